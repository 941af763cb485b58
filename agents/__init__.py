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
"""

from agents.cloth_model import FRAMES, HELD_NODES, ClothModel, ClothRollout, register_inner_model
from agents.selection import Candidate, SelectionResult, SelectionRow, select_model, validation_error
from agents.experiments import FitSpec, loo_jobs, run_fits, sim_jobs, trajectory_errors
from agents.stats import mean_ci, significance_stars, ttest

__all__ = [
    "FRAMES",
    "FitSpec",
    "HELD_NODES",
    "Candidate",
    "ClothModel",
    "ClothRollout",
    "SelectionResult",
    "SelectionRow",
    "loo_jobs",
    "mean_ci",
    "register_inner_model",
    "run_fits",
    "select_model",
    "significance_stars",
    "sim_jobs",
    "trajectory_errors",
    "ttest",
    "validation_error",
]
