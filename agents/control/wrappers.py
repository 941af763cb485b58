"""Wrappers that let one policy run on the surrogate and on the true cloth env unchanged.

- :class:`LatentObservationWrapper`: the true env (``ClothTransport-v0`` or
  ``ClothDeadlineTransport-v1``) seen through the latent observation layout of
  :class:`agents.control.surrogate.CGPDMSurrogateEnv`, ``[x (d) | ee (3) | goal features (k)]`` float32.
  x is *filtered*: at reset the model's initial latent is the prior; after each action the
  previous estimate is pushed through the model's dynamics, ``(x_prior, v) = dynamics(x, u)``,
  and the observed mesh is encoded with that prior: a MAP filter, not a fresh search per step.
  ``info["latent_reconstruction_error"]`` is the mean node distance (m) between the observed
  mesh and ``decode(x, ee)``.

  Two filters minimise the same kind of MAP objective

      J(x) = ½ Σ_j (y_j − μ_j(x))² / s_j  +  ½ Σ_i (x_i − x_prior,i)² / v_i

  (``μ``: the decoder mean, world frame, m; ``s``: the observation variance per mesh
  coordinate, m²; ``v``: the prior variance, latent units²):

  * ``filter="gauss_newton"`` (default, :func:`gauss_newton_encode`): a few Gauss–Newton
    steps from the prior mean, with the decoder mean's Jacobian by forward differences in one
    batched mean-only decode of ``d + 1`` rows per step, ``s`` the decoder's predictive variance
    at the model's initial latent (:func:`observation_weights`; coordinates the decoder pins,
    e.g. the held nodes, have ``s = 0`` and no weight), and a step-halving safeguard so that
    ``J`` never increases. Public ``ClothModel`` methods only (``rollout``, ``decode``,
    ``dynamics``), so it works for any inner model; ``gn_steps + 1`` decodes per control step.
  * ``filter="bfgs"``: the model's own ``encode`` (BFGS from several warm starts, ``s`` the
    model's noise variance), ``encode_kwargs`` passed on (default ``{"max_iter": 10}``).
- :class:`NormalizeAction`: actions in [−1, 1] ↔ meters (``a · max_delta``), for SB3, on either env.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, SupportsFloat, cast

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from agents.common.contracts import ClothModelLike
from agents.control.surrogate import check_task, latent_observation_space, load_model
from cloth_gym.tasks import mean_node_distance
from cloth_gym.utils import as_real_array

FILTERS = ("gauss_newton", "bfgs")
_FD_STEP = 1e-6  # forward-difference step of the decoder Jacobian, × max(1, |x_i|) latent units
_MAX_HALVINGS = 8  # step halvings per Gauss-Newton step before the step is dropped


def mesh_of(obs: Any, D: int | None) -> np.ndarray:
    """The flat mesh [D] from a true env's observation (Dict ``observation`` or the first D entries;
    ``D=None``: the whole flat observation)."""
    if isinstance(obs, dict):
        return np.asarray(obs["observation"], dtype=np.float64)
    return np.asarray(obs, dtype=np.float64)[:D]


class LatentObservationWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Latent observations for a true cloth env (see the module docstring).

    Args:
        env: a ``ClothTransportEnv`` / ``ClothDeadlineTransportEnv`` (possibly wrapped, e.g. by ``gym.make``).
        model: fitted :class:`agents.ClothModel` (or a path); same control dimension as the env.
        min_prior_var: lower bound of the dynamics prior's variance (latent units²) so that the
            filter keeps following the observations when the model is over-confident.
        filter: ``"gauss_newton"`` (default) or ``"bfgs"`` (see the module docstring).
        gn_steps: Gauss–Newton steps per observation (``filter="gauss_newton"``), ≥ 1.
        encode_kwargs: extra arguments of ``model.encode`` (``filter="bfgs"`` only); default
            ``{"max_iter": 10}``: warm-started from the dynamics prior, 10 BFGS iterations give the
            same reconstruction error as 100.

    Raises (at construction):
        TypeError: the env has no task (``env.unwrapped.task``), or the model is not fitted.
        ValueError: the model's mesh dimension ``D`` or control dimension ``E`` differ from the
            env's, or a bad argument.
    """

    def __init__(self, env: gym.Env, model: ClothModelLike | str | Path, min_prior_var: float = 1e-4,
                 encode_kwargs: dict[str, Any] | None = None, filter: str = "gauss_newton",
                 gn_steps: int = 1) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, model=model, min_prior_var=min_prior_var,
                                                 encode_kwargs=encode_kwargs, filter=filter, gn_steps=gn_steps)
        gym.Wrapper.__init__(self, env)
        self.model = load_model(model)
        base: Any = env.unwrapped  # a true cloth task env, read duck-typed (task, mesh_space, episode_steps)
        task = getattr(base, "task", None)
        if task is None:
            raise TypeError(f"LatentObservationWrapper needs a task env (ClothTransport-v0 or "
                            f"ClothDeadlineTransport-v1); {type(base).__name__} has no task")
        self.task = check_task(task)
        E = int(self.model.control_dim)
        if env.action_space.shape != (E,):
            raise ValueError(f"env actions {env.action_space.shape} do not match the model's control dimension {E}")
        self.D = int(self.model.observation_dim)
        mesh_space = getattr(base, "mesh_space", None)
        if mesh_space is None or tuple(mesh_space.shape) != (self.D,):
            shape = None if mesh_space is None else tuple(mesh_space.shape)
            raise ValueError(f"the model's meshes have D = {self.D} coordinates; the env's mesh space is {shape}")
        if not (np.isfinite(min_prior_var) and min_prior_var > 0):
            raise ValueError(f"min_prior_var must be a finite variance > 0, got {min_prior_var!r}")
        if filter not in FILTERS:
            raise ValueError(f"filter must be one of {FILTERS}, got {filter!r}")
        if isinstance(gn_steps, bool) or not isinstance(gn_steps, (int, np.integer)) or gn_steps < 1:
            raise ValueError(f"gn_steps must be an integer >= 1, got {gn_steps!r}")
        self.min_prior_var = float(min_prior_var)
        self.filter, self.gn_steps = filter, int(gn_steps)
        self.encode_kwargs = {"max_iter": 10, **(encode_kwargs or {})}
        self.max_delta = float(cast(spaces.Box, env.action_space).high[0])  # the true envs' actions are a Box
        self.episode_steps = int(base.episode_steps)
        self.observation_space = latent_observation_space(
            self.model.latent_dim, self.task, np.asarray(self.model.ee0), E, self.max_delta, self.episode_steps)
        self.x = np.asarray(self.model.x0, dtype=np.float64)
        self.ee = np.asarray(self.model.ee0, dtype=np.float64)
        self.weights = observation_weights(self.model) if filter == "gauss_newton" else None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        x0 = np.asarray(self.model.x0, dtype=np.float64)[None]
        return self._filter(obs, info, x0, np.full_like(x0, self.min_prior_var))

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        u = np.clip(np.asarray(action, dtype=np.float64), -self.max_delta, self.max_delta)
        obs, reward, terminated, truncated, info = self.env.step(action)
        mean, prior_var = dynamics_prior(self.model, self.x, u, self.min_prior_var)
        latent, info = self._filter(obs, info, mean, prior_var)
        return latent, reward, terminated, truncated, info

    def _filter(self, obs: Any, info: dict[str, Any], x_prior: np.ndarray, prior_var: np.ndarray
                ) -> tuple[np.ndarray, dict[str, Any]]:
        mesh = mesh_of(obs, self.D)
        self.ee = np.asarray(info["ee_position"], dtype=np.float64)
        if self.filter == "gauss_newton":
            assert self.weights is not None  # computed in __init__ for this filter
            self.x, decoded = gauss_newton_encode(self.model, mesh, self.ee, x_prior[0], prior_var[0],
                                                  self.weights, self.gn_steps)
        else:
            x = self.model.encode(mesh[None], ee=self.ee[None], x_prior=x_prior, prior_var=prior_var,
                                  **self.encode_kwargs)
            self.x = x.detach().double().numpy()[0]
            decoded = self.model.decode(torch.as_tensor(self.x[None]), self.ee[None])[0].double().numpy()[0]
        info = dict(info)
        info["latent_reconstruction_error"] = float(mean_node_distance(decoded, mesh))
        info["mesh"] = mesh.astype(np.float32)
        return self.observation(), info

    def observation(self) -> np.ndarray:
        """The current latent observation [d + 3 + k] float32."""
        base: Any = self.env.unwrapped  # the true cloth task env (elapsed_steps, goal_offset)
        steps_left = self.episode_steps - base.elapsed_steps
        goal = self.task.goal_features(np.asarray(base.goal_offset, dtype=np.float64), float(steps_left))
        obs = np.concatenate([self.x, self.ee, goal]).astype(np.float32)
        return obs


class NormalizeAction(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Actions in ``Box(−1, 1)`` mapped to the wrapped env's symmetric box in meters (``a · max_delta``).

    Out-of-range actions are clipped to [−1, 1] first (as the envs clip meters).
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ActionWrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, spaces.Box) or not np.allclose(space.low, -space.high):
            raise TypeError(f"NormalizeAction needs a symmetric Box action space, got {space}")
        self.scale = np.asarray(space.high, dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=space.shape, dtype=np.float32)

    def action(self, action: Any) -> np.ndarray:
        """``action`` [E] in [−1, 1] -> meters [E] float32; ValueError for non-real (complex, string,
        boolean, NaN) actions or the wrong shape."""
        a = as_real_array(action, "action", f"a real array of shape {self.action_space.shape} in [-1, 1]")
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        return (np.clip(a, -1.0, 1.0) * self.scale).astype(np.float32)

    def reverse_action(self, action: Any) -> np.ndarray:
        return (np.asarray(action, dtype=np.float64) / self.scale).astype(np.float32)


def dynamics_prior(model: ClothModelLike, x: np.ndarray, u: np.ndarray, min_prior_var: float) -> tuple[np.ndarray, np.ndarray]:
    """The filter's prior after control ``u`` [E] (m) from latent ``x`` [d]: the dynamics' mean [1, d]
    and its variance floored at ``min_prior_var`` [1, d] (latent units²)."""
    mean, var = model.dynamics(torch.as_tensor(x[None]), torch.as_tensor(u.reshape(1, -1)))
    return mean.double().numpy(), np.maximum(var.double().numpy(), min_prior_var)


def filter_latents(model: ClothModelLike | str | Path, Y: Any, U: Any, min_prior_var: float = 1e-4, gn_steps: int = 1) -> np.ndarray:
    """The latents [T+1, d] that :class:`LatentObservationWrapper` (``filter="gauss_newton"``) would have
    shown along a recorded episode: world-frame meshes ``Y`` [T+1, D] (m) and the applied controls
    ``U`` [T, E] (m), the layout of :class:`agents.loop.rollouts.EpisodeBatch`. The held edge of each
    mesh is the mean of its held nodes (:meth:`agents.ClothModel.held_edge_of`), where the live
    filter reads the env's ``ee_position`` (they agree to ~1e-7 m)."""
    model = load_model(model)
    Y = as_real_array(Y, "Y", "a finite [T+1, D] array of meshes (m)")
    U = as_real_array(U, "U", "a finite [T, E] array of controls (m)")
    D, E = int(model.observation_dim), int(model.control_dim)
    if Y.ndim != 2 or Y.shape[1] != D or U.ndim != 2 or U.shape != (Y.shape[0] - 1, E):
        raise ValueError(f"Y must be [T+1, {D}] and U [T, {E}] with the same T, got {Y.shape} and {U.shape}")
    weights = observation_weights(model)
    ee = model.held_edge_of(Y)
    x_prior = np.asarray(model.x0, dtype=np.float64)[None]
    prior_var = np.full_like(x_prior, min_prior_var)
    X = np.empty((Y.shape[0], int(model.latent_dim)))
    for t in range(Y.shape[0]):
        if t > 0:
            x_prior, prior_var = dynamics_prior(model, X[t - 1], U[t - 1], min_prior_var)
        X[t], _ = gauss_newton_encode(model, Y[t], ee[t], x_prior[0], prior_var[0], weights, gn_steps)
    return X


def decode_means(model: ClothModelLike, X: np.ndarray, ee: np.ndarray) -> np.ndarray:
    """Decoder means [B, D] (world frame, m) of latents ``X`` [B, d] with held edges ``ee`` [B, 3]:
    ``model.rollout`` of zero steps from ``X``, which decodes the mean only (``model.decode`` also
    computes the predictive variance, an O(N²) solve per row)."""
    E = int(model.control_dim)
    return model.rollout(np.zeros((X.shape[0], 0, E)), x0=X, ee0=ee).Y[:, 0]


def observation_weights(model: ClothModelLike) -> np.ndarray:
    """[D] inverse observation variances 1/s (1/m²) of the Gauss-Newton filter: the decoder's
    predictive variance at the model's initial latent ``x0`` (a training latent, so about the
    latent map's noise variance, per coordinate); coordinates the decoder pins (variance 0, e.g.
    the held nodes) get weight 0."""
    _, var = model.decode(torch.as_tensor(np.asarray(model.x0, dtype=np.float64)[None]),
                          np.asarray(model.ee0, dtype=np.float64)[None])
    var = var.double().numpy()[0]
    weights = np.zeros_like(var)
    positive = var > 0
    weights[positive] = 1.0 / var[positive]
    return weights


def gauss_newton_encode(model: ClothModelLike, mesh: np.ndarray, ee: np.ndarray, x_prior: np.ndarray, prior_var: np.ndarray,
                        weights: np.ndarray, steps: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """MAP latent of one observed world-frame mesh by Gauss–Newton from the prior mean on

        J(x) = ½ Σ_j w_j (y_j − μ_j(x))²  +  ½ Σ_i (x_i − x_prior,i)² / v_i.

    Args:
        model: fitted :class:`agents.ClothModel` (only ``rollout`` is called, see :func:`decode_means`).
        mesh: [D] observed mesh ``y`` (m). ee: [3] held edge (m).
        x_prior: [d] prior mean; prior_var: [d] prior variance ``v`` (> 0), latent units².
        weights: [D] inverse observation variances ``w`` (1/m², e.g. :func:`observation_weights`).
        steps: Gauss–Newton steps. Each step decodes ``d + 1`` rows in one batch (the decoder
            mean's Jacobian by forward differences) and takes the full step unless it increases
            ``J``, then halves it (one decode per halving); the last step decodes one row only.

    Returns:
        ``(x [d], decoded [D])``: the latent (float64) and the decoder mean at it (m).
    """
    x = np.array(x_prior, dtype=np.float64)
    v = np.asarray(prior_var, dtype=np.float64)
    d = x.shape[0]
    ee_rows = np.repeat(np.asarray(ee, dtype=np.float64)[None], d + 1, axis=0)

    def evaluate(point: np.ndarray, with_jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """(decoder mean [D], its Jacobian [D, d] or None) at ``point``."""
        if not with_jacobian:
            return decode_means(model, point[None], ee_rows[:1])[0], None
        h = _FD_STEP * np.maximum(1.0, np.abs(point))
        mean = decode_means(model, np.concatenate([point[None], point[None] + np.diag(h)]), ee_rows)
        return mean[0], (mean[1:] - mean[0]).T / h

    def objective(point: np.ndarray, mean: np.ndarray) -> float:
        r = mesh - mean
        return 0.5 * float(np.sum(weights * r * r)) + 0.5 * float(np.sum((point - x_prior) ** 2 / v))

    mu, J = evaluate(x, True)
    f = objective(x, mu)
    for k in range(steps):
        if J is None:  # only the last step's decode has no Jacobian
            break
        JW = J.T * weights  # [d, D]
        try:
            dx = np.linalg.solve(JW @ J + np.diag(1.0 / v), JW @ (mesh - mu) - (x - x_prior) / v)
        except np.linalg.LinAlgError:
            break
        for _ in range(_MAX_HALVINGS):
            trial = x + dx
            mu_t, J_t = evaluate(trial, k < steps - 1)
            f_t = objective(trial, mu_t)
            if np.isfinite(f_t) and f_t <= f:
                x, mu, J, f = trial, mu_t, J_t, f_t
                break
            dx = dx * 0.5
        else:
            break
    return x, mu
