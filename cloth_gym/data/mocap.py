"""Real-data preprocessing of the paper's Sec. 3.2, and noisy mocap recordings synthesised from our simulator.

The real recordings were asynchronous motion capture (< 100 Hz, no guaranteed interval) of
the end-effector and of the 8×8 mesh. :func:`preprocess_mocap` does what the paper did:

1. validate each stream (timestamps strictly increasing, finite values, no gap longer than
   ``max_gap_s``; ValueError naming the stream and the sample otherwise);
2. smooth each stream with a centred moving average over a time window of ``window_s``
   (samples within ±window/2 of each sample; near the ends the window shrinks
   symmetrically), each average placed at the mean time of its samples (so irregular
   sampling causes no lag; :func:`moving_average`);
3. interpolate both streams linearly onto one uniform grid at ``rate_hz`` (20 Hz) over the
   time both streams cover, giving synchronised meshes Y [N, D] and end-effector positions
   [N, 3]; the controls are their differences U_t = ee_{t+1} − ee_t (ΔX, ΔY, ΔZ) with a
   last row of zeros (the authors' layout: N rows, the last one unused).

:func:`synthesise_mocap` makes such recordings from a densely sampled simulated trajectory
(true meshes; the end-effector is the mean of the two held corners) with the noise model
of :class:`MocapNoise`: per stream, sample intervals ``(1 + jitter·v)/rate_hz`` with v ~
U[−1, 1] (mean rate ``rate_hz``; defaults 40 Hz mesh, 60 Hz end-effector, jitter 0.5, so
intervals vary 2:1–3:1 and the rate stays < 100 Hz); each sample except the first and the
last dropped independently with probability ``drop_prob`` (5 %); true positions linearly
interpolated at the sample times plus i.i.d. Gaussian noise per coordinate, σ = 5 mm on
the mesh (an RGB-D camera's depth noise) and 1 mm on the end-effector.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from cloth_gym.sim.mesh import held_nodes
from cloth_gym.utils import as_real_array, check_real

if TYPE_CHECKING:  # imported where used at run time (collection imports the simulator)
    from cloth_gym.data.dataset import ClothDataset
    from cloth_gym.sim import ClothConfig

__all__ = [
    "PREPROCESSING_VERSION",
    "MocapNoise",
    "MocapRecording",
    "MocapSequence",
    "moving_average",
    "preprocess_mocap",
    "synthesise_mocap",
    "synthesise_mocap_dataset",
]

HELD_CORNERS = held_nodes(8)  # the corners the robot holds on the 8×8 cloth
PREPROCESSING_VERSION = 2  # bumped whenever preprocess_mocap / synthesise_mocap change their numbers
MAX_GRID_SAMPLES = 1_000_000  # output rows of preprocess_mocap (≈ 14 h at 20 Hz): beyond, rate_hz or the span is wrong


@dataclass(frozen=True)
class MocapRecording:
    """Raw asynchronous mocap: two streams with their own timestamps (s) and positions (m).

    Attributes:
        t_ee: [K] end-effector timestamps; ee: [K, 3] positions.
        t_mesh: [M] mesh timestamps; mesh: [M, D] node-major meshes (D = 3·nodes).
    """

    t_ee: np.ndarray
    ee: np.ndarray
    t_mesh: np.ndarray
    mesh: np.ndarray


@dataclass(frozen=True)
class MocapSequence:
    """Synchronised, smoothed sequence at a uniform rate.

    Attributes:
        t: [N] grid times, s (t[0] = the later of the two streams' starts).
        Y: [N, D] meshes, m.
        ee: [N, 3] end-effector positions, m.
        U: [N, 3] controls (ΔX, ΔY, ΔZ) m: U[t] = ee[t+1] − ee[t], last row zeros.
    """

    t: np.ndarray
    Y: np.ndarray
    ee: np.ndarray
    U: np.ndarray


@dataclass(frozen=True)
class MocapNoise:
    """Noise model of :func:`synthesise_mocap` (see the module docstring); all rates Hz, lengths m."""

    mesh_rate_hz: float = 40.0
    ee_rate_hz: float = 60.0
    jitter: float = 0.5
    drop_prob: float = 0.05
    mesh_noise_m: float = 0.005
    ee_noise_m: float = 0.001

    def __post_init__(self) -> None:
        for name in ("mesh_rate_hz", "ee_rate_hz"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 < value < 100):
                raise ValueError(f"{name} must be in (0, 100) Hz (mocap below 100 Hz), got {value!r}")
        if not (0 <= self.jitter < 1):
            raise ValueError(f"jitter must be in [0, 1), got {self.jitter!r}")
        if not (0 <= self.drop_prob < 1):
            raise ValueError(f"drop_prob must be in [0, 1), got {self.drop_prob!r}")
        for name in ("mesh_noise_m", "ee_noise_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0 m, got {value!r}")


# --------------------------------------------------------------------------- preprocessing


def _check_stream(name: str, t: np.ndarray, values: np.ndarray, columns: int | None, max_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    t = as_real_array(t, f"{name} timestamps", "a 1-D array of times in s", finite=False)
    values = as_real_array(values, f"{name} positions", "an array of positions in m", finite=False)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"{name}: timestamps must be a 1-D array of >= 2 samples, got shape {t.shape}")
    if values.ndim != 2 or values.shape[0] != t.size or (columns is not None and values.shape[1] != columns):
        want = f"[{t.size}, {columns if columns is not None else 'D'}]"
        raise ValueError(f"{name}: positions must have shape {want}, got {values.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name}: non-finite timestamp at sample {int(np.flatnonzero(~np.isfinite(t))[0])}")
    bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
    if bad.size:
        raise ValueError(f"{name}: NaN or infinite position at sample {int(bad[0])} (t = {t[bad[0]]:.4f} s); "
                         "drop or fill such samples before preprocessing")
    steps = np.diff(t)
    back = np.flatnonzero(steps <= 0)
    if back.size:
        i = int(back[0])
        raise ValueError(f"{name}: timestamps must be strictly increasing, sample {i + 1} (t = {t[i + 1]:.4f} s) "
                         f"is not after sample {i} (t = {t[i]:.4f} s)")
    gaps = np.flatnonzero(steps > max_gap_s)
    if gaps.size:
        i = int(gaps[0])
        raise ValueError(f"{name}: gap of {steps[i]:.4f} s between t = {t[i]:.4f} s and {t[i + 1]:.4f} s "
                         f"exceeds max_gap_s = {max_gap_s} s")
    return t, values


def moving_average(t: np.ndarray, values: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Centred moving average of irregularly sampled ``values`` [M, C] at times ``t`` [M] (s).

    Window i holds the samples j with |t_j − t_i| ≤ h_i, h_i = min(window_s/2, t_i − t_0,
    t_{M−1} − t_i) (it shrinks symmetrically near the ends). Returns ``(t_mean, smoothed)``:
    the mean time [M'] and mean value [M', C] of each window. With irregular sampling the
    samples of a window are not centred on t_i, so the average belongs to their mean time:
    a signal linear in time is then reproduced exactly (assigning it to t_i would lag or lead
    by the offset times the speed — 4 mm at 0.4 m/s with the default jitter). Windows with
    identical sample sets are merged (M' ≤ M; ``t_mean`` strictly increasing).
    ``window_s = 0`` returns the samples unchanged.

    The sums run on times relative to ``t[0]`` (added back to ``t_mean``), so the result does not
    depend on the time origin: absolute (epoch) timestamps keep their sub-millisecond spacing.
    """
    t = as_real_array(t, "t", "a 1-D array of times in s")
    values = as_real_array(values, "values", "an array [M, C] of positions in m")
    window_s = check_real(window_s, "window_s", "a finite number >= 0 s", minimum=0.0)
    if t.ndim != 1 or values.ndim != 2 or values.shape[0] != t.size or t.size == 0:
        raise ValueError(f"t [M] and values [M, C] must share M >= 1, got {t.shape} and {values.shape}")
    origin = t[0]
    t = t - origin
    half = np.minimum(np.minimum(window_s / 2, t - t[0]), t[-1] - t)
    low = np.searchsorted(t, t - half - 1e-12, side="left")
    high = np.searchsorted(t, t + half + 1e-12, side="right")
    distinct = np.r_[True, (low[1:] != low[:-1]) | (high[1:] != high[:-1])]
    low, high = low[distinct], high[distinct]
    counts = (high - low)[:, None]
    value_sums = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    time_sums = np.r_[0.0, np.cumsum(t)]
    return origin + (time_sums[high] - time_sums[low]) / counts[:, 0], (value_sums[high] - value_sums[low]) / counts


def _interpolate(t_grid: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    index = np.clip(np.searchsorted(t, t_grid, side="right") - 1, 0, t.size - 2)
    weight = ((t_grid - t[index]) / (t[index + 1] - t[index]))[:, None]
    return values[index] * (1 - weight) + values[index + 1] * weight


def preprocess_mocap(
    t_ee: np.ndarray,
    ee: np.ndarray,
    t_mesh: np.ndarray,
    mesh: np.ndarray,
    rate_hz: float = 20.0,
    window_s: float = 0.1,
    max_gap_s: float = 0.25,
    duration_s: float | None = None,
) -> MocapSequence:
    """Raw asynchronous streams -> synchronised smoothed sequence at ``rate_hz`` (the paper's Sec. 3.2).

    Args:
        t_ee: [K] end-effector timestamps, s, strictly increasing; ee: [K, 3] positions, m.
        t_mesh: [M] mesh timestamps, s, strictly increasing; mesh: [M, D] meshes, m.
        rate_hz: output rate (the paper: 20 Hz); any real scalar (numpy too) > 0 whose grid stays
            within :data:`MAX_GRID_SAMPLES` rows.
        window_s: moving-average window, s (0: no smoothing).
        max_gap_s: largest allowed interval between consecutive samples of a stream, s.
        duration_s: output span, s (N = round(duration·rate) + 1 samples from the common
            start); ``None``: as long as both streams cover.

    Returns:
        :class:`MocapSequence` (t [N], Y [N, D], ee [N, 3], U [N, 3]).

    Timestamps may have any origin (e.g. epoch seconds): everything is computed on times relative to
    the earlier stream's first sample, and ``t`` is returned on the input's clock.

    Raises:
        ValueError naming the argument (``rate_hz``, ``window_s``, ``max_gap_s``, ``duration_s``:
        real scalars, no bool/str/None) or the stream and sample on non-monotonic or non-finite
        timestamps, NaN positions, complex/string values, a gap longer than ``max_gap_s``, bad
        shapes, a span too short, or a grid beyond :data:`MAX_GRID_SAMPLES`.
    """
    rate_hz = check_real(rate_hz, "rate_hz", "a finite number > 0 Hz", minimum=0.0, strict=True)
    max_gap_s = check_real(max_gap_s, "max_gap_s", "a finite number > 0 s", minimum=0.0, strict=True)
    window_s = check_real(window_s, "window_s", "a finite number >= 0 s", minimum=0.0)
    if duration_s is not None:
        duration_s = check_real(duration_s, "duration_s", "None or a finite number > 0 s", minimum=0.0, strict=True)
    t_ee, ee = _check_stream("end-effector stream", t_ee, ee, 3, max_gap_s)
    t_mesh, mesh = _check_stream("mesh stream", t_mesh, mesh, None, max_gap_s)
    origin = min(t_ee[0], t_mesh[0])  # all arithmetic on times relative to it (epoch timestamps stay exact)
    t_ee, t_mesh = t_ee - origin, t_mesh - origin
    start, stop = max(t_ee[0], t_mesh[0]), min(t_ee[-1], t_mesh[-1])
    available = _grid_samples((stop - start) * rate_hz, "the streams' overlap", rate_hz)
    if duration_s is None:
        n = available
    else:
        n = _grid_samples(duration_s * rate_hz, f"duration_s = {duration_s} s", rate_hz, rounded=True)
        if n > available:
            raise ValueError(f"duration_s = {duration_s} s needs {n} samples at {rate_hz} Hz but the streams "
                             f"overlap for only {stop - start:.4f} s ({available} samples)")
    if n < 2:
        raise ValueError(f"the streams overlap for {stop - start:.4f} s: fewer than 2 samples at {rate_hz} Hz")
    grid = start + np.arange(n) / rate_hz
    ee_sync = _interpolate(grid, *moving_average(t_ee, ee, window_s))
    Y = _interpolate(grid, *moving_average(t_mesh, mesh, window_s))
    U = np.vstack([np.diff(ee_sync, axis=0), np.zeros((1, 3))])
    return MocapSequence(t=origin + grid, Y=Y, ee=ee_sync, U=U)


def _grid_samples(span_samples: float, what: str, rate_hz: float, rounded: bool = False) -> int:
    """Grid rows for a span of ``span_samples`` sample intervals (floor + 1, or round + 1); ValueError
    naming ``rate_hz`` beyond :data:`MAX_GRID_SAMPLES` (never a MemoryError)."""
    if not span_samples + 1 <= MAX_GRID_SAMPLES:
        raise ValueError(f"rate_hz = {rate_hz:g} Hz over {what} gives {span_samples:.3g} grid samples, more than "
                         f"MAX_GRID_SAMPLES = {MAX_GRID_SAMPLES}; lower rate_hz (the paper: 20 Hz)")
    return (int(round(span_samples)) if rounded else int(np.floor(span_samples + 1e-9))) + 1


# --------------------------------------------------------------------------- synthesis


def _sample_times(duration: float, rate_hz: float, jitter: float, drop_prob: float, rng: np.random.Generator) -> np.ndarray:
    n = int(np.ceil(duration * rate_hz * 2)) + 4
    intervals = (1 + jitter * rng.uniform(-1, 1, n)) / rate_hz
    t = np.concatenate([[0.0], np.cumsum(intervals)])
    t = t[t < duration]
    t = np.append(t, duration)  # the recording spans the whole trajectory
    keep = rng.random(t.size) >= drop_prob
    keep[0] = keep[-1] = True
    return t[keep]


def synthesise_mocap(
    Y_true: np.ndarray, dt: float, noise: MocapNoise | None = None, seed: int | np.random.SeedSequence = 0,
    held_corners: tuple[int, int] = HELD_CORNERS,
) -> MocapRecording:
    """A noisy asynchronous mocap recording of one densely sampled true trajectory.

    Args:
        Y_true: [T, D] true meshes at times 0, dt, 2·dt, … (m); the end-effector truth is the
            mean of the ``held_corners`` nodes.
        dt: sample period of ``Y_true``, s (e.g. 0.01 for a 100 Hz simulation).
        noise: :class:`MocapNoise` (defaults in the module docstring).
        seed: seeds sample times, drops and noise.

    Returns:
        :class:`MocapRecording` whose streams start at 0 and end at (T − 1)·dt.
    """
    Y_true = as_real_array(Y_true, "Y_true", "meshes [T, D] in m")
    if Y_true.ndim != 2 or Y_true.shape[0] < 2 or Y_true.shape[1] % 3:
        raise ValueError(f"Y_true must be [T >= 2, 3·nodes], got shape {Y_true.shape}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0 s, got {dt!r}")
    noise = MocapNoise() if noise is None else noise
    rng = np.random.default_rng(seed)
    nodes = Y_true.reshape(len(Y_true), -1, 3)
    ee_true = nodes[:, list(held_corners)].mean(axis=1)
    t_true = np.arange(len(Y_true)) * dt
    duration = t_true[-1]
    t_ee = _sample_times(duration, noise.ee_rate_hz, noise.jitter, noise.drop_prob, rng)
    t_mesh = _sample_times(duration, noise.mesh_rate_hz, noise.jitter, noise.drop_prob, rng)
    ee = _interpolate(t_ee, t_true, ee_true) + noise.ee_noise_m * rng.normal(size=(t_ee.size, 3))
    mesh = _interpolate(t_mesh, t_true, Y_true) + noise.mesh_noise_m * rng.normal(size=(t_mesh.size, Y_true.shape[1]))
    return MocapRecording(t_ee=t_ee, ee=ee, t_mesh=t_mesh, mesh=mesh)


def synthesise_mocap_dataset(
    range_deg: float,
    n_sequences: int = 10,
    duration_s: float = 3.0,
    seed: int = 0,
    noise: MocapNoise | None = None,
    sim_hz: float = 100.0,
    amplitude: float = 0.004,
    frequency_range: tuple[float, float] = (0.2, 0.5),
    rate_hz: float = 20.0,
    window_s: float = 0.1,
    config: ClothConfig | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> ClothDataset:
    """The paper's real experiment, re-enacted on our simulator: ``n_sequences`` recordings of
    ``duration_s`` at range R, commanded at ``sim_hz`` with the real experiment's amplitude
    (0.004 m per 100 Hz step) and frequencies ([0.2, 0.5] Hz), recorded as noisy mocap
    (:func:`synthesise_mocap`) and preprocessed to ``rate_hz`` (:func:`preprocess_mocap`).

    Returns:
        ``ClothDataset`` with Y [P, N, D] (N = duration·rate + 1) and U [P, N, 3]
        (ΔX, ΔY, ΔZ from the smoothed end-effector stream; ΔX is measurement noise only),
        its ``config`` recording the noise model and the settings.
    """
    from cloth_gym.data.collection import collect_dataset
    from cloth_gym.data.dataset import ClothDataset
    from cloth_gym.sim import ClothConfig

    config = replace(ClothConfig() if config is None else config, control_hz=float(sim_hz))
    n_steps = int(round(duration_s * sim_hz))
    truth = collect_dataset(range_deg, n_sequences, seed, config=config, n_steps=n_steps, amplitude=amplitude,
                            frequency_range=frequency_range, workers=workers, progress=progress)
    noise = MocapNoise() if noise is None else noise
    Ys, Us = [], []
    for index, Y_true in enumerate(truth.Y):
        recording = synthesise_mocap(Y_true, 1.0 / sim_hz, noise,
                                     np.random.SeedSequence(seed, spawn_key=(int(round(1000 * range_deg)), index, 1)))
        sequence = preprocess_mocap(recording.t_ee, recording.ee, recording.t_mesh, recording.mesh,
                                    rate_hz=rate_hz, window_s=window_s, duration_s=duration_s)
        Ys.append(sequence.Y)
        Us.append(sequence.U)
    settings = {"source": "cloth_gym.data.mocap.synthesise_mocap_dataset", "noise": noise.__dict__,
                "preprocessing_version": PREPROCESSING_VERSION,
                "sim_hz": sim_hz, "rate_hz": rate_hz, "window_s": window_s, "duration_s": duration_s,
                "simulation": truth.config}
    return ClothDataset(Y=np.stack(Ys), U=np.stack(Us), gamma=truth.gamma, f_y=truth.f_y, f_z=truth.f_z,
                        unstable=truth.unstable, range_deg=float(range_deg), seed=seed, config=settings)
