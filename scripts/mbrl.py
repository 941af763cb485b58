"""The model-based loop on the deadline transport: collect, refit, plan in the model, judge on the true sim, repeat.

See :mod:`agents.loop.mbrl`. Writes ``log.json`` (per iteration: true-sim return, final distance, success
rate, real steps so far, model error on the new episodes), ``episodes.npz`` and ``model.pt`` under
``--out-dir`` after every iteration; ``--resume`` continues an interrupted run.

    OMP_NUM_THREADS=1 python scripts/mbrl.py --iterations 3 --eval-goals 10
    OMP_NUM_THREADS=1 python scripts/mbrl.py --agent policy   # a policy trained in the model, no planning
    OMP_NUM_THREADS=1 python scripts/mbrl.py --agent policy --cloth side_length=0.8   # on another cloth
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from agents.control.latent_policy import LatentPolicyConfig
from agents.loop.mbrl import MAX_COUNT, POLICY_LATENT_DIM, MBRLConfig, check_run_arguments, run_mbrl
from agents.loop.rollouts import MAX_ACTION_NOISE
from cloth_gym import cli
from cloth_gym.sim import ClothConfig
from cloth_gym.utils import field_overrides

REPO_ROOT = Path(__file__).resolve().parent.parent


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    defaults = MBRLConfig()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=cli.integer(1, MAX_COUNT), default=defaults.iterations)
    parser.add_argument("--initial-episodes", type=cli.integer(1, MAX_COUNT), default=defaults.initial_episodes,
                        help="true episodes of each kind (oscillation law, noisy min-jerk) before the first fit")
    parser.add_argument("--episodes-per-iter", type=cli.integer(0, MAX_COUNT), default=defaults.episodes_per_iter,
                        help="agent + noise episodes added per iteration")
    parser.add_argument("--eval-goals", type=cli.integer(1, MAX_COUNT), default=defaults.eval_goals, help="true-sim evaluation goals")
    parser.add_argument("--action-noise", type=cli.real(0.0, MAX_ACTION_NOISE, unit="m"), default=defaults.action_noise, help="exploration std, m")
    parser.add_argument("--inner", choices=["cgpdm", "sparse", "pca"], default=defaults.model_kind,
                        help="inner model (sparse: SparseCGPDM, refits that stay fast as the data grow)")
    parser.add_argument("--latent-dim", type=cli.integer(1, 64), default=None,
                        help=f"latent dimension d of the model (default {MBRLConfig.latent_dim}, "
                             f"or POLICY_LATENT_DIM = {POLICY_LATENT_DIM} with --agent policy)")
    parser.add_argument("--n-samples", type=cli.integer(1, MAX_COUNT), default=defaults.n_samples, help="CEM samples")
    parser.add_argument("--variance-penalty", type=cli.real(0.0), default=defaults.variance_penalty)
    parser.add_argument("--agent", choices=["mpc", "policy"], default=defaults.agent,
                        help="mpc: CEM MPC in the model; policy: a LatentPolicy trained in the model (no planning)")
    policy = LatentPolicyConfig()
    parser.add_argument("--policy-iterations", type=cli.integer(0, MAX_COUNT), default=policy.iterations,
                        help="policy training iterations in the first model (--agent policy)")
    parser.add_argument("--policy-refine-iterations", type=cli.integer(0, MAX_COUNT), default=defaults.policy_refine_iterations,
                        help="further training iterations of the same policy in each refitted model")
    parser.add_argument("--fresh-policy", action="store_true",
                        help="train a fresh policy in every refit (default: continue the same policy)")
    parser.add_argument("--latent-noise", type=cli.real(0.0), default=policy.latent_noise,
                        help="latent noise of policy training (a fresh draw every step), in predictive std (0: mean dynamics)")
    parser.add_argument("--branch-fraction", type=cli.fraction(), default=policy.branch_fraction,
                        help="share of policy training episodes started at the real latent states of the loop's "
                             "goal-directed true episodes (MBPO-style branches; --agent policy)")
    parser.add_argument("--fit-on-evaluation", action="store_true",
                        help="also fit the models on the evaluation episodes (the behaviour before this option)")
    parser.add_argument("--cloth", nargs="+", default=[], metavar="FIELD=VALUE",
                        help="the true env's cloth: ClothConfig fields, e.g. --cloth side_length=0.8 air_drag=3.75")
    parser.add_argument("--seed", type=cli.seed(), default=defaults.seed)
    parser.add_argument("--resume", action="store_true", help="continue from --out-dir's checkpoint")
    parser.add_argument("--out-dir", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "mbrl")
    args = parser.parse_args(argv)
    with cli.checking(parser):  # the config (args.config) and the run's folder, before anything runs
        with cli.about("--cloth"):
            cloth = field_overrides(ClothConfig, args.cloth, "--cloth")
        with cli.about_fields(FLAGS):
            args.config = MBRLConfig(
                iterations=args.iterations, initial_episodes=args.initial_episodes,
                episodes_per_iter=args.episodes_per_iter, eval_goals=args.eval_goals, action_noise=args.action_noise,
                model_kind=args.inner, n_samples=args.n_samples,
                latent_dim=args.latent_dim or (POLICY_LATENT_DIM if args.agent == "policy" else MBRLConfig.latent_dim),
                variance_penalty=args.variance_penalty, seed=args.seed, agent=args.agent,
                policy={"iterations": args.policy_iterations, "latent_noise": args.latent_noise,
                        "branch_fraction": args.branch_fraction},
                policy_refine_iterations=args.policy_refine_iterations, policy_warm_start=not args.fresh_policy,
                fit_on_evaluation=args.fit_on_evaluation, cloth=cloth)
        with cli.about("--out-dir" if not args.resume else "--resume"):
            check_run_arguments(args.config, args.out_dir, args.resume, True)
    return args


# The flag of each MBRLConfig / LatentPolicyConfig field the command line sets.
FLAGS = {"iterations": "--iterations", "initial_episodes": "--initial-episodes",
         "episodes_per_iter": "--episodes-per-iter", "eval_goals": "--eval-goals", "action_noise": "--action-noise",
         "model_kind": "--inner", "latent_dim": "--latent-dim", "n_samples": "--n-samples",
         "variance_penalty": "--variance-penalty", "seed": "--seed", "agent": "--agent",
         "latent_noise": "--latent-noise", "branch_fraction": "--branch-fraction",
         "policy_refine_iterations": "--policy-refine-iterations", "cloth": "--cloth"}


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    torch.set_num_threads(1)
    log = run_mbrl(args.config, args.out_dir, resume=args.resume)
    print("\n| iteration | real steps (fitted on) | all true steps | success rate | final distance (m) | final speed (m/s) | return | "
          "model error on new episodes (m) | filter recon. error (m) |\n|---|---|---|---|---|---|---|---|---|")
    for row in log:
        print(f"| {row['iteration']} | {row['real_steps']} | {row['all_true_steps']} | {row['success_rate']:.2f} | {row['final_distance']:.3f} | "
              f"{row['final_speed']:.3f} | {row['true_return']:.2f} | {row['model_error_new_episodes']:.3f} | "
              f"{row['filter_reconstruction_error']:.4f} |")
    return log


if __name__ == "__main__":
    main()
