"""Where the sweep's fits run: a local process pool or Ray, behind one interface.

``local_results(run, jobs, workers, threads)`` and ``ray_results(...)`` call ``run(job, threads)``
(a picklable module-level function, e.g. :func:`agents.paper.experiments.run_fit`) once per job and
yield ``(index into jobs, result)`` as each finishes (in completion order). ``"local"``: in this
process when ``workers == 1``, else a ``spawn`` process pool whose workers run with ``threads``
torch (and OpenMP) threads; ``"ray"`` (optional extra ``ray``): ``ray.init(address="auto")`` when
``RAY_ADDRESS`` is set, else a local instance of ``workers × threads`` CPUs, one task of ``threads``
CPUs per job. Each job runs the same function with the same arguments on either backend, so the
results are the same.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import TypeVar

__all__ = ["BACKENDS", "local_results", "ray_results"]

BACKENDS = ("local", "ray")

_Job = TypeVar("_Job")
_Result = TypeVar("_Result")


def _init_local_worker(threads: int) -> None:
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import torch

    torch.set_num_threads(threads)


def local_results(run: Callable[[_Job, int], _Result], jobs: Sequence[_Job], workers: int,
                  threads: int) -> Iterator[tuple[int, _Result]]:
    """``(index, run(jobs[index], threads))`` for every job: in this process (``workers == 1``, in
    order) or on a ``spawn`` pool of ``workers`` processes (as they finish)."""
    if workers == 1:
        for index, job in enumerate(jobs):
            yield index, run(job, threads)
        return
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_init_local_worker, initargs=(threads,))
    try:
        futures = {pool.submit(run, job, threads): index for index, job in enumerate(jobs)}
        for future in as_completed(futures):
            yield futures[future], future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def ray_results(run: Callable[[_Job, int], _Result], jobs: Sequence[_Job], workers: int,
                threads: int) -> Iterator[tuple[int, _Result]]:
    """``(index, run(jobs[index], threads))`` for every job, each a Ray task of ``threads`` CPUs (as they finish)."""
    try:
        import ray
    except ImportError as error:
        raise ImportError("backend='ray' needs the optional extra: pip install 'cloth-cgpdm[ray]'") from error
    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):
            ray.init(address="auto", log_to_driver=False)
        else:
            ray.init(num_cpus=workers * threads, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=threads)(run)
    refs = {remote.remote(job, threads): index for index, job in enumerate(jobs)}
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            yield refs[ref], ray.get(ref)
