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

With ``running_cost="held_edge"`` the step rewards are those of the held edge moved as a rigid
body, ``−|ee_t − ee_goal| − speed_weight · |u_t|/dt`` (no decode: ``ee_t`` is known exactly
from the actions), and only the ``terminal_steps + 1`` meshes of the terminal cost are decoded
(one latent-only batched rollout, then one batched mean-only decode): the decode of every
state of every sample is most of the planner's time.

With ``rollout="linear"`` the samples are scored on the model linearised about the current
mean sequence (re-linearised every iteration): one mean-only rollout of the mean, the
dynamics' Jacobians ``A_t = ∂x_{t+1}/∂x_t``, ``B_t = ∂x_{t+1}/∂u_t`` and the decoder mean's
``C_t = ∂y_t/∂x_t`` by forward differences in one batched call each, then every sample is
``δx_{t+1} = A_t δx_t + B_t δu_t``, ``y_t = ȳ_t + C_t δx_t + G δee_t`` (``G = ∂y/∂ee``: the
decode is affine in the held edge), so the cost of a sample no longer involves the GP's
training set. The mean sequence itself is scored exactly (it is the linearisation point; the
samples are scored in float32, the mean's score to float32 rounding).

:class:`MPPIPlanner` replaces the elite refit by the MPPI update: the new mean is the
``softmax(score / temperature)``-weighted mean of the samples (:func:`mppi_weights`).

The search itself (sampling, elites, momentum, bounds, the seeded generator) is a generic optimiser
of :mod:`agents.control.cem` (:class:`~agents.control.cem.CEMOptimizer`,
:class:`~agents.control.cem.MPPIOptimizer`) that the planners hand their cost, ``−score``, as a
callable; the planners own the task's cost and the (exact or linearised) rollouts.

:class:`MPCPolicy` re-plans every step from a latent observation ``[x | ee | goal features]``,
so it runs on the surrogate and, through :class:`agents.control.wrappers.LatentObservationWrapper`,
on the true sim (re-planning from the filtered latent every step). Its first plan starts from
the scripted min-jerk move (:class:`agents.control.baselines.MinJerkController`); each later plan
warm-starts from the previous one shifted by a step (:func:`shift_plan`), with the planner's
``warm_iters`` iterations and ``warm_std`` sampling std.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from agents.common.contracts import ClothModelLike
from agents.control.baselines import MinJerkController
from agents.control.cem import CEMOptimizer, MPPIOptimizer, default_elites
from agents.control.cem import mppi_weights as mppi_weights  # re-exported: it was defined here
from agents.control.surrogate import LatentLayout, check_task, load_model, pad_actions
from cloth_gym.envs import DEFAULT_MAX_DELTA
from cloth_gym.tasks import DeadlineTransportTask, Task, mean_node_distance
from cloth_gym.utils import as_real_array, check_real

RUNNING_COSTS = ("mesh", "held_edge")
ROLLOUTS = ("exact", "linear")
_FD_LATENT = 1e-4  # forward-difference steps of the linearisation: latent units (× max(1, |x|)) ...
_FD_ACTION = 1e-4  # ... and m per step


def shift_plan(plan: np.ndarray) -> np.ndarray:
    """The warm start for the next control step: ``plan`` [H, E] without its first (executed)
    row, a zero action appended -> [H, E]."""
    plan = np.asarray(plan, dtype=np.float64)
    if plan.ndim != 2 or plan.shape[0] < 1:
        raise ValueError(f"plan must have shape [H >= 1, E], got {plan.shape}")
    return np.concatenate([plan[1:], np.zeros_like(plan[:1])])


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
        warm_iters: iterations of a warm-started plan (``plan(..., warm=True)``, as
            :class:`MPCPolicy` does from its second step on); default ``n_iters``.
        warm_std: initial action std of a warm-started plan, m per step; default ``init_std``.
        rollout: ``"exact"`` (every sample rolled out and decoded by the model) or ``"linear"``
            (the model linearised about the mean sequence, see the module docstring).
        running_cost: ``"mesh"`` (the task's step reward on every decoded mesh) or
            ``"held_edge"`` (the rigid held-edge reward, decoding only the terminal window; see
            the module docstring). Without a deadline in the horizon, ``"held_edge"`` decodes nothing.

    With one elite (``n_elites=1``) the refitted std is 0 (plus the 1e-4 floor): the spread of a
    single sample.
    """

    def __init__(self, model: ClothModelLike | str | Path, task: Task | None = None, horizon: int = 30, n_samples: int = 256,
                 n_elites: int | None = None, n_iters: int = 4, init_std: float = 0.01, momentum: float = 0.1,
                 terminal_weight: float = 1.0, variance_penalty: float = 0.0,
                 max_delta: float = DEFAULT_MAX_DELTA, terminal_steps: int = 1, knot_steps: int = 3,
                 seed: int | None = 0, warm_iters: int | None = None, warm_std: float | None = None,
                 running_cost: str = "mesh", rollout: str = "exact") -> None:
        self.model = load_model(model)
        self.task = check_task(task)
        warm_iters = n_iters if warm_iters is None else warm_iters
        for name, value, low in [("horizon", horizon, 1), ("n_samples", n_samples, 2), ("n_iters", n_iters, 1),
                                 ("knot_steps", knot_steps, 1), ("terminal_steps", terminal_steps, 1),
                                 ("warm_iters", warm_iters, 1)]:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if n_elites is None:
            n_elites = default_elites(n_samples)
        if isinstance(n_elites, bool) or not isinstance(n_elites, (int, np.integer)) or not (1 <= n_elites <= n_samples):
            raise ValueError(f"n_elites must be an integer in [1, n_samples={n_samples}], got {n_elites!r}")
        init_std = check_real(init_std, "init_std", "a finite action std > 0 (m per step)", minimum=0, strict=True)
        warm_std = init_std if warm_std is None else \
            check_real(warm_std, "warm_std", "a finite action std > 0 (m per step)", minimum=0, strict=True)
        max_delta = check_real(max_delta, "max_delta", "a finite action bound > 0 (m per step)", minimum=0, strict=True)
        terminal_weight = check_real(terminal_weight, "terminal_weight", "a finite number >= 0", minimum=0)
        variance_penalty = check_real(variance_penalty, "variance_penalty", "a finite number >= 0", minimum=0)
        momentum = check_real(momentum, "momentum", "a number in [0, 1)", minimum=0)
        if momentum >= 1:
            raise ValueError(f"momentum must be in [0, 1), got {momentum!r}")
        if running_cost not in RUNNING_COSTS:
            raise ValueError(f"running_cost must be one of {RUNNING_COSTS}, got {running_cost!r}")
        if rollout not in ROLLOUTS:
            raise ValueError(f"rollout must be one of {ROLLOUTS}, got {rollout!r}")
        if rollout == "linear" and variance_penalty > 0:
            raise ValueError("rollout='linear' has no predictive variance: use variance_penalty=0")
        self.rollout = rollout
        self.horizon = int(horizon)
        self.warm_iters, self.warm_std, self.running_cost = int(warm_iters), float(warm_std), running_cost
        self.max_delta = float(max_delta)
        self.terminal_weight, self.variance_penalty = float(terminal_weight), float(variance_penalty)
        self.E = int(self.model.control_dim)
        self.terminal_steps = int(terminal_steps)
        self.optimizer: CEMOptimizer = CEMOptimizer(
            n_samples=int(n_samples), n_elites=int(n_elites), n_iters=int(n_iters), init_std=float(init_std),
            momentum=float(momentum), bounds=(-self.max_delta, self.max_delta), knot_steps=int(knot_steps), seed=seed)
        self.rest_mesh = self.model.decode(torch.as_tensor(self.model.x0)[None],
                                           torch.as_tensor(self.model.ee0)[None])[0][0].double()
        self._G: torch.Tensor | None = None  # ∂y/∂ee [D, 3] (rollout="linear")

    # the search settings, read from the optimiser
    @property
    def n_samples(self) -> int:
        """Population per iteration."""
        return self.optimizer.n_samples

    @property
    def n_elites(self) -> int:
        """Elites of the CEM refit."""
        return self.optimizer.n_elites

    @property
    def n_iters(self) -> int:
        """Iterations of a cold plan."""
        return self.optimizer.n_iters

    @property
    def init_std(self) -> float:
        """Sampling std of a cold plan, m per step."""
        return self.optimizer.init_std

    @property
    def momentum(self) -> float:
        """Weight of the previous Gaussian in a refit."""
        return self.optimizer.momentum

    @property
    def knot_steps(self) -> int:
        """Steps between the knots of the sampled perturbations."""
        return self.optimizer.knot_steps

    @property
    def generator(self) -> torch.Generator:
        """The sampling generator (the optimiser's)."""
        return self.optimizer.generator

    def score(self, x: torch.Tensor, ee: torch.Tensor, goal: torch.Tensor, U: torch.Tensor,
              deadline_in_horizon: bool) -> torch.Tensor:
        """Objective [N] of action sequences ``U`` [N, H, E] from latent ``x`` [d], held edge ``ee`` [3]
        towards the goal mesh ``goal`` [D] (higher is better).

        Without a variance penalty the whole batch is one mean-only ``model.rollout`` (no predictive
        variances: 1.5–2× faster); with one, a step loop that reads the latent variance.
        ``running_cost="held_edge"``: see :meth:`_score_held_edge`.
        """
        if self.variance_penalty > 0:
            return self._score_stepwise(x, ee, goal, U, deadline_in_horizon)
        if self.running_cost == "held_edge":
            return self._score_held_edge(x, ee, goal, U, deadline_in_horizon)
        N, H = U.shape[0], U.shape[1]
        meshes = torch.as_tensor(self.model.rollout(U.numpy(), x0=x.expand(N, -1).numpy(), ee0=ee.numpy()).Y)
        return self._mesh_score(meshes, goal, H, deadline_in_horizon)

    def _score_held_edge(self, x: torch.Tensor, ee: torch.Tensor, goal: torch.Tensor, U: torch.Tensor,
                         deadline_in_horizon: bool) -> torch.Tensor:
        """:meth:`score` with the rigid held-edge step reward; the meshes of the terminal window
        (the last ``terminal_steps + 1`` states) come from one latent-only rollout of the first
        steps and one batched rollout (mean-only decode) of the window."""
        N, H = U.shape[0], U.shape[1]
        path = ee + torch.cumsum(pad_actions(U), dim=1)  # [N, H, 3] held edge after each step
        ee_goal = torch.as_tensor(self.model.ee0, dtype=path.dtype) + pad_actions(self._goal_offset(goal))
        total = -(path - ee_goal).norm(dim=-1).sum(dim=1)
        speed_weight = float(getattr(self.task, "speed_weight", 0.0))
        if speed_weight > 0:  # only a DeadlineTransportTask has a speed weight (and a dt)
            dt = cast(DeadlineTransportTask, self.task).dt
            total = total - speed_weight * (pad_actions(U).norm(dim=-1) / dt).sum(dim=1)
        if deadline_in_horizon and self.terminal_weight > 0:
            k = min(self.terminal_steps, H)
            X = self._latent_after(x, U[:, :H - k])  # [N, d] latent at step H − k
            start = path[:, H - k - 1] if H > k else ee.expand(N, -1)
            window = torch.as_tensor(self.model.rollout(U[:, H - k:].numpy(), x0=X.numpy(), ee0=start.numpy()).Y)
            terminal = self._terminal_cost(window[:, 1:], goal, window[:, :-1]).mean(dim=1)
            total = total - self.terminal_weight * terminal
        return total

    def linearize(self, x: torch.Tensor, ee: torch.Tensor, U_bar: torch.Tensor) -> dict[str, torch.Tensor]:
        """The model linearised about the action sequence ``U_bar`` [H, E] from ``x`` [d], ``ee`` [3]:
        ``U_bar``, the held-edge path ``ee_bar`` [H+1, 3], the decoded means ``Y_bar`` [H+1, D] and
        the Jacobians ``A`` [H, d, d], ``B`` [H, d, E], ``C`` [H+1, D, d], ``G`` [D, 3] (forward
        differences; see the module docstring)."""
        inner, d, E, H = self.model.model, int(self.model.latent_dim), self.E, U_bar.shape[0]
        X_bar = torch.as_tensor(np.asarray(inner.rollout(U_bar[None].numpy(), x0=x.numpy(), return_Y=False)[0],
                                           dtype=np.float64)[0])  # [H+1, d]
        hx = _FD_LATENT * X_bar.abs().clamp_min(1.0)  # [H+1, d]
        eye_x, eye_u = torch.eye(d, dtype=torch.float64), torch.eye(E, dtype=torch.float64)
        # one-step rows per t: the base, d latent and E action perturbations
        X_rows = torch.cat([X_bar[:H, None], X_bar[:H, None] + hx[:H, :, None] * eye_x,
                            X_bar[:H, None].expand(H, E, d)], dim=1)  # [H, 1+d+E, d]
        U_rows = torch.cat([U_bar[:, None].expand(H, 1 + d, E), U_bar[:, None] + _FD_ACTION * eye_u], dim=1)
        nxt = torch.as_tensor(np.asarray(inner.rollout(U_rows.reshape(-1, 1, E).numpy(),
                                                        x0=X_rows.reshape(-1, d).numpy(), return_Y=False)[0],
                                         dtype=np.float64)[:, 1]).reshape(H, 1 + d + E, d)
        A = ((nxt[:, 1:1 + d] - nxt[:, :1]) / hx[:H, :, None]).transpose(1, 2)  # [H, d(out), d(in)]
        B = ((nxt[:, 1 + d:] - nxt[:, :1]) / _FD_ACTION).transpose(1, 2)  # [H, d, E]
        ee_bar = torch.cat([ee[None], ee + torch.cumsum(pad_actions(U_bar), dim=0)])  # [H+1, 3]
        dec_rows = torch.cat([X_bar[:, None], X_bar[:, None] + hx[:, :, None] * eye_x], dim=1)  # [H+1, 1+d, d]
        Y = torch.as_tensor(self.model.rollout(np.zeros(((H + 1) * (1 + d), 0, E)), x0=dec_rows.reshape(-1, d).numpy(),
                                               ee0=ee_bar[:, None].expand(H + 1, 1 + d, 3).reshape(-1, 3).numpy()
                                               ).Y[:, 0]).reshape(H + 1, 1 + d, -1)
        C = ((Y[:, 1:] - Y[:, :1]) / hx[:, :, None]).transpose(1, 2)  # [H+1, D, d]
        if self._G is None:
            x0 = np.repeat(np.asarray(self.model.x0)[None], 4, axis=0)
            ee_g = np.asarray(self.model.ee0)[None] + np.concatenate([np.zeros((1, 3)), np.eye(3)])
            Yg = torch.as_tensor(self.model.rollout(np.zeros((4, 0, E)), x0=x0, ee0=ee_g).Y[:, 0])
            self._G = (Yg[1:] - Yg[:1]).T  # [D, 3], exact: the decode is affine in ee (1 m steps)
        return {"U_bar": U_bar, "ee_bar": ee_bar, "Y_bar": Y[:, 0], "A": A, "B": B, "C": C, "G": self._G}

    def score_linear(self, lin: dict[str, torch.Tensor], goal: torch.Tensor, U: torch.Tensor,
                     deadline_in_horizon: bool) -> torch.Tensor:
        """:meth:`score` of ``U`` [N, H, E] on the linearised model ``lin`` (:meth:`linearize`)."""
        N, H = U.shape[0], U.shape[1]
        f32 = torch.float32  # the samples in float32: score differences ≫ its rounding, 2× faster norms
        A, B, C, G = (lin[k].to(f32) for k in ("A", "B", "C", "G"))
        dU = (U - lin["U_bar"]).to(f32)
        dx = torch.zeros(N, int(self.model.latent_dim), dtype=f32)
        dX = [dx]
        for t in range(H):
            dx = dx @ A[t].T + dU[:, t] @ B[t].T
            dX.append(dx)
        dX_t = torch.stack(dX, dim=1)  # [N, H+1, d]
        dee = torch.cat([torch.zeros(N, 1, 3, dtype=f32), torch.cumsum(pad_actions(dU), dim=1)], dim=1)
        meshes = lin["Y_bar"].to(f32) + torch.einsum("thd,ntd->nth", C, dX_t) + dee @ G.T  # [N, H+1, D]
        return self._mesh_score(meshes, goal.to(f32), H, deadline_in_horizon).double()

    def _mesh_score(self, meshes: torch.Tensor, goal: torch.Tensor, H: int, deadline_in_horizon: bool) -> torch.Tensor:
        """Objective [N] of decoded trajectories ``meshes`` [N, H+1, D] (module docstring)."""
        total = self.task.step_reward(meshes[:, 1:], goal, meshes[:, :-1]).sum(dim=1)
        if deadline_in_horizon and self.terminal_weight > 0:
            k = min(self.terminal_steps, H)
            terminal = self._terminal_cost(meshes[:, H + 1 - k:], goal, meshes[:, H - k:H]).mean(dim=1)
            total = total - self.terminal_weight * terminal
        return total

    def _latent_after(self, x: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        """Mean latent [N, d] after the controls ``U`` [N, T, E] from ``x`` [d] (mean propagation,
        no decode: the inner model's ``rollout(..., return_Y=False)``)."""
        N, T = U.shape[0], U.shape[1]
        if T == 0:
            return x.expand(N, -1)
        X, _ = self.model.model.rollout(U.numpy(), x0=x.numpy(), return_Y=False)
        return torch.as_tensor(np.asarray(X, dtype=np.float64)[:, -1])

    def _goal_offset(self, goal: torch.Tensor) -> torch.Tensor:
        """The (ΔY, ΔZ) offset [2] (m) of the goal mesh from the planner's rest mesh."""
        return (goal - self.rest_mesh).reshape(-1, 3).mean(dim=0)[1:]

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
             init: np.ndarray | None = None, warm: bool = False) -> np.ndarray:
        """Best action sequence [H, E] (m) found from state (``x`` [d], ``ee`` [3] m) for the goal
        offset [2] (m); ``steps_left`` caps the horizon and places the deadline (None: no deadline
        in view). ``init`` [≤ H, E]: initial mean (zeros beyond its rows); ``warm``: ``init`` is the
        previous plan shifted (:func:`shift_plan`), so plan with ``warm_iters`` iterations from
        ``warm_std``. ValueError for non-finite inputs (named)."""
        x_t = torch.as_tensor(as_real_array(x, "x", f"a finite latent state [{self.model.latent_dim}]"))
        ee_t = torch.as_tensor(as_real_array(ee, "ee", "a finite held-edge position [3] (m)"))
        offset = torch.as_tensor(as_real_array(goal_offset, "goal_offset", "a finite (ΔY, ΔZ) goal offset [2] (m)"))
        if x_t.shape != (self.model.latent_dim,) or ee_t.shape != (3,) or offset.shape != (2,):
            raise ValueError(f"x, ee and goal_offset must have shapes [{self.model.latent_dim}], [3] and [2], "
                             f"got {list(x_t.shape)}, {list(ee_t.shape)} and {list(offset.shape)}")
        with torch.inference_mode():
            return self._plan(x_t, ee_t, offset, steps_left, init, warm)

    def _plan(self, x_t: torch.Tensor, ee_t: torch.Tensor, offset: torch.Tensor, steps_left: int | None,
              init: np.ndarray | None, warm: bool) -> np.ndarray:
        goal = self.task.goal_mesh(self.rest_mesh, offset)
        H = self.horizon if steps_left is None else max(1, min(self.horizon, int(steps_left)))
        deadline = steps_left is not None and int(steps_left) <= self.horizon
        mu = torch.zeros(H, self.E, dtype=torch.float64)
        if init is not None and len(init):
            init_t = torch.as_tensor(as_real_array(init, "init", "a finite action sequence [H, E] (m)"))[:H]
            mu[: init_t.shape[0]] = init_t

        def cost(U: torch.Tensor) -> torch.Tensor:
            """−score [N] of the population ``U`` [N, H, E] (row 0: the optimiser's current mean)."""
            if self.rollout == "linear":
                return -self.score_linear(self.linearize(x_t, ee_t, U[0]), goal, U, deadline)
            return -self.score(x_t, ee_t, goal, U, deadline)

        best_U = self.optimizer.optimize(cost, mu, n_iters=self.warm_iters if warm else self.n_iters,
                                         init_std=self.warm_std if warm else self.init_std)
        return best_U.numpy()

    def _update(self, U: torch.Tensor, scores: torch.Tensor, mu: torch.Tensor, std: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """The optimiser's refit of the sampling Gaussian (mean [H, E], std [H, E]) to ``U`` [N, H, E]
        by ``scores`` [N] (higher is better; :meth:`agents.control.cem.CEMOptimizer.update`)."""
        return self.optimizer.update(U, scores, mu, std)


class MPPIPlanner(CEMPlanner):
    """:class:`CEMPlanner` with the MPPI update: each iteration's new mean is the
    :func:`mppi_weights`-weighted mean of the samples (blended with ``momentum``); the sampling
    std stays ``init_std`` (``warm_std`` when warm). ``n_elites`` is unused.

    Args:
        temperature: softmax temperature, in score units (the score is a sum of step rewards,
            m); smaller concentrates the weight on the best samples. Other arguments: as
            :class:`CEMPlanner`.
    """

    def __init__(self, model: ClothModelLike | str | Path, task: Task | None = None, temperature: float = 0.05, **kwargs: Any) -> None:
        super().__init__(model, task, **kwargs)
        self.temperature = check_real(temperature, "temperature", "a finite temperature > 0 (score units)",
                                      minimum=0, strict=True)
        self.optimizer = MPPIOptimizer(temperature=self.temperature, **self.optimizer.settings())


class MPCPolicy:
    """Re-plan every step with a :class:`CEMPlanner` (or :class:`MPPIPlanner`) from a latent
    observation; execute the first action.

    ``policy(obs)`` reads the latent x, the held edge ee, the goal offset and, for the deadline task,
    the fraction of the episode left from the observation (:class:`~agents.control.surrogate.LatentLayout`:
    ``obs[:d]``, ``obs[d:d+3]``, ``obs[d+3:d+5]``, ``obs[d+5]``); it returns the action
    [E] float32 (m). ValueError for an observation of the wrong length or with NaN / inf.
    :meth:`reset` forgets the warm start (called by :func:`agents.loop.rollouts.run_episodes` at each
    episode start).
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
        layout = LatentLayout.of(self.d, self.planner.task)
        n_obs = layout.size
        obs = as_real_array(obs, "obs", f"a finite latent observation [{n_obs}]")
        if obs.shape != (n_obs,):
            raise ValueError(f"obs must have shape [{n_obs}] (x, ee, goal features), got {obs.shape}")
        x, ee, offset = obs[layout.x], obs[layout.ee], obs[layout.goal_offset]
        steps_left = None
        if isinstance(self.planner.task, DeadlineTransportTask):
            steps_left = max(1, int(round(obs[layout.time_left] * self.episode_steps)))
        warm = self._previous is not None
        if self._previous is not None:  # warm
            init = shift_plan(self._previous)
        elif self.init_move_fraction is not None:  # first plan: start CEM from the scripted min-jerk move
            steps = steps_left or self.planner.horizon
            init = MinJerkController(steps, self.init_move_fraction, self.planner.max_delta).plan(
                offset - (ee[1:] - np.asarray(self.planner.model.ee0)[1:]))
            if self.planner.E == 3:
                init = np.concatenate([np.zeros((len(init), 1)), init], axis=1)
        else:
            init = None
        plan = self.planner.plan(x, ee, offset, steps_left, init=init, warm=warm)
        self._previous = plan
        return plan[0].astype(np.float32)
