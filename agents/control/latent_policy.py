"""Policies trained inside the learned model by back-propagation through its latent rollouts.

:func:`train_latent_policy` optimises a small MLP :class:`LatentPolicy` (latent observation
``[x | ee | goal features]`` -> held-edge deltas in m) on batches of surrogate episodes that start
at the model's initial state with goals drawn by the task. Every episode is rolled out in the
latent space with the model's dynamics; the loss is the MPC's objective (:class:`agents.CEMPlanner`)
built from the same task functions as ``is_success``::

    loss = mean over episodes of [ terminal_weight · mean over the last K steps of
                                       (distance_t / success_threshold + speed_weight · speed_t / speed_threshold)
                                   + variance_penalty · Σ_t mean_j v_x,j(t) ]

and its gradient comes through the model's public ``dynamics``/``decode`` by
:mod:`agents.control.differentiable`. Training episodes are sampled from the model's predictive:
``x_{t+1} = μ_x + latent_noise · √v_x · ε_t`` with a fresh standard-normal ε_t [d] every step
(``noise_mode="step"``, the default; the gradient flows through the reparameterised sample), or
one ε per episode kept for all its steps (``noise_mode="episode"``: a trajectory at one quantile of
the predictive). The loss is the expected cost under that noise, so a policy cannot rely on
details of the mean dynamics that the model does not know; validation runs the mean dynamics.
``obs_noise`` perturbs the latent the policy sees (the filter's error on the true cloth), and
``smoothness_penalty`` charges action changes (keeps the moves in the smooth regime the model was
fitted on). With ``starts=`` (:func:`agents.control.branching.branch_starts`) and ``branch_fraction``,
that share of every batch starts at real latent states of recorded true episodes, MBPO-style,
instead of the model's initial state. Every ``eval_every`` iterations the policy is scored on fixed
validation goals under the mean dynamics (no real steps); the best weights are kept.

The trained policy runs unchanged on the surrogate env and, through
:class:`agents.control.wrappers.LatentObservationWrapper`, on the true cloth: ``policy(obs) -> action`` (m).
:meth:`LatentPolicy.save` writes weights and settings that :meth:`LatentPolicy.load` reads
with ``torch.load(weights_only=True)`` (no code runs on load).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from agents.common.contracts import ClothModelLike
from agents.control.branching import BranchStarts
from agents.control.differentiable import ModelSteps
from agents.control.surrogate import LatentLayout, check_task, latent_observation, load_model, pad_actions
from cloth_gym.envs import DEFAULT_MAX_DELTA
from cloth_gym.tasks import DeadlineTransportTask, Task
from cloth_gym.utils import as_real_array, atomic_open, check_int, check_path, check_real, check_seed, show_progress

FORMAT = "cloth-cgpdm latent policy v1"
MAX_WIDTH = 4096
"""Largest input, output or hidden layer width of a :class:`LatentPolicy`."""
MAX_PARAMETERS = 10_000_000
"""Most weights a :class:`LatentPolicy` may have (80 MB of float64), checked before any is allocated."""
MAX_DELTA = 1.0
"""Largest action bound ``max_delta`` (m per control step; ten times the env's default)."""


def check_hidden(hidden: Any, name: str = "hidden") -> tuple[int, ...]:
    """Layer widths: a list or tuple of integers in [1, :data:`MAX_WIDTH`] (ValueError naming ``name``)."""
    if not isinstance(hidden, (list, tuple)):
        raise ValueError(f"{name} must be a sequence of layer widths in [1, {MAX_WIDTH}], got {hidden!r}")
    return tuple(check_int(h, name, minimum=1, maximum=MAX_WIDTH) for h in hidden)


def _n_parameters(widths: list[int]) -> int:
    return sum((w_in + 1) * w_out for w_in, w_out in zip(widths[:-1], widths[1:]))


@dataclass(frozen=True)
class LatentPolicyConfig:
    """Settings of :func:`train_latent_policy` (units: m, s, latent units)."""

    hidden: tuple[int, ...] = (64, 64)
    iterations: int = 200
    batch_size: int = 64
    learning_rate: float = 3e-3
    terminal_steps: int = 3
    terminal_weight: float = 1.0
    speed_weight: float = 1.0  # weight of the speed term relative to the distance term
    latent_noise: float = 1.0  # multiple of the predictive std (0: mean dynamics)
    noise_mode: str = "step"  # "step": a fresh ε every step; "episode": one ε per episode
    obs_noise: float = 0.0  # std of Gaussian noise on the latent the policy observes (latent units)
    smoothness_penalty: float = 0.0  # weight of Σ_t |u_t − u_{t−1}|² / max_delta²
    variance_penalty: float = 0.0
    branch_fraction: float = 0.0  # share of each batch started at real latent states (``starts=``)
    eval_every: int = 25
    eval_goals: int = 64
    grad_clip: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name, low in {"iterations": 0, "batch_size": 1, "terminal_steps": 1, "eval_every": 1,
                          "eval_goals": 1, "seed": 0}.items():
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=low))
        for name in ("learning_rate", "grad_clip"):
            object.__setattr__(self, name, check_real(getattr(self, name), name, "a finite number > 0",
                                                      minimum=0.0, strict=True))
        for name in ("terminal_weight", "speed_weight", "latent_noise", "variance_penalty", "obs_noise", "smoothness_penalty"):
            object.__setattr__(self, name, check_real(getattr(self, name), name, "a finite number >= 0", minimum=0.0))
        fraction = check_real(self.branch_fraction, "branch_fraction", "a number in [0, 1]", minimum=0.0)
        if fraction > 1.0:
            raise ValueError(f"branch_fraction must be a number in [0, 1], got {fraction!r}")
        object.__setattr__(self, "branch_fraction", fraction)
        if self.noise_mode not in ("episode", "step"):
            raise ValueError(f"noise_mode must be 'episode' or 'step', got {self.noise_mode!r}")
        hidden = tuple(self.hidden) if isinstance(self.hidden, (list, tuple)) else ()
        if not hidden:
            raise ValueError(f"hidden must be a non-empty sequence of layer widths >= 1, got {self.hidden!r}")
        object.__setattr__(self, "hidden", check_hidden(hidden))


class LatentPolicy:
    """Deterministic MLP policy on the latent observation layout; actions in meters.

    ``obs_mean``/``obs_std`` [d + 3 + k] normalise the inputs; the output layer's tanh keeps every
    action inside ±``max_delta`` m. ``policy(obs)`` takes one observation [d + 3 + k] or a batch
    [n, d + 3 + k] (numpy or torch) and returns float32 actions [E] / [n, E];
    :meth:`actions` is the differentiable torch path used in training.
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...] = (64, 64),
                 max_delta: float = DEFAULT_MAX_DELTA, obs_mean: Any = None, obs_std: Any = None,
                 seed: int = 0) -> None:
        self.obs_dim = check_int(obs_dim, "obs_dim", minimum=1, maximum=MAX_WIDTH)
        self.action_dim = check_int(action_dim, "action_dim", minimum=1, maximum=MAX_WIDTH)
        self.max_delta = check_real(max_delta, "max_delta", f"a finite distance in (0, {MAX_DELTA}] m per step",
                                    minimum=0.0, strict=True, maximum=MAX_DELTA)
        self.hidden = check_hidden(hidden)
        n_weights = _n_parameters([self.obs_dim, *self.hidden, self.action_dim])
        if n_weights > MAX_PARAMETERS:
            raise ValueError(f"hidden {list(self.hidden)} gives {n_weights} weights; at most {MAX_PARAMETERS}")
        mean = np.zeros(self.obs_dim) if obs_mean is None else _as_vector(obs_mean, "obs_mean", self.obs_dim)
        std = np.ones(self.obs_dim) if obs_std is None else _as_vector(obs_std, "obs_std", self.obs_dim)
        if not bool((std > 0).all()):
            raise ValueError(f"obs_std must be > 0 everywhere, got {std.tolist()}")
        seed = check_seed(seed, "seed")
        generator_state = torch.random.get_rng_state()
        torch.manual_seed(int(seed))
        layers: list[nn.Module] = []
        width = self.obs_dim
        for h in self.hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        last = nn.Linear(width, self.action_dim)
        with torch.no_grad():
            last.weight.mul_(0.01)
            last.bias.zero_()
        self.net = nn.Sequential(*layers, last).double()
        torch.random.set_rng_state(generator_state)
        self.obs_mean = torch.from_numpy(mean)
        self.obs_std = torch.from_numpy(std)

    def actions(self, obs: torch.Tensor) -> torch.Tensor:
        """Observations [n, d + 3 + k] (float64 tensor) -> actions [n, E] in m (differentiable)."""
        return torch.tanh(self.net((obs - self.obs_mean) / self.obs_std)) * self.max_delta

    def __call__(self, obs: Any) -> np.ndarray:
        arr = as_real_array(obs, "obs", f"a finite real array of shape [{self.obs_dim}] or [n, {self.obs_dim}]")
        if arr.shape[-1:] != (self.obs_dim,) or arr.ndim > 2:
            raise ValueError(f"obs must be finite with shape [{self.obs_dim}] or [n, {self.obs_dim}], "
                             f"got {arr.shape}")
        with torch.no_grad():
            out = self.actions(torch.from_numpy(arr.reshape(-1, self.obs_dim)))
        out_np = out.numpy().astype(np.float32)
        return out_np[0] if arr.ndim == 1 else out_np

    def state(self) -> dict[str, Any]:
        return {k: v.detach().clone() for k, v in self.net.state_dict().items()}

    def copy(self) -> LatentPolicy:
        """An independent policy with the same weights, normalisation and settings (training one leaves
        the other as it was)."""
        clone = LatentPolicy(self.obs_dim, self.action_dim, self.hidden, self.max_delta, self.obs_mean, self.obs_std)
        clone.load_state(self.state())
        return clone

    def load_state(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state)

    def settings(self) -> dict[str, Any]:
        return {"format": FORMAT, "obs_dim": self.obs_dim, "action_dim": self.action_dim,
                "hidden": list(self.hidden), "max_delta": self.max_delta}

    def save(self, path: str | os.PathLike) -> Path:
        """Weights, input normalisation and settings to one file, atomically. Returns the path.
        ValueError for a folder (nothing is written)."""
        path = check_path(path, "path")
        if path.is_dir():
            raise ValueError(f"path {str(path)!r} is a folder; give the policy file's name")
        payload = {"settings": json.dumps(self.settings()), "obs_mean": self.obs_mean, "obs_std": self.obs_std,
                   **{f"net.{k}": v for k, v in self.state().items()}}
        with atomic_open(path, "wb") as handle:
            torch.save(payload, handle)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> LatentPolicy:
        """Read a file written by :meth:`save` (``weights_only``: tensors and strings only).

        ValueError naming the file for anything else: unreadable, a pickle of other objects (never
        unpickled), settings that are not this format's (every setting checked as the constructor
        checks it, before any weight is allocated), and weights or normalisers that are missing,
        of another shape or dtype, or not finite."""
        path = check_path(path, "path")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
            settings = json.loads(payload["settings"])
        except Exception as error:  # torch raises several types (UnpicklingError for foreign globals)
            raise ValueError(f"{path}: not a readable latent-policy file ({type(error).__name__}: {error})") from None
        if not isinstance(settings, dict) or settings.get("format") != FORMAT:
            found = settings.get("format") if isinstance(settings, dict) else type(settings).__name__
            raise ValueError(f"{path}: not a latent-policy file (format {found!r})")
        try:
            tensors = _checked_tensors(payload)
            policy = cls(settings["obs_dim"], settings["action_dim"], settings["hidden"],
                         settings["max_delta"], tensors["obs_mean"].numpy(), tensors["obs_std"].numpy())
            policy._load_checked_state({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        except (KeyError, RuntimeError, TypeError, ValueError) as error:
            raise ValueError(f"{path}: corrupt latent-policy file ({error})") from None
        return policy

    def _load_checked_state(self, state: dict[str, torch.Tensor]) -> None:
        """Load ``state``: exactly the net's keys, each of its shape (dtype float64, finite: checked before)."""
        own = self.net.state_dict()
        if set(state) != set(own):
            raise ValueError(f"the weights must be {sorted(own)}, got {sorted(state)}")
        for key, value in state.items():
            if value.shape != own[key].shape:
                raise ValueError(f"weight {key} must have shape {list(own[key].shape)}, got {list(value.shape)}")
        self.load_state(state)


def _as_vector(value: Any, name: str, size: int) -> np.ndarray:
    """``value`` as a finite float64 vector [size] (a fresh copy); ValueError naming ``name``."""
    vector = np.array(as_real_array(value, name, f"a finite real vector [{size}]"), dtype=np.float64)
    if vector.shape != (size,):
        raise ValueError(f"{name} must have shape [{size}], got {list(vector.shape)}")
    return vector


def _checked_tensors(payload: Any) -> dict[str, torch.Tensor]:
    """The tensors of a policy file: a dict of finite float64 tensors besides ``settings``."""
    if not isinstance(payload, dict):
        raise ValueError(f"the file must hold a dict, got {type(payload).__name__}")
    tensors = {key: value for key, value in payload.items() if key != "settings"}
    for key, value in tensors.items():
        if not isinstance(value, torch.Tensor) or value.dtype != torch.float64:
            raise ValueError(f"{key} must be a float64 tensor, got {type(value).__name__} "
                             f"{getattr(value, 'dtype', '')}")
        if not bool(torch.isfinite(value).all()):
            raise ValueError(f"{key} holds NaN or inf")
    return tensors


@dataclass
class TrainingHistory:
    """Per-iteration training loss and the periodic validation numbers (mean dynamics, fixed goals)."""

    loss: list[float] = field(default_factory=list)
    eval_iteration: list[int] = field(default_factory=list)
    eval_success: list[float] = field(default_factory=list)
    eval_cost: list[float] = field(default_factory=list)
    best_iteration: int = -1

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class LatentRollout:
    """Batched differentiable surrogate episodes of a policy (see the module docstring)."""

    def __init__(self, model: ClothModelLike | str | Path, task: Task | None, max_delta: float = DEFAULT_MAX_DELTA) -> None:
        self.model, self.task = load_model(model), check_task(task)
        self.steps = ModelSteps(self.model)
        self.T = int(self.task.episode_steps)
        self.x0 = torch.as_tensor(self.model.x0, dtype=torch.float64)
        self.ee0 = torch.as_tensor(self.model.ee0, dtype=torch.float64)
        self.rest_mesh = self.model.decode(self.x0[None], self.ee0[None])[0][0].to(torch.float64)
        self.max_delta = float(max_delta)
        self.d, self.E = int(self.model.latent_dim), int(self.model.control_dim)

    def run(self, policy: LatentPolicy, offsets: torch.Tensor, eps: torch.Tensor | None, config: LatentPolicyConfig,
            obs_eps: torch.Tensor | None = None, start: BranchStarts | None = None) -> dict[str, torch.Tensor]:
        """Episodes for goal ``offsets`` [B, 2] (m) with standard-normal latent noise ``eps`` ([B, d] per
        episode or [T, B, d] per step; None: mean dynamics) and observation noise ``obs_eps`` [T, B, d]
        (scaled by ``config.obs_noise``; None: exact latents).

        ``start`` (B rows; None: every episode at the model's initial state): episode i begins at
        ``start.X[i]``/``start.ee[i]`` with ``start.steps_done[i]`` steps already taken
        (≤ T − ``terminal_steps``), and runs from there to the deadline; before its start a row is
        held still and charged nothing.

        Returns per episode: ``cost`` [B] (the loss terms), ``distance``/``speed`` [B] at the deadline,
        ``success`` [B] (``task.step_success`` at the deadline)."""
        task, T, B = self.task, self.T, offsets.shape[0]
        K = min(config.terminal_steps, T)
        X, ee = self.x0.expand(B, -1), self.ee0.expand(B, -1)
        begin = None
        if start is not None:
            if len(start) != B or start.X.shape[1] != self.d:
                raise ValueError(f"start must have {B} rows of latent dimension {self.d}, got {len(start)} × "
                                 f"{start.X.shape[1]}")
            if bool((start.steps_done > T - K).any()):
                raise ValueError(f"a start may have at most T - terminal_steps = {T - K} steps done, got "
                                 f"{int(start.steps_done.max())}")
            X, ee, begin = start.X, start.ee, start.steps_done
        goals = task.goal_mesh(self.rest_mesh, offsets)
        previous = self.rest_mesh.expand(B, -1)
        cost = torch.zeros(B, dtype=torch.float64)
        deadline = task if isinstance(task, DeadlineTransportTask) else None  # the speed terms
        u_previous = None
        for t in range(T):
            steps_left = torch.full((B,), T - t, dtype=torch.int64)
            seen = X if obs_eps is None else X + config.obs_noise * obs_eps[t]
            u = policy.actions(latent_observation(task, seen, ee, offsets, steps_left))
            active = None if begin is None else (begin <= t)[:, None]
            if active is not None:
                u = torch.where(active, u, torch.zeros_like(u))
            if config.smoothness_penalty > 0 and u_previous is not None:
                change = ((u - u_previous) / self.max_delta).square().sum(dim=1)
                if begin is not None:
                    change = torch.where(begin < t, change, torch.zeros_like(change))
                cost = cost + config.smoothness_penalty * change
            u_previous = u
            mean, var = self.steps.dynamics(X, u)
            if eps is not None:
                step_eps = eps[t] if eps.ndim == 3 else eps
                mean = mean + config.latent_noise * (var.clamp_min(0.0) + 1e-12).sqrt() * step_eps
            if active is not None:
                mean, var = torch.where(active, mean, X), torch.where(active, var, torch.zeros_like(var))
            X = mean
            ee = ee + pad_actions(u)
            if config.variance_penalty > 0:
                cost = cost + config.variance_penalty * var.mean(dim=1)
            if t >= T - K - 1:  # the last K steps and the one before (speed)
                mesh = self.steps.decode(X, ee)[0]
                if t >= T - K:
                    term = task.distance(mesh, goals) / task.success_threshold
                    if deadline is not None:
                        term = term + config.speed_weight * deadline.speed(mesh, previous) / deadline.speed_threshold
                    cost = cost + config.terminal_weight * term / K
                previous_final, previous = previous, mesh
        final = previous
        distance = task.distance(final, goals)
        speed = deadline.speed(final, previous_final) if deadline is not None else torch.zeros_like(distance)
        success = task.step_success(final, goals, previous_final)
        return {"cost": cost, "distance": distance, "speed": speed, "success": success}


def initial_policy(rollout: LatentRollout, config: LatentPolicyConfig, rng: np.random.Generator) -> LatentPolicy:
    """A fresh policy whose input normalisation comes from mean-dynamics episodes under random actions."""
    task, T, B = rollout.task, rollout.T, 256
    offsets = torch.as_tensor(np.stack([task.sample_goal_offset(rng) for _ in range(B)]))
    X, ee = rollout.x0.expand(B, -1), rollout.ee0.expand(B, -1)
    observations = []
    with torch.no_grad():
        for t in range(T):
            obs = latent_observation(task, X, ee, offsets, torch.full((B,), T - t, dtype=torch.int64))
            observations.append(obs)
            u = torch.as_tensor(rng.uniform(-0.5, 0.5, size=(B, rollout.E)) * rollout.max_delta)
            X = torch.as_tensor(rollout.model.dynamics(X, u)[0], dtype=torch.float64)
            ee = ee + pad_actions(u)
    stacked = torch.cat(observations)
    std = stacked.std(dim=0)
    std = torch.where(std > 1e-6, std, torch.ones_like(std))
    obs_dim = stacked.shape[1]
    return LatentPolicy(obs_dim, rollout.E, config.hidden, rollout.max_delta, stacked.mean(dim=0), std,
                        seed=config.seed)


def train_latent_policy(model: ClothModelLike | str | Path, task: Task | None = None, config: LatentPolicyConfig | None = None,
                        policy: LatentPolicy | None = None, progress: bool = False,
                        starts: BranchStarts | None = None) -> tuple[LatentPolicy, TrainingHistory]:
    """Train (or, given ``policy``, continue training) a :class:`LatentPolicy` inside ``model``.

    Args:
        model: fitted :class:`agents.ClothModel` (or a path).
        task: the task (default :class:`cloth_gym.tasks.DeadlineTransportTask`).
        config: :class:`LatentPolicyConfig` (all random choices derive from ``config.seed``).
        policy: continue from this policy (its input normalisation is kept).
        progress: a tqdm bar over the iterations.
        starts: real latent states (:func:`agents.control.branching.branch_starts`, filtered under
            ``model``); ``round(config.branch_fraction · batch_size)`` episodes of every batch start
            at rows drawn uniformly from them (with ``steps_done`` ≤ T − ``terminal_steps``) and
            pursue those rows' goals. Needs ``branch_fraction > 0``, and vice versa.

    Returns the policy with the best validation weights (mean dynamics, ``config.eval_goals`` goals)
    and the :class:`TrainingHistory`.
    """
    config = config or LatentPolicyConfig()
    rollout = LatentRollout(model, task)
    seeds = np.random.SeedSequence(config.seed).spawn(4)
    goal_rng, noise_rng = np.random.default_rng(seeds[0]), np.random.default_rng(seeds[1])
    branch = _branch_sampler(rollout, config, starts, np.random.default_rng(seeds[3]))
    if policy is None:
        policy = initial_policy(rollout, config, np.random.default_rng(seeds[2]))
    elif policy.obs_dim != LatentLayout.of(rollout.d, rollout.task).size or policy.action_dim != rollout.E:
        raise ValueError(f"policy has obs_dim {policy.obs_dim} / action_dim {policy.action_dim}; the model and task "
                         f"need {LatentLayout.of(rollout.d, rollout.task).size} / {rollout.E}")
    task = rollout.task
    validation = torch.as_tensor(np.stack([task.sample_goal_offset(np.random.default_rng([config.seed, 1, i]))
                                           for i in range(config.eval_goals)]))
    optimiser = torch.optim.Adam(policy.net.parameters(), lr=config.learning_rate)
    history = TrainingHistory()
    best = (-1.0, math.inf)
    best_state = policy.state()

    def validate(iteration: int) -> None:
        nonlocal best, best_state
        with torch.no_grad():
            out = rollout.run(policy, validation, None, config)
        success, cost = float(out["success"].double().mean()), float(out["cost"].mean())
        history.eval_iteration.append(iteration)
        history.eval_success.append(success)
        history.eval_cost.append(cost)
        if (success, -cost) > (best[0], -best[1]):
            best, best_state, history.best_iteration = (success, cost), policy.state(), iteration

    entry_state = policy.state()
    try:
        validate(0)
        for iteration in tqdm(range(1, config.iterations + 1), desc="latent policy", disable=not show_progress(progress)):
            offsets = torch.as_tensor(np.stack([task.sample_goal_offset(goal_rng) for _ in range(config.batch_size)]))
            start = None if branch is None else branch(offsets)
            if start is not None:
                offsets = start.offsets
            shape = (config.batch_size, rollout.d) if config.noise_mode == "episode" else \
                (rollout.T, config.batch_size, rollout.d)
            eps = torch.as_tensor(noise_rng.standard_normal(shape)) if config.latent_noise > 0 else None
            obs_eps = torch.as_tensor(noise_rng.standard_normal((rollout.T, config.batch_size, rollout.d))) \
                if config.obs_noise > 0 else None
            loss = rollout.run(policy, offsets, eps, config, obs_eps, start)["cost"].mean()
            optimiser.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(policy.net.parameters(), config.grad_clip)
            optimiser.step()
            history.loss.append(float(loss.detach()))
            if iteration % config.eval_every == 0 or iteration == config.iterations:
                validate(iteration)
    except BaseException:  # an interrupted or failing run leaves the given policy as it was
        policy.load_state(entry_state)
        raise
    policy.load_state(best_state)
    return policy, history


def _branch_sampler(rollout: LatentRollout, config: LatentPolicyConfig, starts: BranchStarts | None,
                    rng: np.random.Generator) -> Callable[[torch.Tensor], BranchStarts] | None:
    """None without branching; else ``offsets [B, 2] -> BranchStarts [B]``: the first
    ``B − n_branch`` rows at the model's initial state with those goals, the last ``n_branch`` rows
    drawn from ``starts`` (with their own goals)."""
    if (starts is None) != (config.branch_fraction == 0.0):
        raise ValueError("starts and branch_fraction > 0 go together: pass starts=branch_starts(...) with "
                         f"branch_fraction > 0, or neither (got branch_fraction={config.branch_fraction}, "
                         f"starts={'None' if starts is None else len(starts)})")
    if starts is None:
        return None
    if starts.X.shape[1] != rollout.d:
        raise ValueError(f"starts have latent dimension {starts.X.shape[1]}; the model has {rollout.d}")
    eligible = torch.nonzero(starts.steps_done <= rollout.T - min(config.terminal_steps, rollout.T)).flatten()
    if eligible.numel() == 0:
        raise ValueError(f"no start has at most T - terminal_steps = {rollout.T - config.terminal_steps} steps done")
    n_branch = int(round(config.branch_fraction * config.batch_size))
    x0, ee0 = rollout.x0[None], rollout.ee0[None]

    def sample(offsets: torch.Tensor) -> BranchStarts:
        n_initial = offsets.shape[0] - n_branch
        real = starts.rows(eligible[torch.as_tensor(rng.integers(eligible.numel(), size=n_branch))])
        return BranchStarts(torch.cat([x0.expand(n_initial, -1), real.X]), torch.cat([ee0.expand(n_initial, -1), real.ee]),
                            torch.cat([offsets[:n_initial], real.offsets]),
                            torch.cat([torch.zeros(n_initial, dtype=torch.int64), real.steps_done]))

    return sample
