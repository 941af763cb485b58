"""The CGPDM learns a system with known low-dimensional controlled dynamics.

A driven damped pendulum (2-D state, torque control, nonlinear swings up to ~1.5 rad) is embedded
nonlinearly into D = 60 (``tests.synthetic``). Fitted with the default settings on a few dozen-step
sequences, the model must predict *unseen* control sequences open loop far better than a PCA +
linear-dynamics model of the same latent dimension, and ``encode`` must invert ``decode``.

Thresholds come from measurements over 5 seeds (training seeds 0–4, test seeds 100–104;
P = 8 sequences of 61 steps, 100 L-BFGS iterations); see each test for the measured values.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cgpdm import CGPDM, PCALinear, rmse
from tests.synthetic import open_loop_error, pendulum_sequences

N_TRAIN, N_TEST, N_STEPS, MAX_ITER, LATENT_DIM = 8, 5, 60, 100, 3
TRAIN_SEED, TEST_SEED = 0, 100


@pytest.fixture(scope="module", autouse=True)
def _single_thread():
    """Single-threaded: the CI cores are shared and these small GP problems gain nothing from threads."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def pendulum():
    """(train, test): training (Ys, Us) and held-out (Ys, Us, Ys_clean) pendulum sequences."""
    Ys, Us, _ = pendulum_sequences(N_TRAIN, N_STEPS, TRAIN_SEED)
    return (Ys, Us), pendulum_sequences(N_TEST, N_STEPS, TEST_SEED)


@pytest.fixture(scope="module")
def baseline_error(pendulum) -> float:
    (Ys, Us), (_, Ut, Yc) = pendulum
    return open_loop_error(PCALinear(LATENT_DIM).fit(Ys, Us).predict, Yc, Ut, rmse)


@pytest.fixture(scope="module")
def advanced(pendulum) -> CGPDM:
    (Ys, Us), _ = pendulum
    return CGPDM(LATENT_DIM, "advanced", seed=0).fit(Ys, Us, max_iter=MAX_ITER, progress=False)


def test_baseline_is_a_real_competitor(pendulum, baseline_error):
    """The PCA + linear model explains most of the motion: it beats predicting the mean pose by > 2.5×
    (measured 0.077 vs 0.248 RMSE), so beating it is not trivial."""
    (Ys, _), (_, Ut, Yc) = pendulum
    mean_pose = np.concatenate(Ys).mean(0)
    constant_error = open_loop_error(lambda U: np.repeat(mean_pose[None], len(U) + 1, 0), Yc, Ut, rmse)
    assert baseline_error < constant_error / 2.5


def test_advanced_cgpdm_predicts_unseen_controls_far_better_than_pca_linear(pendulum, advanced, baseline_error):
    """Open-loop RMSE on held-out control sequences (vs. noise-free observations) < 0.5 × baseline.

    Measured CGPDM / baseline ratio over 5 seeds: 0.08–0.27 (λ = 1) and 0.22–0.52 (λ = D/d);
    this seed, default settings: 0.21.
    """
    _, (_, Ut, Yc) = pendulum
    error = open_loop_error(advanced.predict, Yc, Ut, rmse)
    assert error < 0.5 * baseline_error, f"CGPDM {error:.4f} vs PCA+linear {baseline_error:.4f}"


def test_naive_cgpdm_also_beats_pca_linear(pendulum, baseline_error):
    """Naive structure (isotropic kernels, W_x = I), default settings: < 0.6 × baseline.

    Measured ratio over 5 seeds before the dynamics noise floor: 0.08–0.25 (λ = 1) and 0.26–0.41
    (λ = D/d); with the current defaults (λ = D/d, no noise floor, latents fixed at PCA) 0.16–0.21
    over 3 training sets (0.30–0.32 with a floor r = 0.3).
    """
    (Ys, Us), (_, Ut, Yc) = pendulum
    model = CGPDM(LATENT_DIM, "naive", seed=0).fit(Ys, Us, max_iter=MAX_ITER, progress=False)
    error = open_loop_error(model.predict, Yc, Ut, rmse)
    assert error < 0.6 * baseline_error, f"naive CGPDM {error:.4f} vs PCA+linear {baseline_error:.4f}"


def test_decode_of_encode_reconstructs_held_out_meshes(pendulum, advanced):
    """decode(encode(y)) for noisy held-out observations is closer to the clean ones than a rank-d
    PCA reconstruction (the linear map with the same latent dimension) by 2×, and no encoding runs
    away from the training latents (a run-away decodes to about the mean pose).

    Measured over 3 seeds (mean-residual encoder): RMSE / PCA-3 RMSE 0.08–0.33; all latents inside
    the training latents' box. The one mesh with a large error (0.09 vs data scale 0.27) is itself
    0.17 RMSE from every training observation: outside what the decoder has seen.
    """
    (Ys, _), (Yt, _, Yc) = pendulum
    Y, Y_clean = np.concatenate(Yt), np.concatenate(Yc)
    X = advanced.encode(Y).cpu().numpy()
    Y_back = advanced.decode(X)[0].cpu().numpy()

    Y_train = np.concatenate(Ys)
    centre = Y_train.mean(0)
    components = np.linalg.svd(Y_train - centre, full_matrices=False)[2][:LATENT_DIM]
    pca_error = rmse(Y_clean, (Y - centre) @ components.T @ components + centre)
    assert rmse(Y_clean, Y_back) < 0.5 * pca_error

    X_train = np.concatenate(advanced.latent_trajectories)
    low, high = X_train.min(0), X_train.max(0)
    margin = 0.5 * (high - low)
    outside = np.any((X < low - margin) | (X > high + margin), axis=1)
    assert not outside.any(), f"{outside.sum()} of {len(X)} encodings far outside the training latents"


def test_encode_inverts_decode_on_predicted_latents(pendulum, advanced):
    """encode(decode(x)) ≈ x for latent states the model itself predicts for held-out controls
    (on the data manifold but not training points): max error < 1e-3 × latent std.

    Measured (mean-residual encoder): RMS ≈ 1e-9, i.e. the optimiser's tolerance.
    """
    _, (_, Ut, _) = pendulum
    X_pred, _ = advanced.rollout(np.stack(Ut), return_Y=False)
    X = torch.as_tensor(X_pred.reshape(-1, LATENT_DIM))
    X_back = advanced.encode(advanced.decode(X)[0]).cpu()
    latent_std = float(np.concatenate(advanced.latent_trajectories).std(0).mean())
    worst = float((X_back - X).abs().max())
    assert worst < 1e-3 * latent_std, f"max |encode(decode(x)) − x| = {worst:.3g}, latent std {latent_std:.3g}"

