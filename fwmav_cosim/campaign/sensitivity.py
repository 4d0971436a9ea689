"""Global sensitivity analysis: which uncertain parameter drives each metric
(docs/sensitivity.md).

A scenario's ``[sensitivity]`` table::

    [sensitivity]
    method = "sobol"      # or "morris"; --method overrides
    samples = 256         # Sobol': base samples N (a power of 2), N (d + 2) runs;
                          # Morris: trajectories r, r (d + 1) runs; --samples overrides
    seed = 0              # --seed overrides
    levels = 4            # Morris grid levels (even)
    bootstrap = 1000      # resamples for the confidence intervals
    confidence = 0.95
    outputs = []          # FMU outputs whose end value is a metric too
    [sensitivity.parameters]   # as [montecarlo.parameters]
    "plant.mass" = { dist = "uniform", low_rel = 0.9, high_rel = 1.1 }

SALib makes the designs and the estimators, on the unit cube: each parameter's point u in
[0, 1] is mapped to its value by its inverse distribution function
(:meth:`.parameters.Parameter.from_unit`). Sobol' indices do not change under such a
map of independent inputs, so S1 and ST are those of the declared distributions. Morris's
elementary effects are then in the metric's unit for a move across the whole range (mu*
of ``y = a x`` with x in [low, high] is |a| (high - low)); Morris needs bounded
(uniform) parameters. The runs go through the same campaign path as Monte Carlo
(:mod:`.sensitivity_campaign`, :func:`.execute.run_campaign`: cluster, parts on disk,
``--resume``).
"""

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError
from ..scenario import Checker
from .parameters import parse_outputs, parse_parameters
from .plans import CampaignDesign, check_seed
from .summary import campaign_metrics, column_unit

__all__ = ["METHODS", "SensitivityPlan", "parse_sensitivity", "unit_design",
           "sensitivity_design", "estimate", "analyze"]

METHODS = ("sobol", "morris")
"""The sensitivity methods: variance-based Sobol' indices, Morris elementary effects."""

_TOP_KEYS = {"method", "samples", "seed", "levels", "bootstrap", "confidence", "parameters",
             "outputs"}
_DEFAULT_SAMPLES = {"sobol": 256, "morris": 20}


@dataclass(frozen=True)
class SensitivityPlan:
    """A validated ``[sensitivity]`` table (see the module's docstring)."""

    method: str
    samples: int
    seed: int
    levels: int
    bootstrap: int
    confidence: float
    parameters: tuple
    outputs: tuple = ()

    @property
    def names(self):
        return [p.name for p in self.parameters]

    def runs(self):
        """Runs of the design: N (d + 2) for Sobol' (first and total order), r (d + 1) for
        Morris."""
        d = len(self.parameters)
        return self.samples * (d + 2) if self.method == "sobol" else self.samples * (d + 1)


def parse_sensitivity(scenario, model_descriptions, method=None, samples=None, seed=None):
    """Validate a scenario's ``[sensitivity]`` table against its FMUs; ``method``,
    ``samples``, ``seed`` (command-line options, None: the table's) override it. The
    table's ``samples`` belong to its ``method``: another ``method`` without ``samples``
    takes that method's default (Sobol' 256, Morris 20).

    Raises
    ------
    ScenarioError
        Naming the field and what is allowed.
    """
    check = Checker(scenario.label)
    doc = scenario.sensitivity or {}
    check.unknown_keys(doc, _TOP_KEYS, "sensitivity")
    table_method = check.choice(doc, "method", METHODS, where="sensitivity", default="sobol")
    table_samples = check.integer(doc, "samples", "sensitivity", minimum=2)
    method = method or table_method
    if method not in METHODS:
        check.fail(f"--method = {method!r}: must be one of {', '.join(map(repr, METHODS))}")
    if samples is not None:
        n = samples
    elif table_samples is not None and method == table_method:
        n = table_samples
    else:                           # the table's samples are for its own method
        n = _DEFAULT_SAMPLES[method]
    seed = check_seed(seed if seed is not None else
                      check.integer(doc, "seed", "sensitivity", default=0, minimum=0))
    levels = check.integer(doc, "levels", "sensitivity", default=4, minimum=2)
    bootstrap = check.integer(doc, "bootstrap", "sensitivity", default=1000, minimum=10)
    confidence = check.number(doc, "confidence", "sensitivity", default=0.95)
    parameters = parse_parameters(check, scenario, model_descriptions, doc, "sensitivity")
    outputs = parse_outputs(check, scenario, model_descriptions, doc, "sensitivity")
    _check_design(check, method, n, levels, confidence, parameters,
                  samples_name="--samples" if samples is not None else "sensitivity.samples")
    return SensitivityPlan(method, n, seed, levels, bootstrap, confidence, parameters, outputs)


def _check_design(check, method, n, levels, confidence, parameters,
                  samples_name="sensitivity.samples"):
    """The checks that depend on the method (``samples_name``: how the sample size was
    given, the table's key or the command-line option)."""
    if len(parameters) < 2:
        check.fail(f"sensitivity.parameters: {len(parameters)} parameter(s); a sensitivity "
                   "analysis ranks at least 2 ('role.variable' = { dist = ..., ... })")
    if not 0.0 < confidence < 1.0:
        check.fail(f"sensitivity.confidence = {confidence!r}: must be in (0, 1), e.g. 0.95")
    if method == "sobol" and (n < 2 or n & (n - 1)):
        below = 1 << max(1, n.bit_length() - 1)
        check.fail(f"{samples_name} = {n!r}: Sobol' base samples must be a power of 2 "
                   f"(the Sobol' sequence's balance), e.g. {below} or {2 * below}")
    if method == "morris":
        if n < 2:
            check.fail(f"{samples_name} = {n!r}: Morris needs at least 2 trajectories (sigma, "
                       "the spread of the elementary effects, takes two), e.g. 20")
        if levels % 2:
            check.fail(f"sensitivity.levels = {levels!r}: Morris levels must be even "
                       "(e.g. 4), so that every step is of the same size")
        unbounded = [p.name for p in parameters if p.dist != "uniform"]
        if unbounded:
            check.fail(f"sensitivity.parameters: {', '.join(unbounded)}: Morris screens "
                       "bounded ranges; give them dist = 'uniform' (low/high, low_rel/high_rel "
                       "or perturb_low/perturb_high)")


def _problem(plan):
    return {"num_vars": len(plan.parameters), "names": plan.names,
            "bounds": [[0.0, 1.0]] * len(plan.parameters)}


def unit_design(plan):
    """The SALib design on the unit cube: runs x parameters (Saltelli's scheme on a scrambled
    Sobol' sequence, or Morris trajectories), from ``plan.seed``."""
    import warnings
    problem = _problem(plan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if plan.method == "sobol":
            from SALib.sample import sobol
            return sobol.sample(problem, plan.samples, calc_second_order=False,
                                scramble=True, seed=plan.seed)
        from SALib.sample import morris
        return morris.sample(problem, plan.samples, num_levels=plan.levels, seed=plan.seed)


def sensitivity_design(plan):
    """The :class:`.execute.CampaignDesign` of a plan: the unit design mapped to each
    parameter's values."""
    unit = unit_design(plan)
    samples = np.array([[p.from_unit(u) for p, u in zip(plan.parameters, row)]
                        for row in unit], float)
    return CampaignDesign(
        kind="sensitivity", table="sensitivity", names=plan.names, samples=samples,
        seed=plan.seed, outputs=plan.outputs,
        identity=dict(method=plan.method, samples=plan.samples,
                      **({"levels": plan.levels} if plan.method == "morris" else {})),
        metadata=dict(parameters=[p.describe() for p in plan.parameters],
                      outputs=list(plan.outputs)))


def estimate(plan, unit, y):
    """SALib's estimators for one metric.

    Parameters
    ----------
    plan : SensitivityPlan
    unit : numpy.ndarray
        The unit design (:func:`unit_design`), runs x parameters.
    y : numpy.ndarray
        The metric of every run, in design order (finite).

    Returns
    -------
    dict
        By parameter: ``S1``, ``S1_conf``, ``ST``, ``ST_conf`` (Sobol'; ``*_conf`` the half
        width of the bootstrap interval) or ``mu``, ``mu_star``, ``mu_star_conf``, ``sigma``
        (Morris).
    """
    import warnings
    problem = _problem(plan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if plan.method == "sobol":
            from SALib.analyze import sobol
            res = sobol.analyze(problem, y, calc_second_order=False,
                                num_resamples=plan.bootstrap, conf_level=plan.confidence,
                                seed=plan.seed)
            keys = ("S1", "S1_conf", "ST", "ST_conf")
        else:
            from SALib.analyze import morris
            res = morris.analyze(problem, unit, y, num_resamples=plan.bootstrap,
                                 conf_level=plan.confidence, num_levels=plan.levels,
                                 seed=plan.seed)
            keys = ("mu", "mu_star", "mu_star_conf", "sigma")
    return {n: {k: _finite(res[k][j]) for k in keys} for j, n in enumerate(plan.names)}


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _metric_entry(plan, unit, rows, metric, units):
    """One metric's entry of ``sensitivity.json``."""
    values = [r.get(metric) for r in rows]
    entry = dict(unit=units, runs=len(rows), indices=None, note="")
    missing = sum(1 for v in values if v is None or not math.isfinite(v))
    if missing == len(rows):
        entry["note"] = "no run has a value (the scenario does not give this metric)"
        return entry
    if missing:
        entry["note"] = (f"{missing} of {len(rows)} runs have no value (the metric is not "
                         "defined for them: no recovery before the end, a run that failed, or "
                         "no gust found in the run, e.g. a zero amplitude, where a "
                         "[disturbance] start_time defines the gust's window): the "
                         "estimators need every run of the design")
        return entry
    y = np.asarray(values, float)
    if np.ptp(y) == 0.0:
        entry["note"] = f"the metric is the same ({y[0]!r}) in every run: nothing to rank"
        return entry
    entry["indices"] = estimate(plan, unit, y)
    return entry


def analyze(plan, result):
    """The ``sensitivity.json`` content: for every metric of the campaign's table the
    indices of every parameter (or a note why not), with the method, sample size, seed,
    interval level and units."""
    unit = unit_design(plan)
    rows = sorted(result.rows, key=lambda r: r["index"])
    if [r["index"] for r in rows] != list(range(len(unit))):
        raise ScenarioError(f"{result.scenario.label}: the runs table does not hold every run "
                            f"of the design ({len(rows)} of {len(unit)})")
    metrics = {m: _metric_entry(plan, unit, rows, m, column_unit(result, m))
               for m in campaign_metrics(result)}
    return dict(
        scenario=result.scenario.name, method=plan.method, samples=plan.samples,
        runs=len(rows), seed=plan.seed, bootstrap=plan.bootstrap,
        confidence=plan.confidence, **({"levels": plan.levels} if plan.method == "morris"
                                       else {}),
        parameters=plan.names,
        distributions={p.name: dict(p.describe(), unit=column_unit(result, p.name))
                       for p in plan.parameters},
        index_units=_INDEX_UNITS[plan.method], metrics=metrics)


_INDEX_UNITS = {
    "sobol": "S1, ST: dimensionless shares of the metric's variance (first order: the "
             "parameter alone; total: with all its interactions); *_conf: half width of the "
             "bootstrap confidence interval",
    "morris": "mu, mu_star, sigma, mu_star_conf: in the metric's unit, for a move of the "
              "parameter across its whole range (the unit cube's elementary effects)",
}
