"""Benchmark the CGPDM: fit cost for P = 5, 10, 20 sequences of N = 101 (D = 192, d = 3), batched
open-loop rollout throughput (B = 1 and 1024, T = 100; latent only and decoding every step),
``encode`` accuracy and time, and peak memory. Prints Markdown tables with the issue's targets.

    python scripts/bench_cgpdm.py                 # lifted pendulum "cloth" (D = 192, E = 1), 1 thread
    python scripts/bench_cgpdm.py --cloth         # PyBullet cloth, R = 90°, E = 2 (collects data first)
    python scripts/bench_cgpdm.py --threads 2 --sizes 10

Every case runs in a fresh subprocess so that its peak resident memory (``ru_maxrss``, which also
sees torch's allocations) can be reported; "peak RSS Δ" is the growth during the measured work
over the process's peak after imports and data loading. Timings are wall clock, best of
``--repeats`` for rollouts/encoding; on a shared machine they are noisy. The study is
:mod:`agents.studies.cgpdm_benchmark`.
"""

from __future__ import annotations

import argparse

from agents.studies.cgpdm_benchmark import (
    STRUCTURES,
    TEST_SEED_OFFSET,
    CGPDMBenchmarkConfig,
    report_cgpdm_benchmark,
    run_cgpdm_benchmark,
)
from cloth_gym import cli

MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cloth", action="store_true", help="PyBullet cloth data (R = 90°) instead of the lifted pendulum")
    parser.add_argument("--threads", type=cli.integer(1, MAX_COUNT), default=1, help="torch / OpenMP threads per case (default 1 core)")
    parser.add_argument("--sizes", type=cli.integer(1, MAX_COUNT), nargs="+", default=[5, 10, 20], help="numbers of training sequences P")
    parser.add_argument("--structure", default="advanced", choices=list(STRUCTURES))
    parser.add_argument("--balance", default=None, help="λ (float or 'auto'); default: the model's default")
    parser.add_argument("--max-iter", type=cli.integer(0, MAX_COUNT), default=None, help="L-BFGS iterations; default: fit's default")
    parser.add_argument("--batch-sizes", type=cli.integer(1, MAX_COUNT), nargs="+", default=[1, 1024])
    parser.add_argument("--horizon", type=cli.integer(1, MAX_COUNT), default=100, help="rollout steps T")
    parser.add_argument("--n-test", type=cli.integer(1, MAX_COUNT), default=5, help="held-out sequences (prediction / encode accuracy)")
    parser.add_argument("--repeats", type=cli.integer(1, MAX_COUNT), default=3, help="timed repeats of rollouts and encoding (best kept)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=cli.seed(TEST_SEED_OFFSET), default=0)
    args = parser.parse_args(argv)
    with cli.checking(parser), cli.about("--balance"):
        config = CGPDMBenchmarkConfig(
            cloth=args.cloth, threads=args.threads, sizes=tuple(args.sizes), structure=args.structure,
            balance=args.balance, max_iter=args.max_iter, batch_sizes=tuple(args.batch_sizes), horizon=args.horizon,
            n_test=args.n_test, repeats=args.repeats, device=args.device, seed=args.seed)
    print(report_cgpdm_benchmark(run_cgpdm_benchmark(config)))


if __name__ == "__main__":
    main()
