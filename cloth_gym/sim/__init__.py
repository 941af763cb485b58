"""Simulator core: a PyBullet cloth held by two kinematic end-effectors (no Gymnasium)."""

from __future__ import annotations

from cloth_gym.sim.cloth import ClothSim
from cloth_gym.sim.config import ClothConfig
from cloth_gym.sim.mesh import edge_strain, grid_positions, grid_triangles, held_nodes, structural_edges

__all__ = [
    "ClothConfig",
    "ClothSim",
    "edge_strain",
    "grid_positions",
    "grid_triangles",
    "held_nodes",
    "structural_edges",
]
