"""Stable-Baselines3 agents trained in the batched surrogate (or on the true sim, the model-free baseline).

- :func:`train_in_surrogate`: PPO or SAC on :class:`agents.control.vec_surrogate.VecCGPDMSurrogate`
  (actions normalised to [−1, 1]); the result runs on the true sim through
  :class:`agents.control.wrappers.LatentObservationWrapper` as :class:`SB3Policy` (actions back in meters).
- :func:`train_on_true_sim`: SAC (or PPO) directly on ``ClothDeadlineTransport-v1`` (its own
  flat observation: mesh, node velocities, goal features), budget in true-sim steps.

Both are seeded; ``progress=True`` shows a tqdm bar over the training steps.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agents.common.contracts import ClothModelLike
from agents.control.vec_surrogate import VecCGPDMSurrogate
from agents.control.wrappers import NormalizeAction
from cloth_gym.envs import DEFAULT_MAX_DELTA
from cloth_gym.tasks import DeadlineTransportTask, Task
from cloth_gym.utils import show_progress

ALGOS = ("ppo", "sac")


def _algo_class(algo: str) -> Any:
    from stable_baselines3 import PPO, SAC

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    return PPO if algo == "ppo" else SAC


def default_hyperparameters(algo: str, n_envs: int, episode_steps: int) -> dict[str, Any]:
    """Settings that learn the deadline transport in the surrogate within ~10⁵–10⁶ steps on a CPU."""
    if algo == "ppo":
        n_steps = max(episode_steps, 2048 // n_envs)
        return {"n_steps": n_steps, "batch_size": max(64, n_steps * n_envs // 4), "n_epochs": 5,
                "gamma": 0.98, "learning_rate": 1e-3, "ent_coef": 0.0,
                "policy_kwargs": {"net_arch": [128, 128]}}
    return {"learning_rate": 1e-3, "buffer_size": 200_000, "batch_size": 512, "gamma": 0.98,
            "train_freq": 1, "gradient_steps": max(1, n_envs // 8), "learning_starts": 2_000,
            "policy_kwargs": {"net_arch": [128, 128]}}


def train_in_surrogate(model: ClothModelLike | str | Path, task: Task | None = None, algo: str = "ppo", total_steps: int = 200_000,
                       n_envs: int = 256, stochastic: bool = True, seed: int = 0, progress: bool = False,
                       noise: str | None = None, bootstrap_deadline: bool = True, success_bonus: float = 0.0,
                       csv_log: str | Path | None = None, **hyperparameters: Any) -> Any:
    """Train an SB3 ``algo`` in ``n_envs`` batched surrogate envs for ``total_steps`` surrogate steps.

    ``noise`` picks the latent noise of the training envs (:data:`agents.control.surrogate.NOISE_MODES`;
    default ``"step"`` when ``stochastic`` else ``"mean"``); ``bootstrap_deadline`` and
    ``success_bonus`` shape the objective (:class:`agents.VecCGPDMSurrogate`). ``csv_log``: a folder
    for SB3's ``progress.csv`` (``tensorboard_log=DIR``, an SB3 argument, works too). Extra keyword
    arguments override :func:`default_hyperparameters`. Returns the SB3 model.
    """
    cls = _algo_class(algo)
    noise = noise if noise is not None else ("step" if stochastic else "mean")
    vec = VecCGPDMSurrogate(model, n_envs=n_envs, task=task, normalize_actions=True, seed=seed, noise=noise,
                            bootstrap_deadline=bootstrap_deadline, success_bonus=success_bonus)
    vec.seed(seed)
    kwargs = {**default_hyperparameters(algo, n_envs, vec.core.episode_steps), **hyperparameters}
    agent = cls("MlpPolicy", vec, seed=seed, verbose=0, device="cpu", **kwargs)
    _csv_logger(agent, csv_log)
    agent.learn(total_timesteps=int(total_steps), callback=_progress(progress, total_steps, f"{algo.upper()} in the surrogate"))
    return agent


def _csv_logger(agent: Any, folder: str | Path | None) -> None:
    """Send SB3's training statistics to ``folder/progress.csv`` (and TensorBoard when the agent has
    ``tensorboard_log``); nothing when ``folder`` is None."""
    if folder is None:
        return
    from stable_baselines3.common.logger import configure

    formats = ["csv"] + (["tensorboard"] if agent.tensorboard_log else [])
    agent.set_logger(configure(str(folder), formats))


def _progress(enabled: bool, total: int, desc: str) -> Any:
    """A tqdm bar over SB3 timesteps as a callback (SB3's own bar needs ``rich``), or None."""
    if not show_progress(enabled):
        return None
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    class _Bar(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = tqdm(total=int(total), desc=desc, unit="step")

        def _on_step(self) -> bool:
            self.bar.update(self.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    return _Bar()


def train_on_true_sim(task: DeadlineTransportTask | None = None, algo: str = "sac", total_steps: int = 2_000, seed: int = 0,
                      progress: bool = False, eval_every: int | None = None,
                      eval_fn: Callable[[Any, int], None] | None = None, **hyperparameters: Any) -> Any:
    """Model-free baseline: SB3 ``algo`` on the true ``ClothDeadlineTransportEnv`` for ``total_steps`` steps.

    ``eval_fn(agent, steps)`` is called every ``eval_every`` true-sim steps (learning curves)."""
    from cloth_gym.envs import ClothDeadlineTransportEnv

    cls = _algo_class(algo)
    base = ClothDeadlineTransportEnv(task=task)
    env = NormalizeAction(base)
    kwargs = {**default_hyperparameters(algo, 1, base.episode_steps), **hyperparameters}
    if algo == "sac":
        kwargs.update(gradient_steps=hyperparameters.get("gradient_steps", 1),
                      learning_starts=hyperparameters.get("learning_starts", min(500, total_steps // 4)))
    agent = cls("MlpPolicy", env, seed=seed, verbose=0, device="cpu", **kwargs)
    callback = None
    if eval_every is not None and eval_fn is not None:
        from stable_baselines3.common.callbacks import BaseCallback

        every, evaluate = eval_every, eval_fn  # bound here: narrowed to not None for the callback

        class _Every(BaseCallback):
            def _on_step(self) -> bool:
                if self.num_timesteps % int(every) == 0:
                    evaluate(self.model, self.num_timesteps)
                return True

        callback = _Every()
    bar = _progress(progress, total_steps, f"{algo.upper()} on the true sim")
    callbacks = [c for c in (callback, bar) if c is not None]
    agent.learn(total_timesteps=int(total_steps), callback=callbacks or None)
    return agent


class SB3Policy:
    """An SB3 agent trained on normalised actions as a policy ``obs -> action in meters`` (deterministic)."""

    def __init__(self, agent: Any, max_delta: float = DEFAULT_MAX_DELTA) -> None:
        self.agent, self.max_delta = agent, float(max_delta)

    def __call__(self, obs: Any) -> np.ndarray:
        action, _ = self.agent.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        return (np.clip(action, -1.0, 1.0) * self.max_delta).astype(np.float32)
