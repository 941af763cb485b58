"""Studies: experiments as package code (a frozen config, ``run(config) -> result``, ``report(result)``).

May import every other subpackage of :mod:`agents`; nothing imports it. Scripts are thin shims that
parse flags, build the config and call ``run``/``report``.

- :mod:`agents.studies.cache`: the per-(stage, seed) JSON cache and the local executor every study shares;
- :mod:`agents.studies.every_seed`: the checked recipe (:func:`agents.run_recipe`) on every training seed,
  each seed's figure, verdict and real steps (``scripts/policy_study.py --checked``);
- :mod:`agents.studies.models_benchmark`: the cloth's learned models per oscillation range (errors, horizons,
  calibration, fit cost; ``scripts/bench_models.py``);
- :mod:`agents.studies.balance`: the CGPDM fit defaults (balance λ, noise floor, latents, early stopping)
  along the L-BFGS iterations (``scripts/study_balance.py``);
- :mod:`agents.studies.mpc_benchmark`: MPC planner settings on the true sim, ms per control step and
  success, and the latent filters alone (``scripts/bench_mpc.py``);
- :mod:`agents.studies.env_benchmark`: control steps per second and reset time of the simulator, the env
  and vector envs, and each cloth's cost (``scripts/bench_env.py``);
- :mod:`agents.studies.compare_agents`: model-based vs model-free on the deadline transport, learning
  curves and a final table on the true sim (``scripts/compare_agents.py``);
- :mod:`agents.studies.quickstart`: the whole pipeline at small scale, data to a policy judged on the
  true sim (``scripts/quickstart.py``; its summary is the README's quickstart block).
- :mod:`agents.studies.adaptation`: the checked recipe on other cloths beside its from-scratch ceiling
  (``scripts/policy_study.py --checked --adapt``);
- :mod:`agents.studies.cgpdm_benchmark` and :mod:`agents.studies.scale_benchmark`: the CGPDM's fit, rollout and
  encode costs, and exact vs sparse fits past 20 trajectories (``scripts/bench_cgpdm.py``,
  ``scripts/bench_scale.py``), each case in its own interpreter (:mod:`agents.studies.isolated`);
- :mod:`agents.studies.task_qualification`: scripted min-jerk vs a model-based planner on the deadline
  transport (``scripts/qualify_task.py``);
- :mod:`agents.studies.train_agent`: one agent trained in a cloth model, judged on the true sim
  (``scripts/train_agent.py``);
- :mod:`agents.studies.bit_identity`: fixed-seed records of the cgpdm models and tiny studies, compared bit for
  bit across a refactoring (``scripts/check_bit_identity.py``);
- :mod:`agents.studies.docs_blocks`: the generated blocks of README.md and docs/*.md, filled from the files the
  studies write (``scripts/update_docs.py``).

Names are imported on first use (see :mod:`agents`).
"""

from __future__ import annotations

from agents import _lazy_exports

_EXPORTS = {
    "EverySeedConfig": "agents.studies.every_seed",
    "run_every_seed": "agents.studies.every_seed",
    "report_every_seed": "agents.studies.every_seed",
    "ModelsBenchmarkConfig": "agents.studies.models_benchmark",
    "run_models_benchmark": "agents.studies.models_benchmark",
    "report_models_benchmark": "agents.studies.models_benchmark",
    "run_fit_scaling": "agents.studies.models_benchmark",
    "report_fit_scaling": "agents.studies.models_benchmark",
    "BalanceConfig": "agents.studies.balance",
    "run_balance": "agents.studies.balance",
    "report_balance": "agents.studies.balance",
    "MPCBenchmarkConfig": "agents.studies.mpc_benchmark",
    "run_mpc_benchmark": "agents.studies.mpc_benchmark",
    "report_mpc_benchmark": "agents.studies.mpc_benchmark",
    "EnvBenchmarkConfig": "agents.studies.env_benchmark",
    "run_env_benchmark": "agents.studies.env_benchmark",
    "report_env_benchmark": "agents.studies.env_benchmark",
    "CompareAgentsConfig": "agents.studies.compare_agents",
    "run_compare_agents": "agents.studies.compare_agents",
    "report_compare_agents": "agents.studies.compare_agents",
    "QuickstartConfig": "agents.studies.quickstart",
    "run_quickstart": "agents.studies.quickstart",
    "report_quickstart": "agents.studies.quickstart",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS)
