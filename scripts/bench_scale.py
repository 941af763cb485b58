"""Benchmark fits that scale past 20 trajectories: the exact :class:`cgpdm.CGPDM` against
:class:`cgpdm.SparseCGPDM` (``inducing=M``) on P training trajectories of the lifted pendulum
"cloth" (:func:`cgpdm.benchmarks.benchmark_sequences`: D = 192, E = 1, 101 rows each), d = 3.

For each P: fit CPU time (``time.process_time`` of the fit, one torch/OpenMP thread), peak memory
(growth of the peak resident set size, ``ru_maxrss``, over the process's peak after imports and
data generation; each fit runs in a fresh subprocess so that it sees torch's allocations too) and
the open-loop RMSE on ``--n-test`` held-out trajectories (mean over them of the RMSE of
``predict(U)`` against the noise-free observations), exact and sparse side by side. The exact
model is skipped above ``--max-exact`` trajectories (its O(N³) fit). Prints a Markdown table and
writes it to ``--out`` (atomically). The study is :mod:`agents.studies.scale_benchmark`.

    python scripts/bench_scale.py --trajectories 5 10 --max-iter 30 --out outputs/bench_scale.md
    OMP_NUM_THREADS=1 python scripts/bench_scale.py --trajectories 5 10 20 50 --out docs/bench_scale.md  # full size

Issue targets: 50 trajectories (N ≈ 5,000) fitted in ≤ 2 min on one core; open-loop error
≤ 1.1× the exact model's at 20 trajectories.

Results: docs/bench_scale.md (written by the full-size command with ``--out docs/bench_scale.md``).
"""

from __future__ import annotations

import argparse
import sys
from functools import partial

from agents.studies.scale_benchmark import (
    STRUCTURES,
    TEST_SEED_OFFSET,
    FitSettings,
    ScaleBenchmarkConfig,
    report_scale_benchmark,
    run_scale_benchmark,
)
from cloth_gym import cli
from cloth_gym.utils import atomic_open

MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trajectories", type=cli.integer(1, MAX_COUNT), nargs="+", default=[5, 10, 20, 50],
                        help="numbers of training trajectories P")
    parser.add_argument("--max-exact", type=cli.integer(1, MAX_COUNT), default=20, help="fit the exact model only up to this P")
    parser.add_argument("--inducing", type=cli.integer(1, MAX_COUNT), default=200, help="M, inducing inputs per GP of SparseCGPDM")
    parser.add_argument("--learn-inducing", action="store_true", help="optimise the inducing inputs too")
    parser.add_argument("--max-iter", type=cli.integer(0, MAX_COUNT), default=200, help="L-BFGS iterations (fit's default: 200)")
    parser.add_argument("--latent-dim", type=cli.integer(1, MAX_COUNT), default=3)
    parser.add_argument("--structure", default="advanced", choices=list(STRUCTURES))
    parser.add_argument("--n-test", type=cli.integer(1, MAX_COUNT), default=5, help="held-out trajectories")
    parser.add_argument("--seed", type=cli.seed(TEST_SEED_OFFSET), default=0)
    parser.add_argument("--threads", type=cli.integer(1, MAX_COUNT), default=1, help="torch / OpenMP threads per fit")
    parser.add_argument("--out", type=cli.output_file(), default=None, help="write the Markdown table here (atomically)")
    args = parser.parse_args(argv)
    fit = FitSettings(latent_dim=args.latent_dim, structure=args.structure, inducing=args.inducing,
                      learn_inducing=args.learn_inducing, max_iter=args.max_iter, n_test=args.n_test, seed=args.seed,
                      threads=args.threads)
    config = ScaleBenchmarkConfig(trajectories=tuple(args.trajectories), max_exact=args.max_exact, fit=fit)
    text = report_scale_benchmark(run_scale_benchmark(config, echo=partial(print, file=sys.stderr, flush=True)))
    print(text, end="")
    if args.out is not None:
        with atomic_open(args.out, "w") as handle:
            handle.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
