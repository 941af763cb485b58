"""Fit (or load) a cloth model, train an agent in it, judge it on the true sim (and inside the model).

1. Collects ``--train-episodes`` true deadline-transport episodes of each kind (the paper's
   oscillation law, noisy min-jerk moves) and fits a ClothModel (``--inner cgpdm`` or ``pca``), or
   loads ``--model``;
2. trains ``--algo latent`` (a :class:`agents.LatentPolicy`, back-propagation through the model:
   ``--iterations``), or PPO / SAC in ``--n-envs`` batched surrogate envs for ``--steps`` steps
   (``--noise``, ``--no-bootstrap-deadline``, ``--success-bonus`` shape their objective; SB3's
   logs with ``--tensorboard-log DIR`` and/or ``--csv-log DIR``);
3. evaluates it on the true sim through the latent filter wrapper, beside the scripted min-jerk
   move and a random policy, on ``--goals`` seeded goals that training never saw (evaluation seed
   ``--seed`` + 1000), and inside the model on the same goals (the reality gap); prints and writes
   the table. The agent is saved where ``scripts/evaluate_agent.py`` reads it (``agent.pt``: weights
   and settings, no pickle; SB3 agents also as SB3's own ``.zip`` for further training with SB3).

    OMP_NUM_THREADS=1 python scripts/train_agent.py --goals 50                     # LatentPolicy
    OMP_NUM_THREADS=1 python scripts/train_agent.py --algo ppo --steps 300000 --csv-log outputs/ppo_logs

The study is :mod:`agents.studies.train_agent`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.control.latent_policy import LatentPolicyConfig
from agents.control.surrogate import NOISE_MODES
from agents.loop.evaluation import HELD_OUT_SEED_OFFSET
from agents.loop.mbrl import POLICY_LATENT_DIM
from agents.model.cloth_model import ClothModel
from agents.studies.train_agent import (
    ALGOS,
    INNERS,
    TrainAgentConfig,
    report_train_agent,
    run_train_agent,
    write_train_agent,
)
from cloth_gym import cli

REPO_ROOT = Path(__file__).resolve().parent.parent
MAX_COUNT = 1_000_000


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", choices=list(ALGOS), default="latent",
                        help="latent: LatentPolicy trained through the model (default); ppo/sac: SB3 in the surrogate")
    parser.add_argument("--iterations", type=cli.integer(0, MAX_COUNT), default=LatentPolicyConfig.iterations,
                        help="LatentPolicy training iterations (--algo latent)")
    parser.add_argument("--steps", type=cli.integer(1, 10**9), default=None,
                        help="surrogate steps of training (ppo/sac; default 300000)")
    parser.add_argument("--noise", choices=list(NOISE_MODES), default=None,
                        help="latent noise of the SB3 training envs (default: step, or mean with "
                             "--deterministic-surrogate)")
    parser.add_argument("--no-bootstrap-deadline", action="store_true",
                        help="SB3: the deadline terminates the episode (no value bootstrapped past it)")
    parser.add_argument("--success-bonus", type=cli.real(), default=0.0, help="SB3: reward bonus on a successful final step")
    parser.add_argument("--tensorboard-log", type=cli.output_dir(), default=None, help="SB3 TensorBoard log folder (needs tensorboard)")
    parser.add_argument("--csv-log", type=cli.output_dir(), default=None, help="SB3 CSV log folder (progress.csv)")
    parser.add_argument("--n-envs", type=cli.integer(1, 65_536), default=512, help="batched surrogate envs")
    parser.add_argument("--goals", type=cli.integer(1, MAX_COUNT), default=50,
                        help="seeded true-sim evaluation goals (>= 1; checked before training)")
    parser.add_argument("--train-episodes", type=cli.integer(1, MAX_COUNT), default=None,
                        help="true episodes of each kind to fit on (default 8)")
    parser.add_argument("--inner", choices=list(INNERS), default="cgpdm", help="inner latent model")
    parser.add_argument("--latent-dim", type=cli.integer(1, 64), default=None,
                        help=f"latent dimension d of the fitted model (default {POLICY_LATENT_DIM} with --algo latent, "
                             "else the paper's 3)")
    parser.add_argument("--model", type=cli.input_file(), default=None, help="load this ClothModel instead of fitting")
    parser.add_argument("--deterministic-surrogate", action="store_true",
                        help="train on the mean dynamics (default: sample the predictive)")
    parser.add_argument("--seed", type=cli.seed(HELD_OUT_SEED_OFFSET), default=0,
                        help="seed of every random choice (the evaluation goals use seed + HELD_OUT_SEED_OFFSET)")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "train_agent")
    args = parser.parse_args(argv)
    with cli.checking(parser):  # flags that do not go together, the model file and the log's needs, before any work
        args.loaded_model = None
        if args.model is not None:
            for flag, value in (("--latent-dim", args.latent_dim), ("--train-episodes", args.train_episodes)):
                if value is not None:
                    raise cli.FlagError(flag, "applies only when a model is fitted; --model gives the model")
            with cli.about("--model"):
                args.loaded_model = ClothModel.load(args.model)
        if args.algo == "latent":
            for flag, given in (("--steps", args.steps is not None), ("--noise", args.noise is not None),
                                ("--tensorboard-log", args.tensorboard_log is not None),
                                ("--csv-log", args.csv_log is not None)):
                if given:
                    raise cli.FlagError(flag, "applies only to --algo ppo/sac")
        elif args.tensorboard_log is not None:
            try:
                import tensorboard  # noqa: F401
            except ImportError:
                raise cli.FlagError("--tensorboard-log", "needs the tensorboard package: pip install tensorboard") from None
    args.steps = TrainAgentConfig.steps if args.steps is None else args.steps
    args.train_episodes = TrainAgentConfig.train_episodes if args.train_episodes is None else args.train_episodes
    return args


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    config = TrainAgentConfig(
        algo=args.algo, iterations=args.iterations, steps=args.steps, noise=args.noise,
        bootstrap_deadline=not args.no_bootstrap_deadline, success_bonus=args.success_bonus,
        tensorboard_log=args.tensorboard_log, csv_log=args.csv_log, n_envs=args.n_envs, goals=args.goals,
        train_episodes=args.train_episodes, inner=args.inner, latent_dim=args.latent_dim, deterministic_surrogate=args.deterministic_surrogate,
        seed=args.seed, out_dir=args.out_dir)
    result = run_train_agent(config, model=args.loaded_model)
    print("\n" + report_train_agent(result))
    write_train_agent(result)
    return result.rows


if __name__ == "__main__":
    main()
