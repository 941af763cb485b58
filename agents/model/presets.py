"""The project's "best cloth model" recipe, in one place.

The recipe (the best measured cloth setting, README): a :class:`~agents.model.ClothModel` in the
``"held_edge"`` frame around the advanced CGPDM with dynamics noise floor 1.0
(:func:`make_inner_model`), fitted with fixed PCA latents (``optimise_latents=False``) for
``max_iter`` L-BFGS iterations (:func:`fit_options`). ``kind="pca"`` swaps the inner model for
:class:`cgpdm.baselines.PCALinear` (fitted in closed form, no options).

Users:

* :func:`fit_cloth_model` (re-exported as ``agents.fit_cloth_model`` and
  ``agents.loop.mbrl.fit_cloth_model``): the model the MBRL loop and the scripts fit (d = 3 by
  default; latent policies use ``POLICY_LATENT_DIM`` of :mod:`agents.loop.mbrl`);
* ``agents.paper.experiments.build_model``: the sweep column ``"best"`` is
  :func:`cloth_model` with d = 3 and :func:`fit_options` (the paper's ``"advanced"`` / ``"naive"``
  columns are its own protocol, bare ``CGPDM`` on world-frame meshes, and stay there);
* ``tests/agents_models.tiny_model``: :func:`fit_cloth_model` with few iterations.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from agents.model.cloth_model import ClothModel

KINDS = ("cgpdm", "pca", "sparse")
SPARSE_INDUCING = 200
"""Inducing inputs per GP of ``kind="sparse"`` (scripts/bench_scale.py: docs/bench_scale.md)."""
BEST_FRAME = "held_edge"
"""The frame of the best cloth model."""


def make_inner_model(kind: str = "cgpdm", latent_dim: int = 3, seed: int = 0) -> Any:
    """The inner latent model: ``"cgpdm"`` (advanced CGPDM, dynamics noise floor 1.0, the README's best
    cloth setting), ``"sparse"`` (the same as :class:`cgpdm.SparseCGPDM` on ``SPARSE_INDUCING`` inducing
    inputs: fits that scale with the data) or ``"pca"`` (:class:`cgpdm.baselines.PCALinear`; ``seed`` unused)."""
    if kind == "cgpdm":
        from cgpdm import CGPDM

        return CGPDM(latent_dim, "advanced", dynamics_noise_floor=1.0, seed=seed)
    if kind == "pca":
        from cgpdm.baselines import PCALinear

        return PCALinear(latent_dim=latent_dim)
    if kind == "sparse":
        from cgpdm import SparseCGPDM

        return SparseCGPDM(latent_dim, "advanced", dynamics_noise_floor=1.0, seed=seed, inducing=SPARSE_INDUCING)
    raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")


def fit_options(kind: str = "cgpdm", max_iter: int = 150) -> dict[str, Any]:
    """The ``fit`` keywords of the recipe: fixed PCA latents, ``max_iter`` iterations, no progress
    bar for ``"cgpdm"``; none for ``"pca"``."""
    if kind in ("cgpdm", "sparse"):
        return {"optimise_latents": False, "max_iter": max_iter, "progress": False}
    if kind == "pca":
        return {}
    raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")


def cloth_model(kind: str = "cgpdm", latent_dim: int = 3, seed: int = 0) -> ClothModel:
    """A fresh, unfitted best cloth model: :func:`make_inner_model` in the held-edge frame."""
    return ClothModel(make_inner_model(kind, latent_dim, seed), frame=BEST_FRAME)


def fit_cloth_model(Ys: Sequence[np.ndarray], Us: Sequence[np.ndarray], kind: str = "cgpdm", latent_dim: int = 3,
                    max_iter: int = 150, seed: int = 0) -> ClothModel:
    """A :class:`agents.ClothModel` (held-edge frame) fitted on world-frame episodes ``Ys`` [T+1, D], ``Us`` [T, E]
    (:func:`cloth_model` fitted with :func:`fit_options`)."""
    return cloth_model(kind, latent_dim, seed).fit(Ys, Us, **fit_options(kind, max_iter))
