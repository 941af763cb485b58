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
from typing import Any, TypeVar

import numpy as np

from cloth_gym.utils import as_real_array, check_real

try:  # torch is a project dependency, but the tasks work on numpy alone
    import torch
except ImportError:  # pragma: no cover
    torch = None  # type: ignore[assignment]

ArrayT = TypeVar("ArrayT", np.ndarray, "torch.Tensor")

DEFAULT_GOAL_RANGE = (0.3, 0.3)  # m, half-widths of the (ΔY, ΔZ) goal-offset box
DEFAULT_SUCCESS_THRESHOLD = 0.02  # m, mean node distance counted as "at the goal"


def _is_torch(x: Any) -> bool:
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
    use_torch = _check_same_kind(mesh, offset_yz, ("mesh", "offset"))
    if offset_yz.ndim == 0 or offset_yz.shape[-1] != 2:
        raise ValueError(f"offset must have shape [..., 2] = (ΔY, ΔZ), got {tuple(offset_yz.shape)}")
    nodes = as_nodes(mesh, "mesh")
    if use_torch:
        shift = torch.cat([torch.zeros_like(offset_yz[..., :1]), offset_yz], dim=-1)
    else:
        offset_yz = np.asarray(offset_yz, dtype=np.float64)
        shift = np.concatenate([np.zeros_like(offset_yz[..., :1]), offset_yz], axis=-1)
    moved = nodes + shift[..., None, :]
    return moved if nodes is mesh else moved.reshape(*moved.shape[:-2], -1)


@dataclass(frozen=True)
class TransportTask:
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

    def reward(self, achieved: ArrayT, desired: ArrayT) -> ArrayT:
        """Reward [...] = − mean node distance (m) between the meshes; differentiable in torch."""
        return -mean_node_distance(achieved, desired)

    def is_success(self, achieved: ArrayT, desired: ArrayT) -> ArrayT:
        """Boolean [...]: mean node distance below ``success_threshold``."""
        return mean_node_distance(achieved, desired) < self.success_threshold
