"""cgpdm.baselines.PCALinear: the closed-form math, the CGPDM API it shares, persistence, validation."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

import cgpdm
from cgpdm import CGPDM, PCALinear
from tests.synthetic import pendulum_sequences

D, LATENT = 60, 3


@pytest.fixture(scope="module")
def data():
    """Four ragged pendulum sequences (D = 60, E = 1); controls [N_p − 1, 1]."""
    Ys, Us, _ = pendulum_sequences(4, 40, seed=0)
    Ys = [Ys[0], Ys[1][:31], Ys[2][:36], Ys[3]]
    Us = [Us[0], Us[1][:30], Us[2][:35], Us[3]]
    return Ys, Us


@pytest.fixture(scope="module")
def model(data) -> PCALinear:
    return PCALinear(LATENT, seed=0).fit(*data)


def _numpy_reference(Ys, Us, d):
    """The baseline written out by hand: SVD, scores, per-sequence lstsq of [x, u, 1] -> Δ."""
    Y = np.concatenate(Ys)
    mean = Y.mean(0)
    _, _, vt = np.linalg.svd(Y - mean, full_matrices=False)
    V = vt[:d].T
    V = V * np.sign(V[np.abs(V).argmax(0), np.arange(d)])  # the library's sign convention
    inputs, deltas, starts, resid = [], [], [], []
    for Y_p, U_p in zip(Ys, Us):
        X_p = (Y_p - mean) @ V
        inputs.append(np.hstack([X_p[:-1], U_p[: len(X_p) - 1], np.ones((len(X_p) - 1, 1))]))
        deltas.append(np.diff(X_p, axis=0))
        starts.append(X_p[0])
        resid.append(Y_p - mean - X_p @ V.T)
    Z, Delta = np.concatenate(inputs), np.concatenate(deltas)
    coef, *_ = np.linalg.lstsq(Z, Delta, rcond=None)
    return dict(mean=mean, V=V, coef=coef, x0=np.mean(starts, axis=0),
                dyn_var=((Delta - Z @ coef) ** 2).mean(0), obs_var=(np.concatenate(resid) ** 2).mean(0))


def test_equals_a_hand_written_numpy_least_squares_fit(model: PCALinear, data) -> None:
    Ys, Us = data
    ref = _numpy_reference(Ys, Us, LATENT)
    np.testing.assert_allclose(model.components, ref["V"], atol=1e-10)
    A, B, c = model.coefficients
    np.testing.assert_allclose(np.vstack([A.T, B.T, c[None]]), ref["coef"], atol=1e-10)
    np.testing.assert_allclose(model.x0, ref["x0"], atol=1e-12)
    np.testing.assert_allclose(model.Y_mean, ref["mean"], atol=1e-14)
    # Open-loop prediction: x ← x + [x, u, 1] C from x0, decoded by the PCA inverse.
    U = Us[1]
    x, X = ref["x0"], [ref["x0"]]
    for u in U:
        x = x + np.concatenate([x, u, [1.0]]) @ ref["coef"]
        X.append(x)
    Y_ref = np.stack(X) @ ref["V"].T + ref["mean"]
    Y_hat, Y_var = model.predict(U, return_var=True)
    np.testing.assert_allclose(Y_hat, Y_ref, atol=1e-10)
    np.testing.assert_allclose(Y_var, np.broadcast_to(ref["obs_var"], Y_ref.shape), rtol=1e-9)
    mean, var = model.dynamics(torch.as_tensor(np.stack(X[:2])), torch.as_tensor(U[:2]))
    np.testing.assert_allclose(mean.numpy(), np.stack(X[1:3]), atol=1e-10)
    np.testing.assert_allclose(var.numpy(), np.broadcast_to(ref["dyn_var"], (2, LATENT)), rtol=1e-9)
    np.testing.assert_allclose(model.encode(Ys[2]).numpy(), (Ys[2] - ref["mean"]) @ ref["V"], atol=1e-10)
    np.testing.assert_allclose(np.concatenate(model.latent_trajectories),
                               (np.concatenate(Ys) - ref["mean"]) @ ref["V"], atol=1e-10)
    assert model.sequence_lengths == [41, 31, 36, 41]
    assert (model.latent_dim, model.observation_dim, model.control_dim) == (LATENT, D, 1)


def test_encode_with_a_prior_is_the_gaussian_posterior_mean(model: PCALinear, data) -> None:
    """Against the posterior of y ~ N(Y_mean + V x, σ² I), x ~ N(μ, diag v), by normal equations."""
    Y = data[0][0][:5]
    V, mean = model.components, model.Y_mean
    sigma2 = model.decode(torch.zeros(1, LATENT))[1].numpy()[0].mean()
    mu = np.random.default_rng(0).normal(size=(5, LATENT))
    v = np.array([1e-3, 1e-2, 1e-1])
    precision = V.T @ V / sigma2 + np.diag(1 / v)
    expected = np.linalg.solve(precision, ((Y - mean) @ V / sigma2 + mu / v).T).T
    np.testing.assert_allclose(model.encode(Y, x_prior=mu, prior_var=v).numpy(), expected, rtol=1e-9)
    pinned = model.encode(Y, x_prior=mu, prior_var=1e-30)
    np.testing.assert_allclose(pinned.numpy(), mu, atol=1e-12)


def test_rollout_batched_equals_looped_and_sampling_is_seeded(model: PCALinear) -> None:
    rng = np.random.default_rng(3)
    U = rng.normal(size=(5, 12, 1))
    x0 = model.x0 + 0.1 * rng.normal(size=(5, LATENT))
    X, Y = model.rollout(U, x0=x0)
    assert X.shape == (5, 13, LATENT) and Y.shape == (5, 13, D)
    for b in range(5):
        Xb, Yb = model.rollout(U[b:b + 1], x0=x0[b])
        np.testing.assert_allclose(X[b], Xb[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(Y[b], Yb[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.rollout(U[:1])[1][0], model.predict(U[0]), atol=1e-12)
    Xs, Ys = model.rollout(U, n_samples=4, seed=7)
    assert Xs.shape == (5, 4, 13, LATENT) and Ys.shape == (5, 4, 13, D)
    assert np.array_equal(Xs, model.rollout(U, n_samples=4, seed=7)[0])
    assert not np.array_equal(Xs, model.rollout(U, n_samples=4, seed=8)[0])
    # One sampled step: empirical mean/variance match dynamics(x0, u).
    S = 20000
    step = model.rollout(np.zeros((1, 1, 1)), n_samples=S, seed=0, return_Y=False)[0][0, :, 1]
    mean, var = model.dynamics(torch.as_tensor(model.x0)[None], torch.zeros(1, 1))
    assert np.all(np.abs(step.mean(0) - mean.numpy()[0]) < 5 * np.sqrt(var.numpy()[0] / S))
    np.testing.assert_allclose(step.var(0), var.numpy()[0], rtol=5 * np.sqrt(2 / S))
    assert model.rollout(U, return_Y=False)[1] is None


def test_swaps_in_for_cgpdm_fit_options_and_validation(data) -> None:
    Ys, Us = data
    m = PCALinear(LATENT).fit(Ys[:3], Us[:3], max_iter=50, tol=1e-6, progress=False, history_size=10,
                              optimise_latents=False, latent_warmup=0, callback=lambda i, mod: None,
                              validation=([Ys[3]], [Us[3]]), validation_every=5, patience=2)
    assert len(m.validation_history) == 1 and m.validation_history[0][0] == 0
    assert m.validation_history[0][1] == pytest.approx(
        cgpdm.prediction_error(Ys[3], m.predict(Us[3]), "auto"), rel=1e-12)
    with pytest.raises(TypeError):
        m.fit(Ys, Us, unknown_option=1)


def test_constant_columns_and_plain_gpdm(data) -> None:
    Ys, Us = data
    Ys_c = [np.hstack([y, np.full((len(y), 1), 0.7)]) for y in Ys]
    m = PCALinear(LATENT).fit(Ys_c, Us)
    Y_hat, Y_var = m.predict(np.zeros((6, 1)), return_var=True)
    assert np.all(Y_hat[:, -1] == m.Y_mean[-1]) and np.all(Y_var[:, -1] == 0)
    np.testing.assert_allclose(m.Y_mean[-1], 0.7, rtol=1e-15)
    free = PCALinear(2).fit(Ys, None)
    assert free.control_dim == 0
    X, Y = free.rollout(np.zeros((2, 5, 0)))
    assert X.shape == (2, 6, 2) and Y.shape == (2, 6, D)
    np.testing.assert_allclose(free.dynamics(torch.as_tensor(X[:, 0]))[0].numpy(), X[:, 1], atol=1e-12)


def test_save_load_is_bit_identical_and_checked(model: PCALinear, data, tmp_path: Path) -> None:
    path = tmp_path / "sub" / "baseline.cgpdm"
    model.save(path)
    assert os.listdir(path.parent) == ["baseline.cgpdm"]
    loaded = PCALinear.load(path)
    U = np.random.default_rng(0).normal(size=(3, 9, 1))
    for a, b in zip(model.rollout(U, n_samples=2, seed=1), loaded.rollout(U, n_samples=2, seed=1)):
        assert np.array_equal(a, b)
    Y = data[0][0][:4]
    x = model.encode(Y)
    for a, b in (*zip(model.decode(x), loaded.decode(x)), (x, loaded.encode(Y)),
                 *zip(model.dynamics(x, torch.zeros(4, 1)), loaded.dynamics(x, torch.zeros(4, 1)))):
        assert torch.equal(a, b)
    assert np.array_equal(model.x0, loaded.x0) and loaded.sequence_lengths == model.sequence_lengths
    body = torch.load(path, weights_only=True)
    body["tensors"]["param.coef"] = body["tensors"]["param.coef"] * 1.01
    torch.save(body, tmp_path / "tampered.cgpdm")
    with pytest.raises(ValueError, match="inconsistent.*coef"):
        PCALinear.load(tmp_path / "tampered.cgpdm")
    gp = CGPDM(latent_dim=2).fit(data[0], data[1], max_iter=0, progress=False)
    gp.save(tmp_path / "gp.cgpdm")
    with pytest.raises(ValueError, match="not a PCALinear"):
        PCALinear.load(tmp_path / "gp.cgpdm")
    with pytest.raises(ValueError, match="PCALinear"):
        CGPDM.load(path)


@pytest.mark.parametrize(("call", "name"), [
    (lambda m, d: PCALinear(0), "latent_dim"),
    (lambda m, d: PCALinear(2.5), "latent_dim"),
    (lambda m, d: PCALinear(dtype=torch.int64), "dtype"),
    (lambda m, d: PCALinear(D + 1).fit(*d), "latent_dim"),
    (lambda m, d: PCALinear().fit(d[0], d[1][:2]), "Us"),
    (lambda m, d: PCALinear().fit([d[0][0], d[0][1][:, :5]], d[1][:2]), r"Ys\[1\]"),
    (lambda m, d: PCALinear().fit(d[0][0], d[1][0]), "wrap it in a list"),
    (lambda m, d: PCALinear().fit(*d, max_iter=-1), "max_iter"),
    (lambda m, d: PCALinear().fit(*d, validation=(d[0],)), "validation"),
    (lambda m, d: m.predict(np.zeros((4, 2))), "U"),
    (lambda m, d: m.predict(np.full((4, 1), np.nan)), "U contains NaN"),
    (lambda m, d: m.rollout(np.zeros((4, 1))), "U"),
    (lambda m, d: m.rollout(np.zeros((2, 4, 1)), x0=np.zeros((3, LATENT))), "x0"),
    (lambda m, d: m.rollout(np.zeros((2, 4, 1)), n_samples=0), "n_samples"),
    (lambda m, d: m.dynamics(torch.zeros(2, LATENT)), "u is required"),
    (lambda m, d: m.decode(torch.zeros(2, LATENT + 1)), "X"),
    (lambda m, d: m.encode(np.zeros((2, D - 1))), "Y"),
    (lambda m, d: m.encode(np.zeros((2, D)), prior_var=1.0), "prior_var"),
    (lambda m, d: m.encode(np.zeros((2, D)), x_prior=np.zeros((2, LATENT)), prior_var=-1.0), "prior_var"),
    (lambda m, d: m.encode(np.zeros((2, D)), n_starts=0), "n_starts"),
])
def test_bad_inputs_raise_value_errors_naming_them(model: PCALinear, data, call, name) -> None:
    with pytest.raises(ValueError, match=name):
        call(model, data)


def test_unfitted_model_says_so() -> None:
    with pytest.raises(RuntimeError, match="fit"):
        PCALinear().predict(np.zeros((3, 1)))
    with pytest.raises(RuntimeError, match="fit"):
        PCALinear().save("never-written.cgpdm")


def test_load_model_dispatches_on_the_file_class(model: PCALinear, data, tmp_path: Path) -> None:
    model.save(tmp_path / "pca.cgpdm")
    CGPDM(latent_dim=2).fit(*data, max_iter=0, progress=False).save(tmp_path / "gp.cgpdm")
    assert isinstance(cgpdm.load_model(tmp_path / "pca.cgpdm"), PCALinear)
    assert isinstance(cgpdm.load_model(tmp_path / "gp.cgpdm"), CGPDM)
    body = torch.load(tmp_path / "pca.cgpdm", weights_only=True)
    body["config"]["model_class"] = "Mystery"
    torch.save(body, tmp_path / "mystery.cgpdm")
    with pytest.raises(ValueError, match="unknown model class 'Mystery'"):
        cgpdm.load_model(tmp_path / "mystery.cgpdm")


def test_saved_model_files_honour_the_umask(tmp_path):
    import os

    from cgpdm.serialization import write_payload

    mask = os.umask(0o022)
    try:
        path = write_payload(tmp_path / "m.pt", {"x": 1})
    finally:
        os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o644
