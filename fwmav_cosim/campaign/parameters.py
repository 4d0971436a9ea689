"""The uncertain parameters of a campaign: the ``parameters`` table shared by
``[montecarlo]`` and ``[sensitivity]`` (docs/montecarlo.md, docs/sensitivity.md).

Each entry ``"role.variable" = { dist = ..., <one form's keys> }`` names a Real parameter or
input of one of the scenario's FMUs and its distribution, in one of three forms: absolute
values, relative to the nominal value (``*_rel``, factors) or offsets added to it
(``perturb_*``). Every check goes through the scenario's :class:`scenario.Checker`, so a
message names the field and what is allowed. A parameter maps a standard normal and a
standard uniform (:meth:`Parameter.value`, the random plan) or a point of the unit interval
(:meth:`Parameter.from_unit`, the Latin hypercube, Sobol' and sensitivity plans) to its value.
"""

import math
from dataclasses import dataclass
from statistics import NormalDist

from ..errors import ScenarioError
from ..scenario import Checker, effective_start, require_in_range

__all__ = ["DISTRIBUTIONS", "Parameter", "parse_parameters", "parse_outputs", "out_of_range"]

# dist -> form -> (required keys, optional keys with defaults)
DISTRIBUTIONS = {
    "normal": {
        "absolute": (("mean", "std"), {}),
        "relative": (("mean_rel", "std_rel"), {}),
        "perturb": (("perturb_std",), {"perturb_mean": 0.0}),
    },
    "uniform": {
        "absolute": (("low", "high"), {}),
        "relative": (("low_rel", "high_rel"), {}),
        "perturb": (("perturb_low", "perturb_high"), {}),
    },
}
"""The distributions and their three forms: absolute values, relative to the nominal value
(``*_rel``, factors), or offsets added to it (``perturb_*``)."""

_SPREADS = ("std", "std_rel", "perturb_std")     # >= 0
_UNIT_EDGE = 1e-12                               # a unit point of 0 or 1 maps to a finite normal
_STANDARD_NORMAL = NormalDist()


@dataclass(frozen=True)
class Parameter:
    """One sampled start value.

    Parameters
    ----------
    name : str
        ``role.variable``.
    dist : str
        ``normal`` or ``uniform``.
    form : str
        ``absolute``, ``relative`` or ``perturb``.
    args : dict of str to float
        The distribution's numbers, as written (e.g. ``mean_rel``, ``std_rel``).
    nominal : float
        The value the scenario gives the variable without a campaign (its start value,
        or the modelDescription's declared start plus any perturbation).
    """

    name: str
    dist: str
    form: str
    args: dict
    nominal: float

    @property
    def role(self):
        return self.name.split(".")[0]

    @property
    def variable(self):
        return self.name.split(".")[1]

    def _location_scale(self):
        """(location, scale) of the distribution: mean and std of a normal, low and
        high - low of a uniform, in the variable's unit."""
        a, n = self.args, self.nominal
        if self.dist == "normal":
            if self.form == "absolute":
                return a["mean"], a["std"]
            if self.form == "relative":
                return n * a["mean_rel"], n * a["std_rel"]
            return n + a["perturb_mean"], a["perturb_std"]
        if self.form == "absolute":
            return a["low"], a["high"] - a["low"]
        if self.form == "relative":
            return n * a["low_rel"], n * (a["high_rel"] - a["low_rel"])
        return n + a["perturb_low"], a["perturb_high"] - a["perturb_low"]

    def value(self, z, u):
        """The sample from a standard normal ``z`` and a standard uniform ``u`` (the random
        plan; the same arithmetic as ever, so a seed gives the values it always gave)."""
        a, n = self.args, self.nominal
        if self.dist == "normal":
            if self.form == "absolute":
                return a["mean"] + a["std"] * z
            if self.form == "relative":
                return n * (a["mean_rel"] + a["std_rel"] * z)
            return n + a["perturb_mean"] + a["perturb_std"] * z
        if self.form == "absolute":
            return a["low"] + (a["high"] - a["low"]) * u
        if self.form == "relative":
            return n * (a["low_rel"] + (a["high_rel"] - a["low_rel"]) * u)
        return n + a["perturb_low"] + (a["perturb_high"] - a["perturb_low"]) * u

    def from_unit(self, u):
        """The value at the quantile ``u`` in [0, 1] (inverse distribution function; a
        normal's 0 and 1 are moved 1e-12 inside so that the value stays finite)."""
        loc, scale = self._location_scale()
        if self.dist == "normal":
            u = min(max(float(u), _UNIT_EDGE), 1.0 - _UNIT_EDGE)
            return loc + scale * _STANDARD_NORMAL.inv_cdf(u)
        return loc + scale * float(u)

    def describe(self):
        """JSON-able: name, dist, form, args, nominal."""
        return dict(name=self.name, dist=self.dist, form=self.form, args=self.args,
                    nominal=self.nominal)


def parse_parameters(check, scenario, model_descriptions, doc, table):
    """The ``<table>.parameters`` entries of ``doc`` (``table``: ``montecarlo`` or
    ``sensitivity``), in file order.

    Raises
    ------
    ScenarioError
        Naming the field: unknown keys, unknown distributions or variables, a form mixed
        with another, std < 0, high < low, a relative form on a variable whose nominal value
        is 0, a variable that is not a Real parameter or input.
    """
    params = check.table(doc, "parameters", table, default={},
                         usage='"role.variable" = { dist = ..., ... }')
    return tuple(_parameter(check, scenario, model_descriptions, f"{table}.parameters", name,
                            spec) for name, spec in params.items())


def _parameter(check, scenario, model_descriptions, prefix, name, spec):
    """One ``<prefix>."role.variable" = { dist = ..., ... }`` entry."""
    where = f'{prefix}."{name}"'
    role, var = check.reference(name, where)
    check.role(role, scenario.fmus, where, name)
    md = model_descriptions[role]
    variable = _sampled_variable(check, where, name, md, scenario.fmus[role].path.name, var)
    if not isinstance(spec, dict):
        check.fail(f"{where} = {spec!r}: must be an inline table {{ dist = 'normal' | "
                   "'uniform', ... }")
    dist = check.choice(spec, "dist", tuple(DISTRIBUTIONS), where=where)
    form = _form(check, where, dist, spec)
    required, optional = DISTRIBUTIONS[dist][form]
    args = {k: check.number(spec, k, where, required=True,
                            minimum=0 if k in _SPREADS else None) for k in required}
    args.update({k: check.number(spec, k, where, default=d, minimum=0 if k in _SPREADS else None)
                 for k, d in optional.items()})
    for low, high in (("low", "high"), ("low_rel", "high_rel"), ("perturb_low", "perturb_high")):
        if low in args and args[high] < args[low]:
            check.fail(f"{where}.{high} = {args[high]!r}: must be >= {low} = {args[low]!r}")
    nominal = _nominal(check, where, name, effective_start(scenario.fmus[role], md)
                       .get(var, variable.start), dist, form)
    return Parameter(name, dist, form, args, nominal)


def _sampled_variable(check, where, name, md, file_name, var):
    """The model variable a parameter samples: a Real parameter or input of its FMU."""
    variables = {v.name: v for v in md.modelVariables}
    if var not in variables:
        check.fail(f"{where}: unknown variable '{name}' in {file_name}"
                   f"{Checker.hint(var, variables)}")
    v = variables[var]
    if v.type != "Real" or v.causality not in ("parameter", "input"):
        check.fail(f"{where}: '{name}' is a {v.type} {v.causality}; only Real parameters and "
                   "inputs can be sampled")
    return v


def _form(check, where, dist, spec):
    """Which form of ``dist`` (absolute, relative, perturb) the keys of ``spec`` give."""
    forms = DISTRIBUTIONS[dist]
    keys = set(spec) - {"dist"}
    matching = [f for f, (req, opt) in forms.items() if keys & (set(req) | set(opt))]
    if len(matching) != 1:
        allowed = "; ".join(f"{f}: {', '.join(req + tuple(opt))}" for f, (req, opt) in
                            forms.items())
        check.fail(f"{where}: give the keys of exactly one form of a {dist} distribution "
                   f"(got {', '.join(sorted(keys)) or 'none'}); forms: {allowed}")
    form = matching[0]
    required, optional = forms[form]
    unknown = keys - set(required) - set(optional)
    if unknown:
        check.fail(f"{where}: unknown key(s) {', '.join(sorted(unknown))} for a {dist} "
                   f"distribution ({form} form: {', '.join(required + tuple(optional))})")
    missing = [k for k in required if k not in spec]
    if missing:
        check.fail(f"{where}: missing key(s) {', '.join(missing)} ({dist}, {form} form: "
                   f"{', '.join(required + tuple(optional))})")
    return form


def _nominal(check, where, name, value, dist, form):
    """The nominal value a relative or perturb form scales or offsets."""
    absolute = ", ".join(DISTRIBUTIONS[dist]["absolute"][0])
    try:
        nominal = float(value)
    except (TypeError, ValueError):
        nominal = math.nan
    if not math.isfinite(nominal) and form != "absolute":
        check.fail(f"{where}: '{name}' has no finite nominal value (no start value in the "
                   f"scenario nor a declared start); use the absolute form ({absolute})")
    if form == "relative" and nominal == 0.0:
        check.fail(f"{where}: '{name}' has the nominal value 0, so a relative distribution "
                   f"gives only 0; use the absolute ({absolute}) or perturb "
                   f"({', '.join(DISTRIBUTIONS[dist]['perturb'][0])}) form")
    return nominal


def parse_outputs(check, scenario, model_descriptions, doc, table):
    """``<table>.outputs``: FMU outputs (``role.variable``, Real) whose value at the end of
    each run is recorded as a metric column, besides the tracking and disturbance metrics."""
    names = doc.get("outputs", [])
    where = f"{table}.outputs"
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        check.fail(f"{where} = {names!r}: must be a list of \"role.variable\" strings (FMU "
                   "outputs recorded at the end of each run)")
    for name in names:
        role, var = check.reference(name, where)
        check.role(role, scenario.fmus, where, name)
        variables = {v.name: v for v in model_descriptions[role].modelVariables}
        if var not in variables:
            check.fail(f"{where}: unknown variable '{name}' in "
                       f"{scenario.fmus[role].path.name}{Checker.hint(var, variables)}")
        v = variables[var]
        if v.type != "Real" or v.causality != "output":
            check.fail(f"{where}: '{name}' is a {v.type} {v.causality}; only Real outputs "
                       "can be recorded as metrics")
    if len(set(names)) != len(names):
        check.fail(f"{where} = {names!r}: an output is listed twice")
    return tuple(names)


def out_of_range(scenario, names, values, model_descriptions, table="montecarlo"):
    """``(role, message)`` for the first sampled value outside its variable's
    modelDescription min and max (the scenario's own check, :func:`scenario.require_in_range`),
    else None: such a run is recorded as failed without being flown."""
    check = Checker(scenario.label)
    for name, value in zip(names, values):
        role, var = name.split(".")
        variable = {v.name: v for v in model_descriptions[role].modelVariables}[var]
        try:
            require_in_range(check, f'{table}.parameters."{name}": the sample', name,
                             float(value), variable)
        except ScenarioError as exc:
            return role, f"{exc} (not flown)"
    return None
