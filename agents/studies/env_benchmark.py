"""Env benchmark: control steps per second and reset time, raw PyBullet vs ClothSim vs the Gymnasium env
vs vector envs, and each cloth's cost relative to the raw cloth (``scripts/bench_env.py``).

    result = run_env_benchmark(EnvBenchmarkConfig(steps=400, repeats=3))
    print(report_env_benchmark(result))

The rows (raw PyBullet, ``ClothSim.step``, the gym env, Sync/AsyncVectorEnv, ``ClothSim.reset``), each
for the default drag-damped cloth and with air drag off, are listed in ``scripts/bench_env.py --help``.

Each round every row runs ``steps`` control steps, the rows taking turns every :data:`CHUNK_STEPS`
steps, and each row keeps its best of ``repeats`` rounds after a warm-up round, so a machine whose
speed drifts moves all rows together. The ratio table compares cloths (:func:`base_cloths` and any
candidates) by the CPU time of raw PyBullet stepping and of ``ClothSim.step``, each as a rate ratio to
the raw cloth without drag or spring damping (:data:`RAW_CLOTH`) in the same process, interleaved in the
same way (``ratio_steps`` per round, resets not timed).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet
from tqdm import tqdm

from cloth_gym.controls import oscillation_controls, sample_oscillation_params
from cloth_gym.sim import ClothConfig, ClothSim
from cloth_gym.utils import check_int, check_seed, show_progress

EPISODE_STEPS = 100
ENV_ID = "cloth_gym/ClothDynamics-v0"
RAW_CLOTH: dict[str, Any] = dict(air_drag=0.0, damping_stiffness=0.0)  # the reference of the ratio table
UNDAMPED_CLOTH: dict[str, Any] = dict(air_drag=0.0, damping_stiffness=0.012)  # the cloth before air drag
SPEED_HEADING = "Simulator and env speed"  # the two tables' headings in the full output (docs include each)
RATIO_HEADING = "Each cloth's cost"


def episode_controls(seed: int, config: ClothConfig) -> np.ndarray:
    """(ΔY, ΔZ) [EPISODE_STEPS, 2] of one oscillation-law trajectory."""
    params = sample_oscillation_params(np.random.default_rng(seed), 90.0)
    return oscillation_controls(params, EPISODE_STEPS, dt=config.control_dt)


CHUNK_STEPS = 20  # control steps one row runs before the next row's turn (divides EPISODE_STEPS)


def timed(run: Callable[[], int]) -> tuple[float, float, int]:
    """(wall s, this process's CPU s, env steps done) of ``run()``."""
    wall, cpu = time.perf_counter(), time.process_time()
    n = run()
    return time.perf_counter() - wall, time.process_time() - cpu, n


class SimDriver:
    """Drives a ``ClothSim(config)`` with the episode ``controls``: raw PyBullet stepping (``raw``:
    per control step ``substeps`` × (move both hands + stepSimulation) + one getMeshData) or
    ``ClothSim.step``; a reset every ``EPISODE_STEPS`` steps, inside the timed chunk
    (``timed_resets``) or before it."""

    def __init__(self, config: ClothConfig, controls: np.ndarray, raw: bool, timed_resets: bool) -> None:
        self.sim, self.controls, self.raw, self.timed_resets = ClothSim(config), controls, raw, timed_resets
        self.t = 0
        self.offsets = (-0.5 * config.side_length, 0.5 * config.side_length)
        self._at_reset()

    def before_chunk(self) -> None:
        if not self.timed_resets and self.t % EPISODE_STEPS == 0:
            self._reset()

    def _reset(self) -> None:
        self.sim.reset()
        self._at_reset()

    def _at_reset(self) -> None:
        self.handles = self.sim.bullet_handles  # the rebuilt world's ids, read once per episode, not per step
        self.ee = self.sim.ee_position  # where raw stepping has moved the hands

    def chunk(self, n_steps: int) -> int:
        for _ in range(n_steps):
            if self.timed_resets and self.t % EPISODE_STEPS == 0:
                self._reset()
            delta = np.array([0.0, *self.controls[self.t % EPISODE_STEPS]])
            if self.raw:
                self._raw_step(delta)
            else:
                self.sim.step(delta)
            self.t += 1
        return n_steps

    def _raw_step(self, delta: np.ndarray) -> None:
        client, cloth_id, bodies = self.handles
        substeps = self.sim.config.substeps
        for i in range(1, substeps + 1):
            point = self.ee + delta * (i / substeps)
            for body, dx in zip(bodies, self.offsets):
                client.resetBasePositionAndOrientation(body, (point[0] + dx, point[1], point[2]), (0.0, 0.0, 0.0, 1.0))
            client.stepSimulation()
        self.ee = self.ee + delta
        client.getMeshData(cloth_id, -1, flags=pybullet.MESH_DATA_SIMULATION_MESH)

    def close(self) -> None:
        self.sim.close()


class EnvDriver:
    """``gym.make(ENV_ID, config=config)`` (one env) or a Sync/Async vector env of ``n_envs`` default
    envs, stepped with the episode ``controls``; resets (after ``reset(seed=seed)``) happen in its steps."""

    def __init__(self, controls: np.ndarray, seed: int, config: ClothConfig | None = None,
                 vector: str | None = None, n_envs: int = 1) -> None:
        import gymnasium as gym

        import cloth_gym  # noqa: F401  (registers the envs)

        self.controls, self.n_envs, self.t = controls, n_envs, 0
        self.env: Any
        if vector is None:
            self.env = gym.make(ENV_ID, config=config)
        else:
            vector_class = gym.vector.SyncVectorEnv if vector == "sync" else gym.vector.AsyncVectorEnv
            self.env = vector_class([lambda: gym.make(ENV_ID) for _ in range(n_envs)])
        self.vector = vector
        self.env.reset(seed=seed)

    def before_chunk(self) -> None:
        pass

    def chunk(self, n_steps: int) -> int:
        """At least one step; ``n_steps // n_envs`` vector steps of a vector env. Returns env steps done."""
        n_calls = max(1, n_steps // self.n_envs)
        for _ in range(n_calls):
            control = self.controls[self.t % EPISODE_STEPS].astype(np.float32)
            if self.vector is None:
                _, _, terminated, truncated, _ = self.env.step(control)
                if terminated or truncated:
                    self.env.reset()
            else:  # autoreset: truncated envs restart on their next step
                self.env.step(np.repeat(control[None], self.n_envs, axis=0))
            self.t += 1
        return n_calls * self.n_envs

    def close(self) -> None:
        self.env.close()


Driver = SimDriver | EnvDriver


def interleaved_best(drivers: dict[str, Driver], n_steps: int, repeats: int) -> dict[str, tuple[float, float, int]]:
    """(least wall s, least CPU s, env steps) per driver of one round of ``n_steps`` control steps,
    over ``repeats`` rounds after a warm-up round. Within a round the drivers take turns every
    ``CHUNK_STEPS`` steps, so all of them sample the same moments of a machine whose speed drifts.
    Every driver is closed at the end."""
    best: dict[str, tuple[float, float, int]] = {}
    try:
        for round_ in tqdm(range(repeats + 1), desc="interleaved rounds", leave=False,
                           disable=not show_progress(True)):
            totals: dict[str, tuple[float, float, int]] = {name: (0.0, 0.0, 0) for name in drivers}
            for _ in range(max(1, n_steps // CHUNK_STEPS)):
                for name, driver in drivers.items():
                    driver.before_chunk()
                    wall, cpu, n = timed(functools.partial(driver.chunk, CHUNK_STEPS))
                    total_wall, total_cpu, total_n = totals[name]
                    totals[name] = (total_wall + wall, total_cpu + cpu, total_n + n)
            if round_ == 0:  # warm-up
                continue
            for name, (wall, cpu, n) in totals.items():
                previous = best.get(name, (wall, cpu, n))
                best[name] = (min(wall, previous[0]), min(cpu, previous[1]), n)
    finally:
        for driver in drivers.values():
            driver.close()
    return best


def cloth_ratios(configs: dict[str, ClothConfig], n_steps: int, controls: np.ndarray,
                 repeats: int) -> dict[str, dict[str, float]]:
    """Best (least) CPU seconds of a round of ``n_steps`` control steps per cloth, raw PyBullet
    stepping (``"raw"``) and ``ClothSim.step`` (``"sim"``, which alone moves ``drag_nodes="alternating"``
    proxies), all interleaved (:func:`interleaved_best`); resets every episode, not timed."""
    drivers: dict[str, Driver] = {f"{label}|{kind}": SimDriver(config, controls, raw=kind == "raw", timed_resets=False)
                                  for label, config in configs.items() for kind in ("raw", "sim")}
    best = interleaved_best(drivers, n_steps, repeats)
    return {label: {kind: best[f"{label}|{kind}"][1] for kind in ("raw", "sim")} for label in configs}


def ratio_table(configs: dict[str, ClothConfig], best: dict[str, dict[str, float]], n_steps: int) -> str:
    """Markdown table of ``cloth_ratios``: CPU steps/s and rate ratios to the first cloth's raw stepping."""
    reference = next(iter(best.values()))["raw"]
    defaults = ClothConfig()
    lines = ["| cloth | fields (vs default) | drag proxies | raw steps/s (CPU) | raw rate vs raw cloth "
             "| ClothSim.step steps/s (CPU) | ClothSim.step rate vs raw cloth's raw rate |",
             "|---|---|---|---|---|---|---|"]
    for label, config in configs.items():
        changed = ", ".join(f"{name}={getattr(config, name)!r}" for name in ClothConfig.field_names()
                            if getattr(config, name) != getattr(defaults, name)) or "(default)"
        raw, sim = best[label]["raw"], best[label]["sim"]
        lines.append(f"| {label} | {changed} | {len(config.drag_node_indices)} | {n_steps / raw:.0f} "
                     f"| {reference / raw:.2f}× | {n_steps / sim:.0f} | {reference / sim:.2f}× |")
    return "\n".join(lines)


def bench_reset(config: ClothConfig, n_resets: int = 200) -> float:
    """Mean wall time of ``ClothSim.reset()`` in ms (rest shape already cached)."""
    with ClothSim(config) as sim:
        start = time.perf_counter()
        for _ in range(n_resets):
            sim.reset()
        return 1e3 * (time.perf_counter() - start) / n_resets


def markdown_row(name: str, n_envs: int, result: tuple[float, float, int], raw: tuple[float, float, int],
                 cpu_valid: bool = True) -> str:
    """One table row; ratios are time per control step relative to the raw row."""
    wall, cpu, n = result
    rate = n / wall
    wall_ratio = (wall / n) / (raw[0] / raw[2])
    if cpu_valid and cpu > 0:
        cpu_cells = f"{n / cpu:.0f} | {(cpu / n) / (raw[1] / raw[2]):.2f}×"
    else:
        cpu_cells = "n/a (workers) | n/a"
    return f"| {name} | {n_envs} | {rate:.0f} | {rate / n_envs:.0f} | {wall_ratio:.2f}× | {cpu_cells} |"


def base_cloths() -> dict[str, ClothConfig]:
    """The ratio table's first cloths: the raw cloth (the reference), the undamped one and the default."""
    return {"raw cloth": ClothConfig(**RAW_CLOTH), "no drag (undamped)": ClothConfig(**UNDAMPED_CLOTH),
            "drag (default)": ClothConfig()}


@dataclass(frozen=True)
class EnvBenchmarkConfig:
    """Settings of :func:`run_env_benchmark` (the flags of ``scripts/bench_env.py``).

    ``steps``: control steps per row and round of the speed table (≥ :data:`EPISODE_STEPS`);
    ``ratio_steps``: per cloth and round of the ratio table (None: ``steps``), both multiples of
    :data:`CHUNK_STEPS`; ``seed``: oscillation parameters and env resets; ``repeats``: interleaved rounds
    of each table after a warm-up round; ``cloths``: the ratio table's cloths, the first the reference
    (None: :func:`base_cloths`); ``ratios_only``: skip the speed table."""

    steps: int = 400
    seed: int = 0
    repeats: int = 3
    ratio_steps: int | None = None
    cloths: dict[str, ClothConfig] | None = None
    ratios_only: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "steps", check_int(self.steps, "steps", minimum=EPISODE_STEPS))
        object.__setattr__(self, "seed", check_seed(self.seed))
        object.__setattr__(self, "repeats", check_int(self.repeats, "repeats", minimum=1))
        if self.ratio_steps is not None:
            object.__setattr__(self, "ratio_steps", check_int(self.ratio_steps, "ratio_steps", minimum=CHUNK_STEPS))
        for name, value in (("steps", self.steps), ("ratio_steps", self.n_ratio_steps)):
            if value % CHUNK_STEPS:
                raise ValueError(f"{name} must be a multiple of {CHUNK_STEPS}, got {value}")
        if self.cloths is not None:
            if not self.cloths:
                raise ValueError("cloths must name at least one cloth (the first is the reference)")
            object.__setattr__(self, "cloths", dict(self.cloths))

    @property
    def n_ratio_steps(self) -> int:
        """``ratio_steps``, resolved."""
        return self.steps if self.ratio_steps is None else self.ratio_steps

    @property
    def cloth_configs(self) -> dict[str, ClothConfig]:
        """``cloths``, resolved."""
        return base_cloths() if self.cloths is None else self.cloths


@dataclass
class SpeedResult:
    """The speed table's measurements: per row (name, envs, name of its raw row, CPU column valid), the
    best (wall s, CPU s, env steps) per row and the mean reset ms per cloth."""

    default: ClothConfig
    rows: list[tuple[str, int, str, bool]] = field(default_factory=list)
    best: dict[str, tuple[float, float, int]] = field(default_factory=dict)
    resets: dict[str, float] = field(default_factory=dict)


def measure_speed(n_steps: int, seed: int, controls: np.ndarray, repeats: int) -> SpeedResult:
    """The raw / ClothSim / env / vector-env rows and the resets of the default and undamped cloth, all
    rows interleaved (:func:`interleaved_best`, resets every episode timed in every row)."""
    configs = {"drag (default)": ClothConfig(), "no drag": ClothConfig(**UNDAMPED_CLOTH)}
    drivers: dict[str, Driver] = {}
    rows: list[tuple[str, int, str, bool]] = []  # (name, n_envs, name of its raw row, CPU column valid)
    for label, config in configs.items():
        raw_name = f"{label}: raw PyBullet (substeps + anchors + getMeshData, + reset every 100)"
        single: dict[str, Driver] = {
            raw_name: SimDriver(config, controls, raw=True, timed_resets=True),
            f"{label}: ClothSim.step (+ reset every 100)": SimDriver(config, controls, raw=False, timed_resets=True)}
        single[f'{label}: gym.make("{ENV_ID}")'] = EnvDriver(controls, seed, config=config)
        drivers.update(single)
        rows += [(name, 1, raw_name, True) for name in single]
        if label == "drag (default)":
            for kind, class_name in (("sync", "SyncVectorEnv"), ("async", "AsyncVectorEnv")):
                for n_envs in (2, 4):
                    name = f"{label}: {class_name} ×{n_envs}"
                    drivers[name] = EnvDriver(controls, seed, vector=kind, n_envs=n_envs)
                    rows.append((name, n_envs, raw_name, kind == "sync"))
    best = interleaved_best(drivers, n_steps, repeats)
    resets = {label: bench_reset(config) for label, config in configs.items()}
    return SpeedResult(configs["drag (default)"], rows, best, resets)


def speed_tables(speed: SpeedResult, n_steps: int, repeats: int) -> str:
    """The speed and reset tables (Markdown) of :func:`measure_speed`, a caption first."""
    default, best = speed.default, speed.best
    lines = [f"\nPhysics {default.physics_hz:g} Hz, control {default.control_hz:g} Hz ({default.substeps} substeps), "
             f"{default.n_nodes} nodes, {len(default.drag_node_indices)} drag proxies. Every row runs {n_steps} "
             f"control steps per round, taking turns with the other rows every {CHUNK_STEPS} steps; best of "
             f"{repeats} rounds after a warm-up round (wall and CPU separately).\n",
             "| mode | envs | steps/s total (wall) | steps/s per env (wall) | time/step vs raw (wall) "
             "| steps/s (CPU time) | time/step vs raw (CPU) |",
             "|---|---|---|---|---|---|---|",
             *(markdown_row(name, n_envs, best[name], best[raw_name], cpu_valid=cpu_valid)
               for name, n_envs, raw_name, cpu_valid in speed.rows),
             "\n| cloth | ClothSim.reset() (ms, mean of 200) |\n|---|---|",
             *(f"| {label} | {ms:.1f} |" for label, ms in speed.resets.items())]
    return "\n".join(lines)


@dataclass
class EnvBenchmarkResult:
    """The speed table's measurements (None with ``ratios_only``) and the best CPU s per cloth of the ratio
    table (:func:`cloth_ratios`)."""

    config: EnvBenchmarkConfig
    speed: SpeedResult | None
    ratios: dict[str, dict[str, float]]


def run_env_benchmark(config: EnvBenchmarkConfig) -> EnvBenchmarkResult:
    """The speed table's rows (unless ``ratios_only``), then the ratio table's cloths, on one seeded
    oscillation-law episode."""
    cloths = config.cloth_configs
    controls = episode_controls(config.seed, cloths.get("drag (default)", ClothConfig()))
    speed = None if config.ratios_only else measure_speed(config.steps, config.seed, controls, config.repeats)
    ratios = cloth_ratios(cloths, config.n_ratio_steps, controls, config.repeats)
    return EnvBenchmarkResult(config, speed, ratios)


def report_env_benchmark(result: EnvBenchmarkResult) -> str:
    """The printed Markdown: ``## SPEED_HEADING`` and its tables, then ``## RATIO_HEADING`` and the ratio
    table (only the ratio table, its caption first, with ``ratios_only``)."""
    config, ratio_steps = result.config, result.config.n_ratio_steps
    output = []
    if result.speed is not None:
        output.append(f"## {SPEED_HEADING}\n" + speed_tables(result.speed, config.steps, config.repeats) + "\n")
        output.append(f"## {RATIO_HEADING}")
    output.append(f"\nRaw PyBullet stepping and ClothSim.step per cloth, CPU time of this process: every row runs "
                  f"{ratio_steps} control steps per round, taking turns with the others every {CHUNK_STEPS} steps "
                  f"(resets not timed); best of {config.repeats} rounds after a warm-up round; rate relative to the "
                  f"raw cloth ({', '.join(f'{k}={v!r}' for k, v in RAW_CLOTH.items())}) in the same run.\n")
    output.append(ratio_table(config.cloth_configs, result.ratios, ratio_steps))
    return "\n".join(output)
