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
  :func:`train_on_true_sim`, :class:`SB3Policy`; :func:`evaluate_on_true_sim`; the model-based loop
  :func:`run_mbrl` / :class:`MBRLConfig`.
"""

from agents.cloth_model import FRAMES, HELD_NODES, ClothModel, ClothRollout, register_inner_model
from agents.selection import Candidate, SelectionResult, SelectionRow, select_model, validation_error
from agents.experiments import FitSpec, loo_jobs, run_fits, sim_jobs, trajectory_errors
from agents.stats import mean_ci, significance_stars, ttest
from agents.baselines import MinJerkController, RandomPolicy
from agents.evaluation import evaluate_on_true_sim, markdown_table
from agents.mbrl import MBRLConfig, fit_cloth_model, initial_episodes, mpc_agent, run_mbrl
from agents.mpc import CEMPlanner, MPCPolicy
from agents.rollouts import EpisodeBatch, run_episodes
from agents.sb3 import SB3Policy, train_in_surrogate, train_on_true_sim
from agents.surrogate import CGPDMSurrogateEnv, SurrogateBatch
from agents.vec_surrogate import VecCGPDMSurrogate
from agents.wrappers import LatentObservationWrapper, NormalizeAction

__all__ = [
    "CEMPlanner",
    "CGPDMSurrogateEnv",
    "EpisodeBatch",
    "LatentObservationWrapper",
    "MBRLConfig",
    "MPCPolicy",
    "MinJerkController",
    "NormalizeAction",
    "RandomPolicy",
    "SB3Policy",
    "SurrogateBatch",
    "VecCGPDMSurrogate",
    "evaluate_on_true_sim",
    "fit_cloth_model",
    "initial_episodes",
    "markdown_table",
    "mpc_agent",
    "run_episodes",
    "run_mbrl",
    "train_in_surrogate",
    "train_on_true_sim",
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
