"""Reproduce the paper's experiments (Amadio et al., Sec. 3): the simulated sweep and the real-data protocol.

Simulated sweep (Sec. 3.1): for each R in {30, 60, 90, 120}°, 10 of the 50 trajectories are
held out; naive and advanced CGPDMs (d = 3, world-frame meshes) are fitted on 5/10/15/20
sequences drawn without replacement from the other 40 (5 seeded draws each) and predict
every test trajectory open loop from its controls, from the mean training initial latent;
the error is the mean node distance over time and nodes (m). Two extra columns under the
same protocol: the project's best model (``agents.ClothModel``, held-edge frame) and PCA +
linear dynamics. Real-data protocol (Sec. 3.2) on synthesised noisy mocap
(``cloth_gym.data.mocap``): 10 sequences of 3 s per R in {30, 60, 90}°, leave-one-out
cross-validation, the "Noisy mocap [9]" row.

    python scripts/reproduce_paper.py --quick                 # reduced grid, < 10 min on 2 cores
    python scripts/reproduce_paper.py                         # the full grid (cached, resumable)
    python scripts/reproduce_paper.py --report-only           # tables/figures from the cache so far (fits nothing)
    python scripts/reproduce_paper.py --data-dir DIR          # the authors' CSV layout 8x8_rng_swing_{R}_deg/
    python scripts/reproduce_paper.py --backend ray           # on a Ray cluster (RAY_ADDRESS) or a local one
    python scripts/reproduce_paper.py --quick --minari-dir DIR  # also export the datasets to Minari

Quick grid (``--quick``): all four ranges, 25 trajectories per range (10 test, training sets
drawn from the other 15), training sizes 5 and 10, 2 draws, 100 L-BFGS iterations, the four
models; mocap: R in {30, 60, 90}, 5 sequences, leave-one-out, 100 iterations. Full grid: 50
trajectories per range, sizes 5/10/15/20, 5 draws, 200 iterations; mocap 10 sequences.

Writes under ``--out`` (default outputs/paper): table.md / table.csv (our table in the
paper's layout, the paper's Table 1, t-test stars, extra columns), boxplot_sim.png,
boxplot_mocap.png, frames.png, latents.png, loss_curves.png, prediction.gif, timing.md,
cache/ (one file per finished fit; reruns skip them), data/ (collected datasets).
``--docs`` also copies them to docs/paper_*.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from agents.paper.reproduction import (
    FULL,
    N_TEST,
    QUICK,
    SIM_RANGES,
    ReproductionConfig,
    ReproductionInputError,
    run_reproduction,
    write_reproduction,
)
from cloth_gym import cli

REPO_ROOT = Path(__file__).resolve().parent.parent
N_TRAJECTORIES, N_MOCAP = FULL["n_trajectories"], FULL["mocap_sequences"]
MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; every count is checked as it is parsed (``cloth_gym.utils.cli_int``: 0 is refused,
    never replaced by the grid's default), and the grid's consistency before anything runs."""

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="folder in the authors' CSV layout (8x8_rng_swing_{R}_deg/...); default: our own datasets")
    parser.add_argument("--out", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "paper", help="results folder")
    parser.add_argument("--quick", action="store_true", help="the reduced grid (see the module docstring)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local", help="where fits run")
    parser.add_argument("--workers", type=cli.integer(1, MAX_COUNT), default=None, help="parallel fits (default: all CPUs)")
    parser.add_argument("--threads", type=cli.integer(1, MAX_COUNT), default=None, help="torch threads per fit (default: CPUs / workers)")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="seeds splits, draws, models and data")
    parser.add_argument("--models", nargs="+", default=["advanced", "naive", "best", "pca_linear"],
                        choices=["advanced", "naive", "best", "pca_linear"], help="sweep columns")
    parser.add_argument("--ranges", nargs="+", type=cli.real(0.0, 360.0, strict=True, unit="degrees"), default=list(SIM_RANGES), help="R values, degrees")
    parser.add_argument("--sizes", nargs="+", type=cli.integer(1, MAX_COUNT), default=None, help="training sizes (overrides the grid)")
    parser.add_argument("--draws", type=cli.integer(1, MAX_COUNT), default=None, help="draws per size (overrides the grid)")
    parser.add_argument("--max-iter", type=cli.integer(0, MAX_COUNT), default=None, help="L-BFGS iterations (overrides the grid)")
    parser.add_argument("--n-trajectories", type=cli.integer(2, MAX_COUNT), default=None,
                        help=f"trajectories per range (ours; default {N_TRAJECTORIES}, --quick 25)")
    parser.add_argument("--n-test", type=cli.integer(1, MAX_COUNT), default=N_TEST, help="held-out test trajectories per range")
    parser.add_argument("--mocap-sequences", type=cli.integer(2, MAX_COUNT), default=None,
                        help=f"noisy mocap sequences per range (default {N_MOCAP}, --quick 5)")
    parser.add_argument("--no-mocap", action="store_true", help="skip the real-data (noisy mocap) protocol")
    parser.add_argument("--paper-objective", action="store_true",
                        help="fit CGPDMs with the paper's exact objective (balance 1, no noise floor, joint latents)")
    parser.add_argument("--datasets", type=cli.output_dir(), default=None, help="where our datasets live (default OUT/data)")
    parser.add_argument("--docs", action="store_true", help="also copy the table and figures to docs/PREFIX*")
    parser.add_argument("--docs-prefix", type=cli.file_stem(), default="paper_",
                        help="file-name prefix under docs/ (default paper_: paper_results.md, paper_table.csv, ...)")
    parser.add_argument("--report-only", action="store_true",
                        help="fit nothing: tables and figures from the cached fits (e.g. of a sweep still running); "
                             "cells with uncached fits are left out")
    parser.add_argument("--minari-dir", type=cli.output_dir(), default=None,
                        help="also export the simulated datasets to Minari under this folder (extra 'minari')")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    grid = QUICK if args.quick else FULL
    for name in ("sizes", "draws", "max_iter", "n_trajectories", "mocap_sequences"):  # None: the grid's value
        if getattr(args, name) is None:
            setattr(args, name, grid[name])
    args.sizes = tuple(args.sizes)
    if args.data_dir is None and args.n_test + max(args.sizes) > args.n_trajectories:
        parser.error(f"--n-test {args.n_test} + the largest --sizes {max(args.sizes)} exceed --n-trajectories "
                     f"{args.n_trajectories}: the training sets are drawn from the other trajectories")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    config = ReproductionConfig(
        out=args.out, data_dir=args.data_dir, quick=args.quick, backend=args.backend, workers=args.workers,
        threads=args.threads, seed=args.seed, models=tuple(args.models), ranges=tuple(args.ranges), sizes=args.sizes,
        draws=args.draws, max_iter=args.max_iter, n_trajectories=args.n_trajectories, n_test=args.n_test,
        mocap_sequences=args.mocap_sequences, mocap=not args.no_mocap, paper_objective=args.paper_objective,
        datasets=args.datasets, report_only=args.report_only, minari_dir=args.minari_dir,
        progress=not args.no_progress)
    try:
        result = run_reproduction(config)
    except ReproductionInputError as error:
        raise SystemExit(str(error)) from None
    if args.report_only and not result.has_sim:
        print(f"error: no simulated cell has all its fits in {args.out / 'cache'} yet: nothing to report", file=sys.stderr)
        return 2
    command = f"python scripts/reproduce_paper.py {' '.join(argv if argv is not None else sys.argv[1:])}"
    report = write_reproduction(result, command)
    print(report.markdown)
    print(report.timing)
    if args.docs:
        docs = REPO_ROOT / "docs"
        docs.mkdir(exist_ok=True)
        for path in report.written:
            target = docs / (f"{args.docs_prefix}{'results.md' if path.name == 'table.md' else path.name}")
            shutil.copyfile(path, target)
            print(f"copied {path} -> {target}")
    print(json.dumps({"out": str(args.out), "files": [p.name for p in report.written], "wall_s": round(report.wall_s, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
