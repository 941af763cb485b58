"""Sampling model-predictive control over batched latent rollouts of an :class:`agents.ClothModel`.

:class:`CEMPlanner` optimises an action sequence by the cross-entropy method: each iteration
draws ``n_samples`` sequences from a Gaussian (clipped to ±max_delta), rolls them all out
*together* in the latent space (one ``model.dynamics`` and one ``model.decode`` call per time
step for the whole batch), scores them with the task's own reward on the decoded world-frame
meshes, and refits the Gaussian to the ``n_elites`` best. The score of a sequence is

    Σ_t task.step_reward(mesh_t, goal, mesh_{t−1})
    − terminal_weight · mean over the last ``terminal_steps`` steps t ≤ T of
        [ distance_t / success_threshold + speed_t / speed_threshold ]          (if the deadline T is in the horizon)
    − variance_penalty · Σ_t mean_j v_x,j(t)                                              (stay where the model knows)

:class:`MPCPolicy` re-plans every step from a latent observation ``[x | ee | goal features]``,
so it runs on the surrogate and, through :class:`agents.wrappers.LatentObservationWrapper`,
on the true sim (re-planning from the filtered latent every step). Its first plan starts from
the scripted min-jerk move (:class:`agents.baselines.MinJerkController`); each later plan
warm-starts from the previous one shifted by a step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from agents.baselines import MinJerkController
from agents.surrogate import check_task, load_model, pad_actions
from cloth_gym.envs import DEFAULT_MAX_DELTA
from cloth_gym.tasks import DeadlineTransportTask, mean_node_distance


class CEMPlanner:
    """Cross-entropy-method planner (see the module docstring).

    Args:
        model: fitted :class:`agents.ClothModel` (or a path).
        task: the task whose reward is optimised.
        horizon: planning horizon, control steps (capped by the steps left in the episode).
        n_samples, n_elites, n_iters: CEM population, elite count (default: a tenth of the
            population, at least 2) and iterations per plan.
        init_std: initial action std, m per step.
        momentum: weight of the previous Gaussian when refitting to the elites (0 = elites only).
        terminal_weight: weight of the normalised terminal cost at the deadline.
        variance_penalty: weight of the summed predictive latent variance (0 disables it).
        max_delta: action bound, m per step.
        terminal_steps: the terminal cost is averaged over the last ``terminal_steps`` steps before
            the deadline (> 1 asks the cloth to be settled a little early: robust to model error).
        knot_steps: the sampled perturbations are smooth: drawn every ``knot_steps`` steps and
            linearly interpolated in between (1 = white noise). Jittery actions shake the cloth.
        seed: seed of the sampling.
    """

    def __init__(self, model: Any, task: Any = None, horizon: int = 30, n_samples: int = 256,
                 n_elites: int | None = None, n_iters: int = 4, init_std: float = 0.01, momentum: float = 0.1,
                 terminal_weight: float = 1.0, variance_penalty: float = 0.0,
                 max_delta: float = DEFAULT_MAX_DELTA, terminal_steps: int = 1, knot_steps: int = 3,
                 seed: int | None = 0) -> None:
        self.model = load_model(model)
        self.task = check_task(task)
        for name, value, low in [("horizon", horizon, 1), ("n_samples", n_samples, 2), ("n_iters", n_iters, 1),
                                 ("knot_steps", knot_steps, 1), ("terminal_steps", terminal_steps, 1)]:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if n_elites is None:
            n_elites = max(2, int(n_samples) // 10) if n_samples >= 4 else 1
        if not (1 <= n_elites <= n_samples):
            raise ValueError(f"n_elites must be in [1, n_samples={n_samples}], got {n_elites!r}")
        for name, value in [("init_std", init_std), ("max_delta", max_delta)]:
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name, value in [("terminal_weight", terminal_weight), ("variance_penalty", variance_penalty)]:
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not (0 <= momentum < 1):
            raise ValueError(f"momentum must be in [0, 1), got {momentum!r}")
        self.horizon, self.n_samples, self.n_elites, self.n_iters = int(horizon), int(n_samples), int(n_elites), int(n_iters)
        self.init_std, self.momentum, self.max_delta = float(init_std), float(momentum), float(max_delta)
        self.terminal_weight, self.variance_penalty = float(terminal_weight), float(variance_penalty)
        self.E = int(self.model.control_dim)
        self.knot_steps, self.terminal_steps = int(knot_steps), int(terminal_steps)
        self.generator = torch.Generator().manual_seed(0 if seed is None else int(seed))
        self.rest_mesh = self.model.decode(torch.as_tensor(self.model.x0)[None],
                                           torch.as_tensor(self.model.ee0)[None])[0][0].double()

    def score(self, x: torch.Tensor, ee: torch.Tensor, goal: torch.Tensor, U: torch.Tensor,
              deadline_in_horizon: bool) -> torch.Tensor:
        """Objective [N] of action sequences ``U`` [N, H, E] from latent ``x`` [d], held edge ``ee`` [3]
        towards the goal mesh ``goal`` [D] (higher is better).

        Without a variance penalty the whole batch is one mean-only ``model.rollout`` (no predictive
        variances: 1.5–2× faster); with one, a step loop that reads the latent variance.
        """
        if self.variance_penalty > 0:
            return self._score_stepwise(x, ee, goal, U, deadline_in_horizon)
        N, H = U.shape[0], U.shape[1]
        meshes = torch.as_tensor(self.model.rollout(U.numpy(), x0=x.expand(N, -1).numpy(), ee0=ee.numpy()).Y)
        total = self.task.step_reward(meshes[:, 1:], goal, meshes[:, :-1]).sum(dim=1)
        if deadline_in_horizon and self.terminal_weight > 0:
            k = min(self.terminal_steps, H)
            terminal = self._terminal_cost(meshes[:, H + 1 - k:], goal, meshes[:, H - k:H]).mean(dim=1)
            total = total - self.terminal_weight * terminal
        return total

    def _score_stepwise(self, x: torch.Tensor, ee: torch.Tensor, goal: torch.Tensor, U: torch.Tensor,
                        deadline_in_horizon: bool) -> torch.Tensor:
        """:meth:`score` one step at a time, with the variance penalty."""
        N, H = U.shape[0], U.shape[1]
        X = x.expand(N, -1).clone()
        E_pos = ee.expand(N, -1).clone()
        previous = self.model.decode(X[:1], E_pos[:1])[0].double().expand(N, -1)
        total = torch.zeros(N, dtype=torch.float64)
        terminal = torch.zeros(N, dtype=torch.float64)
        task = self.task
        k_terminal = min(self.terminal_steps, H)
        for t in range(H):
            mean, var = self.model.dynamics(X, U[:, t])
            X = mean.double()
            E_pos = E_pos + pad_actions(U[:, t])
            mesh = self.model.decode(X, E_pos)[0].double()
            total = total + task.step_reward(mesh, goal, previous)
            if self.variance_penalty > 0:
                total = total - self.variance_penalty * var.double().mean(dim=1)
            if deadline_in_horizon and t >= H - k_terminal:
                terminal = terminal + self._terminal_cost(mesh, goal, previous) / k_terminal
            previous = mesh
        if deadline_in_horizon and self.terminal_weight > 0:
            total = total - self.terminal_weight * terminal
        return total

    def _terminal_cost(self, mesh: torch.Tensor, goal: torch.Tensor, previous: torch.Tensor) -> torch.Tensor:
        """distance / success_threshold (+ speed / speed_threshold for the deadline task), [N]."""
        cost = mean_node_distance(mesh, goal) / self.task.success_threshold
        if isinstance(self.task, DeadlineTransportTask):
            cost = cost + self.task.speed(mesh, previous) / self.task.speed_threshold
        return cost

    def plan(self, x: Any, ee: Any, goal_offset: Any, steps_left: int | None = None,
             init: np.ndarray | None = None) -> np.ndarray:
        """Best action sequence [H, E] (m) found from state (``x`` [d], ``ee`` [3]) for the goal
        offset [2]; ``steps_left`` caps the horizon and places the deadline (None: no deadline in view)."""
        x_t = torch.as_tensor(np.asarray(x, dtype=np.float64))
        ee_t = torch.as_tensor(np.asarray(ee, dtype=np.float64))
        offset = torch.as_tensor(np.asarray(goal_offset, dtype=np.float64))
        goal = self.task.goal_mesh(self.rest_mesh, offset)
        H = self.horizon if steps_left is None else max(1, min(self.horizon, int(steps_left)))
        deadline = steps_left is not None and int(steps_left) <= self.horizon
        mu = torch.zeros(H, self.E, dtype=torch.float64)
        if init is not None and len(init):
            init_t = torch.as_tensor(np.asarray(init, dtype=np.float64))[:H]
            mu[: init_t.shape[0]] = init_t
        std = torch.full((H, self.E), self.init_std, dtype=torch.float64)
        best_U, best_score = mu.clone(), -float("inf")
        for _ in range(self.n_iters):
            noise = self._smooth_noise(H)
            U = (mu + std * noise).clamp(-self.max_delta, self.max_delta)
            U[0] = mu.clamp(-self.max_delta, self.max_delta)  # always re-score the current mean
            scores = self.score(x_t, ee_t, goal, U, deadline)
            elite_idx = scores.topk(self.n_elites).indices
            elites = U[elite_idx]
            if float(scores[elite_idx[0]]) > best_score:
                best_score, best_U = float(scores[elite_idx[0]]), U[elite_idx[0]].clone()
            mu = self.momentum * mu + (1 - self.momentum) * elites.mean(0)
            std = self.momentum * std + (1 - self.momentum) * elites.std(0) + 1e-4
        return best_U.numpy()

    def _smooth_noise(self, H: int) -> torch.Tensor:
        """[n_samples, H, E] standard-normal perturbations, drawn at knots every ``knot_steps`` steps
        and linearly interpolated (rescaled to unit variance)."""
        n_knots = H // self.knot_steps + 2
        knots = torch.randn((self.n_samples, n_knots, self.E), generator=self.generator, dtype=torch.float64)
        pos = torch.arange(H, dtype=torch.float64) / self.knot_steps
        lo = pos.floor().long()
        w = (pos - lo)[None, :, None]
        noise = knots[:, lo] * (1 - w) + knots[:, lo + 1] * w
        return noise / torch.sqrt((1 - w) ** 2 + w**2)


class MPCPolicy:
    """Re-plan every step with a :class:`CEMPlanner` from a latent observation; execute the first action.

    ``policy(obs)`` reads ``x = obs[:d]``, ``ee = obs[d:d+3]``, the goal offset ``obs[d+3:d+5]`` and,
    for the deadline task, the fraction of the episode left ``obs[d+5]``. :meth:`reset` forgets the
    warm start (called by :func:`agents.rollouts.run_episodes` at each episode start).
    """

    def __init__(self, planner: CEMPlanner, init_move_fraction: float | None = 0.3) -> None:
        self.planner = planner
        self.init_move_fraction = init_move_fraction
        self.d = int(planner.model.latent_dim)
        self.episode_steps = planner.task.episode_steps
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def __call__(self, obs: Any) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        d = self.d
        steps_left = None
        if isinstance(self.planner.task, DeadlineTransportTask):
            steps_left = max(1, int(round(obs[d + 5] * self.episode_steps)))
        if self._previous is not None:
            init = np.concatenate([self._previous[1:], self._previous[-1:] * 0])
        elif self.init_move_fraction is not None:  # first plan: start CEM from the scripted min-jerk move
            steps = steps_left or self.planner.horizon
            init = MinJerkController(steps, self.init_move_fraction, self.planner.max_delta).plan(
                obs[d + 3:d + 5] - (obs[d + 1:d + 3] - np.asarray(self.planner.model.ee0)[1:]))
            if self.planner.E == 3:
                init = np.concatenate([np.zeros((len(init), 1)), init], axis=1)
        else:
            init = None
        plan = self.planner.plan(obs[:d], obs[d:d + 3], obs[d + 3:d + 5], steps_left, init=init)
        self._previous = plan
        return plan[0].astype(np.float32)
