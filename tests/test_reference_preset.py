"""cgpdm.presets: ``fit(..., preset="reference")`` reproduces the reference implementation's training
(issue #29): its initialisation, kernels, noise floors, balance, L-BFGS schedule and rollout start;
the advanced dynamics kernel (SE + linear with bias + white noise) against a dense evaluation and
``gradcheck``; and the default fit's selection by held-out error when validation data is given."""

from __future__ import annotations

import copy
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.func import functional_call

from cgpdm import CGPDM, PRESETS, PCALinear, SparseCGPDM
from cgpdm.fitting import FitOptions
from cgpdm.kernels import Linear, SquaredExponential, WhiteNoise
from cgpdm.metrics import prediction_error
from cgpdm.presets import REFERENCE, Preset, resolve_preset
from tests.synthetic import pendulum_sequences


def _data(seed: int = 0, n: int = 3, steps: int = 12) -> tuple[list[np.ndarray], list[np.ndarray]]:
    Ys, Us, _ = pendulum_sequences(n, steps, seed, noise_std=0.01)
    return Ys, Us


def _fit(max_iter: int | None = None, **options: object) -> CGPDM:
    Ys, Us = _data()
    if max_iter is not None:
        options["max_iter"] = max_iter
    return CGPDM(3, seed=0).fit(Ys, Us, preset="reference", progress=False, **options)


# ---------------------------------------------------------------- the listed settings


def test_the_reference_preset_lists_the_reference_settings() -> None:
    assert PRESETS["reference"] is REFERENCE and resolve_preset("reference") is REFERENCE
    assert REFERENCE.fit == {"max_iter": 26, "step_iterations": 20, "lr": 0.01, "history_size": 7, "max_eval": 25,
                             "tolerance_grad": 1e-7, "tolerance_change": 1e-9, "tol": None,
                             "optimise_latents": True, "latent_warmup": 0}
    assert REFERENCE.init == "reference" and REFERENCE.balance == 1.0
    assert REFERENCE.noise_std_floors == (1e-3, 1e-3) and REFERENCE.noise_floors == pytest.approx((1e-6, 1e-6))
    opts = FitOptions.from_kwargs({"preset": "reference"})
    assert (opts.max_iter, opts.step_iterations, opts.lr, opts.history_size, opts.tol) == (26, 20, 0.01, 7, None)
    assert opts.validation is None and opts.patience is None  # no early stopping, no validation
    # options given with the preset override its optimiser options, and only those
    opts = FitOptions.from_kwargs({"preset": "reference", "max_iter": 3})
    assert (opts.max_iter, opts.lr, opts.step_iterations) == (3, 0.01, 20)


def test_initialisation_kernels_floors_and_balance_at_the_start() -> None:
    Ys, Us = _data()
    model = _fit(max_iter=0)
    assert model.preset is REFERENCE and model.n_iterations == 0
    # X: the unscaled PCA scores of the stacked, centred training meshes (sign per axis free)
    Y = np.concatenate(Ys)
    Yc = Y - Y.mean(0)
    _, _, Vt = np.linalg.svd(Yc, full_matrices=False)
    scores = Yc @ Vt[:3].T
    X = model.X.detach().numpy()
    signs = np.sign((X * scores).sum(0))
    np.testing.assert_allclose(X, scores * signs, atol=1e-9)
    # the advanced kernels, every parameter at 1
    ky, kx = model.kernel_y.parts, model.kernel_x.parts
    assert [type(k) for k in ky] == [SquaredExponential, WhiteNoise]
    assert [type(k) for k in kx] == [SquaredExponential, Linear, WhiteNoise]
    assert isinstance(kx[1], Linear) and kx[1].ard and kx[1].bias
    assert ky[0].ard and kx[0].ard and kx[0].input_dim == 3 + 1
    hp = model.hyperparameters()
    for name in ("w_y", "lambda_y", "w_x", "lambda_x", "phi"):
        np.testing.assert_allclose(hp[name].numpy(), 1.0, rtol=0, atol=1e-12, err_msg=name)
    assert hp["phi"].numel() == 3 + 1 + 1  # [x̃; 1]: the bias weight
    # σ² = σ_num² + exp(raw), raw at 0 (σ = 1 above the floor); σ_num = 1e-3 on both GPs
    for noise in (ky[1], kx[2]):
        assert isinstance(noise, WhiteNoise)
        assert noise.floor == pytest.approx(1e-6, rel=1e-12)
        assert float(noise.log_variance.detach()) == pytest.approx(0.0, abs=1e-12)
    assert model.dynamics_noise_floor_value is None  # no relative floor beside the absolute ones
    # L_y + L_x, balance 1, although the model's own balance is "auto" (D/d)
    assert model.balance == "auto" and model.balance_value == 1.0
    L_y, L_x = model.loss_terms()
    assert float(model.loss().detach()) == pytest.approx(float((L_y + L_x).detach()), rel=1e-14)


def test_the_schedule_is_26_steps_of_at_most_20_lbfgs_iterations() -> None:
    model = _fit()
    assert model.n_iterations == 26 and len(model.loss_history) == 27
    assert 26 < model.n_lbfgs_iterations <= 520
    assert model.validation_history == []
    assert model.loss_history[-1] < model.loss_history[0]
    # the floors hold after training
    for noise in (model.kernel_y.parts[-1], model.kernel_x.parts[-1]):
        assert isinstance(noise, WhiteNoise) and float(noise.variance.detach()) > 1e-6


def test_the_fit_is_the_reference_training_loop() -> None:
    """The preset's fit equals ``torch.optim.LBFGS(lr=0.01, max_iter=20, history_size=7,
    line_search_fn="strong_wolfe")`` stepped by hand on ``L_y + L_x`` from the preset's start."""
    Ys, Us = _data()
    epochs = 4
    start = _fit(max_iter=0)
    manual = copy.deepcopy(start)
    params = list(manual.parameters())
    optimizer = torch.optim.LBFGS(params, lr=0.01, max_iter=20, history_size=7, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        optimizer.zero_grad()
        L_y, L_x = manual.loss_terms()
        loss = L_y + 1.0 * L_x
        loss.backward()
        return loss

    for _ in range(epochs):
        optimizer.step(closure)
    fitted = _fit(max_iter=epochs)
    n_iter = optimizer.state[params[0]]["n_iter"]
    assert fitted.n_lbfgs_iterations == n_iter and fitted.n_iterations == epochs
    for (name, a), b in zip(fitted.named_parameters(), manual.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12, msg=name)


def test_the_rollout_starts_from_the_mean_of_the_training_first_latent_states() -> None:
    Ys, Us = _data()
    model = _fit(max_iter=2)
    first = np.stack([traj[0] for traj in model.latent_trajectories])
    np.testing.assert_allclose(model.x0, first.mean(0), rtol=0, atol=1e-14)
    X, Y = model.rollout(np.asarray(Us[0])[None])
    assert Y is not None
    np.testing.assert_allclose(X[0, 0], model.x0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(model.predict(Us[0]), Y[0], rtol=0, atol=1e-12)


def test_save_and_load_keep_the_preset(tmp_path: Path) -> None:
    model = _fit(max_iter=2)
    Ys, Us = _data()
    model.save(tmp_path / "reference.cgpdm")
    loaded = CGPDM.load(tmp_path / "reference.cgpdm")
    assert loaded.preset is not None and loaded.preset.name == "reference"
    assert loaded.preset.model_config() == REFERENCE.model_config()
    assert loaded.balance_value == 1.0 and loaded.n_lbfgs_iterations == model.n_lbfgs_iterations
    assert loaded.kernel_x.parts[-1].floor == model.kernel_x.parts[-1].floor  # type: ignore[union-attr]
    np.testing.assert_array_equal(loaded.predict(Us[0]), model.predict(Us[0]))


# ---------------------------------------------------------------- bad presets


def test_bad_presets_are_refused_with_the_allowed_names() -> None:
    Ys, Us = _data()
    with pytest.raises(ValueError, match=r"allowed: \['default', 'reference'\]"):
        CGPDM(3).fit(Ys, Us, preset="paper")
    with pytest.raises(TypeError, match="preset"):
        CGPDM(3).fit(Ys, Us, preset=3)
    with pytest.raises(ValueError, match="structure"):
        CGPDM(3, structure="naive").fit(Ys, Us, preset="reference", max_iter=0)
    with pytest.raises(ValueError, match="dynamics_noise_floor"):
        CGPDM(3, dynamics_noise_floor=1.0).fit(Ys, Us, preset="reference", max_iter=0)
    with pytest.raises(ValueError, match="no preset"):
        SparseCGPDM(3, inducing=5).fit(Ys, Us, preset="reference", max_iter=0)
    with pytest.raises(ValueError, match="no preset"):
        PCALinear(3).fit(Ys, Us, preset="reference")
    with pytest.raises(ValueError, match="init"):
        Preset(name="x", init="zeros")
    with pytest.raises(ValueError, match="Preset.fit"):
        Preset(name="x", fit={"validation": None})
    with pytest.raises(ValueError, match="advanced"):
        Preset(name="x", noise_std_floors=(1e-3, 1e-3))
    with pytest.raises(ValueError, match="tol"):
        FitOptions(tol=-1.0)
    with pytest.raises(ValueError, match="lr"):
        FitOptions(lr=0.0)


def test_a_failed_preset_fit_leaves_the_previous_fit() -> None:
    Ys, Us = _data()
    model = CGPDM(3, dynamics_noise_floor=1.0, seed=0).fit(Ys, Us, max_iter=2, progress=False)
    before = model.predict(Us[0])
    with pytest.raises(ValueError):
        model.fit(Ys, Us, preset="reference")
    assert model.preset is None
    np.testing.assert_array_equal(model.predict(Us[0]), before)


def test_default_preset_is_the_default_fit_and_ablations_compose() -> None:
    Ys, Us = _data()
    plain = CGPDM(3, seed=0).fit(Ys, Us, max_iter=5, progress=False)
    named = CGPDM(3, seed=0).fit(Ys, Us, max_iter=5, progress=False, preset="default")
    assert named.loss_history == plain.loss_history
    # one factor of the reference at a time on top of the defaults
    init_only = replace(PRESETS["default"], name="init", init="reference", structures=("advanced",))
    model = CGPDM(3, seed=0).fit(Ys, Us, max_iter=0, preset=init_only)
    assert model.balance_value == plain.balance_value != 1.0
    assert model.kernel_x.parts[-1].floor == 0.0  # type: ignore[union-attr]
    np.testing.assert_allclose(model.hyperparameters()["phi"].numpy(), 1.0, atol=1e-12)
    floors_only = replace(PRESETS["default"], name="floors", noise_std_floors=(1e-3, 1e-3), structures=("advanced",))
    model = CGPDM(3, seed=0).fit(Ys, Us, max_iter=0, preset=floors_only)
    assert model.kernel_y.parts[-1].floor == pytest.approx(1e-6)  # type: ignore[union-attr]
    np.testing.assert_array_equal(model.X.detach().numpy(), plain_start(Ys, Us))


def plain_start(Ys: list[np.ndarray], Us: list[np.ndarray]) -> np.ndarray:
    return CGPDM(3, seed=0).fit(Ys, Us, max_iter=0).X.detach().numpy()


# ---------------------------------------------------------------- the dynamics kernel


def _reference_dynamics_kernel(input_dim: int, seed: int = 0) -> tuple[SquaredExponential, Linear, WhiteNoise]:
    g = torch.Generator().manual_seed(seed)
    se = SquaredExponential(input_dim, ard=True, lengthscale=0.5 + torch.rand(input_dim, generator=g))
    lin = Linear(input_dim, ard=True, bias=True, phi=0.5 + torch.rand(input_dim + 1, generator=g))
    noise = WhiteNoise(variance=0.3 + 1e-6, floor=1e-6)
    return se, lin, noise


def test_the_dynamics_kernel_is_se_plus_linear_with_bias_plus_noise_densely() -> None:
    se, lin, noise = _reference_dynamics_kernel(4)
    kernel = se + lin + noise
    g = torch.Generator().manual_seed(1)
    X1 = torch.randn(7, 4, generator=g, dtype=torch.float64)
    X2 = torch.randn(5, 4, generator=g, dtype=torch.float64)
    lam, phi, var = se.lengthscale.detach(), lin.phi.detach(), float(noise.variance.detach())

    def dense(A: torch.Tensor, B: torch.Tensor, same: bool) -> torch.Tensor:
        K = torch.empty(A.shape[0], B.shape[0], dtype=torch.float64)
        for i in range(A.shape[0]):
            for j in range(B.shape[0]):
                se_ij = torch.exp(-(((A[i] - B[j]) / lam) ** 2).sum())
                lin_ij = (phi[:4] ** 2 * A[i] * B[j]).sum() + phi[4] ** 2
                K[i, j] = se_ij + lin_ij + (var if same and i == j else 0.0)
        return K

    with torch.no_grad():
        torch.testing.assert_close(kernel(X1), dense(X1, X1, True), rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(kernel(X1, X2), dense(X1, X2, False), rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(kernel.diag(X1), torch.diagonal(dense(X1, X1, True)), rtol=1e-12, atol=1e-12)
        M = torch.randn(5, 3, generator=g, dtype=torch.float64)
        torch.testing.assert_close(kernel.cross_matmul(X1, X2, M), dense(X1, X2, False) @ M, rtol=1e-12, atol=1e-12)
    assert kernel.n_hyperparameters() == 4 + 5 + 1


def test_the_dynamics_kernel_gradients_pass_gradcheck() -> None:
    se, lin, noise = _reference_dynamics_kernel(3, seed=2)
    kernel = (se + lin + noise).double()
    names = [name for name, _ in kernel.named_parameters()]
    g = torch.Generator().manual_seed(3)
    X1 = torch.randn(5, 3, generator=g, dtype=torch.float64, requires_grad=True)
    X2 = torch.randn(4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    raw = tuple(p.detach().clone().requires_grad_(True) for p in kernel.parameters())

    def train(X: torch.Tensor, *values: torch.Tensor) -> torch.Tensor:
        return functional_call(kernel, dict(zip(names, values)), (X,))

    def cross(A: torch.Tensor, B: torch.Tensor, *values: torch.Tensor) -> torch.Tensor:
        return functional_call(kernel, dict(zip(names, values)), (A, B))

    assert torch.autograd.gradcheck(train, (X1, *raw))
    assert torch.autograd.gradcheck(cross, (X1, X2, *raw))


def test_the_reference_objective_gradients_pass_gradcheck() -> None:
    """L_y + L_x at the reference start, w.r.t. X and every raw hyperparameter (float64)."""
    Ys, Us = _data(n=2, steps=6)
    model = CGPDM(3, seed=0).fit(Ys, Us, max_iter=0, preset="reference")
    names = [name for name, _ in model.named_parameters()]
    values = tuple(p.detach().clone().requires_grad_(True) for p in model.parameters())

    def objective(*vals: torch.Tensor) -> torch.Tensor:
        return functional_call(model, dict(zip(names, vals)), ())

    assert torch.autograd.gradcheck(objective, values, atol=1e-6, rtol=1e-5)


# ---------------------------------------------------------------- the evidence: held-out selection


def test_the_default_fit_selects_by_held_out_error_when_validation_is_given() -> None:
    """``FitOptions.validation``: the default fit checks the open-loop error on the held-out
    sequences every ``validation_every`` iterations and keeps the parameters of the best check."""
    Ys, Us = _data(n=4, steps=15)
    Ys_val, Us_val = _data(seed=7, n=2, steps=15)
    model = CGPDM(3, seed=0).fit(Ys, Us, max_iter=30, validation=(Ys_val, Us_val), validation_every=5,
                                 validation_metric="rmse", progress=False)
    checks = model.validation_history
    assert [i for i, _ in checks][:-1] == list(range(5, 5 * len(checks) - 4, 5))
    assert checks[-1][0] == model.n_iterations
    best = min(e for _, e in checks)
    true = np.concatenate(Ys_val)
    pred = np.concatenate([model.predict(u) for u in Us_val])
    assert prediction_error(true, pred, "rmse") == pytest.approx(best, rel=1e-9)


def test_the_default_fit_stops_by_held_out_error_with_patience() -> None:
    Ys, Us = _data(n=4, steps=15)
    Ys_val, Us_val = _data(seed=7, n=2, steps=15)
    model = CGPDM(3, seed=0).fit(Ys, Us, max_iter=200, tol=0.0, validation=(Ys_val, Us_val), validation_every=2,
                                 patience=2, validation_metric="rmse", progress=False)
    errors = [e for _, e in model.validation_history]
    best_at = int(np.argmin(errors))
    stopped_early = model.n_iterations < 200
    assert stopped_early, "the held-out error never stalled for 2 checks"
    # stopped by the held-out error: exactly `patience` checks after the best, whose parameters are kept
    assert len(errors) - 1 - best_at == 2 and model.n_iterations == model.validation_history[-1][0]
    true = np.concatenate(Ys_val)
    pred = np.concatenate([model.predict(u) for u in Us_val])
    assert prediction_error(true, pred, "rmse") == pytest.approx(errors[best_at], rel=1e-9)
    assert errors[best_at] == min(errors)


def test_the_reference_preset_with_validation_selects_too() -> None:
    Ys, Us = _data(n=3, steps=12)
    Ys_val, Us_val = _data(seed=7, n=2, steps=12)
    model = CGPDM(3, seed=0).fit(Ys, Us, preset="reference", max_iter=6, validation=(Ys_val, Us_val),
                                 validation_every=2, validation_metric="rmse", progress=False)
    assert [i for i, _ in model.validation_history] == [2, 4, 6]
    true = np.concatenate(Ys_val)
    pred = np.concatenate([model.predict(u) for u in Us_val])
    assert prediction_error(true, pred, "rmse") == pytest.approx(min(e for _, e in model.validation_history),
                                                                 rel=1e-9)
