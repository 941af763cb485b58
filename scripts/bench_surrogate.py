"""Surrogate speed: steps/s of the single and the batched (SB3 VecEnv) surrogate beside the true env, same run.

Fits a small CGPDM ClothModel on a few true deadline-transport episodes (or loads ``--model``),
then times random-action steps of

- the true env ``cloth_gym/ClothDeadlineTransport-v1`` (PyBullet),
- the single surrogate ``cloth_gym/CGPDMSurrogate-v0``,
- :class:`agents.control.vec_surrogate.VecCGPDMSurrogate` with ``--n-envs`` envs (one batched model call per step),

and prints a Markdown table (steps/s = env steps summed over envs, wall clock, auto-resets included).

    OMP_NUM_THREADS=1 python scripts/bench_surrogate.py            # target: batched ≥ 100× the true env
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

import cloth_gym  # noqa: F401  (registers the ids)
from agents.control.vec_surrogate import VecCGPDMSurrogate
from agents.loop.mbrl import fit_cloth_model, initial_episodes
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask, cli

MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-envs", type=cli.integer(1, MAX_COUNT), default=1024, help="envs of the batched surrogate")
    parser.add_argument("--seconds", type=cli.real(0.0, 3600.0, strict=True, unit="s"), default=5.0, help="time budget per measurement, s")
    parser.add_argument("--train-episodes", type=cli.integer(1, MAX_COUNT), default=8, help="true episodes of each kind for the model")
    parser.add_argument("--model", type=cli.input_file(), default=None, help="a saved ClothModel instead of fitting one")
    parser.add_argument("--seed", type=cli.seed(), default=0)
    parser.add_argument("--threads", type=cli.integer(1, MAX_COUNT), default=1, help="torch threads")
    return parser.parse_args(argv)


def time_env(env: gym.Env, seconds: float, seed: int) -> float:
    """Single-env steps/s with random actions (resets included)."""
    env.action_space.seed(seed)
    env.reset(seed=seed)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def time_vec(vec: VecCGPDMSurrogate, seconds: float, seed: int) -> float:
    """Batched steps/s summed over envs."""
    rng = np.random.default_rng(seed)
    vec.reset()
    high = vec.action_space.high
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        vec.step(rng.uniform(-high, high, size=(vec.num_envs, len(high))))
        steps += vec.num_envs
    return steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> list[tuple[str, int, float]]:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    task = DeadlineTransportTask()
    true_env = gym.make("cloth_gym/ClothDeadlineTransport-v1", task=task)
    if args.model:
        from agents import ClothModel

        model = ClothModel.load(args.model)
    else:
        base = ClothDeadlineTransportEnv(task=task)
        data = initial_episodes(base, args.train_episodes, args.seed)
        base.close()
        model = fit_cloth_model(data.Ys, data.Us, seed=args.seed)
    n_train = sum(len(Y) for Y in getattr(model.model, "latent_trajectories", [])) or "?"
    rows = [("true env (PyBullet) ClothDeadlineTransport-v1", 1, time_env(true_env, args.seconds, args.seed))]
    surrogate = gym.make("cloth_gym/CGPDMSurrogate-v0", model=model, task=task)
    rows.append(("surrogate CGPDMSurrogate-v0", 1, time_env(surrogate, args.seconds, args.seed)))
    for n in sorted({1, args.n_envs}):
        vec = VecCGPDMSurrogate(model, n_envs=n, task=task, seed=args.seed)
        rows.append(("VecCGPDMSurrogate (SB3 VecEnv)", n, time_vec(vec, args.seconds, args.seed)))
    base_rate = rows[0][2]
    print(f"\nCGPDM d = {model.latent_dim}, {n_train} training states, torch threads = {args.threads}\n")
    print("| env | envs | steps/s (total) | vs true env |\n|---|---|---|---|")
    for name, n, rate in rows:
        print(f"| {name} | {n} | {rate:,.0f} | {rate / base_rate:.1f}× |")
    true_env.close()
    return rows


if __name__ == "__main__":
    main()
