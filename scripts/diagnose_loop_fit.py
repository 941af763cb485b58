"""Which of the model-based loop's episodes harm the next refit: the first refit of ``mbrl.py --agent policy``
replayed with and without its evaluation episodes.

Runs the loop's iteration 0 exactly as :func:`agents.run_mbrl` does (initial episodes, fit, recipe
policy, the evaluation episodes on the loop's fixed goals, the exploration episodes), then refits
on the initial episodes plus (a) the evaluation and the exploration episodes (the loop with
``fit_on_evaluation=True``), (b) the exploration episodes only (the default), (c) the evaluation
episodes only, and trains a fresh recipe policy in each refit (the seed of the loop's iteration 1).
Each is judged on the loop's goals and on 50 held-out goals, on the true sim and inside its model.
Prints a Markdown table; ``--out`` also writes it.

    OMP_NUM_THREADS=1 python scripts/diagnose_loop_fit.py --out docs/loop_fit_diagnosis.md
"""

from __future__ import annotations

import argparse

import numpy as np

from agents.common import seeding
from agents.control.latent_policy import train_latent_policy
from agents.control.wrappers import LatentObservationWrapper
from agents.loop.evaluation import HELD_OUT_SEED_OFFSET, evaluate_on_true_sim
from agents.loop.mbrl import POLICY_LATENT_DIM, MBRLConfig, eval_seeds, fit_cloth_model, initial_episodes, policy_config
from agents.loop.rollouts import EpisodeBatch, run_episodes
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask, cli
from cloth_gym.utils import atomic_open

MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=cli.seed(), default=0, help="the loop's seed")
    parser.add_argument("--goals", type=cli.integer(1, MAX_COUNT), default=50, help="held-out evaluation goals")
    parser.add_argument("--policy-iterations", type=cli.integer(1, MAX_COUNT), default=200, help="recipe training iterations")
    parser.add_argument("--out", type=cli.output_file(), default=None, help="also write the Markdown table here")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    import torch

    torch.set_num_threads(1)
    config = MBRLConfig(latent_dim=POLICY_LATENT_DIM, agent="policy", seed=args.seed, policy_warm_start=False,
                        policy={"iterations": args.policy_iterations})
    task = DeadlineTransportTask(**config.task)
    env = ClothDeadlineTransportEnv(task=task)
    try:
        data = initial_episodes(env, config.initial_episodes, config.seed, config.action_noise)
        model = fit_cloth_model(data.Ys, data.Us, config.model_kind, config.latent_dim, config.max_iter, config.seed)
        policy, _ = train_latent_policy(model, task, policy_config(config, 0))
        wrapped = LatentObservationWrapper(env, model)
        evaluation = run_episodes(wrapped, policy, eval_seeds(config.seed, config.eval_goals))
        exploration = run_episodes(wrapped, policy, seeding.collection_episode_seeds(config.seed, 0, config.episodes_per_iter),
                                   action_noise=config.action_noise, noise_seed=seeding.collection_noise_seed(config.seed, 0))
        cases = {"initial + evaluation + exploration (fit_on_evaluation=True)": [evaluation, exploration],
                 "initial + exploration (the default)": [exploration],
                 "initial + evaluation": [evaluation]}
        lines = [f"The loop's first refit (`mbrl.py --agent policy`, seed {config.seed}, d = {config.latent_dim}): its "
                 f"iteration-0 policy succeeded on {np.mean(evaluation.success):.2f} of its {config.eval_goals} "
                 f"evaluation episodes and {np.mean(exploration.success):.2f} of its {config.episodes_per_iter} "
                 f"exploration episodes (action noise {config.action_noise} m). A fresh recipe policy in each refit, "
                 f"judged on the loop's goals and on {args.goals} held-out goals (evaluation seed "
                 f"{HELD_OUT_SEED_OFFSET}), on the true sim and inside its model (mean dynamics):\n",
                 "| refit on | real steps | loop goals: success | held-out: success | held-out, in the model: success | "
                 "best validation success in the model |", "|---|---|---|---|---|---|"]
        for name, parts in cases.items():
            fit_on = EpisodeBatch(Ys=list(data.Ys), Us=list(data.Us))
            for part in parts:
                fit_on.extend(EpisodeBatch(Ys=part.Ys, Us=part.Us))
            refit = fit_cloth_model(fit_on.Ys, fit_on.Us, config.model_kind, config.latent_dim, config.max_iter,
                                    config.seed)
            fresh, history = train_latent_policy(refit, task, policy_config(config, 1))
            loop_goals = run_episodes(LatentObservationWrapper(env, refit), fresh, eval_seeds(config.seed, config.eval_goals))
            row = evaluate_on_true_sim({name: fresh}, refit, task, n_goals=args.goals, seed=HELD_OUT_SEED_OFFSET,
                                       progress=False, in_surrogate=True)[0]
            lines.append(f"| {name} | {fit_on.n_steps} | {np.mean(loop_goals.success):.2f} | {row['success']:.2f} | "
                         f"{row['surrogate_success']:.2f} | {max(history.eval_success):.2f} |")
    finally:
        env.close()
    command = "OMP_NUM_THREADS=1 python scripts/diagnose_loop_fit.py" + (f" --out {args.out}" if args.out else "")
    text = "\n".join(lines) + f"\n\nGenerated by `{command}`.\n"
    print(text)
    if args.out is not None:
        with atomic_open(args.out, "w") as handle:
            handle.write(text)
    return text


if __name__ == "__main__":
    main()
