"""Fit (or load) a cloth model, train an SB3 agent in the batched surrogate, judge it on the true sim.

1. Collects ``--train-episodes`` true deadline-transport episodes of each kind (the paper's
   oscillation law, noisy min-jerk moves) and fits a ClothModel (``--inner cgpdm`` or ``pca``), or
   loads ``--model``;
2. trains PPO or SAC (``--algo``) for ``--steps`` surrogate steps in ``--n-envs`` batched envs;
3. evaluates it on the true sim through the latent filter wrapper, beside the scripted min-jerk
   move and a random policy, on ``--goals`` seeded goals; prints and writes the table.

    OMP_NUM_THREADS=1 python scripts/train_agent.py --algo ppo --steps 300000 --goals 50
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from agents.evaluation import SCRIPTED, evaluate_on_true_sim, markdown_table, write_tables
from agents.mbrl import fit_cloth_model, initial_episodes
from agents.sb3 import SB3Policy, train_in_surrogate
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask
from cloth_gym.utils import cli_int

REPO_ROOT = Path(__file__).resolve().parent.parent


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", choices=["ppo", "sac"], default="ppo")
    parser.add_argument("--steps", type=int, default=300_000, help="surrogate steps of training")
    parser.add_argument("--n-envs", type=int, default=512, help="batched surrogate envs")
    parser.add_argument("--goals", type=cli_int(1), default=50,
                        help="seeded true-sim evaluation goals (>= 1; checked before training)")
    parser.add_argument("--train-episodes", type=int, default=8, help="true episodes of each kind to fit on")
    parser.add_argument("--inner", choices=["cgpdm", "pca"], default="cgpdm", help="inner latent model")
    parser.add_argument("--model", type=Path, default=None, help="load this ClothModel instead of fitting")
    parser.add_argument("--deterministic-surrogate", action="store_true",
                        help="train on the mean dynamics (default: sample the predictive)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out-dir", type=Path, default=REPO_ROOT / "outputs" / "train_agent")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    torch.set_num_threads(1)
    task = DeadlineTransportTask()
    start = time.perf_counter()
    if args.model is not None:
        from agents import ClothModel

        model = ClothModel.load(args.model)
    else:
        env = ClothDeadlineTransportEnv(task=task)
        data = initial_episodes(env, args.train_episodes, args.seed)
        env.close()
        model = fit_cloth_model(data.Ys, data.Us, kind=args.inner, seed=args.seed)
        model.save(args.out_dir / f"model_{args.inner}.pt")
        print(f"fitted a {args.inner} ClothModel on {len(data.Us)} true episodes ({data.n_steps} steps) "
              f"in {time.perf_counter() - start:.0f} s")
    start = time.perf_counter()
    agent = train_in_surrogate(model, task, args.algo, args.steps, n_envs=args.n_envs,
                               stochastic=not args.deterministic_surrogate, seed=args.seed, progress=True)
    print(f"trained {args.algo.upper()} for {args.steps} surrogate steps in {time.perf_counter() - start:.0f} s")
    agent.save(args.out_dir / f"{args.algo}_{args.inner}.zip")
    rows = evaluate_on_true_sim({f"{args.algo.upper()} in the {args.inner} surrogate": SB3Policy(agent),
                                 "scripted min-jerk": SCRIPTED, "random": "random"},
                                model, task, n_goals=args.goals, seed=args.seed)
    print("\n" + markdown_table(rows, task))
    write_tables(rows, task, args.out_dir / f"train_agent_{args.algo}_{args.inner}")
    return rows


if __name__ == "__main__":
    main()
