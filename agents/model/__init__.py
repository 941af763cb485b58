"""The learned cloth model: :class:`ClothModel` (a CGPDM-API latent model in world-frame meshes,
its frames and held nodes), model selection (:func:`select_model`) and the best-model recipe
(:mod:`agents.model.presets`: :func:`make_inner_model`, :func:`fit_cloth_model`). The mesh frames
as array functions live in :mod:`agents.model.frames`, the model file format (digests, the inner-class
registry) in :mod:`agents.model.model_file`.

Imports no other ``agents`` subpackage. Names are imported on first use (see :mod:`agents`).
"""

from __future__ import annotations

from agents import _lazy_exports

_EXPORTS = {
    "FRAMES": "agents.model.frames",
    "HELD_NODES": "agents.model.frames",
    "ClothModel": "agents.model.cloth_model",
    "ClothRollout": "agents.model.cloth_model",
    "register_inner_model": "agents.model.model_file",
    "Candidate": "agents.model.selection",
    "SelectionResult": "agents.model.selection",
    "SelectionRow": "agents.model.selection",
    "select_model": "agents.model.selection",
    "validation_error": "agents.model.selection",
    "fit_cloth_model": "agents.model.presets",
    "make_inner_model": "agents.model.presets",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS)
