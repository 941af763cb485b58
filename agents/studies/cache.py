"""The studies' stage cache and executor: one JSON file per (stage, seed), computed at most once.

``cached(folder, stage, seed, compute)`` returns ``compute()`` and writes it to
``folder/<stage>_seed<seed>.json`` atomically, or reads that file when it exists (a rerun or a resumed
study redoes nothing). :func:`map_seeds` runs a picklable per-seed function serially or through the
paper sweep's executors (:mod:`agents.paper.executors`: ``"local"`` worker processes, or ``"ray"``
tasks, one seed each with one torch thread), and returns the results in the order of the seeds.

The backend is where the seeds run, never what they compute: it is no part of any study's cached
settings, and the same study gives the same results on either. A study whose config has no
``backend`` field runs on the ambient backend set by :func:`seed_backend` (``"local"`` by default)::

    with seed_backend("ray"):  # RAY_ADDRESS set: an existing cluster (out_dir on storage every node sees)
        result = run_every_seed(config)
"""

from __future__ import annotations

import contextlib
import contextvars
import json
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, cast

from agents.paper.executors import BACKENDS, local_results, ray_results
from cloth_gym.utils import atomic_open, check_int

_AMBIENT_BACKEND: contextvars.ContextVar[str] = contextvars.ContextVar("seed_backend", default="local")


def distinct_seeds(seeds: Any) -> tuple[int, ...]:
    """``seeds`` (a non-empty list or tuple of distinct integers >= 0) as a tuple; ValueError naming ``seeds``."""
    checked = tuple(check_int(s, "seeds", minimum=0) for s in seeds) if isinstance(seeds, (tuple, list)) else ()
    if not checked or len(set(checked)) != len(checked):
        raise ValueError(f"seeds must be distinct integers >= 0 (at least one), got {seeds!r}")
    return checked


def cache_path(folder: str | Path, stage: str, seed: int) -> Path:
    """``folder/<stage>_seed<seed>.json``."""
    return Path(folder) / f"{stage}_seed{int(seed)}.json"


def cached(folder: str | Path, stage: str, seed: int, compute: Callable[[], dict[str, Any]],
           settings: dict[str, Any] | None = None) -> dict[str, Any]:
    """The cached result of ``stage`` for ``seed``, computing and writing it (atomically) when absent.

    ``settings`` (JSON-ready) are stored with the result under ``"settings"``; a cached result
    computed with other settings is a ValueError naming the file (never reported as this run's)."""
    path = cache_path(folder, stage, seed)
    wanted = json.loads(json.dumps(settings)) if settings is not None else None
    if path.exists():
        try:
            stored = dict(json.loads(path.read_text()))
        except (ValueError, TypeError) as error:
            raise ValueError(f"{path}: not a readable stage result ({error}); delete it to recompute") from None
        if wanted is not None and stored.get("settings") != wanted:
            raise ValueError(f"{path} was computed with other settings than this run's; use another out_dir "
                             "(or delete it to recompute)")
        return stored
    result = compute()
    if wanted is not None:
        result = {**result, "settings": wanted}
    with atomic_open(path, "w") as handle:
        json.dump(result, handle, indent=1)
    return result


def check_backend(backend: Any) -> str:
    """``backend`` when it is one of :data:`agents.paper.executors.BACKENDS`; ValueError naming ``backend``."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    return str(backend)


@contextlib.contextmanager
def seed_backend(backend: str) -> Iterator[str]:
    """Within the block, :func:`map_seeds` called without a ``backend`` runs on ``backend``."""
    token = _AMBIENT_BACKEND.set(check_backend(backend))
    try:
        yield backend
    finally:
        _AMBIENT_BACKEND.reset(token)


def map_seeds(fn: Callable[[int, Any], dict[str, Any]], seeds: Sequence[int], config: Any,
              workers: int = 1, backend: str | None = None) -> list[dict[str, Any]]:
    """``[fn(seed, config) for seed in seeds]`` (``fn`` picklable, module level), in that order.

    ``backend`` (default: the ambient one of :func:`seed_backend`, ``"local"``): ``"local"`` runs in
    this process when ``workers == 1`` or there is one seed, else on a pool of ``workers`` processes;
    ``"ray"`` runs each seed as a Ray task (:func:`agents.paper.executors.ray_results`; a local Ray
    instance of ``workers`` CPUs, or the cluster of ``RAY_ADDRESS``). One torch thread per seed."""
    workers = check_int(workers, "workers", minimum=1)
    backend = check_backend(_AMBIENT_BACKEND.get() if backend is None else backend)
    seeds = list(seeds)
    if backend == "local" and (workers == 1 or len(seeds) < 2):
        return [fn(seed, config) for seed in seeds]
    runner = local_results if backend == "local" else ray_results
    results: list[dict[str, Any] | None] = [None] * len(seeds)
    for index, result in runner(_run_seed, [(fn, seed, config) for seed in seeds], min(workers, len(seeds)), 1):
        results[index] = result
    return cast(list[dict[str, Any]], results)  # every index was yielded once


def _run_seed(job: tuple[Callable[[int, Any], dict[str, Any]], int, Any], threads: int) -> dict[str, Any]:
    """An executor's ``run(job, threads)``: ``fn(seed, config)`` with ``threads`` torch threads."""
    import torch

    fn, seed, config = job
    torch.set_num_threads(threads)
    return fn(seed, config)
