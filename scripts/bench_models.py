"""Benchmark the cloth's learned models on ClothDynamics-v0 data (issue 7's targets); prints one table.

    OMP_NUM_THREADS=1 python scripts/bench_models.py                  # R ∈ {30, 60, 90, 120}°, P = 10 + 10
    OMP_NUM_THREADS=1 python scripts/bench_models.py --quick          # smoke run (one range, tiny data)
    OMP_NUM_THREADS=1 python scripts/bench_models.py --out docs       # writes docs/bench_models.{md,csv,png}

The study is :mod:`agents.studies.models_benchmark` (data, models, metrics and report are described
there): ``run_models_benchmark``/``report_models_benchmark``; ``--scaling-only`` runs
``run_fit_scaling``/``report_fit_scaling``. Timings on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.studies.models_benchmark import (
    QUICK,
    ModelsBenchmarkConfig,
    ModelsBenchmarkResult,
    best_pca,
    run_fit_scaling,
    run_models_benchmark,
    write_fit_scaling,
    write_models_benchmark,
)
from cloth_gym import cli

MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ranges", type=cli.real(0.0, 360.0, strict=True, unit="degrees"), nargs="+", default=[30.0, 60.0, 90.0, 120.0], help="R, degrees")
    parser.add_argument("--train", type=cli.integer(1, MAX_COUNT), default=10, help="training trajectories P per range")
    parser.add_argument("--val", type=cli.integer(1, MAX_COUNT), default=5, help="validation trajectories per range (model selection)")
    parser.add_argument("--test", type=cli.integer(1, MAX_COUNT), default=10, help="test trajectories per range")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="data, model and sampling seed")
    parser.add_argument("--out", type=cli.output_dir(), default=Path("outputs/bench_models"), help="output folder")
    parser.add_argument("--quick", action="store_true", help="smoke run: one range, tiny data, few iterations")
    parser.add_argument("--dims", type=cli.integer(1, MAX_COUNT), nargs="+", default=[2, 3, 4, 6], help="latent dims for select_model")
    parser.add_argument("--structures", nargs="+", default=["advanced", "naive"], choices=["advanced", "naive"])
    parser.add_argument("--select-frames", nargs="+", default=["held_edge"], choices=["held_edge", "world"])
    parser.add_argument("--max-iter", type=cli.integer(0, MAX_COUNT), default=None, help="L-BFGS iterations (default: fit's default)")
    parser.add_argument("--samples", type=cli.integer(1, MAX_COUNT), default=16, help="sampled rollouts per test trajectory (calibration)")
    parser.add_argument("--scaling", type=cli.integer(1, MAX_COUNT), nargs="*", default=[20, 40], help="P values for the fit-cost scaling")
    parser.add_argument("--scaling-iters", type=cli.integer(0, MAX_COUNT), default=15, help="L-BFGS iterations of each scaling fit")
    parser.add_argument("--scaling-only", action="store_true",
                        help="only the fit-cost rows (R = 90° or the first range; a full P = train reference fit first)")
    parser.add_argument("--n-steps", type=cli.integer(1, MAX_COUNT), default=100, help="control steps per trajectory (20 Hz)")
    parser.add_argument("--workers", type=cli.integer(1, MAX_COUNT), default=1, help="simulation processes for data collection")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    args = parser.parse_args(argv)
    if args.quick:
        for name, value in QUICK.items():
            setattr(args, name, list(value) if isinstance(value, tuple) else value)
    for name in ("train", "val", "test", "samples", "n_steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be ≥ 1")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    config = ModelsBenchmarkConfig(
        ranges=tuple(args.ranges), train=args.train, val=args.val, test=args.test, seed=args.seed,
        dims=tuple(args.dims), structures=tuple(args.structures), select_frames=tuple(args.select_frames),
        max_iter=args.max_iter, samples=args.samples, scaling=tuple(args.scaling), scaling_iters=args.scaling_iters,
        n_steps=args.n_steps, workers=args.workers, progress=not args.no_progress)
    command = "python scripts/bench_models.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.scaling_only:
        print(write_fit_scaling(run_fit_scaling(config), args.out, command))
        return

    def on_range(partial: ModelsBenchmarkResult) -> None:
        res = partial.ranges[-1]
        print(f"R = {res.R:g}°: selected {res.selected_label}: {res.scores['selected'].error:.4f} m "
              f"(best PCA + linear {best_pca(res)[1]:.4f} m)", file=sys.stderr, flush=True)
        write_models_benchmark(partial, args.out, command)  # after every range: a crash keeps what is done

    result = run_models_benchmark(config, on_range)
    print(write_models_benchmark(result, args.out, command))
    print(f"\nWrote {args.out}/bench_models.md, .csv, _selection.csv, .png", file=sys.stderr)


if __name__ == "__main__":
    main()
