"""Episodes on an env (:func:`run_episodes`), evaluation on the true simulator
(:func:`evaluate_on_true_sim`, mean ± CI: :func:`mean_ci`) and the model-based RL loop
(:func:`run_mbrl` / :class:`MBRLConfig`: collect, fit a :class:`~agents.model.ClothModel`, act; its
checkpoint format in :mod:`agents.loop.checkpoint`) and the
checked recipe (:func:`run_recipe`: self-checks of model and policy, :mod:`agents.loop.checks`, and repair).

May import :mod:`agents.control` and :mod:`agents.model`. Names are imported on first use (see :mod:`agents`).
"""

from __future__ import annotations

from agents import _lazy_exports

_EXPORTS = {
    "EpisodeBatch": "agents.loop.rollouts",
    "run_episodes": "agents.loop.rollouts",
    "evaluate_on_true_sim": "agents.loop.evaluation",
    "markdown_table": "agents.loop.evaluation",
    "MeanCI": "agents.loop.stats",
    "mean_ci": "agents.loop.stats",
    "MBRLConfig": "agents.loop.mbrl",
    "fit_cloth_model": "agents.loop.mbrl",  # re-export of agents.model.presets
    "make_inner_model": "agents.loop.mbrl",
    "initial_episodes": "agents.loop.mbrl",
    "mpc_agent": "agents.loop.mbrl",
    "run_mbrl": "agents.loop.mbrl",
    "POLICY_LATENT_DIM": "agents.loop.mbrl",
    "choose_on_true_episodes": "agents.loop.policy_selection",
    "Check": "agents.loop.checks",
    "CheckThresholds": "agents.loop.checks",
    "RecipeConfig": "agents.loop.recipe",
    "RecipeResult": "agents.loop.recipe",
    "run_recipe": "agents.loop.recipe",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS)
