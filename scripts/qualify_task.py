"""Does the cloth's dynamics decide the deadline-transport task? Scripted min-jerk vs a model-based planner.

On the same seeded goals of ``cloth_gym/ClothDeadlineTransport-v0`` it measures the success rate of

1. the scripted smooth controller (:class:`agents.baselines.MinJerkController`) for several move
   durations (fractions of the deadline), open loop on the true sim;
2. CEM MPC over a CGPDM :class:`agents.ClothModel` fitted on a few true episodes, re-planning every
   step from the filtered latent of :class:`agents.wrappers.LatentObservationWrapper` on the true
   sim (also reporting the filter's reconstruction error), and the same planner inside the surrogate;
3. a seeded random policy.

    OMP_NUM_THREADS=1 python scripts/qualify_task.py --goals 50

Writes ``qualify_task.md`` / ``.csv`` under ``--out-dir`` and prints the table.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from agents.baselines import MinJerkController, RandomPolicy
from agents.evaluation import markdown_table, summarize, write_tables
from agents.mbrl import eval_seeds, fit_cloth_model, initial_episodes, mpc_agent
from agents.rollouts import OpenLoop, run_episodes
from agents.surrogate import CGPDMSurrogateEnv
from agents.wrappers import LatentObservationWrapper
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask

REPO_ROOT = Path(__file__).resolve().parent.parent


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--goals", type=int, default=50, help="seeded goals per controller")
    parser.add_argument("--seed", type=int, default=0, help="base seed of every random choice")
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.3, 0.5, 0.7],
                        help="min-jerk move durations as fractions of the deadline")
    parser.add_argument("--train-episodes", type=int, default=8,
                        help="true episodes of each kind (oscillation, noisy min-jerk) to fit the model on")
    parser.add_argument("--n-samples", type=int, default=96, help="CEM samples per iteration")
    parser.add_argument("--n-iters", type=int, default=3, help="CEM iterations per plan")
    parser.add_argument("--skip-planner", action="store_true", help="only the scripted and random controllers")
    parser.add_argument("--out-dir", type=Path, default=REPO_ROOT / "outputs" / "qualify_task")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    task = DeadlineTransportTask()
    env = ClothDeadlineTransportEnv(task=task)
    seeds = eval_seeds(args.seed, args.goals)
    goals = [task.sample_goal_offset(np.random.default_rng(s)) for s in seeds]
    rows = []
    for fraction in args.fractions:
        controller = MinJerkController(task.episode_steps, fraction)

        class Scripted(OpenLoop):
            def __init__(self):
                self.i = -1
                super().__init__(np.zeros((1, 2)))

            def reset(self):
                self.i += 1
                self.U, self.t = controller.plan(goals[self.i]), 0

        start = time.perf_counter()
        batch = run_episodes(env, Scripted(), seeds, goal_offsets=goals, progress=f"min-jerk {fraction:g}")
        rows.append(summarize(f"min-jerk, move = {fraction:g} × deadline", batch, time.perf_counter() - start))
        print(rows[-1], flush=True)
    start = time.perf_counter()
    batch = run_episodes(env, RandomPolicy(seed=args.seed), seeds, goal_offsets=goals, progress="random")
    rows.append(summarize("random", batch, time.perf_counter() - start))
    if not args.skip_planner:
        start = time.perf_counter()
        data = initial_episodes(env, args.train_episodes, args.seed)
        model = fit_cloth_model(data.Ys, data.Us, seed=args.seed)
        print(f"model fitted on {len(data.Us)} true episodes ({data.n_steps} steps) in "
              f"{time.perf_counter() - start:.0f} s", flush=True)
        agent = mpc_agent(model, task, args.n_samples, args.n_iters, seed=args.seed)
        start = time.perf_counter()
        wrapped = LatentObservationWrapper(env, model)
        batch = run_episodes(wrapped, agent, seeds, goal_offsets=goals, progress="MPC on the true sim")
        rows.append(summarize(f"CEM MPC (CGPDM, {data.n_steps} true steps) on the true sim", batch,
                        time.perf_counter() - start))
        print(rows[-1], flush=True)
        start = time.perf_counter()
        surrogate = CGPDMSurrogateEnv(model, task=task)
        batch = run_episodes(surrogate, agent, seeds, goal_offsets=goals, progress="MPC in the surrogate")
        rows.append(summarize("CEM MPC inside the surrogate (not the true sim)", batch, time.perf_counter() - start))
    print("\n" + markdown_table(rows, task))
    write_tables(rows, task, args.out_dir / "qualify_task")
    return rows


if __name__ == "__main__":
    main()
