"""Campaigns of a scenario on dask.distributed: Monte Carlo and global sensitivity analysis.

One job a module; each imports only modules above it in this list (no import cycle):

- :mod:`.parameters`: the uncertain parameters table (distributions, nominal values, checks)
  and the recorded outputs, shared by ``[montecarlo]`` and ``[sensitivity]``;
- :mod:`.plans`: what a campaign runs (:class:`~.plans.CampaignDesign`) and the Monte Carlo
  sampling plans (random, Latin hypercube, scrambled Sobol');
- :mod:`.runs`: one run of a sample, reduced to a row (status, metrics);
- :mod:`.summary`: statistics and units of the runs table;
- :mod:`.sensitivity`: the ``[sensitivity]`` table, SALib's designs and estimators;
- :mod:`.store`: the campaign folder, parts written as runs finish, ``--resume``;
- :mod:`.cluster`: the dask cluster, the FMUs' bytes to the workers, the worker's task;
- :mod:`.execute`: a campaign's samples run on the cluster into the store;
- :mod:`.figures`: the figures of a campaign;
- :mod:`.montecarlo`, :mod:`.sensitivity_campaign`: a Monte Carlo / a sensitivity campaign,
  run and written.

The names below are loaded on first use, so ``from fwmav_cosim.campaign.plans import
PLANS`` does not import dask.
"""

import importlib

_EXPORTS = {
    "parameters": ("DISTRIBUTIONS", "Parameter"),
    "plans": ("PLANS", "CampaignDesign", "MonteCarloPlan", "parse_montecarlo", "sample"),
    "runs": ("METRIC_KEYS", "DISTURBANCE_KEYS", "METRIC_UNITS", "run_one", "scenario_for_run"),
    "summary": ("summarize", "column_label"),
    "sensitivity": ("METHODS", "SensitivityPlan", "parse_sensitivity", "analyze"),
    "execute": ("CampaignResult", "CampaignInterrupted", "run_campaign", "default_batch_size"),
    "montecarlo": ("MonteCarloResult", "run_montecarlo", "write_montecarlo", "runs_per_second"),
    "sensitivity_campaign": ("run_sensitivity", "write_sensitivity"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)


def __dir__():
    return __all__
