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
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from agents.control.baselines import RandomPolicy
from agents.control.surrogate import CGPDMSurrogateEnv
from agents.control.wrappers import LatentObservationWrapper
from agents.loop.evaluation import ScriptedMinJerk, markdown_table, summarize, write_tables
from agents.loop.mbrl import eval_seeds, fit_cloth_model, initial_episodes, mpc_agent
from agents.loop.rollouts import EpisodeBatch, run_episodes
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask, cli
from cloth_gym.utils import atomic_open, field_overrides

REPO_ROOT = Path(__file__).resolve().parent.parent
SWEEP_DISTANCES = (0.03, 0.04, 0.05, 0.06)  # m
SWEEP_SPEEDS = (0.04, 0.06, 0.08, 0.10, 0.12)  # m/s
TRUE_SIM_PLANNER = "CEM MPC on the true sim"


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


def threshold_sweep(batches: dict[str, EpisodeBatch], scripted: list[str]) -> str:
    """Markdown: success of the best scripted controller and of the true-sim planner under other thresholds."""
    lines = ["Success rates re-scored from the recorded final distance and speed under other thresholds "
             "(best min-jerk duration | CEM MPC on the true sim; ✓ = qualifies: < 0.50 and > 0.80)", "",
             "| distance < (m) | " + " | ".join(f"speed < {s:g} m/s" for s in SWEEP_SPEEDS) + " |",
             "|---|" + "---|" * len(SWEEP_SPEEDS)]
    planner = batches.get(TRUE_SIM_PLANNER)

    def rate(batch: EpisodeBatch, dist: float, speed: float) -> float:
        return float(np.mean((np.asarray(batch.final_distance) < dist) & (np.asarray(batch.final_speed) < speed)))

    for dist in SWEEP_DISTANCES:
        cells = []
        for speed in SWEEP_SPEEDS:
            best = max(rate(batches[name], dist, speed) for name in scripted)
            if planner is None:
                cells.append(f"{best:.2f} \\| –")
                continue
            mpc = rate(planner, dist, speed)
            cells.append(f"{best:.2f} \\| {mpc:.2f}{' ✓' if best < 0.5 and mpc > 0.8 else ''}")
        lines.append(f"| {dist:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_goal_csv(batches: dict[str, EpisodeBatch], path: Path) -> None:
    with atomic_open(path, "w") as fh:
        writer = csv.writer(fh)
        writer.writerow(["controller", "goal_dy_m", "goal_dz_m", "final_distance_m", "final_speed_mps", "success"])
        for name, batch in batches.items():
            for goal, dist, speed, ok in zip(batch.goals, batch.final_distance, batch.final_speed, batch.success):
                writer.writerow([name, f"{goal[0]:.4f}", f"{goal[1]:.4f}", f"{dist:.5f}", f"{speed:.5f}", int(ok)])


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    task = args.parsed_task
    env = ClothDeadlineTransportEnv(task=task)
    seeds = eval_seeds(args.seed, args.goals)
    goals = [task.sample_goal_offset(np.random.default_rng(s)) for s in seeds]
    rows, batches, scripted = [], {}, []

    def record(name: str, batch: EpisodeBatch, start: float) -> None:
        batches[name] = batch
        rows.append(summarize(name, batch, time.perf_counter() - start))
        print(rows[-1], flush=True)

    for fraction in args.fractions:
        start, name = time.perf_counter(), f"min-jerk, move = {fraction:g} × deadline"
        scripted.append(name)
        record(name, run_episodes(env, ScriptedMinJerk(goals, task.episode_steps, fraction), seeds,
                                  goal_offsets=goals, progress=f"min-jerk {fraction:g}"), start)
    start = time.perf_counter()
    record("random", run_episodes(env, RandomPolicy(seed=args.seed), seeds, goal_offsets=goals, progress="random"), start)
    if not args.skip_planner:
        start = time.perf_counter()
        data = initial_episodes(env, args.train_episodes, args.seed)
        model = fit_cloth_model(data.Ys, data.Us, seed=args.seed)
        print(f"model fitted on {len(data.Us)} true episodes ({data.n_steps} steps) in "
              f"{time.perf_counter() - start:.0f} s", flush=True)
        agent = mpc_agent(model, task, args.n_samples, args.n_iters, seed=args.seed, terminal_steps=args.terminal_steps)
        start = time.perf_counter()
        record(TRUE_SIM_PLANNER, run_episodes(LatentObservationWrapper(env, model), agent, seeds, goal_offsets=goals,
                                              progress="MPC on the true sim"), start)
        rows[-1]["controller"] = f"{TRUE_SIM_PLANNER} (CGPDM, {data.n_steps} true steps)"
        start = time.perf_counter()
        record("CEM MPC inside the surrogate (not the true sim)",
               run_episodes(CGPDMSurrogateEnv(model, task=task), agent, seeds, goal_offsets=goals,
                            progress="MPC in the surrogate"), start)
    sweep = threshold_sweep(batches, scripted)
    print("\n" + markdown_table(rows, task) + "\n" + sweep)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    write_tables(rows, task, args.out_dir / "qualify_task")
    write_goal_csv(batches, args.out_dir / "qualify_task_goals.csv")
    with atomic_open(args.out_dir / "qualify_task_sweep.md", "w") as fh:
        fh.write(sweep)
    return rows


if __name__ == "__main__":
    main()
