"""Agents trained on a learned CGPDM surrogate and evaluated on the true cloth simulator.

This package may use ``cloth_gym`` and ``cgpdm`` (never the other way round). Six subpackages,
each importing only those before it (``tests/test_architecture.py`` checks it):

- :mod:`agents.common`: facts all the others share; :mod:`agents.common.seeding` names every
  random stream (which seed for which episodes, goals and draws).
- :mod:`agents.model`: :class:`ClothModel`, a latent dynamics model (CGPDM API) of the held cloth
  in world-frame meshes, fit in the ``"held_edge"`` or ``"world"`` frame (:class:`ClothRollout` its
  batched output); :func:`select_model`: latent dimension, structure, frame and fit options chosen
  by open-loop error on held-out validation sequences.
- :mod:`agents.control`: everything that acts. The surrogate :class:`CGPDMSurrogateEnv`
  (``cloth_gym/CGPDMSurrogate-v0``) and :class:`VecCGPDMSurrogate` (SB3 ``VecEnv``),
  :class:`LatentObservationWrapper` (filtered latent observations of the true env),
  :class:`NormalizeAction`; :class:`CEMPlanner` / :class:`MPCPolicy`; :class:`MinJerkController`,
  :class:`RandomPolicy`; :func:`train_in_surrogate`, :func:`train_on_true_sim`, :class:`SB3Policy`;
  :class:`LatentPolicy` / :func:`train_latent_policy` (a policy trained by back-propagation through
  the model).
- :mod:`agents.loop`: episodes (:func:`run_episodes`), :func:`evaluate_on_true_sim`, mean ± CI
  (:func:`mean_ci`) and the model-based loop :func:`run_mbrl` / :class:`MBRLConfig`.
- :mod:`agents.paper`: the paper's experimental protocol (splits, open-loop errors, a cached,
  parallel sweep: :func:`sim_jobs`, :func:`loo_jobs`, :func:`run_fits`), its tables and figures
  (:mod:`agents.paper.experiment_report`) and t-test stars (:mod:`agents.paper.stats`);
  ``scripts/reproduce_paper.py`` runs it all.
- :mod:`agents.studies`: experiments as package code (a frozen config, ``run``, ``report``), e.g.
  :mod:`agents.studies.every_seed` (the checked recipe :func:`run_recipe` on every training seed).

``import agents`` (or a subpackage) loads no module: each public name below is imported on first use.
It registers the surrogate's gym id ``cloth_gym/CGPDMSurrogate-v0`` (by entry-point string). The
names below are what users call; everything else stays importable from its module (e.g.
:func:`agents.paper.experiments.sim_jobs`, :func:`agents.control.branching.branch_starts`).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

_EXPORTS = {
    "ClothModel": "agents.model.cloth_model",
    "ClothRollout": "agents.model.cloth_model",
    "select_model": "agents.model.selection",
    "fit_cloth_model": "agents.model.presets",
    "mean_ci": "agents.loop.stats",
    "MinJerkController": "agents.control.baselines",
    "RandomPolicy": "agents.control.baselines",
    "evaluate_on_true_sim": "agents.loop.evaluation",
    "LatentPolicy": "agents.control.latent_policy",
    "LatentPolicyConfig": "agents.control.latent_policy",
    "train_latent_policy": "agents.control.latent_policy",
    "MBRLConfig": "agents.loop.mbrl",
    "initial_episodes": "agents.loop.mbrl",
    "run_mbrl": "agents.loop.mbrl",
    "POLICY_LATENT_DIM": "agents.loop.mbrl",
    "CheckThresholds": "agents.loop.checks",
    "RecipeConfig": "agents.loop.recipe",
    "RecipeResult": "agents.loop.recipe",
    "run_recipe": "agents.loop.recipe",
    "CEMPlanner": "agents.control.mpc",
    "MPCPolicy": "agents.control.mpc",
    "run_episodes": "agents.loop.rollouts",
    "SB3Policy": "agents.control.sb3",
    "train_in_surrogate": "agents.control.sb3",
    "train_on_true_sim": "agents.control.sb3",
    "CGPDMSurrogateEnv": "agents.control.surrogate",
    "VecCGPDMSurrogate": "agents.control.vec_surrogate",
    "LatentObservationWrapper": "agents.control.wrappers",
    "NormalizeAction": "agents.control.wrappers",
}

__all__ = sorted(_EXPORTS)


def _lazy_exports(package: str, exports: Mapping[str, str]
                  ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The module ``__getattr__`` and ``__dir__`` (PEP 562) of ``package`` whose public names are
    ``exports`` (name -> defining module): a name is imported on first use and then kept in the
    package, so importing the package loads no submodule (no SB3, PyBullet or torch)."""
    namespace = sys.modules[package].__dict__

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__


__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS)

SURROGATE_ID = "cloth_gym/CGPDMSurrogate-v0"


def _register_surrogate() -> None:
    """Register the learned surrogate's gym id once (re-importing in vector-env workers is a no-op);
    its spec has no ``max_episode_steps``: the length comes from the ``task`` it is made with."""
    import gymnasium as gym

    if SURROGATE_ID not in gym.registry:
        gym.register(id=SURROGATE_ID, entry_point="agents.control.surrogate:CGPDMSurrogateEnv")


_register_surrogate()
