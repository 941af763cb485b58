"""The paper's experimental protocol (Sec. 3): splits, fits, open-loop errors, a resumable parallel sweep.

Protocol
--------
* **Simulated sweep** (Sec. 3.1, :func:`sim_jobs`): for each range R, ``n_test`` (10) of
  the P (50) trajectories are held out (a seeded permutation, :func:`sim_split`); each
  training set of size n ∈ {5, 10, 15, 20} is drawn without replacement from the other
  P − n_test trajectories, ``n_draws`` (5) seeded draws per size (:func:`draw_training_set`);
  every model of the sweep is fitted on the same draw (paired comparison).
* **Cross-validation** (Sec. 3.2, :func:`loo_jobs`): leave-one-out over the sequences of a
  range (train on 9, test on 1, ×10).
* **Error** (:func:`trajectory_errors`): every test trajectory is predicted open loop from
  its control sequence alone, starting from the model's mean training initial latent
  (``model.x0``; an :class:`agents.ClothModel` starts the held edge where the test trajectory's
  first mesh has it, see ``_rollout``); the error of a
  trajectory is the mean over its time steps and the 64 nodes of the Euclidean distance
  between the true and the predicted node, in meters.

Models (:data:`MODEL_NAMES`, built by :func:`build_model`)
----------------------------------------------------------
``advanced``, ``naive``: the paper's structures, ``cgpdm.CGPDM(3, structure)`` on world-frame
meshes with the library's defaults (``paper_objective=True``: ``balance=1.0``,
``dynamics_noise_floor=None``, ``optimise_latents=True``, the paper's exact fit);
``best``: the project's best cloth model, ``agents.ClothModel`` in the held-edge frame
around ``CGPDM(3, "advanced", dynamics_noise_floor=1.0)`` fitted with fixed PCA latents
(the best measured cloth setting, README; the recipe of :mod:`agents.model.presets`);
``pca_linear``: ``cgpdm.baselines.PCALinear(3)`` (the preset's inner PCA model, bare).

Execution (:func:`run_fits`)
----------------------------
Each fit is a :class:`FitSpec` (everything that determines its numbers, including a digest
of the data) plus its arrays (:class:`FitJob`). Finished fits are cached on disk, one
``.npz`` per fit named by the SHA-256 of the spec (:class:`FitCache`, atomic writes), and
skipped on rerun. Backends: ``"local"`` (a process pool over all cores, ``spawn``
context, ``threads`` torch threads per fit) or ``"ray"`` (optional extra ``ray``:
``ray.init(address="auto")`` when ``RAY_ADDRESS`` is set, else a local instance).
Results are identical across backends: each fit runs the same function with the same seed
and thread count.

Rooms: the disk cache is :mod:`agents.paper.cache` (:class:`FitCache`), the backends are
:mod:`agents.paper.executors` (:func:`~agents.paper.executors.local_results`,
:func:`~agents.paper.executors.ray_results`: any picklable ``run(job, threads)``); this module
keeps the protocol, the model zoo and :func:`run_fits`, and re-exports ``FitCache`` and ``BACKENDS``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import numpy as np
from tqdm.auto import tqdm

from agents.common import seeding
from agents.paper.cache import FitCache as FitCache  # re-exported: scripts and tests import it from here
from agents.paper.executors import BACKENDS as BACKENDS
from agents.paper.executors import local_results, ray_results
from cloth_gym.utils import as_real_array, show_progress

__all__ = [
    "MODEL_LABELS",
    "MODEL_NAMES",
    "FitCache",
    "FitJob",
    "FitResult",
    "FIT_COST_EXPONENT",
    "FitSpec",
    "SweepRun",
    "build_model",
    "cell_key",
    "data_digest",
    "model_fingerprint",
    "draw_training_set",
    "fit_cost_units",
    "loo_jobs",
    "run_fit",
    "run_fits",
    "sim_jobs",
    "sim_split",
    "trajectory_errors",
]

MODEL_NAMES = ("advanced", "naive", "best", "pca_linear")
MODEL_LABELS = {
    "advanced": "advanced",
    "naive": "naive",
    "best": "ClothModel (held edge)",
    "pca_linear": "PCA + linear",
}
CACHE_FORMAT = 1  # part of every FitSpec.key(): a new format misses every old cache file


# --------------------------------------------------------------------------- metric


def trajectory_errors(Y_true: np.ndarray, Y_pred: np.ndarray) -> np.ndarray:
    """Per-trajectory error: mean over time steps and nodes of the node distance.

    The paper's metric on predictions made elsewhere (``run_fit``: a batched ``_rollout`` from the
    model's ``x0``, a ClothModel from each test sequence's own held edge unless all are within
    :data:`START_SNAP_M` of its ``ee0``). Unlike :func:`agents.model.selection.validation_error`
    and :func:`agents.loop.mbrl.open_loop_error` it predicts nothing and returns one error per
    trajectory, not their mean (see the latter's docstring for how the three differ).

    Args:
        Y_true, Y_pred: [B, T, 3·n_nodes] (or [T, 3·n_nodes] for one trajectory), node-major
            (x, y, z per node), m.

    Returns:
        [B] (or a 0-d array) of mean Euclidean node distances, m.
    """
    Y_true = as_real_array(Y_true, "Y_true", "meshes [B, T, D] in m", finite=False)
    Y_pred = as_real_array(Y_pred, "Y_pred", "meshes [B, T, D] in m", finite=False)
    if Y_true.shape != Y_pred.shape:
        raise ValueError(f"Y_true and Y_pred shapes differ: {Y_true.shape} vs {Y_pred.shape}")
    if Y_true.ndim not in (2, 3) or Y_true.shape[-1] % 3 or Y_true.shape[-1] == 0:
        raise ValueError(f"Y_true must be [B, T, 3·n_nodes] or [T, 3·n_nodes], got shape {Y_true.shape}")
    distances = np.linalg.norm((Y_true - Y_pred).reshape(*Y_true.shape[:-1], -1, 3), axis=-1)
    return distances.mean(axis=(-2, -1))


# --------------------------------------------------------------------------- splits


def _range_key(range_deg: float) -> int:
    return int(round(1000 * float(range_deg)))


def _check_count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def sim_split(n_trajectories: int, range_deg: float, seed: int = 0, n_test: int = 10) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Held-out test indices and the training pool of one range (disjoint, sorted).

    The split is a permutation drawn from ``SeedSequence(seed, spawn_key=(round(1000·R),))``:
    the first ``n_test`` indices are the test set, the rest the pool.
    """
    n_trajectories = _check_count("n_trajectories", n_trajectories, 2)
    n_test = _check_count("n_test", n_test, 1)
    if n_test >= n_trajectories:
        raise ValueError(f"n_test must be < n_trajectories = {n_trajectories}, got {n_test}")
    rng = seeding.split_rng(seed, _range_key(range_deg))
    order = rng.permutation(n_trajectories)
    return tuple(sorted(map(int, order[:n_test]))), tuple(sorted(map(int, order[n_test:])))


def draw_training_set(pool: Sequence[int], size: int, draw: int, range_deg: float, seed: int = 0) -> tuple[int, ...]:
    """``size`` indices drawn without replacement from ``pool`` (sorted), seeded by
    ``SeedSequence(seed, spawn_key=(round(1000·R), size, draw))``."""
    pool_array = np.asarray(pool, dtype=int)
    size = _check_count("size", size, 1)
    draw = _check_count("draw", draw, 0)
    if size > pool_array.size:
        raise ValueError(f"size {size} exceeds the training pool of {pool_array.size} trajectories")
    rng = seeding.training_draw_rng(seed, _range_key(range_deg), size, draw)
    return tuple(sorted(map(int, rng.choice(pool_array, size=size, replace=False))))


def data_digest(Y: np.ndarray, U: np.ndarray) -> str:
    """SHA-256 (hex, 16 chars) of a dataset's meshes and controls: cache keys change with the data."""
    h = hashlib.sha256()
    for array in (Y, U):
        array = np.ascontiguousarray(array, dtype=np.float64)
        h.update(str(array.shape).encode())
        h.update(array.tobytes())
    return h.hexdigest()[:16]


# --------------------------------------------------------------------------- fit specs and jobs


@dataclass(frozen=True)
class FitSpec:
    """Everything that determines one fit's numbers (hashed into its cache key).

    Attributes:
        experiment: ``"sim"`` or ``"mocap"`` (the table row group).
        range_deg: oscillation range R, degrees.
        model: one of :data:`MODEL_NAMES`.
        n_train: training-set size (the ``[n]`` of the table row).
        draw: training draw (sim) or cross-validation fold (mocap).
        train, test: trajectory indices into the range's dataset.
        max_iter: L-BFGS iterations (ignored by ``pca_linear``).
        seed: model seed.
        data: :func:`data_digest` of the range's dataset.
        paper_objective: the paper's exact CGPDM fit instead of the library defaults.
    """

    experiment: str
    range_deg: float
    model: str
    n_train: int
    draw: int
    train: tuple[int, ...]
    test: tuple[int, ...]
    max_iter: int
    seed: int
    data: str
    paper_objective: bool = False

    def __post_init__(self) -> None:
        if self.model not in MODEL_NAMES:
            raise ValueError(f"model must be one of {MODEL_NAMES}, got {self.model!r}")
        if set(self.train) & set(self.test):
            raise ValueError(f"train and test overlap: {sorted(set(self.train) & set(self.test))}")
        if len(self.train) != self.n_train or not self.test:
            raise ValueError(f"need n_train = {len(self.train)} training and >= 1 test indices")

    def key(self) -> str:
        """SHA-256 (hex, 24 chars) of the spec's canonical JSON."""
        text = json.dumps({"cache_format": CACHE_FORMAT, **asdict(self)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:24]

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> FitSpec:
        raw = json.loads(text)
        raw["train"], raw["test"] = tuple(raw["train"]), tuple(raw["test"])
        return cls(**raw)


@dataclass(frozen=True, eq=False)
class FitJob:
    """A spec and its arrays: ``Ys``/``Us`` lists of [N_p, D] / [N_p, E] for ``train`` and ``test``."""

    spec: FitSpec
    Ys_train: list[np.ndarray]
    Us_train: list[np.ndarray]
    Ys_test: list[np.ndarray]
    Us_test: list[np.ndarray]


@dataclass(frozen=True, eq=False)
class FitResult:
    """What a fit leaves behind (all numpy; what the tables and figures need).

    Attributes:
        errors: [n_test] per-trajectory open-loop errors, m.
        wall_s: fit + prediction wall time, s.
        loss_history: [iterations + 1] training objective (empty for ``pca_linear``).
        train_latents: [n_train, N, d] training latent trajectories (NaN if unavailable).
        test_latents: [n_test, T + 1, d] predicted latent trajectories of the test set.
        first_prediction: [T + 1, D] float32 predicted meshes of the first test trajectory.
        cpu_s: CPU time of the fit + prediction in its process, s (NaN if not recorded): what
            it would take on an idle core, unlike ``wall_s`` on a shared machine.
    """

    errors: np.ndarray
    wall_s: float
    loss_history: np.ndarray
    train_latents: np.ndarray
    test_latents: np.ndarray
    first_prediction: np.ndarray
    cached: bool = field(default=False, compare=False)
    cpu_s: float = float("nan")


# --------------------------------------------------------------------------- models


START_SNAP_M = 1e-9  # m: test starts this close to a ClothModel's ee0 start from ee0 (bit-identical to before)


def build_model(name: str, seed: int = 0, paper_objective: bool = False, max_iter: int = 200) -> tuple[Any, dict[str, Any]]:
    """A fresh, unfitted model of sweep column ``name`` and its ``fit`` keyword arguments.

    ``"best"`` and ``"pca_linear"`` are the recipe of :mod:`agents.model.presets` with d = 3
    (``"best"``: :func:`~agents.model.presets.cloth_model` and
    :func:`~agents.model.presets.fit_options`, the model ``agents.fit_cloth_model`` fits;
    ``"pca_linear"``: the bare inner :class:`~cgpdm.baselines.PCALinear`, not wrapped in a
    ClothModel, unlike ``fit_cloth_model(kind="pca")``). ``"advanced"`` / ``"naive"`` are the
    paper's protocol (bare ``CGPDM`` on world-frame meshes, library defaults or the paper's exact
    objective), deliberately not the preset. ``paper_objective`` affects only those two.
    """
    if name in ("advanced", "naive"):
        from cgpdm import CGPDM

        if paper_objective:
            model = CGPDM(3, name, balance=1.0, dynamics_noise_floor=None, seed=seed)
            return model, {"max_iter": max_iter, "progress": False, "optimise_latents": True}
        return CGPDM(3, name, seed=seed), {"max_iter": max_iter, "progress": False}
    if name == "best":
        from agents.model import presets

        return presets.cloth_model("cgpdm", 3, seed), presets.fit_options("cgpdm", max_iter)
    if name == "pca_linear":
        from agents.model import presets

        return presets.make_inner_model("pca", 3, seed), presets.fit_options("pca", max_iter)
    raise ValueError(f"model must be one of {MODEL_NAMES}, got {name!r}")


def model_fingerprint(spec: FitSpec) -> str:
    """JSON of the resolved settings of the spec's model (library defaults included), stored with
    each cached fit: a cached fit made under other defaults (e.g. after a library upgrade
    changed ``dynamics_noise_floor="auto"``) is refitted rather than reused."""
    from agents.model.cloth_model import ClothModel
    from cgpdm import CGPDM

    model, fit_kwargs = build_model(spec.model, spec.seed, spec.paper_objective, spec.max_iter)
    inner = _inner(model)
    settings: dict[str, Any] = {"class": type(model).__name__, "inner": type(inner).__name__,
                                "frame": model.frame if isinstance(model, ClothModel) else None, "fit": fit_kwargs}
    if isinstance(inner, CGPDM):
        from cgpdm.fitting import AUTO_OPTIMISE_LATENTS

        settings.update(structure=inner.structure, balance=inner.balance,
                        floor=inner.dynamics_noise_floor_value,
                        optimise_latents=fit_kwargs.get("optimise_latents", AUTO_OPTIMISE_LATENTS[inner.structure]))
    return json.dumps(settings, sort_keys=True, default=str)


def _inner(model: Any) -> Any:
    """The inner model of a :class:`~agents.model.ClothModel`; any other model itself."""
    from agents.model.cloth_model import ClothModel

    return model.model if isinstance(model, ClothModel) else model


def _training_latents(model: Any, n_train: int, n_states: int) -> np.ndarray:
    latents = getattr(_inner(model), "latent_trajectories", None)
    if latents is None:  # not available
        return np.full((n_train, n_states, 3), np.nan)
    try:
        stacked = np.stack([np.asarray(x, dtype=np.float64) for x in latents])
    except (TypeError, ValueError):  # not available or unequal lengths
        return np.full((n_train, n_states, 3), np.nan)
    return stacked


def _rollout(model: Any, U: np.ndarray, Y0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-loop mean rollout [B, T, E] -> (X [B, T+1, d], Y [B, T+1, D]) from the model's x0; a
    ClothModel starts each test sequence from its own held edge (of its first mesh ``Y0`` [B, D]) —
    real recordings start millimetres apart — or, where every start is within
    :data:`START_SNAP_M` of the model's ``ee0`` (simulated data), from ``ee0`` itself."""
    from agents.model.cloth_model import ClothModel

    if isinstance(model, ClothModel):
        starts = model.held_edge_of(Y0)
        own = not np.all(np.abs(starts - model.ee0) <= START_SNAP_M)
        out = model.rollout(U, ee0=starts if own else model.ee0)  # a ClothRollout (X, Y, ee)
        return np.asarray(out.X), np.asarray(out.Y)
    X, Y = model.rollout(U)  # the CGPDM API: (X, Y)
    return np.asarray(X), np.asarray(Y)


def run_fit(job: FitJob, threads: int | None = 1) -> FitResult:
    """Fit the job's model on its training set and predict its test set open loop.

    ``threads``: torch intra-op threads during the fit (restored afterwards; ``None``: leave).
    Test sequences must have equal lengths; controls [N, E] use their first N − 1 rows.
    """
    import torch

    spec = job.spec
    lengths = {len(Y) for Y in job.Ys_test}
    if len(lengths) != 1:
        raise ValueError(f"test sequences must have equal lengths, got {sorted(lengths)}")
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        start, cpu_start = time.perf_counter(), time.process_time()
        model, fit_kwargs = build_model(spec.model, spec.seed, spec.paper_objective, spec.max_iter)
        model.fit(list(job.Ys_train), list(job.Us_train), **fit_kwargs)
        T = lengths.pop() - 1
        U = np.stack([np.asarray(u, dtype=np.float64)[:T] for u in job.Us_test])
        X, Y = _rollout(model, U, np.stack([np.asarray(y, dtype=np.float64)[0] for y in job.Ys_test]))
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    finally:
        torch.set_num_threads(previous)
    Y_true = np.stack([np.asarray(y, dtype=np.float64) for y in job.Ys_test])
    history = np.asarray(getattr(_inner(model), "loss_history", []), dtype=np.float64)
    return FitResult(
        errors=trajectory_errors(Y_true, Y), wall_s=float(wall), loss_history=history,
        train_latents=_training_latents(model, spec.n_train, len(job.Ys_train[0])),
        test_latents=X.astype(np.float64), first_prediction=Y[0].astype(np.float32), cpu_s=float(cpu),
    )


# --------------------------------------------------------------------------- job builders


def _dataset_arrays(dataset: Any) -> tuple[np.ndarray, np.ndarray]:
    Y = as_real_array(getattr(dataset, "Y", None), "dataset.Y", "meshes [P, N, D] in m")
    U = as_real_array(getattr(dataset, "U", None), "dataset.U", "controls [P, N, E] in m")
    if Y.ndim != 3 or U.ndim != 3 or U.shape[:2] != Y.shape[:2]:
        raise ValueError(f"dataset must have Y [P, N, D] and U [P, N, E], got {Y.shape} and {U.shape}")
    return Y, U


def _make_job(spec: FitSpec, Y: np.ndarray, U: np.ndarray) -> FitJob:
    return FitJob(spec, [Y[i] for i in spec.train], [U[i] for i in spec.train],
                  [Y[i] for i in spec.test], [U[i] for i in spec.test])


def sim_jobs(
    datasets: dict[float, Any],
    models: Sequence[str] = ("advanced", "naive"),
    sizes: Sequence[int] = (5, 10, 15, 20),
    n_draws: int = 5,
    n_test: int = 10,
    max_iter: int = 200,
    seed: int = 0,
    paper_objective: bool = False,
) -> list[FitJob]:
    """The simulated sweep: per range, ``len(sizes) × n_draws × len(models)`` fits.

    Args:
        datasets: {R: dataset with ``Y`` [P, N, D] and ``U`` [P, N, E]} (e.g. ``ClothDataset``).
        models: sweep columns, from :data:`MODEL_NAMES`.
        sizes: training-set sizes; each must fit the pool of P − n_test trajectories.
        n_draws: seeded training draws per size; ``seed`` also seeds the models.
    """
    _check_count("n_draws", n_draws, 1)
    _check_count("max_iter", max_iter, 0)
    for name in models:
        if name not in MODEL_NAMES:
            raise ValueError(f"models must be from {MODEL_NAMES}, got {name!r}")
    jobs = []
    for range_deg, dataset in datasets.items():
        Y, U = _dataset_arrays(dataset)
        digest = data_digest(Y, U)
        test, pool = sim_split(len(Y), range_deg, seed, n_test)
        for size in sizes:
            for draw in range(n_draws):
                train = draw_training_set(pool, size, draw, range_deg, seed)
                for name in models:
                    spec = FitSpec("sim", float(range_deg), name, int(size), draw, train, test,
                                   int(max_iter), int(seed), digest, bool(paper_objective))
                    jobs.append(_make_job(spec, Y, U))
    return jobs


def loo_jobs(
    datasets: dict[float, Any],
    models: Sequence[str] = ("advanced", "naive"),
    max_iter: int = 200,
    seed: int = 0,
    paper_objective: bool = False,
    experiment: str = "mocap",
) -> list[FitJob]:
    """Leave-one-out cross-validation per range: fold k trains on all sequences but k, tests on k."""
    jobs = []
    for range_deg, dataset in datasets.items():
        Y, U = _dataset_arrays(dataset)
        if len(Y) < 2:
            raise ValueError(f"range {range_deg}: leave-one-out needs >= 2 sequences, got {len(Y)}")
        digest = data_digest(Y, U)
        for fold in range(len(Y)):
            train = tuple(i for i in range(len(Y)) if i != fold)
            for name in models:
                spec = FitSpec(experiment, float(range_deg), name, len(train), fold, train, (fold,),
                               int(max_iter), int(seed), digest, bool(paper_objective))
                jobs.append(_make_job(spec, Y, U))
    return jobs


# --------------------------------------------------------------------------- execution


@dataclass
class SweepRun:
    """Results of :func:`run_fits` in the order of the jobs, and what was cached vs fitted."""

    specs: list[FitSpec]
    results: list[FitResult]
    n_cached: int
    n_fitted: int
    wall_s: float
    fit_seconds: float  # sum of the fitted jobs' own wall times (CPU-time proxy)
    n_missing: int = 0  # jobs neither cached nor run (``cached_only``): their cells are left out

    def pairs(self) -> Iterator[tuple[FitSpec, FitResult]]:
        return zip(self.specs, self.results)


#: GP fit time grows ~ n_train^2.3 × iterations (bench_cgpdm: 4.2 s, 19 s, 99 s at P = 5, 10, 20).
FIT_COST_EXPONENT = 2.3


def fit_cost_units(model: str, n_train: int, max_iter: int) -> float:
    """Relative fit cost: n^FIT_COST_EXPONENT × iterations for the GP models, n for PCA + linear
    (closed form). Orders the sweep (largest first) and extrapolates its timing."""
    return float(n_train) if model == "pca_linear" else float(n_train) ** FIT_COST_EXPONENT * max(max_iter, 1)


def run_fits(
    jobs: Sequence[FitJob],
    cache_dir: str | os.PathLike | None,
    backend: str = "local",
    workers: int | None = None,
    threads: int | None = None,
    progress: bool = True,
    on_result: Callable[[FitSpec, FitResult], Any] | None = None,
    cached_only: bool = False,
) -> SweepRun:
    """Run the fits not yet in the cache (in parallel), cache each as it finishes.

    Args:
        jobs: from :func:`sim_jobs` / :func:`loo_jobs`.
        cache_dir: folder of :class:`FitCache` (``None``: no caching).
        backend: ``"local"`` (process pool; ``workers=1`` runs in this process) or ``"ray"``.
        workers: parallel fits (default: all CPUs).
        threads: torch threads per fit (default: ``max(1, cpus // workers)``).
        on_result: called with each (spec, result) as it becomes available.
        cached_only: run nothing: report on a sweep still running elsewhere, or an interrupted one.

    Returns:
        :class:`SweepRun` with one result per job, in the order of ``jobs``; with ``cached_only``,
        only the jobs of the cells (experiment, size, range, model) whose fits are all cached, so
        that no table mixes complete and partial cells (``n_missing`` counts the uncached jobs).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    cpus = os.cpu_count() or 1
    workers = cpus if workers is None else _check_count("workers", workers, 1)
    threads = max(1, cpus // workers) if threads is None else _check_count("threads", threads, 1)
    start = time.perf_counter()
    cache = FitCache(cache_dir) if cache_dir is not None else None
    results: list[FitResult | None] = [cache.load(job.spec) if cache else None for job in jobs]
    todo = sorted((i for i, r in enumerate(results) if r is None),
                  key=lambda i: -fit_cost_units(jobs[i].spec.model, jobs[i].spec.n_train, jobs[i].spec.max_iter))
    n_cached = len(jobs) - len(todo)
    if cached_only:
        return _cached_cells(jobs, results, len(todo), time.perf_counter() - start)
    fit_seconds = 0.0
    if on_result is not None:
        for job, result in zip(jobs, results):
            if result is not None:
                on_result(job.spec, result)
    todo_jobs = [jobs[i] for i in todo]
    runner = local_results if backend == "local" else ray_results
    with tqdm(total=len(todo), desc=f"fits ({backend}, {n_cached} cached)", unit="fit", disable=not show_progress(progress)) as bar:
        if todo_jobs:
            for position, result in runner(run_fit, todo_jobs, min(workers, len(todo_jobs)), threads):
                index = todo[position]
                if cache is not None:
                    cache.save(jobs[index].spec, result)
                results[index] = result
                fit_seconds += result.wall_s
                if on_result is not None:
                    on_result(jobs[index].spec, result)
                bar.update()
    # every job now has its result (cached, or fitted above)
    return SweepRun([job.spec for job in jobs], cast(list[FitResult], list(results)), n_cached, len(todo),
                    time.perf_counter() - start, fit_seconds)


def cell_key(spec: FitSpec) -> tuple[str, int, float, str]:
    """(experiment, n_train, R, model): the table cell a fit belongs to."""
    return spec.experiment, spec.n_train, spec.range_deg, spec.model


def _cached_cells(jobs: Sequence[FitJob], results: list[FitResult | None], n_missing: int, wall_s: float) -> SweepRun:
    incomplete = {cell_key(job.spec) for job, result in zip(jobs, results) if result is None}
    kept = [(job.spec, result) for job, result in zip(jobs, results)
            if result is not None and cell_key(job.spec) not in incomplete]  # (a missing result's cell is incomplete)
    return SweepRun([spec for spec, _ in kept], [result for _, result in kept], len(kept), 0, wall_s, 0.0, n_missing)


def group_errors(run: SweepRun | Iterable[tuple[FitSpec, FitResult]]) -> dict[tuple[str, int, float, str], np.ndarray]:
    """{(experiment, n_train, R, model): [draws, n_test] errors, draws sorted} of a sweep."""
    pairs = run.pairs() if isinstance(run, SweepRun) else run
    cells: dict[tuple[str, int, float, str], list[tuple[int, np.ndarray]]] = {}
    for spec, result in pairs:
        cells.setdefault(cell_key(spec), []).append(
            (spec.draw, np.asarray(result.errors)))
    grouped = {}
    for key, draws in cells.items():
        draws.sort(key=lambda item: item[0])
        grouped[key] = np.stack([errors for _, errors in draws])
    return grouped
