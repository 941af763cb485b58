r"""Issue #29: the default CGPDM fit vs the reference implementation's training
(``fit(preset="reference")``) and one-factor ablations (init, noise floors, balance, optimiser,
rollout start), on PyBullet cloth data in the authors' release layout; writes a Markdown report.
The experiment is :mod:`agents.paper.reference_gap`.

    # the full experiment (the paper's four ranges, 3 data seeds, 10 + 10 sequences, 100 steps; hours on 2 cores)
    OMP_NUM_THREADS=1 python scripts/reference_gap.py --out docs/reference_gap.md
    # a tiny smoke run (minutes)
    OMP_NUM_THREADS=1 python scripts/reference_gap.py --ranges 60 --seeds 0 --n-train 3 --n-test 2 \
        --n-trajectories 5 --n-steps 30 --max-iter 40 --out /tmp/reference_gap.md
    # on the authors' release (or any folder of 8x8_rng_swing_{R}_deg/ folders)
    OMP_NUM_THREADS=1 python scripts/reference_gap.py --data-dir DIR --out /tmp/reference_gap.md
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from agents.paper.reference_gap import GapConfig, report_markdown, run_reference_gap, variants
from cloth_gym import cli
from cloth_gym.utils import atomic_open


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--ranges", type=cli.real(0.0), nargs="+", default=[30.0, 60.0, 90.0, 120.0],
                        help="oscillation ranges R, degrees")
    parser.add_argument("--seeds", type=cli.seed(), nargs="+", default=[0, 1, 2], help="data seeds")
    parser.add_argument("--n-train", type=cli.integer(2), default=10, help="training sequences per range")
    parser.add_argument("--n-test", type=cli.integer(1), default=10, help="held-out sequences per range")
    parser.add_argument("--n-trajectories", type=cli.integer(3), default=30, help="trajectories collected per range")
    parser.add_argument("--n-steps", type=cli.integer(2), default=100, help="control steps per trajectory")
    parser.add_argument("--max-iter", type=cli.integer(1), default=200, help="the default fit's L-BFGS iterations")
    parser.add_argument("--variants", nargs="+", default=None, choices=[v.name for v in variants()],
                        help="run only these variants (default: all)")
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="read this release-layout folder instead of collecting")
    parser.add_argument("--out", type=cli.output_file(), default=Path("reference_gap.md"), help="Markdown report")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = GapConfig(ranges=tuple(args.ranges), seeds=tuple(args.seeds), n_train=args.n_train,
                           n_test=args.n_test, n_trajectories=args.n_trajectories, n_steps=args.n_steps,
                           data_dir=args.data_dir, max_iter=args.max_iter,
                           variant_names=None if args.variants is None else tuple(args.variants))
    except ValueError as error:
        parser.error(cli.one_line(str(error)))
    rows = run_reference_gap(config, log=lambda line: print(line, flush=True))
    command = "python scripts/reference_gap.py " + " ".join(shlex.quote(a) for a in (argv if argv is not None
                                                                                    else sys.argv[1:]))
    text = report_markdown(rows, config, command.strip())
    with atomic_open(args.out, "w") as handle:
        handle.write(text)
    print(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
