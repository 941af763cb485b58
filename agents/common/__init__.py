"""Facts every other ``agents`` subpackage shares: the random-stream scheme (:mod:`agents.common.seeding`)
and the typed contracts of a cloth model and a task (:mod:`agents.common.contracts`).

Imports no other ``agents`` subpackage; every subpackage may import it. Names are imported on
first use (see :mod:`agents`).
"""

from __future__ import annotations

from agents import _lazy_exports

_EXPORTS = {
    "ClothModelLike": "agents.common.contracts",
    "TaskLike": "agents.common.contracts",
    "HELD_OUT_SEED_OFFSET": "agents.common.seeding",
    "SELECTION_SEED_OFFSET": "agents.common.seeding",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS)
