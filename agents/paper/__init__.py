"""The paper's experimental protocol: splits, open-loop errors and a cached, parallel sweep
(:mod:`~agents.paper.experiments`; its disk cache :mod:`~agents.paper.cache`, its local and Ray
backends :mod:`~agents.paper.executors`), its tables and figures (:mod:`~agents.paper.experiment_report`)
and t-tests with the paper's stars (:mod:`~agents.paper.stats`); the whole reproduction, datasets to tables,
figures and timing (:mod:`~agents.paper.reproduction`), is what ``scripts/reproduce_paper.py`` runs.

May import :mod:`agents.model`, :mod:`agents.control` and :mod:`agents.loop`; nothing else in
``agents`` imports it. Names are imported on first use (see :mod:`agents`).
"""

from __future__ import annotations

from agents import _lazy_exports

_EXPORTS = {
    "FitSpec": "agents.paper.experiments",
    "loo_jobs": "agents.paper.experiments",
    "run_fits": "agents.paper.experiments",
    "sim_jobs": "agents.paper.experiments",
    "trajectory_errors": "agents.paper.experiments",
    "ReproductionConfig": "agents.paper.reproduction",
    "run_reproduction": "agents.paper.reproduction",
    "write_reproduction": "agents.paper.reproduction",
    "significance_stars": "agents.paper.stats",
    "ttest": "agents.paper.stats",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS)
