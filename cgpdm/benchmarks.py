"""Synthetic controlled systems with known low-dimensional dynamics and an open-loop error
measure, for tests, benchmarks and studies of the models of this package (the PCA +
linear-dynamics yardstick is :class:`cgpdm.baselines.PCALinear`).

The system is a driven, damped pendulum (state θ [rad], ω [rad/s]; control: torque per unit
inertia u [rad/s²]) integrated with RK4 at ``substeps`` × the 20 Hz sampling rate, control held
constant over each 50 ms step. Like the cloth data, every sequence starts from rest and is driven
by a smooth, seeded random control signal (a sum of sinusoids). Its 2-D state is embedded
nonlinearly into D dimensions by a fixed, seeded map:

- :class:`TanhEmbedding`: a random 2-layer tanh network of (sin θ, cos θ, ω / ω₀), any D (60 in tests);
- :class:`SheetEmbedding`: a cloth-shaped D = 192 lift: an 8×8 sheet of side 1 m hanging from its
  top edge that swings by θ and bends with ω (node layout as ``cloth_gym``: row k // 8 counted from
  the free edge, column k % 8 along +X), so errors read in meters like cloth errors.

Sequences follow the CGPDM data convention: Y [N, D] observations y_0..y_{N-1} and U [N - 1, E]
controls, u_t applied between y_t and y_{t+1}.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from cgpdm.metrics import open_loop_error  # open_loop_error: re-exported, its home is metrics

__all__ = ["SAMPLE_DT", "Pendulum", "SheetEmbedding", "SimulatedDataset", "TanhEmbedding", "benchmark_sequences",
           "lifted_cloth_sequences", "open_loop_error", "pendulum_sequences"]

SAMPLE_DT = 0.05  # s, 20 Hz like the cloth data


@dataclass(frozen=True)
class Pendulum:
    """Driven damped pendulum θ'' = −ω₀² sin θ − c θ' + u.

    natural_frequency_hz: small-swing frequency ω₀ / 2π [Hz]; damping: c [1/s];
    dt: sampling period [s]; substeps: RK4 steps per sample (control held constant);
    torque_amplitude: peak of each sinusoidal control component [rad/s²];
    control_frequency_range: band of the control sinusoids [Hz]; n_components: sinusoids per signal.
    """

    natural_frequency_hz: float = 0.5
    damping: float = 0.5
    dt: float = SAMPLE_DT
    substeps: int = 20
    torque_amplitude: float = 2.0
    control_frequency_range: tuple[float, float] = (0.2, 0.8)
    n_components: int = 3

    @property
    def omega0(self) -> float:
        """Natural angular frequency ω₀ [rad/s]."""
        return 2.0 * np.pi * self.natural_frequency_hz

    def sample_controls(self, rng: np.random.Generator, n_steps: int) -> np.ndarray:
        """Smooth random torques U [n_steps, 1]: a sum of ``n_components`` random sinusoids."""
        lo, hi = self.control_frequency_range
        freqs = rng.uniform(lo, hi, size=self.n_components)
        phases = rng.uniform(0.0, 2.0 * np.pi, size=self.n_components)
        amps = self.torque_amplitude * rng.uniform(0.5, 1.0, size=self.n_components)
        t = np.arange(n_steps)[:, None] * self.dt
        u = (amps * np.sin(2.0 * np.pi * freqs * t + phases)).sum(axis=1)
        return u[:, None]

    def simulate(self, U: np.ndarray, state0: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
        """States S [T + 1, 2] = (θ, ω) at the sample times for controls U [T, 1]."""
        state = np.asarray(state0, dtype=np.float64)
        h = self.dt / self.substeps
        states = [state.copy()]
        for u in np.asarray(U, dtype=np.float64)[:, 0]:
            for _ in range(self.substeps):
                state = self._rk4_step(state, u, h)
            states.append(state.copy())
        return np.stack(states)

    def _rk4_step(self, s: np.ndarray, u: float, h: float) -> np.ndarray:
        k1 = self._derivative(s, u)
        k2 = self._derivative(s + 0.5 * h * k1, u)
        k3 = self._derivative(s + 0.5 * h * k2, u)
        k4 = self._derivative(s + h * k3, u)
        return s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    def _derivative(self, s: np.ndarray, u: float) -> np.ndarray:
        theta, omega = s
        return np.array([omega, -self.omega0**2 * np.sin(theta) - self.damping * omega + u])


class TanhEmbedding:
    """Fixed random smooth map (θ, ω) -> R^dim: y = W₂ tanh(W₁ [sin θ, cos θ, ω/ω₀] + b₁)."""

    def __init__(self, dim: int = 60, seed: int = 0, hidden: int = 16, omega_scale: float = np.pi) -> None:
        rng = np.random.default_rng(seed)
        self.dim, self.omega_scale = dim, omega_scale
        self.w1 = rng.normal(0.0, 1.0, size=(3, hidden))
        self.b1 = rng.normal(0.0, 0.5, size=hidden)
        self.w2 = rng.normal(0.0, 1.0 / np.sqrt(hidden), size=(hidden, dim))

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """States [T, 2] (θ, ω) -> noise-free observations [T, dim]."""
        theta, omega = states[:, 0], states[:, 1]
        features = np.stack([np.sin(theta), np.cos(theta), omega / self.omega_scale], axis=1)
        return np.tanh(features @ self.w1 + self.b1) @ self.w2


class SheetEmbedding:
    """Cloth-shaped lift (θ, ω) -> R^(3 n_side²): a hanging sheet that swings and bends.

    A point at distance s ∈ [0, 1] m below the held edge (X ∈ [−0.5, 0.5]) sits at angle
    φ(s, X) = θ (0.6 + 0.4 s) − bend · ω s² + twist · sin θ · X from the vertical, so the free edge
    swings further than the top and lags behind when moving fast. Node k: row k // n_side from
    the free edge, column k % n_side along +X; output is [x₀, y₀, z₀, x₁, ...] in meters.
    """

    def __init__(self, n_side: int = 8, bend: float = 0.08, twist: float = 0.3) -> None:
        self.n_side, self.bend, self.twist = n_side, bend, twist
        rows, cols = np.divmod(np.arange(n_side * n_side), n_side)
        self.x = -0.5 + cols / (n_side - 1)
        self.s = (n_side - 1 - rows) / (n_side - 1)

    @property
    def dim(self) -> int:
        return 3 * self.n_side**2

    def __call__(self, states: np.ndarray) -> np.ndarray:
        """States [T, 2] (θ, ω) -> noise-free meshes [T, 3 n_side²] (meters)."""
        theta, omega = states[:, :1], states[:, 1:2]
        phi = theta * (0.6 + 0.4 * self.s) - self.bend * omega * self.s**2 + self.twist * np.sin(theta) * self.x
        x = np.broadcast_to(self.x, phi.shape)
        y = self.s * np.sin(phi)
        z = -self.s * np.cos(phi)
        return np.stack([x, y, z], axis=2).reshape(len(states), -1)


def pendulum_sequences(
    n_sequences: int,
    n_steps: int,
    seed: int,
    embedding: Callable[[np.ndarray], np.ndarray] | None = None,
    noise_std: float = 0.01,
    pendulum: Pendulum | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """``n_sequences`` pendulum runs from rest, each with ``n_steps`` controls.

    Returns (Ys, Us, Ys_clean): observations [n_steps + 1, D] (embedding plus i.i.d. Gaussian
    noise of std ``noise_std``), controls [n_steps, 1], and the noise-free observations (score
    predictions against these: the noise is not predictable). ``embedding`` defaults to
    ``TanhEmbedding(60, seed=0)`` — the map is fixed; ``seed`` draws controls and noise only.
    """
    embedding = TanhEmbedding() if embedding is None else embedding
    pendulum = Pendulum() if pendulum is None else pendulum
    rng = np.random.default_rng(seed)
    Ys, Us, Ys_clean = [], [], []
    for _ in range(n_sequences):
        U = pendulum.sample_controls(rng, n_steps)
        Y = embedding(pendulum.simulate(U))
        Ys.append(Y + noise_std * rng.normal(size=Y.shape))
        Us.append(U)
        Ys_clean.append(Y)
    return Ys, Us, Ys_clean


def lifted_cloth_sequences(
    n_sequences: int, n_steps: int, seed: int, noise_std: float = 0.002
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Cloth-shaped synthetic data: pendulum through :class:`SheetEmbedding` (D = 192, meters).

    Returns (Ys [n_steps + 1, 192], Us [n_steps, 1], Ys_clean) as :func:`pendulum_sequences`.
    """
    return pendulum_sequences(n_sequences, n_steps, seed, embedding=SheetEmbedding(), noise_std=noise_std)


class SimulatedDataset(Protocol):
    """What a simulator passed to :func:`benchmark_sequences` returns (e.g. a ``cloth_gym``
    ``ClothDataset``): per-trajectory observations ``Y``, controls ``U`` and ``unstable`` flags."""

    Y: Any
    U: Any
    unstable: Any


def benchmark_sequences(
    n_sequences: int, seed: int, n_steps: int = 100, simulator: Callable[..., SimulatedDataset] | None = None
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """D = 192 sequences for the benchmark scripts: (Ys, Us, Ys_clean).

    Default: the lifted pendulum (:func:`lifted_cloth_sequences`). With ``simulator``:
    ``simulator(n_sequences, seed, n_steps=n_steps)`` (e.g. ``functools.partial(
    cloth_gym.data.collect_dataset, 90.0)``, PyBullet cloth at R = 90°), noise-free, so Ys_clean
    is Ys; RuntimeError if it went unstable on a trajectory (its tail would be a frozen mesh).
    """
    if simulator is None:
        return lifted_cloth_sequences(n_sequences, n_steps, seed)
    dataset = simulator(n_sequences, seed, n_steps=n_steps)
    unstable = np.asarray(dataset.unstable, dtype=bool)
    if unstable.any():
        raise RuntimeError(f"simulation went unstable on trajectories {np.flatnonzero(unstable)}")
    Ys = list(dataset.Y)
    return Ys, list(dataset.U), Ys


