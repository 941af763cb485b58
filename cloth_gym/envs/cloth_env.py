"""Gymnasium environments around :class:`cloth_gym.sim.ClothSim`.

Action: ``Box(-max_delta, max_delta, (E,), float32)``, the displacement of the held edge
(both end-effectors together) over one control period, meters: (ΔY, ΔZ) for
``action_dims="yz"`` (E = 2, ΔX = 0) or (ΔX, ΔY, ΔZ) for ``"xyz"`` (E = 3). Out-of-range
components are clipped to ±max_delta; a wrong shape or a non-finite value raises ValueError.

Observation: the 64 node positions, node-major flat (x, y, z of node 0, then node 1, ...),
D = 192, meters, float32. Node k is row ``k // 8`` from the free (bottom) edge, column
``k % 8`` along +X; Z is up.

Episodes last ``episode_steps`` control steps (default 100 = 5 s at 20 Hz) and then end with
``truncated=True``; the env counts steps itself, so no ``TimeLimit`` wrapper is registered
(``gym.make(..., max_episode_steps=n)`` would add an *outer* limit the env does not know
about: set the length with ``episode_steps=n`` instead). If the cloth goes numerically
unstable the episode is truncated early with ``info["sim_unstable"] = True``; the observation
then holds the last finite mesh, clipped into the observation box, never NaN.

``info`` on every reset/step: ``ee_position`` [3] float32 (midpoint of the held edge, m),
``time`` (s since reset), ``sim_unstable`` (bool), ``unstable_reason`` (str naming what failed:
non-finite nodes, a node too far from the hands, a slipped corner, or the mesh leaving the
observation box; ``None`` while sound).

Copying: ``copy.deepcopy(env)`` and ``pickle`` give an independent env in the same state
(its own PyBullet client; the same episode, step count, goal and random-generator state):
the copy is rebuilt from the constructor arguments and the actions applied since the last
reset are replayed, which reproduces the cloth bit for bit (PyBullet is deterministic).
The original is never touched. If the simulator was driven behind the env's back (through
``env.sim`` directly) the state cannot be reproduced and copying raises TypeError.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cloth_gym.sim import ClothConfig, ClothSim
from cloth_gym.tasks import DeadlineTransportTask, TransportTask
from cloth_gym.utils import as_real_array, check_int, check_real

DEFAULT_EPISODE_STEPS = 100  # control steps: 5 s at 20 Hz, the paper's trajectory length
DEFAULT_MAX_DELTA = 0.1  # m per control step, the released data's scale
MAX_ACTION_BOUND = 100.0
"""Largest ``max_delta`` (m per control step): far beyond any robot (a tenth of it already tears the
cloth from the hands), small enough that the float32 spaces built from it stay finite."""
ACTION_DIMS = {"yz": (1, 2), "xyz": (0, 1, 2)}  # which of (X, Y, Z) an action moves


class ResetNeededError(gym.error.ResetNeeded, RuntimeError):
    """``step`` called before ``reset`` or after the episode ended."""


class ClothEnv(gym.Env):
    """Common machinery: one :class:`ClothSim`, action checking, episode bookkeeping, rendering.

    Args:
        config: cloth and physics parameters; None for the defaults.
        episode_steps: control steps per episode (truncation after the last one).
        action_dims: ``"yz"`` -> actions (ΔY, ΔZ); ``"xyz"`` -> (ΔX, ΔY, ΔZ).
        max_delta: bound of each action component, m per control step (larger values are clipped).
        render_mode: None or ``"rgb_array"`` (offscreen TinyRenderer frame from ``render()``).
        render_size: (width, height) of rendered frames, pixels.

    Subclasses define the observation space and the task through the ``_task_*`` hooks.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    supported_options: frozenset[str] = frozenset()
    _init_args: tuple[tuple[Any, ...], dict[str, Any]]  # set by __new__

    def __new__(cls, *args: Any, **kwargs: Any) -> ClothEnv:
        # Record the constructor arguments (of any subclass): copies and unpickled envs are
        # rebuilt from them with a fresh simulator (see __setstate__).
        env = super().__new__(cls)
        env._init_args = (args, dict(kwargs))
        return env

    def __init__(
        self,
        config: ClothConfig | None = None,
        episode_steps: int = DEFAULT_EPISODE_STEPS,
        action_dims: str = "yz",
        max_delta: float = DEFAULT_MAX_DELTA,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (320, 240),
    ) -> None:
        _check_init_args(config, episode_steps, action_dims, max_delta, render_mode, render_size)
        self.episode_steps = int(episode_steps)
        self.action_dims = action_dims
        self.max_delta = float(max_delta)
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.sim = self._make_sim(config)
        self.config = self.sim.config
        self.metadata = {**type(self).metadata, "render_fps": self.config.control_hz}
        self._moved_axes = ACTION_DIMS[action_dims]
        self.action_space = spaces.Box(
            -self.max_delta, self.max_delta, shape=(len(self._moved_axes),), dtype=np.float32
        )
        self._mesh_low, self._mesh_high = self._mesh_bounds(self._extra_travel())
        self.mesh_space = spaces.Box(
            self._mesh_low.astype(np.float32), self._mesh_high.astype(np.float32), dtype=np.float32
        )
        self._steps = 0
        self._episode_over = True
        self._sim_deltas: list[np.ndarray] = []  # (ΔX, ΔY, ΔZ) applied to the sim since its reset

    def _make_sim(self, config: ClothConfig | None) -> ClothSim:
        """The simulator this env drives (a subclass's world, e.g. with a table, is built here, once)."""
        return ClothSim(config)

    # ----------------------------------------------------------------- Gym API
    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Cloth back at rest, held edge at ``config.initial_ee_position``, time 0.

        ``seed``: None or an integer >= 0; ``options``: None or a mapping of the names in
        ``supported_options``. Bad values raise ValueError/TypeError naming them.
        """
        if seed is not None:
            seed = check_int(seed, "seed", minimum=0, expected="None or an integer >= 0")
        options = self._check_options(options)
        super().reset(seed=seed)
        self.sim.reset()
        self._sim_deltas = []
        self._steps = 0
        self._episode_over = False
        self._task_reset(options)
        mesh, _ = self._observe_mesh()
        return self._task_observation(mesh), self._info(mesh, unstable=False, final=False)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Move the held edge by the (clipped) ``action`` over one control period."""
        if self._episode_over:
            raise ResetNeededError(
                "call reset() before step(): the episode has not started or has ended (truncated)"
            )
        delta = self._action_to_delta(action)
        self.sim.step(delta)
        self._sim_deltas.append(delta)
        self._steps += 1
        mesh, escaped = self._observe_mesh()
        unstable = bool(self.sim.unstable or escaped)
        truncated = unstable or self._steps >= self.episode_steps
        self._episode_over = truncated
        reward = self._task_reward(mesh)
        info = self._info(mesh, unstable=unstable, final=truncated)
        return self._task_observation(mesh), reward, False, truncated, info

    def render(self) -> np.ndarray | None:
        """RGB frame uint8 [H, W, 3] for ``render_mode="rgb_array"``; None without a render mode."""
        if self.render_mode is None:
            return None
        width, height = self.render_size
        return self.sim.render(width=width, height=height)

    def close(self) -> None:
        """Free the physics client; idempotent."""
        self.sim.close()
        super().close()

    # ----------------------------------------------------------------- helpers
    @property
    def dt(self) -> float:
        """Control period, s."""
        return 1.0 / self.config.control_hz

    @property
    def elapsed_steps(self) -> int:
        """Control steps taken in the current episode."""
        return self._steps

    def _action_to_delta(self, action: Any) -> np.ndarray:
        """Validated, clipped action [E] -> (ΔX, ΔY, ΔZ) [3] float64, meters."""
        form = f"{len(self._moved_axes)} real numbers ({', '.join('Δ' + a.upper() for a in self.action_dims)}) in m"
        arr = as_real_array(action, "action", form, finite=False)
        if arr.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape} ({form}), got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"action must be finite ({form}), got {arr.tolist()}")
        delta = np.zeros(3)
        delta[list(self._moved_axes)] = np.clip(arr, -self.max_delta, self.max_delta)
        return delta

    def _observe_mesh(self) -> tuple[np.ndarray, bool]:
        """(flat mesh [3N] float32 clipped into the observation box, whether clipping was needed)."""
        mesh = self.sim.mesh.reshape(-1)
        finite = bool(np.all(np.isfinite(mesh)))
        clipped = np.clip(np.nan_to_num(mesh), self._mesh_low, self._mesh_high)
        escaped = not finite or bool(np.any(clipped != mesh))
        return clipped.astype(np.float32), escaped

    def _mesh_bounds(self, extra_travel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-coordinate bounds [3N] float64 (exactly float32-representable) of any sane mesh.

        The hands travel at most ``episode_steps * max_delta`` per moved axis; a node farther than
        ``config.instability_distance`` side lengths from them makes the sim unstable, so a stable
        mesh always lies inside. ``extra_travel`` [3] widens the box (e.g. goal offsets).
        """
        travel = np.zeros(3)
        travel[list(self._moved_axes)] = self.episode_steps * self.max_delta
        reach = self.config.instability_distance * self.config.side_length
        half = np.maximum(travel, extra_travel) + reach
        centre = np.asarray(self.config.initial_ee_position, dtype=np.float64)
        n_nodes = self.sim.n_nodes
        low = np.tile(centre - half, n_nodes).astype(np.float32).astype(np.float64)
        high = np.tile(centre + half, n_nodes).astype(np.float32).astype(np.float64)
        return low, high

    def _check_options(self, options: Mapping[str, Any] | None) -> dict[str, Any]:
        if options is None:
            return {}
        if not isinstance(options, Mapping):
            raise TypeError(f"options must be a mapping or None, got {type(options).__name__}")
        unknown = sorted(set(options) - self.supported_options, key=repr)
        if unknown:
            supported = sorted(self.supported_options) or "none"
            raise ValueError(f"unknown reset option(s) {unknown}; supported options: {supported}")
        return dict(options)

    def _info(self, mesh: np.ndarray, unstable: bool, final: bool) -> dict[str, Any]:
        info = {
            "ee_position": self.sim.ee_position.astype(np.float32),
            "time": float(self.sim.time),
            "sim_unstable": unstable,
            "unstable_reason": self._unstable_reason(unstable),
        }
        info.update(self._task_info(mesh, unstable=unstable, final=final))
        return info

    def _unstable_reason(self, unstable: bool) -> str | None:
        if not unstable:
            return None
        return self.sim.unstable_reason or "a node left the observation box"

    # ----------------------------------------------------------------- copy / pickle
    def __getstate__(self) -> dict[str, Any]:
        """Everything but the simulator, plus a fingerprint of its state to check the replay."""
        state = {key: value for key, value in self.__dict__.items() if key != "sim"}
        sim = self.sim
        state["_sim_fingerprint"] = None if sim.closed else (sim.mesh, sim.ee_position, sim.time, sim.unstable)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild from the constructor arguments with a fresh simulator, then replay the episode."""
        state = dict(state)
        fingerprint = state.pop("_sim_fingerprint")
        args, kwargs = state["_init_args"]
        type(self).__init__(self, *args, **kwargs)
        self.__dict__.update(state)
        try:
            if fingerprint is None:
                self.sim.close()  # a copy of a closed env is closed
            else:
                self._replay_sim(fingerprint)
        except BaseException:
            self.sim.close()
            raise

    def _replay_sim(self, fingerprint: tuple[np.ndarray, np.ndarray, float, bool]) -> None:
        """Reset the fresh sim and re-apply the logged deltas; TypeError if the state differs."""
        self.sim.reset()
        for delta in self._sim_deltas:
            if self.sim.unstable:
                break
            self.sim.step(delta)
        mesh, ee, time, unstable = fingerprint
        same = (
            np.array_equal(self.sim.mesh, mesh) and np.array_equal(self.sim.ee_position, ee)
            and self.sim.time == time and self.sim.unstable == unstable
        )
        if not same:
            raise TypeError(
                f"cannot copy or unpickle this {type(self).__name__}: its simulator was changed outside "
                "the env (env.sim stepped or reset directly), so its state cannot be rebuilt; "
                "call env.reset() first"
            )

    # ----------------------------------------------------------------- task hooks
    def _extra_travel(self) -> np.ndarray:
        """[3] extra half-width (m) of the observation box beyond the hands' reach."""
        return np.zeros(3)

    def _task_reset(self, options: dict[str, Any]) -> None:
        """Set up the task at reset (``options`` already checked against ``supported_options``)."""

    def _task_observation(self, mesh: np.ndarray) -> Any:
        raise NotImplementedError

    def _task_reward(self, mesh: np.ndarray) -> float:
        raise NotImplementedError

    def _task_info(self, mesh: np.ndarray, unstable: bool, final: bool) -> dict[str, Any]:
        return {}


MAX_EPISODE_STEPS = 10**7  # control steps (about 6 days at 20 Hz)


class GoalOffsetMixin:
    """Shared by the goal-offset tasks: the goal is the rest mesh translated by ``goal_offset``
    (ΔY, ΔZ), drawn by ``task.sample_goal_offset`` or given as ``reset(options={"goal_offset": …})``."""

    # Provided by the ClothEnv subclass that mixes this in (task, goal_offset and goal by its __init__).
    task: TransportTask | DeadlineTransportTask
    sim: ClothSim
    np_random: np.random.Generator
    goal_offset: np.ndarray
    goal: np.ndarray

    def _extra_travel(self) -> np.ndarray:
        return np.array([0.0, *self.task.goal_range])

    def _goal_for(self, offset: np.ndarray) -> np.ndarray:
        return self.task.goal_mesh(self.sim.rest_mesh, offset).reshape(-1).astype(np.float32)

    def _reset_goal(self, options: dict[str, Any]) -> None:
        if "goal_offset" in options:
            self.goal_offset = self.task.check_goal_offset(options["goal_offset"])
        else:
            self.goal_offset = self.task.sample_goal_offset(self.np_random)
        self.goal = self._goal_for(self.goal_offset)


class ClothDynamicsEnv(ClothEnv):
    """The paper's data-collection setting: no task, reward 0.0, observation = flat mesh [192].

    Registered as ``cloth_gym/ClothDynamics-v0``; kwargs as :class:`ClothEnv`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.observation_space = self.mesh_space

    def _task_observation(self, mesh: np.ndarray) -> np.ndarray:
        return mesh

    def _task_reward(self, mesh: np.ndarray) -> float:
        return 0.0


def _check_init_args(
    config: Any, episode_steps: Any, action_dims: Any, max_delta: Any, render_mode: Any, render_size: Any
) -> None:
    """Raise ValueError/TypeError naming the first bad constructor argument."""
    if config is not None and not isinstance(config, ClothConfig):
        raise TypeError(f"config must be a ClothConfig or None, got {type(config).__name__}")
    check_int(episode_steps, "episode_steps", minimum=1, expected="an integer >= 1 (control steps)")
    if episode_steps > MAX_EPISODE_STEPS:  # beyond, the observation bounds overflow float
        raise ValueError(f"episode_steps must be <= {MAX_EPISODE_STEPS} control steps, got {episode_steps}")
    if not isinstance(action_dims, str) or action_dims not in ACTION_DIMS:
        raise ValueError(f"action_dims must be one of {sorted(ACTION_DIMS)}, got {action_dims!r}")
    check_real(max_delta, "max_delta", f"a finite distance in (0, {MAX_ACTION_BOUND:g}] m per control step", minimum=0.0,
               strict=True, maximum=MAX_ACTION_BOUND)
    if render_mode is not None and (
        not isinstance(render_mode, str) or render_mode not in ClothEnv.metadata["render_modes"]
    ):
        raise ValueError(
            f"render_mode must be None or one of {ClothEnv.metadata['render_modes']}, got {render_mode!r}"
        )
    if (
        not isinstance(render_size, (tuple, list))
        or len(render_size) != 2
        or not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s > 0 for s in render_size)
    ):
        raise ValueError(f"render_size must be two positive integers (width, height) in pixels, got {render_size!r}")
