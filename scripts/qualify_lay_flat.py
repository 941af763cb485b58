"""Does the cloth's dynamics decide the lay-flat task? Min-jerk, a two-phase script and the true-dynamics oracle.

On the same seeded goals of ``cloth_gym/ClothLayFlat-v0`` it measures (a) the straight min-jerk move to
the final pose, (b) a two-phase "swing over, then lay back" script tuned on separate goals and (c) CEM
on the true sim (the dynamics oracle, with its cost in true steps); the task qualifies when (a) < 0.2,
(b) < 0.5 and (c) >= 0.8 (logic: :mod:`agents.studies.lay_flat_qualification`).

    OMP_NUM_THREADS=1 python scripts/qualify_lay_flat.py --goals 50 --out-dir docs
    OMP_NUM_THREADS=1 python scripts/qualify_lay_flat.py --goals 5 --oracle-goals 2 --task deadline_steps=40
    OMP_NUM_THREADS=1 python scripts/qualify_lay_flat.py --deadlines 38 41 44 --oracle-goals 10

``--deadlines`` runs the qualification once per deadline and writes ``lay_flat_deadline_sweep.md``
beside each deadline's own files (``lay_flat_qualification_d<N>.*``).

Writes ``lay_flat_qualification.md`` (with this command in it) / ``.csv`` and
``lay_flat_qualification_goals.csv`` under ``--out-dir`` and prints the table.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from agents.studies.lay_flat_qualification import (
    LayFlatQualificationConfig,
    report,
    run,
    sweep,
    sweep_report,
    write,
    write_sweep,
)
from cloth_gym import LayFlatTask, cli
from cloth_gym.utils import field_overrides

REPO_ROOT = Path(__file__).resolve().parent.parent
MAX_COUNT = 10**6


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--goals", type=cli.integer(1, MAX_COUNT), default=50, help="seeded goals judged")
    parser.add_argument("--oracle-goals", type=cli.integer(0, MAX_COUNT), default=None,
                        help="how many of the goals (the first) the oracle plans for (default: all)")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="base seed of every random choice")
    parser.add_argument("--fractions", type=cli.real(0.0, 1.0, strict=True), nargs="+", default=[0.3, 0.5, 0.7],
                        help="min-jerk move durations as fractions of the deadline")
    parser.add_argument("--tuning-goals", type=cli.integer(1, MAX_COUNT), default=6,
                        help="goals spread over the goal range that the two-phase script is tuned on")
    parser.add_argument("--oracle-samples", type=cli.integer(1, MAX_COUNT), default=16, help="CEM candidates per iteration")
    parser.add_argument("--oracle-iters", type=cli.integer(1, MAX_COUNT), default=6, help="most CEM iterations per goal")
    parser.add_argument("--task", action="append", default=[], metavar="NAME=VALUE",
                        help="LayFlatTask field override (repeatable), e.g. deadline_steps=40")
    parser.add_argument("--deadlines", type=cli.integer(1, MAX_COUNT), nargs="+", default=None, metavar="N",
                        help="run once per deadline (control steps; overrides --task deadline_steps) and write the sweep table")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "qualify_lay_flat")
    args = parser.parse_args(argv)
    with cli.checking(parser), cli.about("--task"):
        args.parsed_task = LayFlatTask(**field_overrides(LayFlatTask, args.task, "--task"))
    with cli.checking(parser), cli.about("--oracle-goals"):
        args.config = LayFlatQualificationConfig(
            goals=args.goals, oracle_goals=args.goals if args.oracle_goals is None else args.oracle_goals,
            seed=args.seed, fractions=tuple(args.fractions), tuning_goals=args.tuning_goals,
            oracle_samples=args.oracle_samples, oracle_iters=args.oracle_iters, task=args.parsed_task)
    return args


def main(argv: list[str] | None = None) -> list[Path]:
    args = parse_args(argv)
    words = sys.argv[1:] if argv is None else argv
    command = "OMP_NUM_THREADS=1 python scripts/qualify_lay_flat.py " + " ".join(shlex.quote(w) for w in words)
    say = lambda line: print(line, flush=True)  # noqa: E731
    if args.deadlines is None:
        result = run(args.config, progress=say)
        print("\n" + report(result, command.strip()))
        return write(result, args.out_dir, command.strip())
    results = sweep(args.config, args.deadlines, progress=say)
    print("\n" + sweep_report(results, command.strip()))
    return write_sweep(results, args.out_dir, command.strip())


if __name__ == "__main__":
    main()
