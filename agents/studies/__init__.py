"""Studies: experiments as package code (a frozen config, ``run(config) -> result``, ``report(result)``).

May import every other subpackage of :mod:`agents`; nothing imports it. Scripts are thin shims that
parse flags, build the config and call ``run``/``report``.

- :mod:`agents.studies.cache`: the per-(stage, seed) JSON cache and the local executor every study shares;
- :mod:`agents.studies.every_seed`: the checked recipe (:func:`agents.run_recipe`) on every training seed,
  each seed's figure, verdict and real steps (``scripts/policy_study.py --checked``).

Names are imported on first use (see :mod:`agents`).
"""

from __future__ import annotations

from agents import _lazy_exports

_EXPORTS = {
    "EverySeedConfig": "agents.studies.every_seed",
    "run_every_seed": "agents.studies.every_seed",
    "report_every_seed": "agents.studies.every_seed",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = _lazy_exports(__name__, _EXPORTS)
