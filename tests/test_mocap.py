"""cloth_gym.data.mocap: preprocessing of asynchronous noisy mocap and the synthesiser."""

from __future__ import annotations

import numpy as np
import pytest

from cloth_gym.controls import OscillationParams, oscillation_controls
from cloth_gym.data.mocap import (
    MocapNoise,
    moving_average,
    preprocess_mocap,
    synthesise_mocap,
    synthesise_mocap_dataset,
)

MESH_NOISE, EE_NOISE = 0.005, 0.001  # m, the MocapNoise defaults


def signal(t: np.ndarray) -> np.ndarray:
    """A known smooth 3-D path [T, 3], m (cloth-like speeds: up to 0.3 m/s)."""
    return np.stack([0.1 * np.sin(2 * np.pi * 0.5 * t), 1.0 + 0.05 * np.cos(2 * np.pi * 0.3 * t), 0.02 * t], axis=1)


def irregular_recording(seed: int, window_s: float = 0.1):
    """Irregular (40 / 60 Hz ± 50 %), 5 % dropped, noisy samples of ``signal``; preprocessed to 20 Hz."""
    rng = np.random.default_rng(seed)
    truth = signal(np.arange(0, 3.0 + 1e-9, 0.001))
    recording = synthesise_mocap(np.tile(truth, (1, 2)), dt=0.001, seed=seed,
                                 held_corners=(0, 1))  # two "nodes", both on the path: ee = the path
    del rng
    return preprocess_mocap(recording.t_ee, recording.ee, recording.t_mesh, recording.mesh,
                            window_s=window_s, duration_s=3.0)


def test_preprocessing_recovers_a_known_smooth_signal():
    """Stated tolerance: mesh RMSE ≤ 0.8 σ_mesh (4 mm) and ee RMSE ≤ 1.5 σ_ee (1.5 mm), over 10 recordings;
    smoothing beats plain interpolation of the raw samples."""
    for seed in range(10):
        sequence = irregular_recording(seed)
        truth = signal(sequence.t)
        mesh_rmse = np.sqrt(np.mean((sequence.Y - np.tile(truth, (1, 2))) ** 2))
        ee_rmse = np.sqrt(np.mean((sequence.ee - truth) ** 2))
        assert mesh_rmse <= 0.8 * MESH_NOISE, (seed, mesh_rmse)
        assert ee_rmse <= 1.5 * EE_NOISE, (seed, ee_rmse)
        raw = irregular_recording(seed, window_s=0.0)
        assert mesh_rmse < np.sqrt(np.mean((raw.Y - np.tile(truth, (1, 2))) ** 2))


def test_output_grid_and_controls():
    sequence = irregular_recording(0)
    assert sequence.t.shape == (61,) and sequence.Y.shape == (61, 6) and sequence.U.shape == (61, 3)
    np.testing.assert_allclose(np.diff(sequence.t), 0.05)
    np.testing.assert_allclose(sequence.U[:-1], np.diff(sequence.ee, axis=0))
    assert np.all(sequence.U[-1] == 0)


def test_moving_average_is_centred_and_shrinks_at_the_ends():
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.4])  # irregular
    t_mean, line = moving_average(t, 2.0 * t[:, None] + 1.0, 0.25)
    np.testing.assert_allclose(line[:, 0], 2.0 * t_mean + 1.0)  # a straight line is reproduced exactly
    assert np.all(np.diff(t_mean) > 0) and t_mean[0] == 0.0 and t_mean[-1] == pytest.approx(0.4)
    bumps = np.array([[0.0], [3.0], [0.0], [0.0], [6.0]])
    _, smoothed = moving_average(np.linspace(0, 0.4, 5), bumps, 0.25)
    np.testing.assert_allclose(smoothed[:, 0], [0.0, 1.0, 1.0, 2.0, 6.0])


def _streams():
    t = np.linspace(0, 1, 30)
    return t, np.zeros((30, 3)), t.copy(), np.zeros((30, 6))


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (lambda s: s[0].__setitem__(5, s[0][3]), "end-effector stream: timestamps must be strictly increasing"),
        (lambda s: s[2].__setitem__(slice(10, 12), s[2][10:12][::-1]), "mesh stream: timestamps must be strictly"),
        (lambda s: s[3].__setitem__((4, 2), np.nan), "mesh stream: NaN"),
        (lambda s: s[1].__setitem__((7, 0), np.inf), "end-effector stream: NaN or infinite"),
        (lambda s: s[0].__setitem__(0, np.nan), "non-finite timestamp"),
    ],
)
def test_bad_streams_raise_named_errors(corrupt, message):
    streams = _streams()
    corrupt(streams)
    with pytest.raises(ValueError, match=message):
        preprocess_mocap(*streams)


def test_gaps_shapes_and_durations_raise():
    t, ee, tm, mesh = _streams()
    keep = np.r_[0:10, 20:30]  # a 0.34 s hole in the mesh stream
    with pytest.raises(ValueError, match="mesh stream: gap of"):
        preprocess_mocap(t, ee, tm[keep], mesh[keep])
    preprocess_mocap(t, ee, tm[keep], mesh[keep], max_gap_s=0.5)  # allowed when asked
    with pytest.raises(ValueError, match=r"positions must have shape \[30, 3\]"):
        preprocess_mocap(t, ee[:, :2], tm, mesh)
    with pytest.raises(ValueError, match="duration_s"):
        preprocess_mocap(t, ee, tm, mesh, duration_s=2.0)
    with pytest.raises(ValueError, match="rate_hz"):
        preprocess_mocap(t, ee, tm, mesh, rate_hz=0)


def test_synthesiser_noise_model():
    truth = np.tile(signal(np.arange(0, 3.0 + 1e-9, 0.01)), (1, 2))
    recording = synthesise_mocap(truth, dt=0.01, seed=3, held_corners=(0, 1))
    for t, rate in ((recording.t_mesh, 40.0), (recording.t_ee, 60.0)):
        steps = np.diff(t)
        assert np.all(steps > 0) and t[0] == 0 and t[-1] == pytest.approx(3.0)
        assert 1 / steps.mean() < 100 and abs(1 / np.median(steps) - rate) < 0.2 * rate
        assert steps.max() > 1.5 * (1 + 0.5) / rate * 0.9  # dropped frames leave double intervals
    residual = recording.mesh - np.tile(signal(recording.t_mesh), (1, 2))
    assert np.std(residual) == pytest.approx(MESH_NOISE, rel=0.1)
    with pytest.raises(ValueError, match="mesh_rate_hz"):
        MocapNoise(mesh_rate_hz=120.0)
    with pytest.raises(ValueError, match="drop_prob"):
        MocapNoise(drop_prob=1.0)


def test_synthesised_dataset_from_the_simulator():
    ds = synthesise_mocap_dataset(30.0, n_sequences=2, duration_s=0.5, workers=1, progress=False)
    assert ds.Y.shape == (2, 11, 192) and ds.U.shape == (2, 11, 3)
    for i in range(2):  # the measured held-edge steps follow the commanded ones (5 commands of 100 Hz per step)
        params = OscillationParams(ds.gamma[i], ds.f_y[i], ds.f_z[i])
        commanded = oscillation_controls(params, 50, dt=0.01, amplitude=0.004).reshape(10, 5, 2).sum(1)
        assert np.abs(ds.U[i, :-1, 1:] - commanded).max() < 0.006  # m; steps are up to 0.02 m
        assert np.abs(commanded).max() > 0.01
    assert ds.config["noise"]["mesh_noise_m"] == MESH_NOISE
