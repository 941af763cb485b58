"""CGPDM API behaviour: shapes, batched rollouts, sampling, persistence, validation, encode."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from cgpdm import CGPDM

D, E, LATENT = 9, 1, 2


def _driven_oscillator(n_seq: int, seed: int, lengths: list[int] | None = None):
    """A damped driven oscillator (2-D state, 1-D control) embedded nonlinearly into D = 9."""
    rng = np.random.default_rng(seed)
    A = np.random.default_rng(123).normal(size=(2, D))  # fixed embedding across calls
    lengths = lengths or [30] * n_seq
    Ys, Us = [], []
    for n in lengths:
        u = 0.5 * np.sin(np.linspace(0, rng.uniform(2, 4), n - 1) + rng.uniform(0, 3))[:, None]
        z = np.zeros((n, 2))
        for t in range(n - 1):
            z[t + 1] = z[t] + 0.2 * np.array([z[t, 1], -z[t, 0] - 0.3 * z[t, 1] + u[t, 0]])
        Ys.append(np.tanh(z @ A) + 0.5 * z[:, :1] ** 2 + 1e-3 * rng.normal(size=(n, D)))
        Us.append(u)
    return Ys, Us


@pytest.fixture(scope="module")
def data():
    return _driven_oscillator(4, seed=0, lengths=[30, 25, 28, 22])


@pytest.fixture(scope="module")
def model(data) -> CGPDM:
    Ys, Us = data
    return CGPDM(latent_dim=LATENT, structure="advanced", seed=0).fit(Ys, Us, max_iter=25, progress=False)


def test_fit_shapes_and_monotone_loss(model: CGPDM, data) -> None:
    Ys, _ = data
    assert [x.shape for x in model.latent_trajectories] == [(n, LATENT) for n in (30, 25, 28, 22)]
    assert model.x0.shape == (LATENT,)
    assert np.allclose(model.x0, np.mean([x[0] for x in model.latent_trajectories], axis=0))
    np.testing.assert_allclose(model.Y_mean, np.concatenate(Ys).mean(0), rtol=1e-12)
    hist = np.array(model.loss_history)
    assert 2 <= len(hist) <= 26  # initial value + one per iteration
    assert np.all(np.diff(hist) <= 1e-9 * np.abs(hist[:-1]))  # strong-Wolfe L-BFGS never increases it
    assert hist[-1] < hist[0]
    assert model.n_loss_evaluations >= len(hist) - 1


def test_predict_rollout_dynamics_decode_shapes(model: CGPDM, data) -> None:
    _, Us = data
    U = Us[0][:12]
    Y_hat, Y_var = model.predict(U, return_var=True)
    assert Y_hat.shape == Y_var.shape == (13, D) and isinstance(Y_hat, np.ndarray)
    assert np.all(Y_var > 0)
    np.testing.assert_array_equal(model.predict(U), Y_hat)
    X, Y = model.rollout(np.stack([U, U[::-1]]))
    assert X.shape == (2, 13, LATENT) and Y.shape == (2, 13, D)
    np.testing.assert_allclose(Y[0], Y_hat, rtol=0, atol=1e-12)
    np.testing.assert_allclose(X[:, 0], np.broadcast_to(model.x0, (2, LATENT)), atol=0)
    X_only, nothing = model.rollout(np.stack([U]), return_Y=False)
    assert nothing is None
    np.testing.assert_allclose(X_only, X[:1], rtol=0, atol=1e-12)
    mean, var = model.dynamics(torch.as_tensor(X[:, 3]), torch.as_tensor(U[3:4]).expand(2, -1))
    assert mean.shape == var.shape == (2, LATENT) and isinstance(mean, torch.Tensor)
    np.testing.assert_allclose(mean[0].numpy(), X[0, 4], atol=1e-12)  # rollout steps with dynamics
    mean, var = model.decode(X[0])
    assert mean.shape == var.shape == (13, D)
    np.testing.assert_allclose(mean.numpy(), Y_hat, atol=1e-12)


def test_batched_rollout_equals_loop_of_single_rollouts(model: CGPDM) -> None:
    rng = np.random.default_rng(5)
    U = 0.5 * rng.normal(size=(6, 15, E))
    x0 = model.x0 + 0.1 * rng.normal(size=(6, LATENT))
    X, Y = model.rollout(U, x0=x0)
    for b in range(6):
        Xb, Yb = model.rollout(U[b : b + 1], x0=x0[b])
        np.testing.assert_allclose(X[b], Xb[0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(Y[b], Yb[0], rtol=0, atol=1e-10)


def test_sampling_is_reproducible_and_matches_the_one_step_distribution(model: CGPDM) -> None:
    U = np.zeros((2, 5, E))
    X1, Y1 = model.rollout(U, n_samples=4, seed=3)
    X2, Y2 = model.rollout(U, n_samples=4, seed=3)
    assert X1.shape == (2, 4, 6, LATENT) and Y1.shape == (2, 4, 6, D)
    assert np.array_equal(X1, X2) and np.array_equal(Y1, Y2)
    assert not np.array_equal(X1, model.rollout(U, n_samples=4, seed=4)[0])
    assert not np.array_equal(X1[0, 0], X1[0, 1])  # samples differ
    # One step from x0: the empirical mean/variance match N(μ_x, v_x W_x⁻²).
    S = 20000
    X, _ = model.rollout(np.zeros((1, 1, E)), n_samples=S, seed=0, return_Y=False)
    mean, var = model.dynamics(torch.as_tensor(model.x0)[None], torch.zeros(1, E))
    step = X[0, :, 1]
    se = np.sqrt(var.numpy()[0] / S)  # standard error of the sample mean
    assert np.all(np.abs(step.mean(0) - mean.numpy()[0]) < 5 * se)
    np.testing.assert_allclose(step.var(0), var.numpy()[0], rtol=5 * np.sqrt(2 / S))


def test_save_load_is_bit_identical(model: CGPDM, data, tmp_path: Path) -> None:
    path = tmp_path / "sub" / "model.cgpdm"
    model.save(path)
    assert sorted(os.listdir(path.parent)) == ["model.cgpdm"]  # atomic: no temp file left
    loaded = CGPDM.load(path)
    U = np.stack([data[1][0][:10], data[1][1][:10]])
    for a, b in zip(model.rollout(U), loaded.rollout(U)):
        assert np.array_equal(a, b)
    assert np.array_equal(model.predict(U[0], return_var=True)[1], loaded.predict(U[0], return_var=True)[1])
    x = torch.as_tensor(model.latent_trajectories[0][:4])
    for a, b in zip(model.dynamics(x, torch.as_tensor(U[0][:4])), loaded.dynamics(x, torch.as_tensor(U[0][:4]))):
        assert torch.equal(a, b)
    assert all(torch.equal(v, loaded.hyperparameters()[k]) for k, v in model.hyperparameters().items())
    assert loaded.loss_history == model.loss_history
    assert loaded.structure == model.structure and loaded.balance == model.balance
    assert float(loaded.loss().detach()) == float(model.loss().detach())


def test_load_rejects_corrupt_truncated_and_foreign_files(model: CGPDM, tmp_path: Path) -> None:
    good = tmp_path / "good.cgpdm"
    model.save(good)
    raw = good.read_bytes()
    truncated = tmp_path / "truncated.cgpdm"
    truncated.write_bytes(raw[: len(raw) // 2])
    corrupt = tmp_path / "corrupt.cgpdm"
    corrupt.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)))
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    for bad in (truncated, corrupt):
        with pytest.raises(ValueError, match="not a readable CGPDM model file"):
            CGPDM.load(bad)
    with pytest.raises(ValueError, match="not a CGPDM model file"):
        CGPDM.load(foreign)
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": "cgpdm", "obj": Path("x")}, pickled)  # arbitrary objects are refused
    with pytest.raises(ValueError, match="CGPDM"):
        CGPDM.load(pickled)
    body = torch.load(good, weights_only=True)
    body["tensors"]["data.Y"] = body["tensors"]["data.Y"][:, :3]
    inconsistent = tmp_path / "inconsistent.cgpdm"
    torch.save(body, inconsistent)
    with pytest.raises(ValueError, match="inconsistent"):
        CGPDM.load(inconsistent)
    with pytest.raises(FileNotFoundError):
        CGPDM.load(tmp_path / "missing.cgpdm")


def test_invalid_training_data_errors_name_the_sequence(data) -> None:
    Ys, Us = data
    m = CGPDM(latent_dim=LATENT)
    bad_len = list(Us)
    bad_len[1] = Us[1][:-3]
    with pytest.raises(ValueError, match=r"Us\[1\].*N_p = 25"):
        m.fit(Ys, bad_len, max_iter=0, progress=False)
    nan = [y.copy() for y in Ys]
    nan[2][4, 1] = np.nan
    with pytest.raises(ValueError, match=r"Ys\[2\].*NaN"):
        m.fit(nan, Us, max_iter=0, progress=False)
    inf_u = [u.copy() for u in Us]
    inf_u[3][0, 0] = np.inf
    with pytest.raises(ValueError, match=r"Us\[3\].*inf"):
        m.fit(Ys, inf_u, max_iter=0, progress=False)
    wrong_d = list(Ys)
    wrong_d[1] = Ys[1][:, :5]
    with pytest.raises(ValueError, match=r"Ys\[1\].*D = 5"):
        m.fit(wrong_d, Us, max_iter=0, progress=False)
    wrong_e = list(Us)
    wrong_e[2] = np.hstack([Us[2], Us[2]])
    with pytest.raises(ValueError, match=r"Us\[2\].*E = 2"):
        m.fit(Ys, wrong_e, max_iter=0, progress=False)
    with pytest.raises(ValueError, match=r"Ys\[1\].*at least 2"):
        m.fit([Ys[0], Ys[1][:1]], [Us[0], Us[1][:0]], max_iter=0, progress=False)
    with pytest.raises(ValueError, match=r"Ys\[0\].*2-D"):
        m.fit([Ys[0][0]], None, max_iter=0, progress=False)
    with pytest.raises(ValueError, match="one array per sequence"):
        m.fit(Ys, Us[:2], max_iter=0, progress=False)
    with pytest.raises(ValueError, match="wrap it in a list"):
        m.fit(Ys[0], Us[0], max_iter=0, progress=False)
    with pytest.raises(ValueError, match="latent_dim"):
        CGPDM(latent_dim=0)
    with pytest.raises(ValueError, match="structure"):
        CGPDM(structure="fancy")
    with pytest.raises(ValueError, match="balance"):
        CGPDM(balance=-1.0)
    for bad in (-0.1, float("nan"), "high", True):
        with pytest.raises(ValueError, match="dynamics_noise_floor"):
            CGPDM(dynamics_noise_floor=bad)
    with pytest.raises(RuntimeError, match="fit"):
        CGPDM().predict(np.zeros((3, 1)))


def test_invalid_prediction_inputs(model: CGPDM) -> None:
    with pytest.raises(ValueError, match=r"U must have shape \[T, E=1\]"):
        model.predict(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="U contains NaN"):
        model.predict(np.full((5, 1), np.nan))
    with pytest.raises(ValueError, match=r"U must have shape \[B, T, E=1\]"):
        model.rollout(np.zeros((5, 1)))
    with pytest.raises(ValueError, match="x0"):
        model.rollout(np.zeros((3, 5, 1)), x0=np.zeros((2, LATENT)))
    with pytest.raises(ValueError, match="n_samples"):
        model.rollout(np.zeros((1, 5, 1)), n_samples=0)
    with pytest.raises(ValueError, match=r"X must have shape \[B, 2\]"):
        model.decode(torch.zeros(4, 3))
    with pytest.raises(ValueError, match="u is required"):
        model.dynamics(torch.zeros(2, LATENT))
    with pytest.raises(ValueError, match=r"Y must have shape \[B, 9\]"):
        model.encode(np.zeros((2, 8)))


def test_plain_gpdm_without_controls() -> None:
    Ys, _ = _driven_oscillator(3, seed=1, lengths=[20, 24, 18])
    m = CGPDM(latent_dim=LATENT).fit(Ys, None, max_iter=10, progress=False)
    assert m.control_dim == 0
    hp = m.hyperparameters()
    assert hp["lambda_x"].shape == (LATENT,) and hp["phi"].shape == (LATENT + 1,)
    Y_hat = m.predict(np.zeros((7, 0)))
    X, Y = m.rollout(np.zeros((3, 7, 0)))
    assert Y_hat.shape == (8, D) and X.shape == (3, 8, LATENT)
    np.testing.assert_allclose(Y[0], Y_hat, atol=1e-12)
    mean, _ = m.dynamics(torch.as_tensor(m.x0)[None])
    np.testing.assert_allclose(mean[0].numpy(), X[0, 1], atol=1e-12)
    with pytest.raises(ValueError, match=r"validation Us is None|E = 0|E=0"):
        m.predict(np.zeros((7, 1)))


def test_constant_output_columns_are_predicted_exactly(data) -> None:
    Ys, Us = data
    Ys_c = [np.hstack([y, np.full((y.shape[0], 1), 0.7)]) for y in Ys]  # e.g. a held node's x
    m = CGPDM(latent_dim=LATENT).fit(Ys_c, Us, max_iter=5, progress=False)
    assert m.balance_value == pytest.approx(D / LATENT)  # λ = D/d counts informative outputs
    assert np.isfinite(m.loss_history).all()
    Y_hat, Y_var = m.predict(Us[0], return_var=True)
    assert np.all(Y_hat[:, -1] == 0.7) and np.all(Y_var[:, -1] == 0)


def test_encode_recovers_latents(model: CGPDM, data) -> None:
    Ys, _ = data
    X_train = torch.as_tensor(np.concatenate(model.latent_trajectories))
    Y_train = torch.as_tensor(np.concatenate(Ys))
    w = model.hyperparameters()["w_y"]
    # encode(decode(x)) = x off the training points (the latent map is injective near the data).
    X_off = X_train[::5] + 0.02
    Y_dec, _ = model.decode(X_off)
    torch.testing.assert_close(model.encode(Y_dec), X_off, rtol=0, atol=1e-5)
    # On training meshes the encoder finds latents that fit them at least as well (W_y-weighted
    # squared residual, the encoder's objective) as the training latents themselves.
    X_map = model.encode(Y_train)
    sse_map = (((model.decode(X_map)[0] - Y_train) * w) ** 2).sum()
    sse_train = (((model.decode(X_train)[0] - Y_train) * w) ** 2).sum()
    assert sse_map <= sse_train * (1 + 1e-6)
    # The full-density objective is optimised too: its optimum scores at least as well as the
    # residual encoder's solution under that objective.
    from cgpdm.model import _EncodeObjective

    density = _EncodeObjective(model, Y_train[:10], None, use_variance=True)
    X_density = model.encode(Y_train[:10], use_variance=True)
    assert torch.all(density(X_density) <= density(X_map[:10]) + 1e-9)
    # A strong prior pins the solution to x_prior; batched rows are independent.
    prior = X_train[:6] + 0.3
    X_pinned = model.encode(Y_train[:6], x_prior=prior, prior_var=1e-10)
    torch.testing.assert_close(X_pinned, prior, rtol=0, atol=1e-4)
    single = model.encode(Y_train[3:4])
    torch.testing.assert_close(single[0], X_map[3], rtol=0, atol=1e-6)


def test_callback_and_validation_early_stopping(data) -> None:
    Ys, Us = data
    seen: list[int] = []
    m = CGPDM(latent_dim=LATENT).fit(Ys[:3], Us[:3], max_iter=12, validation=([Ys[3]], [Us[3]]),
                                      validation_every=3, callback=lambda i, mod: seen.append(i),
                                      progress=False)
    assert seen == list(range(1, len(seen) + 1)) and len(seen) >= 3
    iterations = [i for i, _ in m.validation_history]
    assert iterations[: len(iterations) - 1] == list(range(3, 3 * len(iterations) - 2, 3))
    best = min(e for _, e in m.validation_history)
    # The kept parameters are those of the best check: re-measuring gives the best error.
    assert m._validation_error(m._prepare_sequences([Ys[3]], [Us[3]], "Ys", "Us"), "auto") == \
        pytest.approx(best, rel=1e-9)


def test_fit_backtracks_from_a_singular_line_search_trial(data) -> None:
    """A trial point whose kernel matrix cannot be factorised counts as +inf, not as a crash."""
    from cgpdm import CholeskyError

    Ys, Us = data
    m = CGPDM(latent_dim=LATENT)
    calls = {"n": 0}
    exact = m.loss_terms

    def flaky_loss_terms():
        calls["n"] += 1
        if calls["n"] in (2, 3):
            raise CholeskyError("K_y is not positive definite (simulated)")
        return exact()

    m.loss_terms = flaky_loss_terms
    m.fit(Ys, Us, max_iter=5, progress=False)
    hist = np.array(m.loss_history)
    assert calls["n"] > 4 and np.isfinite(hist).all() and hist[-1] < hist[0]


def test_naive_structure_fits_and_predicts(data) -> None:
    Ys, Us = data
    m = CGPDM(latent_dim=LATENT, structure="naive").fit(Ys, Us, max_iter=10, progress=False)
    assert m.loss_history[-1] < m.loss_history[0]
    assert m.predict(Us[0]).shape == (30, D)
    assert set(m.hyperparameters()) == {"w_y", "beta1", "beta2", "alpha1", "alpha2", "alpha3", "alpha4"}


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu(data) -> None:
    Ys, Us = data
    cpu = CGPDM(latent_dim=LATENT).fit(Ys, Us, max_iter=0, progress=False)
    gpu = CGPDM(latent_dim=LATENT, device="cuda").fit(Ys, Us, max_iter=0, progress=False)
    assert gpu.X.device.type == "cuda"
    assert float(gpu.loss().detach()) == pytest.approx(float(cpu.loss().detach()), rel=1e-9)
    gpu.fit(Ys, Us, max_iter=5, progress=False)
    X, Y = gpu.rollout(np.stack([Us[0], Us[0]]), n_samples=2, seed=0)
    assert X.shape == (2, 2, 30, LATENT) and np.isfinite(Y).all()
    assert gpu.encode(Ys[0][:3]).device.type == "cuda"


@pytest.mark.parametrize("structure", ["advanced", "naive"])
def test_dynamics_noise_floor_bounds_the_fitted_noise_and_survives_save_load(data, structure: str,
                                                                            tmp_path: Path) -> None:
    Ys, Us = data
    r = 0.5
    m = CGPDM(latent_dim=LATENT, structure=structure, dynamics_noise_floor=r, seed=0).fit(
        Ys, Us, max_iter=15, progress=False)
    hp = m.hyperparameters()
    noise = hp["sigma_x"] ** 2 if structure == "advanced" else 1.0 / hp["alpha4"]
    w_x = hp.get("w_x", torch.ones(LATENT))
    whitened = (m.posterior.Delta_train * w_x).square().mean(0)
    assert float(noise) >= r * float(whitened.log().mean().exp()) * (1 - 1e-12)
    unbounded = CGPDM(latent_dim=LATENT, structure=structure, dynamics_noise_floor=None, seed=0).fit(
        Ys, Us, max_iter=15, progress=False)
    assert m.loss_history != unbounded.loss_history  # the option changes the fit
    path = tmp_path / "floor.cgpdm"
    m.save(path)
    loaded = CGPDM.load(path)
    assert loaded.dynamics_noise_floor == r
    assert float(loaded.loss().detach()) == float(m.loss().detach())
    U = np.stack([Us[0][:12], Us[1][:12]])
    assert np.array_equal(m.rollout(U, n_samples=3, seed=1)[0], loaded.rollout(U, n_samples=3, seed=1)[0])


def test_auto_noise_floor_is_off_and_an_explicit_floor_is_active_and_saved(data, tmp_path: Path) -> None:
    Ys, Us = data
    assert CGPDM(structure="naive").dynamics_noise_floor_value is None
    assert CGPDM(structure="advanced").dynamics_noise_floor_value is None
    naive = CGPDM(latent_dim=LATENT, structure="naive", dynamics_noise_floor=0.3, seed=0).fit(
        Ys, Us, max_iter=3, progress=False)
    raw = naive.kernel_x.kernels[-1].log_variance.detach().exp()
    assert float(naive.hyperparameters()["alpha4"] ** -1) > float(raw)  # the floor is active
    naive.save(tmp_path / "naive.cgpdm")
    loaded = CGPDM.load(tmp_path / "naive.cgpdm")
    assert loaded.dynamics_noise_floor == 0.3 and loaded.dynamics_noise_floor_value == 0.3
    assert torch.equal(loaded.hyperparameters()["alpha4"], naive.hyperparameters()["alpha4"])


def test_fixed_latents_keep_the_pca_initialisation_and_still_decrease_the_loss(data) -> None:
    Ys, Us = data
    init = CGPDM(latent_dim=LATENT, seed=0).fit(Ys, Us, max_iter=0, progress=False)
    fixed = CGPDM(latent_dim=LATENT, seed=0).fit(Ys, Us, max_iter=15, optimise_latents=False, progress=False)
    assert torch.equal(fixed.X.detach(), init.X.detach())
    assert fixed.X.requires_grad  # frozen only during the fit
    hist = np.array(fixed.loss_history)
    assert np.all(np.diff(hist) <= 1e-9 * np.abs(hist[:-1])) and hist[-1] < hist[0]
    assert fixed.loss().item() == pytest.approx(hist[-1], rel=1e-12)  # the same objective L_y + λ·L_x
    moved = {k for k, v in fixed.state_dict().items() if not torch.equal(v, init.state_dict()[k])}
    assert "X" not in moved and "log_w_y" in moved and "log_w_x" in moved


def test_latent_warmup_fixes_x_first_then_optimises_it(data) -> None:
    Ys, Us = data
    init = CGPDM(latent_dim=LATENT, seed=0).fit(Ys, Us, max_iter=0, progress=False)
    X_after: dict[int, torch.Tensor] = {}
    m = CGPDM(latent_dim=LATENT, seed=0).fit(Ys, Us, max_iter=10, latent_warmup=4, progress=False,
                                             callback=lambda i, mod: X_after.__setitem__(i, mod.X.detach().clone()))
    assert all(torch.equal(X_after[i], init.X.detach()) for i in range(1, 5))
    assert not torch.equal(m.X.detach(), init.X.detach())
    hist = np.array(m.loss_history)
    assert np.all(np.diff(hist) <= 1e-9 * np.abs(hist[:-1]))  # the restart at the switch never increases it


@pytest.mark.parametrize(("kwargs", "error", "name"), [
    ({"optimise_latents": "no"}, TypeError, "optimise_latents"),
    ({"optimise_latents": 0}, TypeError, "optimise_latents"),
    ({"latent_warmup": -1}, ValueError, "latent_warmup"),
    ({"latent_warmup": 2.5}, ValueError, "latent_warmup"),
    ({"latent_warmup": True}, ValueError, "latent_warmup"),
])
def test_latent_options_are_validated(data, kwargs, error, name) -> None:
    Ys, Us = data
    with pytest.raises(error, match=name):
        CGPDM(latent_dim=LATENT).fit(Ys, Us, max_iter=1, progress=False, **kwargs)


def test_auto_latent_optimisation_is_structure_dependent(data) -> None:
    """``optimise_latents="auto"``: naive keeps the PCA latents, advanced optimises them; a
    requested warm-up means a joint phase follows for both."""
    Ys, Us = data

    def latents(structure: str, **kwargs) -> torch.Tensor:
        return CGPDM(latent_dim=LATENT, structure=structure).fit(Ys, Us, progress=False, **kwargs).X.detach()

    for structure, moves in (("naive", False), ("advanced", True)):
        assert torch.equal(latents(structure, max_iter=8), latents(structure, max_iter=0)) is not moves, structure
    assert not torch.equal(latents("naive", max_iter=8, latent_warmup=3), latents("naive", max_iter=0))
