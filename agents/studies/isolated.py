"""One measurement in a fresh interpreter, so that its peak resident memory is its own.

    result = run_isolated("agents.studies.scale_benchmark", "sparse:20", {"seed": 0, ...}, threads=1)

The parent (:func:`run_isolated`) starts ``python -m MODULE --case CASE --settings JSON --threads N``
with ``OMP_NUM_THREADS``/``MKL_NUM_THREADS`` set to N before torch loads and this package on
``PYTHONPATH``; the child (MODULE's ``if __name__ == "__main__": serve_case(run_case)``) sets torch's
threads to N, calls ``run_case(case, settings)`` and prints its JSON-able dict on one ``RESULT {json}``
line, which the parent returns. ``ru_maxrss`` (:func:`peak_rss_mb`) then sees every allocation of
the case, torch's included, and nothing of the cases before it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

PACKAGE_ROOT = Path(__file__).resolve().parents[2]
"""The folder holding ``agents``: put on the child's ``PYTHONPATH`` so that ``python -m`` finds it."""
PREFIX = "RESULT "

Case = Callable[[str, dict[str, Any]], dict[str, Any]]


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MB (Linux reports KiB, macOS bytes)."""
    scale = 1 / 1024 if sys.platform != "darwin" else 1 / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale


def run_isolated(module: str, case: str, settings: dict[str, Any], threads: int) -> dict[str, Any]:
    """``module``'s case ``case`` with ``settings`` (JSON-able) in a fresh interpreter with ``threads``
    torch/OpenMP/MKL threads: the dict it returned. RuntimeError (with the child's stderr tail) when the
    child fails or prints no result."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
           "PYTHONPATH": os.pathsep.join([str(PACKAGE_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    argv = [sys.executable, "-m", module, "--case", case, "--settings", json.dumps(settings),
            "--threads", str(threads)]
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, check=False)
    lines = [line for line in proc.stdout.splitlines() if line.startswith(PREFIX)]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"benchmark case {case} failed:\n{proc.stderr[-4000:]}")
    result: dict[str, Any] = json.loads(lines[-1].removeprefix(PREFIX))
    return result


def serve_case(run_case: Case, argv: list[str] | None = None) -> None:
    """The child side of :func:`run_isolated`: parse its arguments, set torch's threads, print the
    ``RESULT`` line of ``run_case(case, settings)``."""
    parser = argparse.ArgumentParser(description="one isolated benchmark case (started by run_isolated)")
    parser.add_argument("--case", required=True)
    parser.add_argument("--settings", required=True, type=json.loads)
    parser.add_argument("--threads", required=True, type=int)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(PREFIX + json.dumps(run_case(args.case, args.settings)), flush=True)
