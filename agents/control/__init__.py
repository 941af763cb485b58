"""Everything that acts on the cloth: the learned surrogate envs, the latent observation filter and
action wrappers, the reference controllers, MPC, the Stable-Baselines3 glue and latent policies.

- :mod:`~agents.control.surrogate` (:class:`CGPDMSurrogateEnv`, :class:`SurrogateBatch`, the latent
  observation layout :class:`LatentLayout`), :mod:`~agents.control.vec_surrogate`
  (:class:`VecCGPDMSurrogate`), :mod:`~agents.control.wrappers` (:class:`LatentObservationWrapper`,
  :class:`NormalizeAction`);
- :mod:`~agents.control.baselines` (:class:`MinJerkController`, :class:`RandomPolicy`),
  :mod:`~agents.control.mpc` (:class:`CEMPlanner`, :class:`MPCPolicy`; the task's cost and rollouts) over
  the generic optimisers of :mod:`~agents.control.cem` (``CEMOptimizer``, ``MPPIOptimizer``: a cost callable);
- :mod:`~agents.control.sb3` (:func:`train_in_surrogate`, :func:`train_on_true_sim`,
  :class:`SB3Policy`), :mod:`~agents.control.policy_io` (policy files without pickle);
- :mod:`~agents.control.latent_policy` (:class:`LatentPolicy`, :func:`train_latent_policy`), trained
  through :mod:`~agents.control.differentiable`, optionally from real latent states
  (:mod:`~agents.control.branching`: :class:`BranchStarts`, :func:`branch_starts`).

May import :mod:`agents.model` only. Names are imported on first use (see :mod:`agents`).
"""

from __future__ import annotations

from agents import _lazy_exports

_EXPORTS = {
    "CGPDMSurrogateEnv": "agents.control.surrogate",
    "LatentLayout": "agents.control.surrogate",
    "SurrogateBatch": "agents.control.surrogate",
    "VecCGPDMSurrogate": "agents.control.vec_surrogate",
    "LatentObservationWrapper": "agents.control.wrappers",
    "NormalizeAction": "agents.control.wrappers",
    "MinJerkController": "agents.control.baselines",
    "RandomPolicy": "agents.control.baselines",
    "CEMPlanner": "agents.control.mpc",
    "MPCPolicy": "agents.control.mpc",
    "SB3Policy": "agents.control.sb3",
    "train_in_surrogate": "agents.control.sb3",
    "train_on_true_sim": "agents.control.sb3",
    "load_agent": "agents.control.policy_io",
    "load_policy": "agents.control.policy_io",
    "save_policy": "agents.control.policy_io",
    "LatentPolicy": "agents.control.latent_policy",
    "LatentPolicyConfig": "agents.control.latent_policy",
    "train_latent_policy": "agents.control.latent_policy",
    "BranchStarts": "agents.control.branching",
    "branch_starts": "agents.control.branching",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS)
