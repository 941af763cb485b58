"""The cloth's mesh frames: meshes, held nodes and the held edge, as pure array functions.

Conventions (as :mod:`cloth_gym`): a mesh ``Y`` is ``[..., D]`` with ``D = 3·n_nodes``,
node-major ``(x, y, z)`` per node, meters, world frame. The *held edge* ``ee`` [..., 3] is the
mean of the held nodes (default the corners 56 and 63, which the robot holds).

``"world"``: meshes as they are. ``"held_edge"``: every node minus the held edge, so that the
held nodes sit at their offsets from it. ``"held_edge_xy"``: every node minus the held edge's
horizontal position (x, y) only, heights as in the world: a surface at a fixed world height (a
table top) stays at one height in this frame, while the hands' horizontal moves are removed. :class:`agents.model.cloth_model.ClothModel` applies these
transforms with its fitted held nodes and offsets.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

import numpy as np
import torch

from cloth_gym.sim.mesh import held_nodes
from cloth_gym.utils import as_real_array

__all__ = ["FRAMES", "HELD_NODES", "ArrayLike", "check_held_nodes", "check_mesh_dim", "corner_offsets",
           "finite_array", "frame_meshes", "frame_shift", "held_mean", "nodes", "pad_deltas", "place", "zero_held"]

FRAMES = ("held_edge", "world", "held_edge_xy")
HELD_NODES = held_nodes(8)  # the held corners of the 8×8 cloth (top row, first and last column)

ArrayLike = np.ndarray | torch.Tensor | Sequence[float]
_ArrayT = TypeVar("_ArrayT", np.ndarray, torch.Tensor)


def check_held_nodes(held_nodes: Sequence[int]) -> tuple[int, ...]:
    """``held_nodes`` as a tuple of distinct non-negative ints (ValueError otherwise)."""
    if isinstance(held_nodes, (str, bytes)) or not isinstance(held_nodes, Sequence) or not held_nodes or \
            any(isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0 for k in held_nodes) or \
            len(set(held_nodes)) != len(held_nodes):
        raise ValueError(f"held_nodes must be a non-empty sequence of distinct non-negative int node indices, "
                         f"got {held_nodes!r}")
    return tuple(int(k) for k in held_nodes)


def check_mesh_dim(D: int, held: tuple[int, ...], name: str) -> None:
    """``D`` is ``3·n_nodes`` with the held nodes in range (ValueError naming ``name`` otherwise)."""
    if D % 3 != 0 or D == 0:
        raise ValueError(f"{name} has D = {D} columns; a mesh needs D = 3 × n_nodes (192 for the 8×8 cloth)")
    if max(held) >= D // 3:
        raise ValueError(f"{name} has {D // 3} nodes (D = {D}); held_nodes {list(held)} are out of range "
                         "(the 8×8 cloth has D = 192)")


def finite_array(value: ArrayLike, name: str) -> np.ndarray:
    """``value`` as a finite float64 array through the shared check (:func:`cloth_gym.utils.as_real_array`:
    complex, str, bool, None and ragged inputs refused, naming ``name``); NaN/inf: ValueError naming ``name``."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu()
    array = as_real_array(value, name, "a real numeric array", finite=False)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or inf")
    return array


def nodes(Y: _ArrayT) -> _ArrayT:
    """[..., D] -> [..., D/3, 3] (a view; explicit node count, so empty batches reshape too)."""
    return Y.reshape(*Y.shape[:-1], Y.shape[-1] // 3, 3)


def held_mean(Y: np.ndarray, held: tuple[int, ...]) -> np.ndarray:
    """[..., D] -> mean of the held nodes [..., 3]."""
    return nodes(Y)[..., list(held), :].mean(-2)


def corner_offsets(offsets: np.ndarray, side: float) -> np.ndarray:
    """Two held corners' offsets from the held edge: ``∓(side/2, 0, 0)``, ordered as the measured ``offsets`` [2, 3]."""
    sign = np.where(offsets[:, 0] >= offsets[::-1, 0], 1.0, -1.0)
    sign = np.array([-1.0, 1.0]) if sign[0] == sign[1] else sign
    corners = np.zeros((2, 3))
    corners[:, 0] = sign * side / 2
    return corners


def pad_deltas(U: np.ndarray) -> np.ndarray:
    """[..., E] -> [..., 3]: E = 2 is (ΔY, ΔZ) with ΔX = 0."""
    if U.shape[-1] == 3:
        return U
    return np.concatenate([np.zeros(U.shape[:-1] + (1,)), U], axis=-1)


def frame_shift(ee: _ArrayT, frame: str) -> _ArrayT:
    """What ``frame`` subtracts from every node of a mesh whose held edge is ``ee`` [..., 3]: ``ee``
    (``"held_edge"``), its horizontal part ``(x, y, 0)`` (``"held_edge_xy"``) or zeros (``"world"``)."""
    if frame == "held_edge":
        return ee
    shift = ee * 0.0
    if frame == "held_edge_xy":
        shift[..., :2] = ee[..., :2]
    return shift


def frame_meshes(Y: np.ndarray, ee: np.ndarray, frame: str) -> np.ndarray:
    """World meshes [..., D] -> ``frame``'s meshes (a new array): every node minus :func:`frame_shift` of
    the held edge ``ee`` [..., 3]."""
    return (nodes(Y) - frame_shift(ee, frame)[..., None, :]).reshape(Y.shape)


def place(Y_inner: _ArrayT, ee: _ArrayT, offsets: np.ndarray, held: tuple[int, ...], frame: str) -> _ArrayT:
    """Inner-frame meshes [..., D] + held edge [..., 3] -> world meshes, held nodes on ``ee + offsets``
    (numpy or torch, both the same kind)."""
    mesh = nodes(Y_inner)
    held_offsets = (torch.as_tensor(offsets, dtype=mesh.dtype, device=mesh.device)
                    if isinstance(mesh, torch.Tensor) else offsets)
    mesh = mesh + frame_shift(ee, frame)[..., None, :]  # a new array: the held nodes are set in place below
    mesh[..., list(held), :] = ee[..., None, :] + held_offsets
    return mesh.reshape(Y_inner.shape)


def zero_held(var: _ArrayT, held: tuple[int, ...]) -> _ArrayT:
    """Per-coordinate variances [..., D] with the held nodes' set to 0 (a copy)."""
    mesh = nodes(var)
    mesh = mesh.clone() if isinstance(mesh, torch.Tensor) else mesh.copy()
    mesh[..., list(held), :] = 0.0
    return mesh.reshape(var.shape)
