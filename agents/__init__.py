"""Agents trained on a learned CGPDM surrogate and evaluated on the true cloth simulator.

This package may use ``cloth_gym`` and ``cgpdm`` (never the other way round).

- :class:`ClothModel`: a latent dynamics model (CGPDM API) of the held cloth in world-frame
  meshes, fit in the ``"held_edge"`` or ``"world"`` frame; :class:`ClothRollout` its batched output.
- :func:`select_model`: latent dimension, structure, frame and fit options chosen by open-loop
  error on held-out validation sequences.
"""

from agents.cloth_model import FRAMES, HELD_NODES, ClothModel, ClothRollout, register_inner_model
from agents.selection import Candidate, SelectionResult, SelectionRow, select_model, validation_error

__all__ = [
    "FRAMES",
    "HELD_NODES",
    "Candidate",
    "ClothModel",
    "ClothRollout",
    "SelectionResult",
    "SelectionRow",
    "register_inner_model",
    "select_model",
    "validation_error",
]
