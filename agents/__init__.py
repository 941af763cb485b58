"""Agents trained on a learned CGPDM surrogate and evaluated on the true cloth simulator.

This package may use ``cloth_gym`` and ``cgpdm`` (never the other way round).

- :class:`ClothModel`: a latent dynamics model (CGPDM API) of the held cloth in world-frame
  meshes, fit in the ``"held_edge"`` or ``"world"`` frame; :class:`ClothRollout` its batched output.
- :func:`select_model`: latent dimension, structure, frame and fit options chosen by open-loop
  error on held-out validation sequences.
- :mod:`agents.experiments`: the paper's experimental protocol (splits, open-loop errors, a
  cached, parallel sweep: :func:`sim_jobs`, :func:`loo_jobs`, :func:`run_fits`);
  :mod:`agents.experiment_report` its tables and figures; :mod:`agents.stats` mean ± CI and
  t-test stars (``scripts/reproduce_paper.py`` runs it all).
- The surrogate and agents: :class:`CGPDMSurrogateEnv` (``cloth_gym/CGPDMSurrogate-v0``),
  :class:`VecCGPDMSurrogate` (SB3 ``VecEnv``), :class:`LatentObservationWrapper` (filtered latent
  observations of the true env), :class:`NormalizeAction`; :class:`CEMPlanner` / :class:`MPCPolicy`;
  :class:`MinJerkController`, :class:`RandomPolicy`; :func:`train_in_surrogate`,
  :func:`train_on_true_sim`, :class:`SB3Policy`; :class:`LatentPolicy` / :func:`train_latent_policy`
  (a policy trained by back-propagation through the model); :func:`evaluate_on_true_sim`; the model-based loop
  :func:`run_mbrl` / :class:`MBRLConfig`.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "FRAMES": "agents.cloth_model",
    "HELD_NODES": "agents.cloth_model",
    "ClothModel": "agents.cloth_model",
    "ClothRollout": "agents.cloth_model",
    "register_inner_model": "agents.cloth_model",
    "Candidate": "agents.selection",
    "SelectionResult": "agents.selection",
    "SelectionRow": "agents.selection",
    "select_model": "agents.selection",
    "validation_error": "agents.selection",
    "FitSpec": "agents.experiments",
    "loo_jobs": "agents.experiments",
    "run_fits": "agents.experiments",
    "sim_jobs": "agents.experiments",
    "trajectory_errors": "agents.experiments",
    "mean_ci": "agents.stats",
    "significance_stars": "agents.stats",
    "ttest": "agents.stats",
    "MinJerkController": "agents.baselines",
    "RandomPolicy": "agents.baselines",
    "evaluate_on_true_sim": "agents.evaluation",
    "markdown_table": "agents.evaluation",
    "LatentPolicy": "agents.latent_policy",
    "LatentPolicyConfig": "agents.latent_policy",
    "train_latent_policy": "agents.latent_policy",
    "MBRLConfig": "agents.mbrl",
    "fit_cloth_model": "agents.mbrl",
    "initial_episodes": "agents.mbrl",
    "mpc_agent": "agents.mbrl",
    "run_mbrl": "agents.mbrl",
    "CEMPlanner": "agents.mpc",
    "MPCPolicy": "agents.mpc",
    "EpisodeBatch": "agents.rollouts",
    "run_episodes": "agents.rollouts",
    "SB3Policy": "agents.sb3",
    "train_in_surrogate": "agents.sb3",
    "train_on_true_sim": "agents.sb3",
    "CGPDMSurrogateEnv": "agents.surrogate",
    "SurrogateBatch": "agents.surrogate",
    "VecCGPDMSurrogate": "agents.vec_surrogate",
    "LatentObservationWrapper": "agents.wrappers",
    "NormalizeAction": "agents.wrappers",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """The public names, imported on first use (``import agents`` loads no submodule, SB3 or PyBullet)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'agents' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
