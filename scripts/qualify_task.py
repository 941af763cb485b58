"""Does the cloth's dynamics decide the deadline-transport task? Scripted min-jerk vs a model-based planner.

On the same seeded goals of ``cloth_gym/ClothDeadlineTransport-v1`` it measures the success rate of

1. the scripted smooth controller (:class:`agents.control.baselines.MinJerkController`) for several move
   durations (fractions of the deadline), open loop on the true sim;
2. CEM MPC over a CGPDM :class:`agents.ClothModel` fitted on a few true episodes, re-planning every
   step from the filtered latent of :class:`agents.control.wrappers.LatentObservationWrapper` on the true
   sim (also reporting the filter's reconstruction error), and the same planner inside the surrogate;
3. a seeded random policy.

A task qualifies when the best min-jerk duration succeeds on < 50 % of the goals and the planner
on the true sim on > 80 %. Besides the table it writes every episode's final distance and speed
(``qualify_task_goals.csv``) and a sweep of the success thresholds over those finals
(``qualify_task_sweep.md``: which (distance, speed) thresholds would qualify; the planner's
behaviour was optimised for the configured thresholds, so its column is indicative off them).

    OMP_NUM_THREADS=1 python scripts/qualify_task.py --goals 50
    OMP_NUM_THREADS=1 python scripts/qualify_task.py --goals 20 --task goal_range=0.3,0.15 --task min_offset_y=0.15

Writes ``qualify_task.md`` / ``.csv``, ``qualify_task_goals.csv`` and ``qualify_task_sweep.md`` under
``--out-dir`` and prints the tables.

The study is :mod:`agents.studies.task_qualification`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.studies.task_qualification import (
    TaskQualificationConfig,
    report_task_qualification,
    run_task_qualification,
    write_task_qualification,
)
from cloth_gym import DeadlineTransportTask, cli
from cloth_gym.utils import field_overrides

REPO_ROOT = Path(__file__).resolve().parent.parent


MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_task(pairs: list[str]) -> DeadlineTransportTask:
    """``["name=value", ...]`` -> DeadlineTransportTask (goal_range as ``dy,dz``); unknown names raise ValueError."""
    return DeadlineTransportTask(**field_overrides(DeadlineTransportTask, pairs, "--task"))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--goals", type=cli.integer(1, MAX_COUNT), default=50, help="seeded goals per controller")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="base seed of every random choice")
    parser.add_argument("--fractions", type=cli.real(0.0, 1.0, strict=True), nargs="+", default=[0.3, 0.5, 0.7],
                        help="min-jerk move durations as fractions of the deadline")
    parser.add_argument("--train-episodes", type=cli.integer(1, MAX_COUNT), default=8,
                        help="true episodes of each kind (oscillation, noisy min-jerk) to fit the model on")
    parser.add_argument("--n-samples", type=cli.integer(1, MAX_COUNT), default=384, help="CEM samples per iteration")
    parser.add_argument("--n-iters", type=cli.integer(1, MAX_COUNT), default=3, help="CEM iterations per plan")
    parser.add_argument("--terminal-steps", type=cli.integer(1, MAX_COUNT), default=3, help="steps the planner's terminal cost averages")
    parser.add_argument("--task", action="append", default=[], metavar="NAME=VALUE",
                        help="DeadlineTransportTask field override (repeatable), e.g. speed_threshold=0.06")
    parser.add_argument("--skip-planner", action="store_true", help="only the scripted and random controllers")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "qualify_task")
    args = parser.parse_args(argv)
    with cli.checking(parser), cli.about("--task"):
        args.parsed_task = parse_task(args.task)
    return args


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    config = TaskQualificationConfig(
        goals=args.goals, seed=args.seed, fractions=tuple(args.fractions), train_episodes=args.train_episodes,
        n_samples=args.n_samples, n_iters=args.n_iters, terminal_steps=args.terminal_steps, task=args.parsed_task,
        skip_planner=args.skip_planner)
    result = run_task_qualification(config)
    print("\n" + report_task_qualification(result))
    write_task_qualification(result, args.out_dir)
    return result.rows


if __name__ == "__main__":
    main()
