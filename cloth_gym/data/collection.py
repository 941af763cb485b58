"""Collect the paper's oscillation datasets with the PyBullet cloth: seeded, parallel, reproducible.

For each oscillation range R, trajectory i draws its parameters (γ, f_Y, f_Z) from its own
generator ``numpy.random.default_rng(trajectory_seed(seed, R, i))``, so the arrays depend
only on (seed, R, i, settings), never on the number of worker processes or the order in
which they finish. Every trajectory starts from the same configuration (``ClothSim.reset``)
and applies n_steps controls of the oscillation law (``cloth_gym.controls``).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from cloth_gym.controls import (
    DEFAULT_AMPLITUDE,
    DEFAULT_FREQUENCY_RANGE,
    OscillationParams,
    check_frequency_range,
    oscillation_controls,
    sample_oscillation_params,
)
from cloth_gym.data.dataset import ClothDataset
from cloth_gym.sim import ClothConfig, ClothSim
from cloth_gym.utils import as_real_array, check_int, check_real, show_progress

PAPER_RANGES_DEG = (30.0, 60.0, 90.0, 120.0)
PAPER_N_TRAJECTORIES = 50
PAPER_N_STEPS = 100  # 5 s at 20 Hz


@dataclasses.dataclass(frozen=True)
class _Task:
    range_deg: float
    index: int
    seed: int
    n_steps: int
    amplitude: float
    frequency_range: tuple[float, float]


def trajectory_seed(seed: int, range_deg: float, index: int) -> np.random.SeedSequence:
    """Seed of trajectory ``index`` of range R: ``SeedSequence(seed, spawn_key=(round(1000·R), index))``."""
    seed = check_int(seed, "seed", minimum=0)
    range_deg = check_real(range_deg, "range_deg", "a finite angle >= 0 degrees", minimum=0.0)
    index = check_int(index, "index", minimum=0)
    return np.random.SeedSequence(seed, spawn_key=(int(round(1000 * range_deg)), index))


def rollout_oscillation(
    sim: ClothSim, params: OscillationParams, n_steps: int = PAPER_N_STEPS, amplitude: float = DEFAULT_AMPLITUDE
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Reset ``sim`` and apply ``n_steps`` controls of the oscillation law ``params``.

    Returns (Y [n_steps+1, 3·n_nodes] m, U [n_steps+1, 2] (ΔY, ΔZ) m, unstable). U has one
    row per state (the last one is not applied). If the simulator goes unstable, the
    remaining rows of Y repeat the last finite mesh.
    """
    if not isinstance(sim, ClothSim):
        raise TypeError(f"sim must be a ClothSim, got {type(sim).__name__}")
    n_steps = check_int(n_steps, "n_steps", minimum=1)
    U = oscillation_controls(params, n_steps + 1, dt=1.0 / sim.config.control_hz, amplitude=amplitude)
    Y = np.empty((n_steps + 1, 3 * sim.n_nodes))
    Y[0] = sim.reset().reshape(-1)
    for t in range(n_steps):
        Y[t + 1] = sim.step(np.array([0.0, U[t, 0], U[t, 1]])).reshape(-1)
        if sim.unstable:
            Y[t + 2 :] = Y[t + 1]
            break
    return Y, U, bool(sim.unstable)


def collect_dataset(range_deg: float, n_trajectories: int = PAPER_N_TRAJECTORIES, seed: int = 0, **kwargs: Any) -> ClothDataset:
    """One range; keyword arguments as in :func:`collect_datasets`."""
    range_deg = check_real(range_deg, "range_deg", "a finite angle >= 0 degrees", minimum=0.0)
    return collect_datasets([range_deg], n_trajectories, seed, **kwargs)[range_deg]


def collect_datasets(
    ranges_deg: Sequence[float] = PAPER_RANGES_DEG,
    n_trajectories: int = PAPER_N_TRAJECTORIES,
    seed: int = 0,
    *,
    config: ClothConfig | None = None,
    n_steps: int = PAPER_N_STEPS,
    amplitude: float = DEFAULT_AMPLITUDE,
    frequency_range: tuple[float, float] = DEFAULT_FREQUENCY_RANGE,
    workers: int | None = None,
    progress: bool = True,
) -> dict[float, ClothDataset]:
    """Collect ``n_trajectories`` oscillation trajectories for each range R (degrees).

    Args:
        ranges_deg: oscillation ranges R; γ ~ U[−R/2, R/2].
        n_trajectories: P per range.
        seed: base seed (>= 0); see :func:`trajectory_seed`.
        config: cloth configuration (default ``ClothConfig()``).
        n_steps: control steps per trajectory (N = n_steps + 1 states).
        amplitude: A, m per control step.
        frequency_range: (low, high) Hz for f_Y, f_Z.
        workers: processes (default: all CPUs, at most one per trajectory); 1 runs in
            this process. Each worker builds one ClothSim and reuses it via ``reset``.
        progress: show a tqdm progress bar.

    Returns:
        {R: ClothDataset} in the order of ``ranges_deg``, with E = 2 controls.
    """
    ranges = _validated_ranges(ranges_deg)
    n_trajectories = check_int(n_trajectories, "n_trajectories", minimum=1)
    seed = check_int(seed, "seed", minimum=0)
    n_steps = check_int(n_steps, "n_steps", minimum=1)
    amplitude = check_real(amplitude, "amplitude", "a finite amplitude > 0 m per control step", minimum=0.0, strict=True)
    frequency_range = check_frequency_range(frequency_range)
    if config is not None and not isinstance(config, ClothConfig):
        raise TypeError(f"config must be a ClothConfig or None, got {type(config).__name__}")
    if not isinstance(progress, bool):
        raise TypeError(f"progress must be a bool, got {type(progress).__name__}")
    config = ClothConfig() if config is None else config
    tasks = [
        _Task(r, i, seed, n_steps, amplitude, frequency_range)
        for r in ranges
        for i in range(n_trajectories)
    ]
    if workers is not None:
        workers = check_int(workers, "workers", minimum=1, expected="None or an integer >= 1")
    workers = min(workers or os.cpu_count() or 1, len(tasks))
    results = {}
    with tqdm(total=len(tasks), desc="collecting trajectories", unit="traj", disable=not show_progress(progress)) as bar:
        for task, result in _run_tasks(tasks, config, workers):
            results[task.range_deg, task.index] = result
            bar.update()
    metadata = _metadata(config, seed, n_steps, amplitude, frequency_range)
    return {r: _assemble(r, n_trajectories, seed, results, metadata) for r in ranges}


def _run_tasks(tasks: list[_Task], config: ClothConfig, workers: int) -> Iterator[tuple[_Task, _Result]]:
    """Yield (task, result) as trajectories finish."""
    if workers == 1:
        sim = ClothSim(config)
        try:
            for task in tasks:
                yield task, _run_task(sim, task)
        finally:
            sim.close()
        return
    context = multiprocessing.get_context("spawn")  # no inherited physics clients or torch threads
    pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker, initargs=(config,))
    try:
        futures = {pool.submit(_run_in_worker, task): task for task in tasks}
        for future in as_completed(futures):
            yield futures[future], future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)  # on an error, do not run the remaining trajectories


_Result = tuple[np.ndarray, np.ndarray, np.ndarray, bool]
"""One trajectory: (meshes Y, controls U, oscillation parameters [3] = (γ, f_Y, f_Z), unstable)."""

_WORKER_SIM: ClothSim | None = None


def _init_worker(config: ClothConfig) -> None:
    global _WORKER_SIM
    _WORKER_SIM = ClothSim(config)


def _run_in_worker(task: _Task) -> _Result:
    assert _WORKER_SIM is not None  # built by _init_worker when this worker process started
    return _run_task(_WORKER_SIM, task)


def _run_task(sim: ClothSim, task: _Task) -> _Result:
    rng = np.random.default_rng(trajectory_seed(task.seed, task.range_deg, task.index))
    params = sample_oscillation_params(rng, task.range_deg, task.frequency_range)
    Y, U, unstable = rollout_oscillation(sim, params, task.n_steps, task.amplitude)
    return Y, U, params.as_array(), unstable


def _assemble(range_deg: float, n_trajectories: int, seed: int, results: dict, metadata: dict) -> ClothDataset:
    Y, U, param_rows, unstable = zip(*(results[range_deg, i] for i in range(n_trajectories)))
    params = np.stack(param_rows)
    return ClothDataset(
        Y=np.stack(Y), U=np.stack(U), gamma=params[:, 0], f_y=params[:, 1], f_z=params[:, 2],
        unstable=np.array(unstable, dtype=bool), range_deg=range_deg, seed=seed, config=metadata,
    )


def _metadata(config: ClothConfig, seed: int, n_steps: int, amplitude: float,
              frequency_range: tuple[float, float]) -> dict[str, Any]:
    """JSON-ready description of how the data was made (stored in the .npz as config_json)."""
    collection = {
        "n_steps": n_steps,
        "amplitude_m": float(amplitude),
        "frequency_range_hz": [float(f) for f in frequency_range],
        "control_dt_s": 1.0 / config.control_hz,
        "seed": seed,
        "trajectory_seed": "numpy SeedSequence(seed, spawn_key=(round(1000 * range_deg), index))",
    }
    return {"source": "cloth_gym.sim", "cloth": cloth_json(config), "collection": collection}


def cloth_json(config: ClothConfig) -> dict[str, Any]:
    """``config``'s fields as JSON-ready values: the ``"cloth"`` entry a collected dataset's
    ``config`` carries, so that a cached dataset can be compared with the cloth it should have."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=_jsonable))


def _jsonable(value: Any) -> Any:
    return value.tolist() if hasattr(value, "tolist") else str(value)


def _validated_ranges(ranges_deg: Sequence[float]) -> list[float]:
    form = "a non-empty sequence of finite angles >= 0 degrees"
    array = as_real_array(ranges_deg, "ranges_deg", form)
    if array.ndim != 1 or array.size == 0 or np.any(array < 0):
        raise ValueError(f"ranges_deg must be {form}, got {ranges_deg!r}")
    ranges = [float(r) for r in array]
    if len(set(ranges)) != len(ranges):
        raise ValueError(f"ranges_deg must not repeat a range, got {ranges}")
    return ranges

