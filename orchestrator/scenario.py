"""Loading and validating TOML scenario files.

A scenario names the FMUs by role (``plant``, ``controller``, ``reference``, or any other
name for an FMU outside the contract, declared with ``role = "extra"``), their start values,
the communication step, the master algorithm and what to record. See
``docs/orchestrator.md`` for the schema. Validation happens in two stages:
:func:`load_scenario` checks the file on its own (keys, types, ranges, FMU files);
:func:`validate_against_fmus` checks it against the FMUs' model descriptions (variable names,
start-value types, connection causalities). Every error names the file, the field and what is
allowed.
"""

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .contract import CLOSED_LOOP_CONNECTIONS, CONTRACT, closest, contract_outputs
from .errors import ScenarioError

__all__ = [
    "SCENARIO_DIR", "ALGORITHMS", "STEPPINGS", "FmuSpec", "Connection", "Bounds", "Scenario",
    "resolve_scenario_path", "list_scenarios", "load_scenario", "with_overrides",
    "validate_against_fmus", "effective_start", "closest",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
"""pathlib.Path: where the shipped scenarios live."""

ALGORITHMS = ("gauss-seidel", "jacobi")
STEPPINGS = ("fixed", "events")

_TOP_KEYS = {"name", "description", "start_time", "stop_time", "step", "algorithm", "stepping",
             "event_margin", "event_slack", "default_connections", "fmus", "outputs", "connections", "bounds",
             "disturbance", "montecarlo"}
_FMU_KEYS = {"path", "role", "start", "perturb"}
EXTRA_ROLE = "extra"
"""str: the ``role`` value that declares an FMU outside the contract (not checked)."""
_OUTPUT_KEYS = {"variables"}
_CONNECTION_KEYS = {"from", "to"}
_BOUND_KEYS = {"max_speed", "max_chi_error_deg"}
_DISTURBANCE_KEYS = {"wind_role", "start_time", "end_time", "vx_tolerance"}
_ROLE_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class FmuSpec:
    """One FMU of a scenario.

    Parameters
    ----------
    role : str
        Role name (the key under ``[fmus]``), also the FMU's instance name.
    path : pathlib.Path
        Resolved, existing ``.fmu`` file.
    start : dict of str to (float, int, bool or str)
        Start values / parameters by FMU variable name, applied before initialisation.
    perturb : dict of str to float
        Offsets added to the variables' declared start values (modelDescription), e.g.
        ``u_start = 0.05`` puts the plant 0.05 m/s off its default (trim) initial state.
    """

    role: str
    path: Path
    start: dict = field(default_factory=dict)
    perturb: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """A connection ``src_role.src_var -> dst_role.dst_var``."""

    src_role: str
    src_var: str
    dst_role: str
    dst_var: str

    def __str__(self):
        return f"{self.src_role}.{self.src_var} -> {self.dst_role}.{self.dst_var}"


@dataclass(frozen=True)
class Bounds:
    """Divergence bounds; None means not checked.

    Parameters
    ----------
    max_speed : float or None
        Bound on the plant's instantaneous ``hypot(vx, vz)``, m/s.
    max_chi_error_deg : float or None
        Bound on ``|chi - chi_ref|``, deg (chi_ref from the controller, else from the
        contract's formula 70 deg - 20 deg/(m/s) * vx_ref).
    """

    max_speed: float | None = None
    max_chi_error_deg: float | None = None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build it with :func:`load_scenario`.

    Parameters
    ----------
    name : str
        Scenario name (results go to ``<out>/<name>/``).
    source : pathlib.Path or None
        The TOML file, None if built in code.
    start_time, stop_time, step : float
        Seconds; ``step`` is the communication step (the maximum step for ``events``).
    algorithm : str
        One of :data:`ALGORITHMS`.
    stepping : str
        One of :data:`STEPPINGS`.
    fmus : dict of str to FmuSpec
        By role, in file order.
    connections : list of Connection
        The contract's closed-loop connections (if enabled and the roles exist) and the
        scenario's extra ones.
    outputs : list of str or None
        ``role.variable`` names to record; None means all contract outputs of every role.
    bounds : Bounds
    event_margin : float
        Seconds added to each event step so the psi crossing is really passed.
    event_slack : float
        Relative lengthening of each Gauss-Seidel event step, so that the crossing is passed
        even if the controller lowers f at the update that starts the step (by up to this
        fraction); the controller then acts at most ``slack`` half wingbeats late.
    description : str
    disturbance : dict or None
        The ``[disturbance]`` table (keys ``wind_role``, ``start_time``, ``end_time``,
        ``vx_tolerance``; see ``orchestrator/metrics.py``), None if absent.
    montecarlo : dict or None
        The raw ``[montecarlo]`` table, validated by ``orchestrator/montecarlo.py``; None if
        absent. A plain ``run`` ignores it.
    """

    name: str
    source: Path | None
    start_time: float
    stop_time: float
    step: float
    algorithm: str
    stepping: str
    fmus: dict
    connections: list
    outputs: list | None
    bounds: Bounds
    event_margin: float = 1e-9
    event_slack: float = 1e-3
    description: str = ""
    disturbance: dict | None = None
    montecarlo: dict | None = None

    @property
    def label(self):
        """str: file name used in error messages."""
        return self.source.name if self.source is not None else f"<scenario {self.name}>"


def _hint(name, candidates):
    matches = closest(name, candidates)
    return f" (did you mean {', '.join(repr(m) for m in matches)}?)" if matches else ""


def list_scenarios():
    """Names of the shipped scenarios in :data:`SCENARIO_DIR`, sorted."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def resolve_scenario_path(name_or_path):
    """Find a scenario file.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        An existing file, or a bare name resolved to ``orchestrator/scenarios/<name>.toml``.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ScenarioError
        If neither exists; the message lists the shipped scenarios.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path.resolve()
    if path.parent == Path(".") and path.suffix in ("", ".toml"):
        shipped = SCENARIO_DIR / f"{path.stem}.toml"
        if shipped.is_file():
            return shipped
    raise ScenarioError(
        f"scenario {str(name_or_path)!r} not found (neither a file nor a shipped scenario; "
        f"shipped: {', '.join(list_scenarios()) or 'none'})")


class _Checker:
    """Type/range checks that prefix messages with the file name."""

    def __init__(self, label):
        self.label = label

    def fail(self, msg):
        raise ScenarioError(f"{self.label}: {msg}")

    def keys(self, table, allowed, where):
        for key in table:
            if key not in allowed:
                prefix = f"{where}." if where else ""
                self.fail(f"unknown key '{prefix}{key}'{_hint(key, allowed)}; allowed keys"
                          f"{' in [' + where + ']' if where else ''}: {', '.join(sorted(allowed))}")

    def number(self, table, key, where="", default=None, required=False):
        name = f"{where}.{key}" if where else key
        if key not in table:
            if required:
                self.fail(f"missing required key '{name}' (a number, seconds)")
            return default
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(f"{name} = {value!r}: must be a number")
        if not math.isfinite(value):
            self.fail(f"{name} = {value!r}: must be finite")
        return float(value)

    def choice(self, table, key, allowed, default):
        value = table.get(key, default)
        if value not in allowed:
            self.fail(f"{key} = {value!r}: must be one of {', '.join(repr(a) for a in allowed)}")
        return value

    def string(self, table, key, where="", default=None, required=False):
        name = f"{where}.{key}" if where else key
        if key not in table:
            if required:
                self.fail(f"missing required key '{name}' (a string)")
            return default
        value = table[key]
        if not isinstance(value, str):
            self.fail(f"{name} = {value!r}: must be a string")
        return value


def _split_ref(check, text, field_name):
    if not isinstance(text, str) or text.count(".") != 1 or not all(text.split(".")):
        check.fail(f"{field_name} = {text!r}: must be a string 'role.variable'")
    return tuple(text.split("."))


def _check_times(check, start_time, stop_time, step, event_margin):
    if step <= 0:
        check.fail(f"step = {step!r}: must be > 0")
    if stop_time <= start_time:
        check.fail(f"stop_time {stop_time!r} is before start_time {start_time!r}: "
                   "stop_time must be > start_time")
    if step > stop_time - start_time:
        check.fail(f"step = {step!r}: must not exceed stop_time - start_time = "
                   f"{stop_time - start_time!r}")
    if event_margin <= 0 or event_margin >= step:
        check.fail(f"event_margin = {event_margin!r}: must be > 0 and < step")


def _check_role(check, name, spec, where):
    """``[fmus.NAME]``: NAME is a contract role, or the table says ``role = "extra"``."""
    declared = spec.get("role")
    if name in CONTRACT:
        if declared is not None:
            check.fail(f"{where}.role = {declared!r}: '{name}' is a contract role (checked "
                       f"against its contract); role = {EXTRA_ROLE!r} is for FMUs outside "
                       "the contract, under another name")
        return
    if declared == EXTRA_ROLE:
        return
    if declared is not None:
        check.fail(f"{where}.role = {declared!r}: the only allowed value is {EXTRA_ROLE!r} "
                   f"(an FMU outside the contract); contract roles: {', '.join(CONTRACT)}")
    check.fail(f"[{where}]: unknown role '{name}'{_hint(name, CONTRACT)}; the contract roles "
               f"are {', '.join(CONTRACT)}. An FMU outside the contract (a gust source, "
               f"say) needs role = {EXTRA_ROLE!r} in its table")


def _check_closed_loop(check, fmus, default_connections):
    """A plant and a reference without a controller would fly open loop, silently."""
    if default_connections and "plant" in fmus and "reference" in fmus \
            and "controller" not in fmus:
        check.fail("the scenario has [fmus.plant] and [fmus.reference] but no "
                   "[fmus.controller]: the closed loop has no controller and the plant would "
                   "fly open loop. Add [fmus.controller] (check the spelling of the table "
                   "name); for a deliberate open-loop run set default_connections = false")


def _fmu_dirs(fmu_dir):
    if fmu_dir is None:
        return None
    if isinstance(fmu_dir, (str, Path)):
        return [Path(fmu_dir)]
    return [Path(d) for d in fmu_dir]


def _find_fmu(check, where, rel, base, fmu_dir):
    """Resolve ``path`` relative to the scenario file, or by file name in the --fmu-dir
    folders (the first folder that has it)."""
    dirs = _fmu_dirs(fmu_dir)
    if not dirs:
        candidates = [base / rel]
        how = f"relative to {base}"
    else:
        candidates = [d / Path(rel).name for d in dirs]
        how = "by file name in --fmu-dir " + ", ".join(str(d) for d in dirs)
    for candidate in candidates:
        if candidate.resolve().is_file():
            return candidate.resolve()
    tried = ", ".join(str(c.resolve()) for c in candidates)
    check.fail(f"{where}.path = {rel!r}: FMU file not found (looked {how}: {tried})")


def load_scenario(path, fmu_dir=None):
    """Read and validate a scenario file (without opening the FMUs).

    Parameters
    ----------
    path : str or pathlib.Path
        A ``.toml`` file, or a shipped scenario's name (see :func:`resolve_scenario_path`).
    fmu_dir : str, pathlib.Path or list of them, optional
        If given, every FMU is looked up by the file name of its path in these folders, the
        first that has it, instead of relative to the scenario file. None means paths are
        relative to the scenario file.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        On malformed TOML, unknown keys, wrong types or ranges, missing FMU files or
        inconsistent connections; the message names the file and the field.
    """
    path = resolve_scenario_path(path)
    check = _Checker(path.name)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path.name}: invalid TOML: {exc}") from exc
    check.keys(doc, _TOP_KEYS, "")

    name = check.string(doc, "name", default=path.stem)
    if not _ROLE_RE.match(name.replace("-", "_")):
        check.fail(f"name = {name!r}: must be letters, digits, '_' or '-' (used as a directory)")
    description = check.string(doc, "description", default="")
    start_time = check.number(doc, "start_time", default=0.0)
    stop_time = check.number(doc, "stop_time", required=True)
    step = check.number(doc, "step", required=True)
    event_margin = check.number(doc, "event_margin", default=1e-9)
    _check_times(check, start_time, stop_time, step, event_margin)
    event_slack = check.number(doc, "event_slack", default=1e-3)
    if not 0 <= event_slack < 0.1:
        check.fail(f"event_slack = {event_slack!r}: must be in [0, 0.1)")
    algorithm = check.choice(doc, "algorithm", ALGORITHMS, "gauss-seidel")
    stepping = check.choice(doc, "stepping", STEPPINGS, "fixed")
    default_connections = doc.get("default_connections", True)
    if not isinstance(default_connections, bool):
        check.fail(f"default_connections = {default_connections!r}: must be true or false")

    fmus_doc = doc.get("fmus")
    if not isinstance(fmus_doc, dict) or not fmus_doc:
        check.fail("missing required table [fmus] with at least one [fmus.<role>] "
                   f"(contract roles: {', '.join(CONTRACT)})")
    fmus = {}
    base = path.parent
    for role, spec in fmus_doc.items():
        where = f"fmus.{role}"
        if not _ROLE_RE.match(role):
            check.fail(f"[{where}]: role names must be identifiers")
        if not isinstance(spec, dict):
            check.fail(f"{where} = {spec!r}: must be a table with 'path'")
        check.keys(spec, _FMU_KEYS, where)
        _check_role(check, role, spec, where)
        rel = check.string(spec, "path", where, required=True)
        fmu_path = _find_fmu(check, where, rel, base, fmu_dir)
        start = spec.get("start", {})
        if not isinstance(start, dict):
            check.fail(f"{where}.start = {start!r}: must be a table of variable = value")
        for var, value in start.items():
            if not isinstance(value, (bool, int, float, str)):
                check.fail(f"{where}.start.{var} = {value!r}: must be a float, integer, "
                           "boolean or string")
        perturb = spec.get("perturb", {})
        if not isinstance(perturb, dict):
            check.fail(f"{where}.perturb = {perturb!r}: must be a table of variable = offset")
        for var, value in perturb.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                check.fail(f"{where}.perturb.{var} = {value!r}: must be a number (an offset "
                           "added to the declared start value)")
            if var in start:
                check.fail(f"{where}.perturb.{var}: '{var}' is also in {where}.start; give "
                           "either a start value or an offset")
        fmus[role] = FmuSpec(role, fmu_path, dict(start), {k: float(v) for k, v in
                                                          perturb.items()})

    if stepping == "events" and "plant" not in fmus:
        check.fail("stepping = 'events' needs a [fmus.plant] (its psi and f time the steps)")
    _check_closed_loop(check, fmus, default_connections)

    connections = []
    if default_connections:
        for src_role, src_var, dst_role, dst_var in CLOSED_LOOP_CONNECTIONS:
            if src_role in fmus and dst_role in fmus:
                connections.append(Connection(src_role, src_var, dst_role, dst_var))
    extra = doc.get("connections", [])
    if not isinstance(extra, list):
        check.fail("connections must be an array of tables: [[connections]] from = "
                   "'role.var', to = 'role.var'")
    for i, conn in enumerate(extra):
        where = f"connections[{i}]"
        if not isinstance(conn, dict):
            check.fail(f"{where} = {conn!r}: must be a table with 'from' and 'to'")
        check.keys(conn, _CONNECTION_KEYS, where)
        for key in ("from", "to"):
            if key not in conn:
                check.fail(f"{where}: missing key '{key}' ('role.variable')")
        src = _split_ref(check, conn["from"], f"{where}.from")
        dst = _split_ref(check, conn["to"], f"{where}.to")
        for ref, key in ((src, "from"), (dst, "to")):
            if ref[0] not in fmus:
                check.fail(f"{where}.{key} = {conn[key]!r}: unknown role '{ref[0]}'"
                           f"{_hint(ref[0], fmus)}; roles: {', '.join(fmus)}")
        # an extra connection to an input replaces a default one to the same input
        connections = [c for c in connections if (c.dst_role, c.dst_var) != dst]
        connections.append(Connection(*src, *dst))
    seen = {}
    for conn in connections:
        key = (conn.dst_role, conn.dst_var)
        if key in seen:
            check.fail(f"input {conn.dst_role}.{conn.dst_var} is connected twice "
                       f"({seen[key]} and {conn})")
        seen[key] = conn

    outputs = None
    if "outputs" in doc:
        out_doc = doc["outputs"]
        if not isinstance(out_doc, dict):
            check.fail("outputs must be a table: [outputs] variables = ['role.var', ...]")
        check.keys(out_doc, _OUTPUT_KEYS, "outputs")
        variables = out_doc.get("variables")
        if variables is not None:
            if not isinstance(variables, list) or not variables:
                check.fail(f"outputs.variables = {variables!r}: must be a non-empty list of "
                           "'role.variable' strings")
            for i, ref in enumerate(variables):
                role, _ = _split_ref(check, ref, f"outputs.variables[{i}]")
                if role not in fmus:
                    check.fail(f"outputs.variables[{i}] = {ref!r}: unknown role '{role}'"
                               f"{_hint(role, fmus)}; roles: {', '.join(fmus)}")
            outputs = list(dict.fromkeys(variables))

    bounds_doc = doc.get("bounds", {})
    if not isinstance(bounds_doc, dict):
        check.fail("bounds must be a table: [bounds] max_speed = ..., max_chi_error_deg = ...")
    check.keys(bounds_doc, _BOUND_KEYS, "bounds")
    bounds = Bounds(check.number(bounds_doc, "max_speed", "bounds"),
                    check.number(bounds_doc, "max_chi_error_deg", "bounds"))
    for key in _BOUND_KEYS:
        value = getattr(bounds, key)
        if value is not None and value <= 0:
            check.fail(f"bounds.{key} = {value!r}: must be > 0")
    if bounds.max_speed is not None and "plant" not in fmus:
        check.fail("bounds.max_speed needs a [fmus.plant] (its vx, vz)")
    if bounds.max_chi_error_deg is not None and "plant" not in fmus:
        check.fail("bounds.max_chi_error_deg needs a [fmus.plant] (its chi)")

    disturbance = None
    if "disturbance" in doc:
        dist_doc = doc["disturbance"]
        if not isinstance(dist_doc, dict):
            check.fail("disturbance must be a table: [disturbance] wind_role = 'wind', "
                       "start_time = ..., end_time = ..., vx_tolerance = ...")
        check.keys(dist_doc, _DISTURBANCE_KEYS, "disturbance")
        wind_role = check.string(dist_doc, "wind_role", "disturbance", default=None)
        if wind_role is not None and wind_role not in fmus:
            check.fail(f"disturbance.wind_role = {wind_role!r}: unknown role"
                       f"{_hint(wind_role, fmus)}; roles: {', '.join(fmus)}")
        disturbance = dict(
            wind_role=wind_role,
            start_time=check.number(dist_doc, "start_time", "disturbance"),
            end_time=check.number(dist_doc, "end_time", "disturbance"),
            vx_tolerance=check.number(dist_doc, "vx_tolerance", "disturbance", default=0.02))
        if not disturbance["vx_tolerance"] > 0:
            check.fail(f"disturbance.vx_tolerance = {disturbance['vx_tolerance']!r}: must be > 0")
        if disturbance["start_time"] is not None and disturbance["end_time"] is not None \
                and disturbance["end_time"] < disturbance["start_time"]:
            check.fail(f"disturbance.end_time = {disturbance['end_time']!r}: must be >= "
                       f"disturbance.start_time = {disturbance['start_time']!r}")
    montecarlo = doc.get("montecarlo")
    if montecarlo is not None and not isinstance(montecarlo, dict):
        check.fail("montecarlo must be a table: [montecarlo] seed = ..., "
                   "[montecarlo.parameters] 'role.var' = { dist = ... } (docs/montecarlo.md)")

    return Scenario(name=name, source=path, start_time=start_time, stop_time=stop_time,
                    step=step, algorithm=algorithm, stepping=stepping, fmus=fmus,
                    connections=connections, outputs=outputs, bounds=bounds,
                    event_margin=event_margin, event_slack=event_slack,
                    description=description, disturbance=disturbance,
                    montecarlo=montecarlo)


def with_overrides(scenario, algorithm=None, step=None, stop_time=None, stepping=None):
    """A copy of a scenario with command-line overrides applied and re-checked.

    Parameters
    ----------
    scenario : Scenario
    algorithm, stepping : str, optional
        None keeps the scenario's value.
    step, stop_time : float, optional
        None keeps the scenario's value.

    Returns
    -------
    Scenario
    """
    changes = {k: v for k, v in dict(algorithm=algorithm, step=step, stop_time=stop_time,
                                      stepping=stepping).items() if v is not None}
    new = dataclasses.replace(scenario, **changes)
    check = _Checker(f"{new.label} (with overrides)")
    if new.algorithm not in ALGORITHMS:
        check.fail(f"algorithm = {new.algorithm!r}: must be one of {', '.join(ALGORITHMS)}")
    if new.stepping not in STEPPINGS:
        check.fail(f"stepping = {new.stepping!r}: must be one of {', '.join(STEPPINGS)}")
    if new.stepping == "events" and "plant" not in new.fmus:
        check.fail("stepping = 'events' needs a [fmus.plant]")
    _check_times(check, new.start_time, new.stop_time, new.step, new.event_margin)
    return new


_PY_TYPES = {
    "Real": ((int, float), "a float"),
    "Integer": ((int,), "an integer"),
    "Enumeration": ((int,), "an integer"),
    "Boolean": ((bool,), "a boolean"),
    "String": ((str,), "a string"),
}


def _value_matches(value, fmi_type):
    types, _ = _PY_TYPES.get(fmi_type, ((), "?"))
    if isinstance(value, bool) and fmi_type != "Boolean":
        return False
    return isinstance(value, types)


def validate_against_fmus(scenario, model_descriptions):
    """Check a scenario's variable references against the FMUs' model descriptions.

    Parameters
    ----------
    scenario : Scenario
    model_descriptions : dict of str to fmpy.model_description.ModelDescription
        By role.

    Returns
    -------
    list of str
        ``role.variable`` names to record (the scenario's outputs, or by default every
        contract output the FMUs have, and every output of a non-contract role).

    Raises
    ------
    ScenarioError
        On an unknown variable (with close matches), a start value whose type does not
        match the variable's declared type, a start value on an output, or a connection
        from a non-output / to a non-input / between different types.
    """
    check = _Checker(scenario.label)
    variables = {role: {v.name: v for v in md.modelVariables}
                 for role, md in model_descriptions.items()}

    def lookup(role, var, field_name, shown):
        vars_ = variables[role]
        if var not in vars_:
            check.fail(f"{field_name} = {shown!r}: unknown variable '{role}.{var}' in "
                       f"{scenario.fmus[role].path.name}"
                       f"{_hint(var, vars_)}")
        return vars_[var]

    for role, spec in scenario.fmus.items():
        for var, value in spec.start.items():
            v = lookup(role, var, f"fmus.{role}.start.{var}", value)
            if v.causality in ("output", "local", "independent") or \
                    v.variability == "constant":
                check.fail(f"fmus.{role}.start.{var} = {value!r}: '{role}.{var}' is a "
                           f"{v.variability} {v.causality} and cannot be given a start value "
                           "(only parameters and inputs can)")
            if not _value_matches(value, v.type):
                check.fail(f"fmus.{role}.start.{var} = {value!r}: '{role}.{var}' is declared "
                           f"{v.type} in the modelDescription, so the value must be "
                           f"{_PY_TYPES.get(v.type, ((), 'of type ' + v.type))[1]}")
        for var, value in spec.perturb.items():
            v = lookup(role, var, f"fmus.{role}.perturb.{var}", value)
            if v.type not in ("Real", "Integer") or v.causality not in ("parameter", "input"):
                check.fail(f"fmus.{role}.perturb.{var}: '{role}.{var}' is a {v.type} "
                           f"{v.causality}; only Real or Integer parameters and inputs can be "
                           "perturbed")
            if v.start is None:
                check.fail(f"fmus.{role}.perturb.{var}: '{role}.{var}' declares no start "
                           "value to perturb; use fmus.{role}.start instead")
    for i, conn in enumerate(scenario.connections):
        src = lookup(conn.src_role, conn.src_var, f"connection {conn}",
                     f"{conn.src_role}.{conn.src_var}")
        dst = lookup(conn.dst_role, conn.dst_var, f"connection {conn}",
                     f"{conn.dst_role}.{conn.dst_var}")
        if src.causality != "output":
            check.fail(f"connection {conn}: '{conn.src_role}.{conn.src_var}' has causality "
                       f"'{src.causality}', a connection must start at an output")
        if dst.causality != "input":
            check.fail(f"connection {conn}: '{conn.dst_role}.{conn.dst_var}' has causality "
                       f"'{dst.causality}', a connection must end at an input")
        if src.type != dst.type or src.type == "String":
            check.fail(f"connection {conn}: types {src.type} -> {dst.type}; only Real, "
                       "Integer or Boolean variables of the same type can be connected")
    if scenario.outputs is not None:
        for i, ref in enumerate(scenario.outputs):
            role, var = ref.split(".")
            v = lookup(role, var, f"outputs.variables[{i}]", ref)
            if v.type == "String":
                check.fail(f"outputs.variables[{i}] = {ref!r}: String variables cannot be "
                           "recorded")
        return list(scenario.outputs)
    recorded = []
    for role in scenario.fmus:
        if role in CONTRACT:
            names = [n for n in contract_outputs(role) if n in variables[role]]
        else:
            names = [n for n, v in variables[role].items()
                     if v.causality == "output" and v.type != "String"]
        recorded += [f"{role}.{n}" for n in names]
    return recorded


def effective_start(spec, model_description):
    """The start values an FMU gets: ``start`` plus each ``perturb`` offset on its default.

    Parameters
    ----------
    spec : FmuSpec
    model_description : fmpy.model_description.ModelDescription

    Returns
    -------
    dict of str to value
        By variable name, in the order start values, then perturbed variables.
    """
    values = dict(spec.start)
    variables = {v.name: v for v in model_description.modelVariables}
    for name, delta in spec.perturb.items():
        var = variables[name]
        base = float(var.start)
        values[name] = base + delta if var.type == "Real" else int(round(base + delta))
    return values
