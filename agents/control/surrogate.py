"""The learned surrogate of a cloth task: a Gymnasium env whose state is the latent x and the held edge.

``gym.make("cloth_gym/CGPDMSurrogate-v0", model=cloth_model, task=task)`` (the id is registered by ``import agents``) or
``CGPDMSurrogateEnv(model, task)``.

- **State**: latent x [d] of an :class:`agents.ClothModel` and the held-edge position ee [3] (m).
- **Step**: ``x ← μ_x(x, u) + √v_x · ε`` with ε chosen by ``noise`` (:data:`NOISE_MODES`):
  ``"mean"`` ε = 0 (the model's mean dynamics, the default); ``"step"`` a fresh ε ~ N(0, I) every
  step (an independent draw from the predictive; ``stochastic=True`` is this mode); ``"episode"``
  one ε ~ N(0, I) per episode, kept for all its steps (a trajectory that stays at one quantile of the
  predictive: smooth, so speeds stay meaningful, while every episode meets a different model error).
  ``ee ← ee + u`` (3-D padded). The action is clipped to ``±max_delta`` like the true env.
- **Reward, goals, termination, success**: the SAME task object as the true env
  (:mod:`cloth_gym.tasks`), evaluated on the decoded world-frame mesh (decoder mean); the goal
  mesh is ``task.goal_mesh(rest_mesh, offset)`` with ``rest_mesh`` the decoded initial state
  (or the one given).
- **Observation** (float32, the *latent observation layout*, shared with
  :class:`agents.control.wrappers.LatentObservationWrapper` on the true env)::

      [ x (d) | ee (3, m) | task.goal_features (k) ]

  with k = 2 for :class:`TransportTask` (goal offset ΔY, ΔZ in m) and k = 3 for
  :class:`DeadlineTransportTask` (ΔY, ΔZ, fraction of the episode left); :class:`LatentLayout`
  names its parts (``obs[layout.ee]``, ``layout.split(obs)``) for the code that reads it.
- ``info``: ``latent_variance`` [d] (predictive variance of the latent step), ``mesh_variance``
  [D] (decoder variance, m²), ``mesh`` [D], ``ee_position`` [3], ``distance`` (m), ``speed``
  (m/s, deadline task), ``goal_offset`` [2], ``is_success`` (last step only, as the true envs).

:class:`SurrogateBatch` is the batched core (torch, one model call per step for all rows); the
single env is its one-row case and :class:`agents.control.vec_surrogate.VecCGPDMSurrogate` its SB3
``VecEnv`` face, so both behave identically.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from agents.common.contracts import ClothModelLike, TaskLike
from cloth_gym.envs import DEFAULT_MAX_DELTA
from cloth_gym.tasks import DEFAULT_CONTROL_DT, DeadlineTransportTask, Task, TransportTask, mean_node_speed
from cloth_gym.utils import check_action

TASK_TYPES = (TransportTask, DeadlineTransportTask)
NOISE_MODES = ("mean", "step", "episode")


def check_noise(noise: str | None, stochastic: bool) -> str:
    """The latent-noise mode: ``noise`` if given (one of :data:`NOISE_MODES`), else "step" for
    ``stochastic=True`` and "mean" for False; ValueError naming the argument otherwise."""
    if noise is None:
        return "step" if stochastic else "mean"
    if noise not in NOISE_MODES:
        raise ValueError(f"noise must be one of {NOISE_MODES}, got {noise!r}")
    if stochastic and noise != "step":
        raise ValueError(f"stochastic=True means noise='step'; got noise={noise!r} as well")
    return noise


def check_task(task: Any) -> TransportTask | DeadlineTransportTask:
    """``task`` or the default :class:`DeadlineTransportTask`; TypeError for anything else."""
    if task is None:
        return DeadlineTransportTask()
    if not isinstance(task, TASK_TYPES):
        raise TypeError(f"task must be a TransportTask or DeadlineTransportTask, got {type(task).__name__}")
    return task


def load_model(model: ClothModelLike | str | Path) -> ClothModelLike:
    """A fitted :class:`agents.ClothModel`, or one loaded from a path (str / Path)."""
    if isinstance(model, (str, Path)):
        from agents.model.cloth_model import ClothModel

        return ClothModel.load(model)
    for name in ("dynamics", "decode", "encode", "x0", "ee0", "latent_dim", "control_dim"):
        if not hasattr(model, name):
            raise TypeError(f"model must be a fitted agents.ClothModel (or a path to one); "
                            f"{type(model).__name__} lacks {name!r}")
    return model


def pad_actions(u: torch.Tensor) -> torch.Tensor:
    """Held-edge deltas [n, E] (E = 2: ΔY, ΔZ; E = 3: ΔX, ΔY, ΔZ) -> [n, 3] (m)."""
    if u.shape[-1] == 3:
        return u
    return torch.cat([torch.zeros_like(u[..., :1]), u], dim=-1)


@dataclass(frozen=True)
class LatentLayout:
    """Where the parts of a latent observation ``[x (d) | ee (3, m) | task.goal_features (k)]`` lie.

    ``d``: the latent dimension; ``k``: the number of goal features (``task.goal_dim``: 2, the goal
    offset ΔY, ΔZ in m; 3 for the deadline task, also the fraction of the episode left). The slices
    index an observation's last axis: ``obs[..., layout.ee]``; :meth:`split` gives all three parts.
    """

    d: int
    k: int

    @classmethod
    def of(cls, latent_dim: int, task: TaskLike) -> LatentLayout:
        """The layout of a ``latent_dim`` model's observations on ``task``."""
        return cls(int(latent_dim), int(task.goal_dim))

    @classmethod
    def of_size(cls, latent_dim: int, size: int) -> LatentLayout:
        """The layout of observations of ``size`` values from a ``latent_dim`` model (k = size − d − 3)."""
        return cls(int(latent_dim), int(size) - int(latent_dim) - 3)

    @property
    def size(self) -> int:
        """d + 3 + k values."""
        return self.d + 3 + self.k

    @property
    def x(self) -> slice:
        """The latent x [d]."""
        return slice(0, self.d)

    @property
    def ee(self) -> slice:
        """The held-edge position [3] (m)."""
        return slice(self.d, self.d + 3)

    @property
    def goal(self) -> slice:
        """The goal features [k]."""
        return slice(self.d + 3, self.size)

    @property
    def goal_offset(self) -> slice:
        """The goal offset (ΔY, ΔZ) [2] (m): the first two goal features."""
        return slice(self.d + 3, self.d + 5)

    @property
    def time_left(self) -> int:
        """The index of the fraction of the episode left (the deadline task's third goal feature)."""
        return self.d + 5

    def split(self, obs: Any) -> tuple[Any, Any, Any]:
        """``(x [..., d], ee [..., 3], goal features [..., k])`` of observations ``obs`` [..., d + 3 + k] (views)."""
        return obs[..., self.x], obs[..., self.ee], obs[..., self.goal]


def latent_observation(task: TaskLike, X: torch.Tensor, ee: torch.Tensor, offsets: torch.Tensor,
                       steps_left: torch.Tensor) -> torch.Tensor:
    """The latent observation layout ``[x (d) | ee (3, m) | task.goal_features (k)]`` [n, d + 3 + k]
    for latents ``X`` [n, d], held edges ``ee`` [n, 3], goal ``offsets`` [n, 2] (m) and the control
    steps left [n]; float64, differentiable in ``X`` and ``ee``."""
    goal = task.goal_features(offsets, steps_left.to(torch.float64))
    return torch.cat([X, ee, goal], dim=1)


def latent_observation_space(latent_dim: int, task: TaskLike, ee0: np.ndarray, action_dim: int,
                             max_delta: float, episode_steps: int) -> spaces.Box:
    """The latent observation box [d + 3 + k] float32: x unbounded; ee within the hands' reach
    (``ee0 ± episode_steps · max_delta`` on the moved axes); goal features within the task's box."""
    reach = np.zeros(3)
    reach[3 - action_dim:] = episode_steps * max_delta
    goal_high = np.array([*task.goal_range] + ([1.0] if task.goal_dim == 3 else []))
    low = np.concatenate([np.full(latent_dim, -np.inf), ee0 - reach - 1e-3, -goal_high])
    high = np.concatenate([np.full(latent_dim, np.inf), ee0 + reach + 1e-3, goal_high])
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


class SurrogateBatch:
    """n surrogate episodes advanced together: one ``dynamics`` and one ``decode`` call per step.

    Args:
        model: fitted :class:`agents.ClothModel` (or a path to one).
        task: the task object (default :class:`DeadlineTransportTask`).
        n: number of rows (episodes).
        stochastic: ``noise="step"`` (kept for existing code).
        max_delta: action bound, m per step (actions are clipped to it, as in the true env).
        episode_steps: default ``task.episode_steps``.
        rest_mesh: [D] the mesh the goal meshes translate (default: the decoded initial state).
        seed: seed of the latent noise.
        noise: latent noise mode (module docstring); default from ``stochastic``.

    State tensors (float64): ``X`` [n, d], ``ee`` [n, 3], ``mesh``/``previous`` [n, D],
    ``offsets`` [n, 2], ``goals`` [n, D], ``steps`` [n] (int64).
    """

    def __init__(self, model: ClothModelLike | str | Path, task: Task | None = None, n: int = 1, stochastic: bool = False,
                 max_delta: float = DEFAULT_MAX_DELTA, episode_steps: int | None = None,
                 rest_mesh: Any = None, seed: int | None = None, noise: str | None = None) -> None:
        self.noise = check_noise(noise, stochastic)
        self.model = load_model(model)
        self.task = check_task(task)
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive int (number of envs), got {n!r}")
        if not isinstance(max_delta, (int, float, np.number)) or not (np.isfinite(max_delta) and max_delta > 0):
            raise ValueError(f"max_delta must be a finite distance > 0 m, got {max_delta!r}")
        steps = self.task.episode_steps if episode_steps is None else episode_steps
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ValueError(f"episode_steps must be an integer >= 1, got {episode_steps!r}")
        if isinstance(self.task, DeadlineTransportTask) and steps != self.task.deadline_steps:
            raise ValueError(f"episode_steps ({steps}) must equal task.deadline_steps ({self.task.deadline_steps})")
        self.n, self.max_delta, self.episode_steps = int(n), float(max_delta), int(steps)
        self.stochastic = self.noise != "mean"
        self.d, self.E = int(self.model.latent_dim), int(self.model.control_dim)
        self.dt = float(getattr(self.task, "dt", DEFAULT_CONTROL_DT))  # s per control step
        self.x0 = torch.as_tensor(self.model.x0, dtype=torch.float64)
        self.ee0 = torch.as_tensor(self.model.ee0, dtype=torch.float64)
        start_mesh, _ = self.model.decode(self.x0[None], self.ee0[None])
        self.start_mesh = start_mesh[0].to(torch.float64)
        self.D = int(self.start_mesh.shape[0])
        if rest_mesh is None:
            self.rest_mesh = self.start_mesh.clone()
        else:
            self.rest_mesh = torch.as_tensor(np.asarray(rest_mesh, dtype=np.float64).reshape(-1))
            if self.rest_mesh.shape != (self.D,):
                raise ValueError(f"rest_mesh must have {self.D} values (a [D] or [n_nodes, 3] mesh)")
        self.generator = torch.Generator().manual_seed(0 if seed is None else int(seed))
        self.X = self.x0.repeat(self.n, 1)
        self.ee = self.ee0.repeat(self.n, 1)
        self.mesh = self.start_mesh.repeat(self.n, 1)
        self.previous = self.mesh.clone()
        self.offsets = torch.zeros(self.n, 2, dtype=torch.float64)
        self.goals = self.task.goal_mesh(self.rest_mesh, self.offsets)
        self.steps = torch.zeros(self.n, dtype=torch.int64)
        self.eps = torch.zeros(self.n, self.d, dtype=torch.float64)  # the per-episode ε ("episode" noise)

    def seed_noise(self, seed: int) -> None:
        """Re-seed the latent noise generator."""
        self.generator.manual_seed(int(seed))

    def reset_rows(self, rows: torch.Tensor | np.ndarray, offsets: np.ndarray) -> None:
        """Put ``rows`` (indices) back at the initial state with goal ``offsets`` [len(rows), 2] (m)."""
        rows = torch.as_tensor(rows, dtype=torch.int64)
        self.X[rows] = self.x0
        self.ee[rows] = self.ee0
        self.mesh[rows] = self.start_mesh
        self.previous[rows] = self.start_mesh
        self.offsets[rows] = torch.as_tensor(offsets, dtype=torch.float64)
        self.goals[rows] = self.task.goal_mesh(self.rest_mesh, self.offsets[rows])
        self.steps[rows] = 0
        if self.noise == "episode":
            self.eps[rows] = torch.randn(len(rows), self.d, generator=self.generator, dtype=torch.float64)

    def observations(self) -> np.ndarray:
        """[n, d + 3 + k] float32 latent observations."""
        obs = latent_observation(self.task, self.X, self.ee, self.offsets, self.episode_steps - self.steps)
        return obs.to(torch.float32).numpy()

    def step(self, actions: np.ndarray | torch.Tensor) -> dict[str, torch.Tensor]:
        """Advance every row by its action [n, E] (m, clipped to ±max_delta).

        Returns tensors over rows: ``reward``, ``terminated``, ``truncated``, ``success`` (task
        success on the final step, False otherwise), ``distance``, ``speed`` (m/s),
        ``latent_variance`` [n, d], ``mesh_variance`` [n, D].
        """
        u = torch.from_numpy(check_action(actions, (self.n, self.E), "actions"))  # real, finite, exact shape
        u = u.clamp(-self.max_delta, self.max_delta)
        mean, var = self.model.dynamics(self.X, u)
        if self.noise == "step":
            noise = torch.randn(mean.shape, generator=self.generator, dtype=mean.dtype)
            mean = mean + var.clamp_min(0.0).sqrt() * noise
        elif self.noise == "episode":
            mean = mean + var.clamp_min(0.0).sqrt() * self.eps.to(mean.dtype)
        self.X = mean.to(torch.float64)
        self.ee = self.ee + pad_actions(u)
        mesh, mesh_var = self.model.decode(self.X, self.ee)
        self.previous, self.mesh = self.mesh, mesh.to(torch.float64)
        self.steps = self.steps + 1
        return self.evaluate(var, mesh_var)

    def evaluate(self, latent_var: torch.Tensor, mesh_var: torch.Tensor) -> dict[str, torch.Tensor]:
        """Task numbers of the current meshes (see :meth:`step`)."""
        task = self.task
        truncated = self.steps >= self.episode_steps
        success = task.step_success(self.mesh, self.goals, self.previous) & truncated
        speed = mean_node_speed(self.mesh, self.previous, self.dt)
        return {
            "reward": task.step_reward(self.mesh, self.goals, self.previous),
            "terminated": task.terminated(self.mesh, self.goals, self.previous),
            "truncated": truncated,
            "success": success,
            "distance": task.distance(self.mesh, self.goals),
            "speed": speed,
            "latent_variance": latent_var,
            "mesh_variance": mesh_var,
        }


class CGPDMSurrogateEnv(gym.Env):
    """The learned surrogate as a Gymnasium env (registered ``cloth_gym/CGPDMSurrogate-v0``).

    Args as :class:`SurrogateBatch` (``model`` required) plus ``render_mode`` (unsupported: None).
    Reset ``options``: ``{"goal_offset": (dy, dz)}`` as the true envs. Action
    ``Box(±max_delta, (E,), float32)`` with E the model's control dimension; observation the
    latent layout (module docstring).
    """

    metadata = {"render_modes": [], "render_fps": 20}

    def __init__(self, model: ClothModelLike | str | Path | None = None, task: Task | None = None, stochastic: bool = False,
                 max_delta: float = DEFAULT_MAX_DELTA, episode_steps: int | None = None,
                 rest_mesh: Any = None, render_mode: str | None = None, noise: str | None = None) -> None:
        if model is None:
            raise ValueError("model is required: a fitted agents.ClothModel or a path to one")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (the surrogate does not render), got {render_mode!r}")
        self.render_mode = None
        self.core = SurrogateBatch(model, task, 1, stochastic, max_delta, episode_steps, rest_mesh, noise=noise)
        self.model, self.task = self.core.model, self.core.task
        self.episode_steps = self.core.episode_steps
        self.max_delta = self.core.max_delta
        self.action_space: spaces.Box = spaces.Box(-self.max_delta, self.max_delta, shape=(self.core.E,),
                                                   dtype=np.float32)
        self.observation_space = latent_observation_space(
            self.core.d, self.task, self.core.ee0.numpy(), self.core.E, self.max_delta, self.episode_steps)
        self._over = True

    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.core.seed_noise(seed)
        options = dict(options or {})
        unknown = sorted(set(options) - {"goal_offset"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; supported options: ['goal_offset']")
        if "goal_offset" in options:
            offset = self.task.check_goal_offset(options["goal_offset"])
        else:
            offset = self.task.sample_goal_offset(self.np_random)
        self.core.reset_rows(np.array([0]), offset[None])
        self._over = False
        zero = torch.zeros(1, self.core.d, dtype=torch.float64), torch.zeros(1, self.core.D, dtype=torch.float64)
        info = self._info(self.core.evaluate(*zero), final=False)
        return self.core.observations()[0], info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._over:
            raise gym.error.ResetNeeded("call reset() before step(): the episode has not started or has ended")
        arr = check_action(action, self.action_space.shape, "action")  # as the true env: no complex/str/bool
        out = self.core.step(arr[None])
        terminated, truncated = bool(out["terminated"][0]), bool(out["truncated"][0])
        self._over = terminated or truncated
        return (self.core.observations()[0], float(out["reward"][0]), terminated, truncated,
                self._info(out, final=truncated))

    def _info(self, out: dict[str, torch.Tensor], final: bool) -> dict[str, Any]:
        core = self.core
        return {
            "ee_position": core.ee[0].to(torch.float32).numpy(),
            "mesh": core.mesh[0].to(torch.float32).numpy(),
            "time": float(core.steps[0]) * core.dt,
            "latent_variance": out["latent_variance"][0].to(torch.float32).numpy(),
            "mesh_variance": out["mesh_variance"][0].to(torch.float32).numpy(),
            "distance": float(out["distance"][0]),
            "speed": float(out["speed"][0]),
            "goal_offset": core.offsets[0].to(torch.float32).numpy(),
            "is_success": bool(final and out["success"][0]),
        }
