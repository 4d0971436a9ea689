"""Sampling plans of a Monte Carlo campaign: the ``[montecarlo]`` table and its samples.

``plan`` (``--plan``) chooses how the runs cover the parameters' distributions:

- ``random`` (default): ``numpy.random.Generator(PCG64(seed))``, row i from the i-th draw
  of ``len(parameters)`` standard normals and then as many standard uniforms, so the first
  k rows do not depend on the number of runs;
- ``lhs``: a Latin hypercube of ``runs`` points (``scipy.stats.qmc.LatinHypercube``,
  seeded), each column stratified into ``runs`` equal-probability bins; the whole design
  depends on ``runs``;
- ``sobol``: a scrambled Sobol' sequence (``scipy.stats.qmc.Sobol``, Owen scrambling,
  seeded), a prefix of one sequence (balanced for a power of 2 runs).

The quasi-random plans give points of the unit cube, mapped to each parameter's value by
its inverse distribution function (:meth:`parameters.Parameter.from_unit`). Samples are
drawn up front in the client, so the plan, its seed and the number of runs fix every run's
values (recorded in ``campaign.json`` and the table's metadata; ``--resume`` needs them the
same).
"""

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import ScenarioError
from ..scenario import Checker
from .parameters import parse_outputs, parse_parameters

__all__ = ["PLANS", "CampaignDesign", "MonteCarloPlan", "parse_montecarlo", "sample",
           "unit_cube", "check_seed"]

PLANS = ("random", "lhs", "sobol")
"""The sampling plans of a Monte Carlo campaign."""

_TOP_KEYS = {"seed", "runs", "plan", "parameters", "outputs"}


@dataclass(frozen=True)
class CampaignDesign:
    """What a campaign runs.

    Parameters
    ----------
    kind : str
        ``montecarlo`` or ``sensitivity``: the folder ``<name>_<kind>``.
    table : str
        The scenario table that declared it, for the messages.
    names : list of str
        Sampled parameters, ``role.variable``.
    samples : numpy.ndarray
        Runs x parameters: every run's values.
    seed : int
    outputs : tuple of str
        FMU outputs recorded as metrics (end values).
    identity : dict
        Further JSON-able entries that name the campaign (``plan``, ``method``, ...):
        ``--resume`` needs them the same.
    metadata : dict
        Further JSON-able schema metadata (``fwmav.<key>``), e.g. the parameters'
        distributions.
    """

    kind: str
    table: str
    names: list
    samples: np.ndarray
    seed: int
    outputs: tuple = ()
    identity: dict = dataclasses.field(default_factory=dict)
    metadata: dict = dataclasses.field(default_factory=dict)

    @property
    def runs(self):
        return int(self.samples.shape[0])


@dataclass(frozen=True)
class MonteCarloPlan:
    """A validated ``[montecarlo]`` table: ``seed``, ``runs`` (None: not given), the
    sampling ``plan`` (:data:`PLANS`), the parameters in file order and the extra
    ``outputs`` recorded as metrics."""

    seed: int
    runs: int | None
    parameters: tuple
    plan: str = "random"
    outputs: tuple = ()

    @property
    def names(self):
        return [p.name for p in self.parameters]


def check_seed(seed):
    """ScenarioError unless ``seed`` is an integer >= 0."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"seed = {seed!r}: must be an integer >= 0")
    return seed


def parse_montecarlo(scenario, model_descriptions):
    """Validate a scenario's ``[montecarlo]`` table against its FMUs.

    Parameters
    ----------
    scenario : Scenario
    model_descriptions : dict of str to ModelDescription
        By role (:func:`fwmav_cosim.master.prepare`).

    Returns
    -------
    MonteCarloPlan
        With no parameters if the scenario has no ``[montecarlo]`` table.

    Raises
    ------
    ScenarioError
        Naming the field and what is allowed (the scenario's :class:`scenario.Checker`).
    """
    check = Checker(scenario.label)
    doc = scenario.montecarlo or {}
    check.unknown_keys(doc, _TOP_KEYS, "montecarlo")
    seed = check.integer(doc, "seed", "montecarlo", default=0, minimum=0)
    runs = check.integer(doc, "runs", "montecarlo", minimum=1)
    plan = check.choice(doc, "plan", PLANS, where="montecarlo", default="random")
    parameters = parse_parameters(check, scenario, model_descriptions, doc, "montecarlo")
    if scenario.montecarlo is not None and not parameters:
        check.fail("montecarlo.parameters: none, so every run would fly the same flight; "
                   'declare the uncertain ones, e.g. "plant.mass" = { dist = "normal", '
                   "mean_rel = 1.0, std_rel = 0.05 } (docs/montecarlo.md)")
    outputs = parse_outputs(check, scenario, model_descriptions, doc, "montecarlo")
    return MonteCarloPlan(seed, runs, parameters, plan, outputs)


def sample(plan, runs, seed=None, kind=None):
    """All sampled values, one row per run index.

    Parameters
    ----------
    plan : MonteCarloPlan
    runs : int
    seed : int, optional
        None means ``plan.seed``.
    kind : str, optional
        One of :data:`PLANS`; None means ``plan.plan``.

    Returns
    -------
    numpy.ndarray
        Shape (runs, len(plan.parameters)); see the module's docstring for each plan.
    """
    seed = plan.seed if seed is None else seed
    kind = plan.plan if kind is None else kind
    if kind == "random":
        return _random_rows(plan.parameters, runs, seed)
    unit = unit_cube(kind, runs, len(plan.parameters), seed)
    return np.array([[p.from_unit(u) for p, u in zip(plan.parameters, row)] for row in unit],
                    float).reshape(runs, len(plan.parameters))


def _random_rows(parameters, runs, seed):
    rng = np.random.Generator(np.random.PCG64(seed))
    n = len(parameters)
    out = np.empty((runs, n))
    for i in range(runs):
        z = rng.standard_normal(n)
        u = rng.random(n)
        for j, p in enumerate(parameters):
            out[i, j] = p.value(z[j], u[j])
    return out


def unit_cube(kind, runs, dimensions, seed):
    """``runs`` points of the unit cube of a quasi-random plan (``lhs`` or ``sobol``)."""
    from scipy.stats import qmc
    if dimensions == 0:
        return np.empty((runs, 0))
    if kind == "lhs":
        return qmc.LatinHypercube(d=dimensions, rng=seed).random(runs)
    with warnings.catch_warnings():     # balance needs 2^m points; a prefix is still valid
        warnings.simplefilter("ignore", UserWarning)
        return qmc.Sobol(d=dimensions, scramble=True, rng=seed).random(runs)
