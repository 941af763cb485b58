"""Exactness of the CGPDM objective and predictions against a dense, independent evaluation
of the paper's equations (Sec. 2.2–2.3), gradients (gradcheck), and the paper's parameter
counts. The reference here builds every kernel matrix entry by entry from the formulas and
uses torch.logdet / torch.linalg.solve; it shares no code with cgpdm.kernels or cgpdm.linalg.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cgpdm import CGPDM, CholeskyError, Linear, Scale, SquaredExponential, WhiteNoise, linalg


@pytest.fixture(autouse=True)
def _float64_default():
    """The reference builds tensors with the default dtype: make it float64 for this module only."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(previous)


# Ragged lengths, several P (the paper's multiple-sequence case uses N − P transitions).
LENGTHS = {1: [9], 2: [6, 9], 3: [5, 8, 6]}
D, d, E = 5, 2, 2


def _random_data(lengths: list[int], D: int, E: int, seed: int):
    rng = np.random.default_rng(seed)
    Ys = [rng.normal(size=(n, D)) + 3.0 for n in lengths]  # non-zero mean: Y_mean must be removed
    Us = [rng.normal(size=(n - 1, E)) for n in lengths] if E else None
    return Ys, Us


def _randomised_model(structure: str, lengths: list[int], E: int = E, seed: int = 0, **options) -> CGPDM:
    """A model with random X and random hyperparameters (not just the initialisation)."""
    Ys, Us = _random_data(lengths, D, E, seed)
    model = CGPDM(latent_dim=d, structure=structure, seed=seed, **options).fit(Ys, Us, max_iter=0, progress=False)
    gen = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for _name, p in model.named_parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    model._refresh_cache()
    return model


# ---------------------------------------------------------------- the dense reference


def _ref_k_y(a: torch.Tensor, b: torch.Tensor, hp: dict, structure: str) -> torch.Tensor:
    """Noise-free k_y(a, b) for two single points, straight from the paper's formulas."""
    if structure == "advanced":  # exp(−‖a − b‖²_{Λ_y⁻¹}), Λ_y⁻¹ = diag(λ_y⁻²)
        return torch.exp(-sum((a[i] - b[i]) ** 2 / hp["lambda_y"][i] ** 2 for i in range(a.numel())))
    return torch.exp(-hp["beta1"] / 2 * sum((a[i] - b[i]) ** 2 for i in range(a.numel())))


def _ref_k_x(a: torch.Tensor, b: torch.Tensor, hp: dict, structure: str) -> torch.Tensor:
    """Noise-free k_x(x̃_a, x̃_b)."""
    n = a.numel()
    if structure == "advanced":
        se = torch.exp(-sum((a[i] - b[i]) ** 2 / hp["lambda_x"][i] ** 2 for i in range(n)))
        a1, b1 = torch.cat([a, a.new_ones(1)]), torch.cat([b, b.new_ones(1)])  # [x̃ᵀ, 1] Φ [x̃′ᵀ, 1]ᵀ
        return se + sum(hp["phi"][i] ** 2 * a1[i] * b1[i] for i in range(n + 1))
    se = hp["alpha1"] * torch.exp(-hp["alpha2"] / 2 * sum((a[i] - b[i]) ** 2 for i in range(n)))
    return se + hp["alpha3"] * sum(a[i] * b[i] for i in range(n))


def _noise(hp: dict, structure: str, which: str) -> torch.Tensor:
    if structure == "advanced":
        return hp[f"sigma_{which}"] ** 2
    return 1.0 / hp["beta2"] if which == "y" else 1.0 / hp["alpha4"]


def _ref_matrix(points: torch.Tensor, k, noise: torch.Tensor) -> torch.Tensor:
    n = points.shape[0]
    K = torch.empty(n, n)
    for r in range(n):
        for s in range(n):
            K[r, s] = k(points[r], points[s]) + (noise if r == s else 0.0)  # Kronecker δ of indices
    return K


def _ref_sequences(model: CGPDM, Ys, Us):
    """Concatenated Y (raw), X, Δ and X̃ built sequence by sequence (no boundary crossing)."""
    Xs = [torch.as_tensor(x) for x in model.latent_trajectories]
    Y = torch.cat([torch.as_tensor(y) for y in Ys])
    Delta = torch.cat([x[1:] - x[:-1] for x in Xs])
    if Us is None:
        X_tilde = torch.cat([x[:-1] for x in Xs])
    else:
        X_tilde = torch.cat([torch.cat([x[:-1], torch.as_tensor(u)[: x.shape[0] - 1]], 1) for x, u in zip(Xs, Us)])
    return Y, torch.cat(Xs), Delta, X_tilde


def _ref_losses(model: CGPDM, Ys, Us) -> tuple[torch.Tensor, torch.Tensor]:
    hp, s = model.hyperparameters(), model.structure
    Y, X, Delta, X_tilde = _ref_sequences(model, Ys, Us)
    Y = Y - Y.mean(0)
    N, Dy = Y.shape
    P = len(Ys)
    W_y2 = torch.diag(hp["w_y"] ** 2)
    K_y = _ref_matrix(X, lambda a, b: _ref_k_y(a, b, hp, s), _noise(hp, s, "y"))
    L_y = (Dy / 2 * torch.logdet(K_y) + 0.5 * torch.trace(torch.linalg.solve(K_y, Y @ W_y2 @ Y.T))
           - N * torch.log(torch.prod(hp["w_y"])))
    w_x = hp["w_x"] if s == "advanced" else torch.ones(X.shape[1])
    K_x = _ref_matrix(X_tilde, lambda a, b: _ref_k_x(a, b, hp, s), _noise(hp, s, "x"))
    L_x = (X.shape[1] / 2 * torch.logdet(K_x)
           + 0.5 * torch.trace(torch.linalg.solve(K_x, Delta @ torch.diag(w_x ** 2) @ Delta.T))
           - (N - P) * torch.log(torch.prod(w_x)))
    return L_y, L_x


# ---------------------------------------------------------------- tests


@pytest.mark.parametrize("structure", ["advanced", "naive"])
@pytest.mark.parametrize("P", [1, 2, 3])
@pytest.mark.parametrize("floor", [None, "auto"])
def test_loss_equals_dense_paper_equations(structure: str, P: int, floor: str | None) -> None:
    model = _randomised_model(structure, LENGTHS[P], seed=P, dynamics_noise_floor=floor)
    Ys, Us = _random_data(LENGTHS[P], D, E, P)
    L_y, L_x = (t.detach() for t in model.loss_terms())
    ref_y, ref_x = _ref_losses(model, Ys, Us)
    # Same math in float64 via different algorithms (Cholesky vs LU): agreement to ~1e-12 relative.
    assert float(L_y) == pytest.approx(float(ref_y), rel=1e-10, abs=1e-9)
    assert float(L_x) == pytest.approx(float(ref_x), rel=1e-10, abs=1e-9)
    # The optimised objective is L_y + λ·L_x with λ = D/d for balance="auto".
    assert float(model.loss().detach()) == pytest.approx(float(ref_y + D / d * ref_x), rel=1e-10)


@pytest.mark.parametrize("structure", ["advanced", "naive"])
def test_loss_plain_gpdm_without_controls(structure: str) -> None:
    model = _randomised_model(structure, LENGTHS[2], E=0, seed=7)
    Ys, _ = _random_data(LENGTHS[2], D, 0, 7)
    ref_y, ref_x = _ref_losses(model, Ys, None)
    L_y, L_x = (t.detach() for t in model.loss_terms())
    assert float(L_y) == pytest.approx(float(ref_y), rel=1e-10)
    assert float(L_x) == pytest.approx(float(ref_x), rel=1e-10)


@pytest.mark.parametrize("structure", ["advanced", "naive"])
def test_balance_one_is_the_paper_objective(structure: str) -> None:
    Ys, Us = _random_data(LENGTHS[2], D, E, 3)
    model = CGPDM(latent_dim=d, structure=structure, balance=1.0, dynamics_noise_floor=None).fit(
        Ys, Us, max_iter=0, progress=False)
    L_y, L_x = (t.detach() for t in model.loss_terms())
    assert float(model.loss().detach()) == pytest.approx(float(L_y + L_x), rel=1e-14)


@pytest.mark.parametrize("structure", ["advanced", "naive"])
@pytest.mark.parametrize("floor", [None, 0.5])
def test_gradcheck_loss_wrt_latents_and_raw_hyperparameters(structure: str, floor: float | None) -> None:
    model = _randomised_model(structure, [4, 5], E=1, seed=11, dynamics_noise_floor=floor)
    names = [n for n, p in model.named_parameters() if p.requires_grad]
    assert "X" in names and len(names) >= 5
    start = tuple(p.detach().clone().requires_grad_(True) for n, p in model.named_parameters() if p.requires_grad)

    def objective(*values: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(model, dict(zip(names, values)), ())

    assert torch.autograd.gradcheck(objective, start, eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("structure", ["advanced", "naive"])
def test_dynamics_noise_floor_is_its_formula_and_keeps_the_paper_equations(structure: str) -> None:
    r = 0.7
    model = _randomised_model(structure, LENGTHS[3], seed=5, dynamics_noise_floor=r)
    Ys, Us = _random_data(LENGTHS[3], D, E, 5)
    hp = model.hyperparameters()
    _, _, Delta, _ = _ref_sequences(model, Ys, Us)
    w_x = hp["w_x"] if structure == "advanced" else torch.ones(d)
    # s = geometric mean over latent dimensions of mean_t (Δ_tj w_x,j)²
    s = math.prod(float(((Delta[:, j] * w_x[j]) ** 2).mean()) for j in range(d)) ** (1 / d)
    raw = float(model.kernel_x.kernels[-1].log_variance.detach().exp())
    assert float(_noise(hp, structure, "x")) == pytest.approx(r * s + raw, rel=1e-12)
    # The floor only reparameterises the noise: L_y, L_x are still the paper's equations at the
    # resulting σ_x², and the objective is still L_y + λ·L_x (no extra term).
    L_y, L_x = (t.detach() for t in model.loss_terms())
    ref_y, ref_x = _ref_losses(model, Ys, Us)
    assert float(L_x) == pytest.approx(float(ref_x), rel=1e-10)
    assert float(model.loss().detach()) == pytest.approx(float(ref_y + D / d * ref_x), rel=1e-10)


def test_without_noise_floor_the_noise_is_the_plain_log_parameter() -> None:
    model = _randomised_model("naive", LENGTHS[2], seed=4, dynamics_noise_floor=None)
    assert model.dynamics_noise_floor_value is None
    noise = model.kernel_x.kernels[-1]
    assert torch.equal(noise.variance, noise.log_variance.exp())  # σ_x² = exp(raw) exactly: the paper's model


@pytest.mark.parametrize("E_dim", [0, 3])
def test_parameter_counts_match_paper(E_dim: int) -> None:
    Ys, Us = _random_data([6, 7], 8, E_dim, 0)
    dd = 3
    adv = CGPDM(latent_dim=dd, structure="advanced").fit(Ys, Us, max_iter=0, progress=False)
    # θ_y = [w_y (D), λ_y (d — the paper's "λ_{y,D}" is a typo), σ_y];
    # θ_x = [w_x (d), λ_x (d+E — the paper's θ_x lists d of them but Λ_x has d+E), φ (d+E+1), σ_x].
    assert adv.n_hyperparameters() == (8 + dd + 1, dd + (dd + E_dim) + (dd + E_dim + 1) + 1)
    shapes = {k: tuple(v.shape) for k, v in adv.hyperparameters().items()}
    assert shapes == {"w_y": (8,), "lambda_y": (dd,), "sigma_y": (), "w_x": (dd,), "lambda_x": (dd + E_dim,),
                      "phi": (dd + E_dim + 1,), "sigma_x": ()}
    naive = CGPDM(latent_dim=dd, structure="naive").fit(Ys, Us, max_iter=0, progress=False)
    assert naive.n_hyperparameters() == (8 + 2, 4)  # θ_y = [w_y, β₁, β₂], θ_x = [α₁ … α₄]
    assert set(naive.hyperparameters()) == {"w_y", "beta1", "beta2", "alpha1", "alpha2", "alpha3", "alpha4"}
    for model in (adv, naive):  # everything trainable besides X is counted
        n_trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
        assert n_trainable - 13 * dd == sum(model.n_hyperparameters())


@pytest.mark.parametrize("structure", ["advanced", "naive"])
def test_dynamics_and_decode_equal_dense_predictive_formulas(structure: str) -> None:
    model = _randomised_model(structure, LENGTHS[3], seed=5)
    Ys, Us = _random_data(LENGTHS[3], D, E, 5)
    hp, s = model.hyperparameters(), structure
    Y, X, Delta, X_tilde = _ref_sequences(model, Ys, Us)
    gen = torch.Generator().manual_seed(0)
    x_star = X[[0, 4, 9]] + 0.2 * torch.randn(3, d, generator=gen)
    u_star = torch.randn(3, E, generator=gen)

    K_x = _ref_matrix(X_tilde, lambda a, b: _ref_k_x(a, b, hp, s), _noise(hp, s, "x"))
    w_x = hp["w_x"] if s == "advanced" else torch.ones(d)
    mean, var = model.dynamics(x_star, u_star)
    for b in range(3):
        xt = torch.cat([x_star[b], u_star[b]])
        k = torch.stack([_ref_k_x(xt, X_tilde[j], hp, s) for j in range(X_tilde.shape[0])])
        mu = x_star[b] + Delta.T @ torch.linalg.solve(K_x, k)  # μ_x = x* + Δᵀ K_x⁻¹ k_x
        v = _ref_k_x(xt, xt, hp, s) + _noise(hp, s, "x") - k @ torch.linalg.solve(K_x, k)
        torch.testing.assert_close(mean[b], mu, rtol=1e-9, atol=1e-11)
        torch.testing.assert_close(var[b], v / w_x ** 2, rtol=1e-8, atol=1e-12)

    K_y = _ref_matrix(X, lambda a, b: _ref_k_y(a, b, hp, s), _noise(hp, s, "y"))
    Y_mean = Y.mean(0)
    mean, var = model.decode(x_star)
    for b in range(3):
        k = torch.stack([_ref_k_y(x_star[b], X[j], hp, s) for j in range(X.shape[0])])
        mu = Y_mean + (Y - Y_mean).T @ torch.linalg.solve(K_y, k)
        v = _ref_k_y(x_star[b], x_star[b], hp, s) + _noise(hp, s, "y") - k @ torch.linalg.solve(K_y, k)
        torch.testing.assert_close(mean[b], mu, rtol=1e-9, atol=1e-10)
        torch.testing.assert_close(var[b], v / hp["w_y"] ** 2, rtol=1e-8, atol=1e-12)


def test_controls_with_unused_last_row_give_identical_loss() -> None:
    Ys, Us = _random_data(LENGTHS[2], D, E, 4)
    rng = np.random.default_rng(1)
    Us_full = [np.vstack([u, rng.normal(size=(1, E))]) for u in Us]  # [N_p, E]: last row unused
    a = CGPDM(latent_dim=d).fit(Ys, Us, max_iter=0, progress=False)
    b = CGPDM(latent_dim=d).fit(Ys, Us_full, max_iter=0, progress=False)
    assert float(a.loss().detach()) == float(b.loss().detach())


def test_pca_initialisation_is_deterministic_and_spans_principal_axes() -> None:
    Ys, Us = _random_data(LENGTHS[3], 6, E, 9)
    X1 = np.concatenate(CGPDM(latent_dim=3).fit(Ys, Us, max_iter=0, progress=False).latent_trajectories)
    X2 = np.concatenate(CGPDM(latent_dim=3).fit(Ys, Us, max_iter=0, progress=False).latent_trajectories)
    assert np.array_equal(X1, X2)
    Yc = np.concatenate(Ys) - np.concatenate(Ys).mean(0)
    _, S, Vt = np.linalg.svd(Yc, full_matrices=False)
    scores = Yc @ Vt[:3].T
    # Same subspace and ordering: each latent column is ± a fixed multiple of a PCA score.
    ratio = X1 / scores
    assert np.allclose(np.abs(ratio), np.abs(ratio[0, 0]), rtol=1e-8)
    assert X1[:, 0].std() == pytest.approx(1.0, rel=1e-12)


# ---------------------------------------------------------------- linalg and kernels


def test_cholesky_escalates_jitter_then_names_the_matrix() -> None:
    v = torch.tensor([[1.0, 2.0, 3.0]])
    singular = v.T @ v  # PSD, rank 1: plain Cholesky fails
    assert int(torch.linalg.cholesky_ex(singular).info) != 0
    L = linalg.cholesky(singular, "K_test")
    assert torch.allclose(L @ L.T, singular, atol=1e-3)
    with pytest.raises(CholeskyError, match="K_bad"):
        linalg.cholesky(-torch.eye(3), "K_bad")
    with pytest.raises(CholeskyError, match="K_nan.*NaN"):
        linalg.cholesky(torch.full((2, 2), math.nan), "K_nan")


def test_gaussian_energy_value_and_gradient() -> None:
    gen = torch.Generator().manual_seed(0)
    A = torch.randn(6, 6, generator=gen)
    K = (A @ A.T + 6 * torch.eye(6)).requires_grad_(True)
    B = torch.randn(6, 3, generator=gen, requires_grad=True)
    value = linalg.gaussian_energy(K, B, 2.5)
    ref = 2.5 / 2 * torch.logdet(K) + 0.5 * torch.trace(B.T @ torch.linalg.solve(K, B))
    assert float(value.detach()) == pytest.approx(float(ref.detach()), rel=1e-12)
    # Gradient w.r.t. a symmetric parameterisation of K (as kernels build it) and w.r.t. B.
    S = A.detach().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda S, B: linalg.gaussian_energy(S @ S.T + 6 * torch.eye(6), B, 2.5),
                                    (S, B.detach().clone().requires_grad_(True)))


def test_kernel_conventions_and_noise_on_training_diagonal_only() -> None:
    gen = torch.Generator().manual_seed(0)
    X1, X2 = torch.randn(4, 2, generator=gen), torch.randn(3, 2, generator=gen)
    # ARD with λ = √2 (paper's no-½ convention) equals the isotropic precision-1 (½) convention.
    ard = SquaredExponential(2, ard=True, lengthscale=math.sqrt(2.0))
    iso = SquaredExponential(2, ard=False, precision=1.0)
    torch.testing.assert_close(ard(X1, X2), iso(X1, X2), rtol=1e-13, atol=0.0)
    torch.testing.assert_close(iso(X1, X2), torch.exp(-0.5 * torch.cdist(X1, X2) ** 2), rtol=1e-12, atol=0.0)
    k = SquaredExponential(2) + Linear(2, ard=True, bias=True, phi=torch.tensor([0.5, 2.0, 3.0])) \
        + WhiteNoise(0.25)
    assert len(k.kernels) == 3  # + flattens into one Sum
    lin = (X1 * torch.tensor([0.25, 4.0])) @ X1.T + 9.0
    torch.testing.assert_close(k(X1), torch.exp(-torch.cdist(X1, X1) ** 2) + lin + 0.25 * torch.eye(4))
    torch.testing.assert_close(k(X1, X1), torch.exp(-torch.cdist(X1, X1) ** 2) + lin)  # cross: no δ
    torch.testing.assert_close(k.diag(X1), k(X1).diagonal())
    M = torch.randn(3, 2, generator=gen)
    torch.testing.assert_close(k.cross_matmul(X1, X2, M), k(X1, X2) @ M)
    scaled = Scale(SquaredExponential(2, ard=False, precision=2.0), variance=3.0)
    torch.testing.assert_close(scaled(X1, X2), 3.0 * torch.exp(-torch.cdist(X1, X2) ** 2))
    assert k.n_hyperparameters() == 2 + 3 + 1
    with pytest.raises(ValueError, match="positive"):
        WhiteNoise(-1.0)
