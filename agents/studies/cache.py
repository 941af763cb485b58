"""The studies' stage cache and executor: one JSON file per (stage, seed), computed at most once.

``cached(folder, stage, seed, compute)`` returns ``compute()`` and writes it to
``folder/<stage>_seed<seed>.json`` atomically, or reads that file when it exists (a rerun or a resumed
study redoes nothing). :func:`map_seeds` runs a picklable per-seed function serially or in worker
processes (one seed each, one torch thread per process), in the order of the seeds.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from cloth_gym.utils import atomic_open, check_int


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


def map_seeds(fn: Callable[[int, Any], dict[str, Any]], seeds: Sequence[int], config: Any,
              workers: int = 1) -> list[dict[str, Any]]:
    """``[fn(seed, config) for seed in seeds]``, in ``workers`` processes when > 1 (``fn`` picklable)."""
    workers = check_int(workers, "workers", minimum=1)
    if workers == 1 or len(seeds) < 2:
        return [fn(seed, config) for seed in seeds]
    with ProcessPoolExecutor(min(workers, len(seeds)), initializer=_one_thread) as pool:
        return list(pool.map(fn, seeds, [config] * len(seeds)))


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)
