"""Tasks on plain cloth-mesh arrays: goal sampling, reward and success.

Every function accepts ``np.ndarray`` or ``torch.Tensor`` (both arguments of the same
kind), broadcasts over leading batch axes and returns the same kind; torch inputs stay
differentiable. A mesh is either node-major flat ``[..., 3 * n_nodes]`` (x, y, z of node 0,
then node 1, ...; the Gym observation layout) or ``[..., n_nodes, 3]``; a trailing axis of
length 3 means the latter. Units are meters.

The Gym environments and the learned surrogate (a later issue) both use these objects, so a
policy is judged by exactly the same numbers on the simulator and on the model. This module
imports neither gymnasium nor pybullet.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from cloth_gym.utils import as_real_array, check_int, check_real

if TYPE_CHECKING:
    from typing_extensions import TypeIs

try:  # torch is a project dependency, but the tasks work on numpy alone
    import torch
except ImportError:  # pragma: no cover
    torch = None  # type: ignore[assignment]

ArrayT = TypeVar("ArrayT", np.ndarray, "torch.Tensor")

DEFAULT_GOAL_RANGE = (0.3, 0.3)  # m, half-widths of the (ΔY, ΔZ) goal-offset box
DEFAULT_SUCCESS_THRESHOLD = 0.02  # m, mean node distance counted as "at the goal"
DEFAULT_TRANSPORT_STEPS = 100  # control steps of a transport episode (5 s at 20 Hz)
DEFAULT_CONTROL_DT = 0.05  # s, one control step at 20 Hz


def _is_torch(x: Any) -> TypeIs[torch.Tensor]:
    return torch is not None and isinstance(x, torch.Tensor)


def _check_same_kind(a: Any, b: Any, names: tuple[str, str]) -> bool:
    """True for torch, False for numpy; TypeError on mixed or unsupported inputs."""
    a_torch, b_torch = _is_torch(a), _is_torch(b)
    if a_torch != b_torch:
        raise TypeError(
            f"{names[0]} and {names[1]} must both be np.ndarray or both torch.Tensor, "
            f"got {type(a).__name__} and {type(b).__name__}"
        )
    if not a_torch:
        for name, x in zip(names, (a, b)):
            if not isinstance(x, np.ndarray):
                raise TypeError(f"{name} must be an np.ndarray or torch.Tensor, got {type(x).__name__}")
    return a_torch


def as_nodes(mesh: ArrayT, name: str = "mesh") -> ArrayT:
    """View a mesh [..., 3 * n_nodes] or [..., n_nodes, 3] as [..., n_nodes, 3]."""
    if mesh.ndim == 0:
        raise ValueError(f"{name} must have shape [..., 3 * n_nodes] or [..., n_nodes, 3], got a scalar")
    if mesh.shape[-1] == 3 and mesh.ndim >= 2:
        return mesh
    if mesh.shape[-1] % 3 != 0 or mesh.shape[-1] == 0:
        raise ValueError(
            f"{name} must have shape [..., 3 * n_nodes] or [..., n_nodes, 3], got {tuple(mesh.shape)}"
        )
    return mesh.reshape(*mesh.shape[:-1], mesh.shape[-1] // 3, 3)


def mean_node_distance(achieved: ArrayT, desired: ArrayT) -> ArrayT:
    """Mean over nodes of the Euclidean distance between two meshes, meters.

    ``achieved`` and ``desired``: meshes [..., 3 * n_nodes] or [..., n_nodes, 3] (broadcast
    over the leading axes). Returns [...] (float64 for integer/float numpy input).
    """
    use_torch = _check_same_kind(achieved, desired, ("achieved", "desired"))
    a, b = as_nodes(achieved, "achieved"), as_nodes(desired, "desired")
    if a.shape[-2] != b.shape[-2]:
        raise ValueError(f"achieved has {a.shape[-2]} nodes but desired has {b.shape[-2]}")
    if use_torch:
        return torch.linalg.vector_norm(a - b, dim=-1).mean(dim=-1)
    diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return np.linalg.norm(diff, axis=-1).mean(axis=-1)


def translate_mesh(mesh: ArrayT, offset_yz: ArrayT) -> ArrayT:
    """Shift a mesh by (0, ΔY, ΔZ); same layout as ``mesh``.

    ``mesh``: [..., 3 * n_nodes] or [..., n_nodes, 3]; ``offset_yz``: [..., 2] meters, broadcast
    against the mesh's leading axes.
    """
    _check_same_kind(mesh, offset_yz, ("mesh", "offset"))
    if offset_yz.ndim == 0 or offset_yz.shape[-1] != 2:
        raise ValueError(f"offset must have shape [..., 2] = (ΔY, ΔZ), got {tuple(offset_yz.shape)}")
    nodes = as_nodes(mesh, "mesh")
    if _is_torch(offset_yz):  # then both are tensors (checked above)
        shift = torch.cat([torch.zeros_like(offset_yz[..., :1]), offset_yz], dim=-1)
    else:
        offset_yz = np.asarray(offset_yz, dtype=np.float64)
        shift = np.concatenate([np.zeros_like(offset_yz[..., :1]), offset_yz], axis=-1)
    moved = nodes + shift[..., None, :]
    return moved if nodes is mesh else moved.reshape(*moved.shape[:-2], -1)


class _GoalOffsets:
    """Goal offsets (ΔY, ΔZ) in the box ±``goal_range`` and their goal meshes, shared by
    :class:`TransportTask` and :class:`DeadlineTransportTask` (both frozen dataclasses with a
    ``goal_range`` field)."""

    goal_range: tuple[float, float]

    def _box_goal_offset(self, rng: np.random.Generator) -> np.ndarray:
        """A goal offset (ΔY, ΔZ) [2] float64, meters, uniformly in ±goal_range."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a np.random.Generator, got {type(rng).__name__}")
        half = np.asarray(self.goal_range)
        return rng.uniform(-half, half)

    def check_goal_offset(self, offset: Any) -> np.ndarray:
        """Validate a user goal offset; returns it as [2] float64 or raises ValueError naming it."""
        form = "two finite numbers (ΔY, ΔZ) in meters"
        arr = as_real_array(offset, "goal_offset", form)
        if arr.shape != (2,):
            raise ValueError(f"goal_offset must be {form}, got shape {arr.shape}")
        if np.any(np.abs(arr) > np.asarray(self.goal_range) + 1e-12):
            raise ValueError(
                f"goal_offset {arr.tolist()} lies outside ±goal_range {list(self.goal_range)} m; "
                "widen TransportTask.goal_range to use it"
            )
        return arr

    def goal_mesh(self, rest_mesh: ArrayT, offset: ArrayT) -> ArrayT:
        """Goal mesh: ``rest_mesh`` [..., N, 3] or [..., 3N] shifted by ``offset`` [..., 2] (ΔY, ΔZ)."""
        return translate_mesh(rest_mesh, offset)

    def distance(self, achieved: ArrayT, desired: ArrayT) -> ArrayT:
        """Mean node distance [...] in meters (see :func:`mean_node_distance`)."""
        return mean_node_distance(achieved, desired)


@dataclass(frozen=True)
class TransportTask(_GoalOffsets):
    """Anti-sway transport: bring the cloth to rest hanging from a displaced held edge.

    A goal is an offset (ΔY, ΔZ) of the held edge from its initial position, drawn uniformly
    in the box ``[-goal_range, goal_range]`` (per axis, meters). The goal mesh is the rest
    mesh translated by that offset (exact: the cloth hangs freely, there is no floor).

    Reward per control step = − mean node distance (m) to the goal mesh, so the best value is
    0. Success = mean node distance < ``success_threshold`` (m); the environments evaluate it
    on the last step of an episode.
    """

    goal_range: tuple[float, float] = DEFAULT_GOAL_RANGE
    success_threshold: float = DEFAULT_SUCCESS_THRESHOLD

    def __post_init__(self) -> None:
        form = "two finite half-widths >= 0 m for (ΔY, ΔZ)"
        goal_range = as_real_array(self.goal_range, "goal_range", form)
        if goal_range.shape != (2,) or np.any(goal_range < 0):
            raise ValueError(f"goal_range must be {form}, got {self.goal_range!r}")
        object.__setattr__(self, "goal_range", tuple(float(r) for r in goal_range))
        threshold = check_real(
            self.success_threshold, "success_threshold", "a finite distance > 0 m", minimum=0.0, strict=True
        )
        object.__setattr__(self, "success_threshold", threshold)

    def sample_goal_offset(self, rng: np.random.Generator) -> np.ndarray:
        """Draw a goal offset (ΔY, ΔZ) [2] float64, meters, uniformly in ±goal_range."""
        return self._box_goal_offset(rng)

    def reward(self, achieved: ArrayT, desired: ArrayT) -> ArrayT:
        """Reward [...] = − mean node distance (m) between the meshes; differentiable in torch."""
        return -mean_node_distance(achieved, desired)

    def is_success(self, achieved: ArrayT, desired: ArrayT) -> ArrayT:
        """Boolean [...]: mean node distance below ``success_threshold``."""
        return mean_node_distance(achieved, desired) < self.success_threshold

    # ---- the common task protocol shared with DeadlineTransportTask (true env and surrogate)
    @property
    def episode_steps(self) -> int:
        """Control steps of an episode of this task (the envs' default ``episode_steps``)."""
        return DEFAULT_TRANSPORT_STEPS

    @property
    def goal_dim(self) -> int:
        """k, the length of :meth:`goal_features`: (ΔY, ΔZ) goal offset, m."""
        return 2

    def goal_features(self, offset: ArrayT, steps_left: ArrayT | float | None = None) -> ArrayT:
        """Goal part [..., k = 2] of a latent observation: the goal offset (ΔY, ΔZ), m (``steps_left`` unused)."""
        return offset

    def step_reward(self, achieved: ArrayT, desired: ArrayT, previous: ArrayT | None = None) -> ArrayT:
        """Per-step reward [...] = :meth:`reward` (``previous``, the mesh one step before, is unused)."""
        return self.reward(achieved, desired)

    def step_success(self, achieved: ArrayT, desired: ArrayT, previous: ArrayT | None = None) -> ArrayT:
        """Success [...] if this were the last step: :meth:`is_success` (``previous`` unused)."""
        return self.is_success(achieved, desired)

    def terminated(self, achieved: ArrayT, desired: ArrayT, previous: ArrayT | None = None) -> ArrayT:
        """Early termination [...]: never (all False); episodes end by truncation after ``episode_steps``."""
        return _all_false(mean_node_distance(achieved, desired))


def _all_false(like: ArrayT) -> ArrayT:
    return torch.zeros_like(like, dtype=torch.bool) if _is_torch(like) else np.zeros(np.shape(like), dtype=bool)


def mean_node_speed(mesh: ArrayT, previous: ArrayT, dt: float) -> ArrayT:
    """Mean over nodes of the speed between two consecutive meshes, m/s: mean node distance / ``dt``.

    ``mesh``, ``previous``: [..., 3 * n_nodes] or [..., n_nodes, 3], meters; ``dt`` the time
    between them, s. Returns [...].
    """
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite time > 0 s, got {dt!r}")
    return mean_node_distance(mesh, previous) / dt


class _SettleByDeadline(_GoalOffsets):
    """The deadline protocol shared by :class:`DeadlineTransportTask` and :class:`LayFlatTask` (frozen
    dataclasses with ``deadline_steps``, ``dt``, ``speed_weight``, ``success_threshold`` and
    ``speed_threshold`` fields): at the goal and at rest on the last of ``deadline_steps`` steps."""

    deadline_steps: int
    dt: float
    speed_weight: float
    success_threshold: float
    speed_threshold: float

    @property
    def episode_steps(self) -> int:
        """Control steps of an episode = ``deadline_steps``."""
        return int(self.deadline_steps)

    @property
    def goal_dim(self) -> int:
        """k = 3: (ΔY, ΔZ) goal offset (m) and the fraction of the episode left."""
        return 3

    def goal_features(self, offset: ArrayT, steps_left: ArrayT | float) -> ArrayT:
        """[..., 3] = (ΔY, ΔZ, steps_left / deadline_steps) for offsets [..., 2] and step counts [...]."""
        frac = steps_left / float(self.deadline_steps)
        if _is_torch(offset):
            frac = torch.as_tensor(frac, dtype=offset.dtype, device=offset.device)
            return torch.cat([offset, frac.expand(offset.shape[:-1])[..., None]], dim=-1)
        frac = np.broadcast_to(np.asarray(frac, dtype=np.float64), np.shape(offset)[:-1])
        return np.concatenate([np.asarray(offset, dtype=np.float64), frac[..., None]], axis=-1)

    def speed(self, achieved: ArrayT, previous: ArrayT) -> ArrayT:
        """Mean node speed [...] (m/s) between ``previous`` and ``achieved`` meshes ``dt`` apart."""
        return mean_node_speed(achieved, previous, self.dt)

    def step_reward(self, achieved: ArrayT, desired: ArrayT, previous: ArrayT) -> ArrayT:
        """Reward [...] = − distance(achieved, desired) − speed_weight · speed(achieved, previous); torch differentiable."""
        return -(mean_node_distance(achieved, desired) + self.speed_weight * self.speed(achieved, previous))

    def step_success(self, achieved: ArrayT, desired: ArrayT, previous: ArrayT) -> ArrayT:
        """Boolean [...]: at the goal (distance < success_threshold) and settled (speed < speed_threshold)."""
        return (mean_node_distance(achieved, desired) < self.success_threshold) & (
            self.speed(achieved, previous) < self.speed_threshold
        )

    def terminated(self, achieved: ArrayT, desired: ArrayT, previous: ArrayT | None = None) -> ArrayT:
        """Early termination [...]: never (all False); the episode ends at the deadline."""
        return _all_false(mean_node_distance(achieved, desired))


@dataclass(frozen=True)
class DeadlineTransportTask(_SettleByDeadline):
    """Deadline transport: move the cloth by a large offset and have it *settled there* at the deadline.

    The goal is the same as :class:`TransportTask`'s (the rest mesh translated by an offset
    (ΔY, ΔZ) drawn uniformly in ``±goal_range`` m), but with larger offsets and a fixed
    deadline of ``deadline_steps`` control steps (the episode length). Success is decided on
    the last step only, and needs both

    - mean node distance to the goal mesh < ``success_threshold`` (m), and
    - mean node speed (m/s; consecutive meshes ``dt`` s apart) < ``speed_threshold``:

    arriving with the cloth still swinging fails, so the cloth's dynamics decide success (a
    smooth min-jerk move of the hands to the goal leaves it swinging; see
    ``scripts/qualify_task.py``). Reward per step = − distance − ``speed_weight`` · speed
    (m; ``speed_weight`` in s). Episodes never terminate early.

    Goals are drawn uniformly in the box ``±goal_range``; ``min_offset_y`` > 0 (m) leaves out the
    small moves, |ΔY| < ``min_offset_y``, that any controller settles in time (user goals inside the
    box stay allowed). A latent observation carries ``goal_features`` = (ΔY, ΔZ, steps left / deadline_steps).
    """

    goal_range: tuple[float, float] = (0.3, 0.15)
    success_threshold: float = 0.03
    speed_threshold: float = 0.08
    min_offset_y: float = 0.15
    deadline_steps: int = 20
    speed_weight: float = 0.1
    dt: float = DEFAULT_CONTROL_DT

    def __post_init__(self) -> None:
        object.__setattr__(self, "goal_range", _check_goal_range(self.goal_range))
        for name in ("success_threshold", "speed_threshold", "dt"):
            check_real(getattr(self, name), name, "a finite number > 0", minimum=0.0, strict=True)
        check_real(self.speed_weight, "speed_weight", "a finite number >= 0 s", minimum=0.0)
        check_real(self.min_offset_y, "min_offset_y", f"a number in [0, goal_range[0] = {self.goal_range[0]}] m",
                   minimum=0.0, maximum=self.goal_range[0])
        check_int(self.deadline_steps, "deadline_steps", minimum=1, expected="an integer >= 1 (control steps)")

    def sample_goal_offset(self, rng: np.random.Generator) -> np.ndarray:
        """Draw a goal offset (ΔY, ΔZ) [2] float64, m: |ΔY| uniform in [``min_offset_y``, goal_range[0]]
        with a random sign, ΔZ uniform in ±goal_range[1] (``min_offset_y = 0``: uniform in the box
        ±goal_range, the same draws as :meth:`TransportTask.sample_goal_offset`)."""
        if self.min_offset_y == 0:  # the box of TransportTask (the same goals for the same rng)
            return self._box_goal_offset(rng)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a np.random.Generator, got {type(rng).__name__}")
        dy = rng.uniform(self.min_offset_y, self.goal_range[0]) * rng.choice((-1.0, 1.0))
        return np.array([dy, rng.uniform(-self.goal_range[1], self.goal_range[1])])


def _check_goal_range(goal_range: Any) -> tuple[float, float]:
    form = "two finite half-widths >= 0 m for (ΔY, ΔZ)"
    values = tuple(float(r) for r in np.atleast_1d(as_real_array(goal_range, "goal_range", form)))
    if len(values) != 2 or not all(r >= 0 for r in values):
        raise ValueError(f"goal_range must be {form}, got {goal_range!r}")
    return values


Task = TransportTask | DeadlineTransportTask
"""Any task of the common protocol (episode_steps, goal_dim, goal offsets and meshes,
goal_features, step_reward, step_success, terminated)."""


# ----------------------------------------------------------------------------- lay flat on a table
def _grid_quads(n_side: int) -> np.ndarray:
    """Triangles [2 (n_side−1)², 3] (node indices, documented order) of the cloth grid, two per quad
    (the diagonal choice does not matter for the area a mesh covers)."""
    rows, cols = np.divmod(np.arange((n_side - 1) ** 2), n_side - 1)
    a = rows * n_side + cols
    b, d = a + 1, a + n_side
    return np.concatenate([np.stack([a, b, d + 1], axis=1), np.stack([a, d + 1, d], axis=1)])


def coverage(achieved: ArrayT, desired: ArrayT, n_side: int, resolution: int = 24) -> ArrayT:
    """Share [...] in [0, 1] of the goal area covered by the cloth, seen from above (SoftGym style).

    The goal area is the axis-aligned X–Y rectangle spanned by the ``desired`` mesh (a flat goal
    cloth); it is sampled at the ``resolution``² cell centres of a regular grid, and a sample counts
    as covered when it lies in the vertical projection of one of the ``achieved`` mesh's grid
    triangles (``n_side`` nodes per side, documented node order). Heights are ignored: a cloth held
    flat above the goal covers it too; the success test is the node distance, this is a figure.
    Meshes [..., 3 · n_nodes] or [..., n_nodes, 3], numpy or torch (not differentiable: the
    result of a torch input is a float tensor without gradient).
    """
    use_torch = _check_same_kind(achieved, desired, ("achieved", "desired"))
    n_side = check_int(n_side, "n_side", minimum=2)
    resolution = check_int(resolution, "resolution", minimum=1)
    a: Any = as_nodes(achieved, "achieved")
    g: Any = as_nodes(desired, "desired")
    if a.shape[-2] != n_side * n_side or g.shape[-2] != n_side * n_side:
        raise ValueError(f"coverage needs meshes of n_side² = {n_side * n_side} nodes, "
                         f"got {a.shape[-2]} and {g.shape[-2]}")
    tri = _grid_quads(n_side)
    cells = (np.arange(resolution) + 0.5) / resolution  # [R] fractions of the rectangle
    frac: Any
    if use_torch:
        a, g = a.detach(), g.detach()
        low, high = g[..., :2].amin(dim=-2), g[..., :2].amax(dim=-2)  # [..., 2]
        frac = torch.as_tensor(np.stack(np.meshgrid(cells, cells, indexing="ij"), -1).reshape(-1, 2),
                               dtype=g.dtype, device=g.device)
        points = low[..., None, :] + frac * (high - low)[..., None, :]  # [..., P, 2]
        corners = a[..., torch.as_tensor(tri, device=a.device), :2]  # [..., T, 3, 2]
    else:
        a, g = np.asarray(a, dtype=np.float64), np.asarray(g, dtype=np.float64)
        low, high = g[..., :2].min(axis=-2), g[..., :2].max(axis=-2)
        frac = np.stack(np.meshgrid(cells, cells, indexing="ij"), -1).reshape(-1, 2)
        points = low[..., None, :] + frac * (high - low)[..., None, :]
        corners = a[..., tri, :2]
    p = points[..., :, None, :]  # [..., P, 1, 2]
    v = [corners[..., None, :, k, :] for k in range(3)]  # each [..., 1, T, 2]

    def cross(o: Any, s: Any, t: Any) -> Any:  # z of (s − o) × (t − o)
        return (s[..., 0] - o[..., 0]) * (t[..., 1] - o[..., 1]) - (s[..., 1] - o[..., 1]) * (t[..., 0] - o[..., 0])

    c0, c1, c2 = cross(v[0], v[1], p), cross(v[1], v[2], p), cross(v[2], v[0], p)  # [..., P, T]
    inside = ((c0 >= 0) & (c1 >= 0) & (c2 >= 0)) | ((c0 <= 0) & (c1 <= 0) & (c2 <= 0))
    if use_torch:
        return inside.any(dim=-1).to(g.dtype).mean(dim=-1)
    return inside.any(axis=-1).mean(axis=-1)


@dataclass(frozen=True)
class LayFlatTask(_SettleByDeadline):
    """Lay the cloth flat on a table at a goal, at rest, by a deadline, the hands still holding its edge.

    The scene (world frame, m; Z up, the cloth hangs in the X–Z plane from its held edge at
    ``ClothConfig.initial_ee_position``, (0, 0, 1.5) by default): a rigid table, a box spanning
    X ∈ ±``table_half_width``, Y ∈ [``table_near_y``, ``table_far_y``] and Z ∈ [0, ``table_top``], in
    front of (+Y) the hanging cloth, whose free edge hangs below the top. Cloth nodes lying on the
    table rest ``rest_height`` above its top (PyBullet keeps them one collision margin,
    ``ClothConfig.collision_margin``, away from it).

    The goal is the cloth lying flat and straight on the table, its held edge towards the robot
    (−Y) and its free edge at Y = ``nominal_far_y`` + ΔY: the flat grid of ``n_side`` × ``n_side``
    nodes spaced ``side_length / (n_side − 1)``, at Z = ``table_top + rest_height``
    (:meth:`flat_mesh`, :meth:`goal_mesh`). Like the transport tasks a goal is an offset (ΔY, ΔZ)
    (m) of that mesh, drawn uniformly in ±``goal_range``; the table top is fixed, so
    ``goal_range[1]`` is 0 by default and ΔZ = 0. The hands end where the goal's held edge is
    (:meth:`final_hand_position`), holding it: no release (see docs/lay_flat.md).

    Success is decided on the last of ``deadline_steps`` control steps (``dt`` s each) and needs
    mean node distance to the goal mesh < ``success_threshold`` (m) and mean node speed
    (consecutive meshes) < ``speed_threshold`` (m/s). Reward per step = − distance −
    ``speed_weight`` · speed, as :class:`DeadlineTransportTask`; :func:`coverage` is reported
    beside it. ``goal_features`` = (ΔY, ΔZ, steps left / deadline_steps), as the deadline task's.
    """

    goal_range: tuple[float, float] = (0.2, 0.0)
    nominal_far_y: float = 1.5
    table_top: float = 0.9
    table_near_y: float = 0.2
    table_far_y: float = 2.2
    table_half_width: float = 0.75
    rest_height: float = 0.02
    n_side: int = 8
    side_length: float = 1.0
    success_threshold: float = 0.04
    speed_threshold: float = 0.05
    deadline_steps: int = 35
    speed_weight: float = 0.1
    dt: float = DEFAULT_CONTROL_DT
    coverage_resolution: int = 24

    def __post_init__(self) -> None:
        object.__setattr__(self, "goal_range", _check_goal_range(self.goal_range))
        for name in ("success_threshold", "speed_threshold", "dt", "table_top", "table_half_width", "side_length"):
            object.__setattr__(self, name, check_real(getattr(self, name), name, "a finite number > 0",
                                                      minimum=0.0, strict=True))
        for name in ("nominal_far_y", "table_near_y", "table_far_y"):
            object.__setattr__(self, name, check_real(getattr(self, name), name, "a finite coordinate (m)"))
        object.__setattr__(self, "speed_weight", check_real(self.speed_weight, "speed_weight",
                                                            "a finite number >= 0 s", minimum=0.0))
        object.__setattr__(self, "rest_height", check_real(self.rest_height, "rest_height",
                                                           "a finite height >= 0 m", minimum=0.0))
        check_int(self.deadline_steps, "deadline_steps", minimum=1, expected="an integer >= 1 (control steps)")
        check_int(self.n_side, "n_side", minimum=2, expected="an integer >= 2 (nodes per side)")
        check_int(self.coverage_resolution, "coverage_resolution", minimum=1, expected="an integer >= 1")
        if self.table_far_y <= self.table_near_y:
            raise ValueError(f"table_far_y ({self.table_far_y}) must be > table_near_y ({self.table_near_y})")
        near = self.nominal_far_y - self.goal_range[0] - self.side_length
        far = self.nominal_far_y + self.goal_range[0]
        tol = 1e-9  # m: goals exactly at the table edge are allowed (rounding of the sums above)
        if near < self.table_near_y - tol or far > self.table_far_y + tol or self.side_length / 2 > self.table_half_width:
            raise ValueError(
                f"every goal cloth must lie on the table: goals span Y ∈ [{near:g}, {far:g}] m, X ∈ "
                f"±{self.side_length / 2:g} m, the table Y ∈ [{self.table_near_y:g}, {self.table_far_y:g}] m, "
                f"X ∈ ±{self.table_half_width:g} m (change nominal_far_y, goal_range or the table)")

    @property
    def hand_floor(self) -> float:
        """Lowest Z (m) of the held edge: the height of cloth resting on the table top. The env
        clips actions so that the hands never go lower (they could not enter the table)."""
        return self.table_top + self.rest_height

    def sample_goal_offset(self, rng: np.random.Generator) -> np.ndarray:
        """Draw a goal offset (ΔY, ΔZ) [2] float64, m, uniformly in ±goal_range (ΔZ = 0 by default)."""
        return self._box_goal_offset(rng)

    def check_goal_offset(self, offset: Any) -> np.ndarray:
        """Validate a user goal offset; returns [2] float64 or raises ValueError naming it."""
        form = "two finite numbers (ΔY, ΔZ) in meters"
        arr = as_real_array(offset, "goal_offset", form)
        if arr.shape != (2,):
            raise ValueError(f"goal_offset must be {form}, got shape {arr.shape}")
        if np.any(np.abs(arr) > np.asarray(self.goal_range) + 1e-12):
            raise ValueError(
                f"goal_offset {arr.tolist()} lies outside ±goal_range {list(self.goal_range)} m (ΔY moves the "
                "goal along the table, ΔZ must stay within goal_range[1], 0 by default: the table top is fixed); "
                "widen LayFlatTask.goal_range to use it")
        return arr

    def flat_mesh(self) -> np.ndarray:
        """The nominal goal [n_nodes, 3] float64, m: the flat grid on the table, free edge (row 0)
        at Y = ``nominal_far_y``, held edge (last row) ``side_length`` nearer, columns along +X."""
        spacing = self.side_length / (self.n_side - 1)
        rows, cols = np.divmod(np.arange(self.n_side * self.n_side), self.n_side)
        x = -self.side_length / 2 + cols * spacing
        y = self.nominal_far_y - rows * spacing
        return np.stack([x, y, np.full_like(x, self.hand_floor)], axis=1)

    def goal_mesh(self, rest_mesh: ArrayT, offset: ArrayT) -> ArrayT:
        """Goal mesh [..., N, 3] or [..., 3N] (the layout of ``rest_mesh``): :meth:`flat_mesh`
        shifted by ``offset`` [..., 2] (ΔY, ΔZ). ``rest_mesh`` gives the layout, the array kind,
        dtype and device and the node count (it must have n_side² nodes); its values are unused."""
        _check_same_kind(rest_mesh, offset, ("rest_mesh", "offset"))
        nodes = as_nodes(rest_mesh, "rest_mesh")
        if nodes.shape[-2] != self.n_side * self.n_side:
            raise ValueError(f"rest_mesh has {nodes.shape[-2]} nodes, the task's cloth {self.n_side ** 2}")
        flat: Any = self.flat_mesh()
        if _is_torch(rest_mesh):
            flat = torch.as_tensor(flat, dtype=rest_mesh.dtype, device=rest_mesh.device)
        flat = flat.reshape(-1) if nodes is not rest_mesh else flat
        return translate_mesh(flat, offset)

    def final_hand_position(self, offset: Any) -> np.ndarray:
        """(Y, Z) [2] float64, m, of the held-edge midpoint in the goal mesh of ``offset`` [2]."""
        dy, dz = self.check_goal_offset(offset)
        return np.array([self.nominal_far_y + dy - self.side_length, self.hand_floor + dz])

    def coverage(self, achieved: ArrayT, desired: ArrayT) -> ArrayT:
        """Share [...] of the goal area covered by the cloth seen from above (:func:`coverage`)."""
        return coverage(achieved, desired, self.n_side, self.coverage_resolution)
