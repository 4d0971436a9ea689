"""Loading and validating TOML scenario files.

A scenario names the FMUs by role (``plant``, ``controller``, ``reference``, or any other
name for an FMU outside the contract, declared with ``role = "extra"``), their start values,
the communication step, the master algorithm and what to record. See
``docs/orchestrator.md`` for the schema. Validation happens in two stages:
:func:`load_scenario` checks the file on its own (keys, types, ranges, FMU files);
:func:`validate_against_fmus` checks it against the FMUs' model descriptions (variable names,
start-value types, connection causalities). Every error names the file, the field and what is
allowed. Command-line overrides go through the same checks (:func:`with_overrides`).

How it is built
---------------
Each section of the file has one small reader (``_read_settings``, ``_read_fmus``,
``_read_connections``, ``_read_outputs``, ``_read_bounds``, ``_read_disturbance``), and all
of them check values with one :class:`Checker`. A rule that ties fields together is one
public function, ``require_*(check, ...)``, listed in :data:`PRECONDITIONS`, so that other
modules (the master, Monte Carlo) check the same rule with the same message::

    require_stop_after_start(check, start_time, stop_time)
    require_step_in_window(check, step, start_time, stop_time)
    require_margin_below_step(check, event_margin, step, stepping="events")
    require_record_step_events(check, record_step, stepping, start_time, stop_time)
    require_event_plant(check, stepping, roles, plant_variables=None)
    require_controller_in_loop(check, roles, default_connections)
    require_bounds_plant(check, bounds, roles)
    require_inputs_connected_once(check, connections)
    require_disturbance_window(check, start_time, end_time)

``check`` is a :class:`Checker` or just a label such as ``scenario.label``.

The checker, for other schemas (e.g. ``[montecarlo]``)
------------------------------------------------------
``check = Checker(label, names=None)``; every failure raises :class:`ScenarioError`
``"<label>: <message>"``. ``where`` is the dotted path of the enclosing table
(``"bounds"``, ``'montecarlo.parameters."plant.mass"'``), so messages name the full field;
``names`` maps a field to how it is shown (``{"stop_time": "--stop-time"}``). Each getter
returns ``default`` when the key is absent (and fails with ``missing required key`` if
``required=True``):

- ``check.fail(msg)``: raise with the label.
- ``check.unknown_keys(table, allowed, where="")``: the first unknown key, with close
  matches and the allowed keys.
- ``check.table(doc, key, where="", usage=None, what="a table", default=None)``: a dict;
  the message shows ``usage`` (an example) or ``<name> = <value>: must be <what>``.
- ``check.number(table, key, where="", default=None, required=False, unit=None,
  positive=False, minimum=None, below=None)``: a finite float; refuses booleans, strings,
  nan (``must be finite``), inf, and values outside ``> 0`` / ``>= minimum`` / ``< below``
  (``must be in [0, 0.1)``).
- ``check.integer(table, key, where="", default=None, required=False, minimum=None)``:
  an int (``must be an integer >= 1``).
- ``check.string(...)``, ``check.boolean(table, key, where="", default=None)``,
  ``check.choice(table, key, allowed, default=None, where="")``.
- ``check.reference(text, name)``: ``"role.variable"`` split in two;
  ``check.role(role, roles, name, shown)``: a known role, with close matches.
- ``Checker.hint(name, candidates)``: the ``" (did you mean ...?)"`` text alone.
"""

import dataclasses
import math
import numbers
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .contract import CLOSED_LOOP_CONNECTIONS, CONTRACT, closest, contract_outputs
from .errors import ScenarioError

__all__ = [
    "SCENARIO_DIR", "ALGORITHMS", "STEPPINGS", "OVERRIDABLE", "FmuSpec", "Connection", "Bounds",
    "Scenario", "Checker", "PRECONDITIONS", "require_stop_after_start", "require_step_in_window",
    "require_margin_below_step", "require_record_step_events", "require_event_plant",
    "require_controller_in_loop",
    "require_bounds_plant", "require_inputs_connected_once", "require_disturbance_window",
    "resolve_scenario_path", "list_scenarios", "load_scenario", "with_overrides",
    "validate_against_fmus", "effective_start", "closest", "require_in_range",
    "variable_range", "fmu_search_path", "last_build_record", "FMU_DIR_ENV", "BUILD_HINT",
    "parse_assignment", "parse_value", "command_line_names", "FMU_KINDS", "PORTABLE_FOLDER",
    "fmus_of_kind", "portable_of",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
"""pathlib.Path: where the shipped scenarios live."""

ALGORITHMS = ("gauss-seidel", "jacobi")
FMI_VERSIONS = (2, 3)
FMI3_FOLDER = "fmi3"
"""Where the FMI 3.0 build of an FMU lies, beside its FMI 2.0 build (``fwmav-cosim build``)."""
PORTABLE_FOLDER = "portable"
"""Where the portable build of an FMU lies, beside it (``fwmav-cosim build``, docs/portable.md)."""
FMU_KINDS = ("auto", "portable", "python")
"""Which form of a shipped FMU a scenario flies (``--fmu-kind``, docs/portable.md): ``auto``
its portable build (``DIR/portable/X.fmu`` beside ``DIR/X.fmu``, what ``fwmav-cosim build``
writes) where there is one of that very FMU, else the FMU as found; ``portable`` that build,
or an error; ``python`` the Python FMU (a portable build found is swapped back for the Python
FMU it was made from)."""
STEPPINGS = ("fixed", "events")

_TOP_KEYS = {"name", "description", "start_time", "stop_time", "step", "algorithm", "stepping",
             "event_margin", "event_slack", "record_step", "fmi_version", "default_connections",
             "fmus", "outputs",
             "connections", "bounds", "disturbance", "montecarlo", "sensitivity"}
_FMU_KEYS = {"path", "role", "start", "perturb"}
EXTRA_ROLE = "extra"
"""str: the ``role`` value that declares an FMU outside the contract (not checked)."""
_OUTPUT_KEYS = {"variables"}
_CONNECTION_KEYS = {"from", "to"}
_BOUND_KEYS = {"max_speed", "max_chi_error_deg"}
_DISTURBANCE_KEYS = {"wind_role", "start_time", "end_time", "vx_tolerance"}
_ROLE_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")   # fullmatch ("$" let a final newline by)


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
        ``vx_tolerance``; see ``fwmav_cosim/metrics.py``), None if absent.
    montecarlo : dict or None
        The raw ``[montecarlo]`` table, validated by ``fwmav_cosim/campaign/plans.py``; None
        if absent. A plain ``run`` ignores it.
    sensitivity : dict or None
        The raw ``[sensitivity]`` table, validated by ``fwmav_cosim/campaign/sensitivity.py``;
        None if absent. A plain ``run`` ignores it.
    record_step : float or None
        With event stepping: also record (and communicate) on the grid start_time + k
        record_step, s, so the figures show the instantaneous signals within each wingbeat
        (the controller still acts at its half-wingbeat events); None: at the events only.    fmi_version : int
        2 or 3: the FMI version of every FMU of the run (3: the builds in ``fmus/fmi3/``;
        with event stepping the plant returns early at its crossings, see ``stepping.py``).
    command_line : dict
        What the command line changed: ``{"fmu": {role: path}, "set": {"role.var": value}}``
        (``--fmu``, ``--set``; empty if nothing); messages name the option, summary.json
        shows it.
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
    sensitivity: dict | None = None
    record_step: float | None = None
    fmi_version: int = 2
    command_line: dict = field(default_factory=dict)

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
        An existing file, or a bare name resolved to ``fwmav_cosim/scenarios/<name>.toml``.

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
    if path.is_dir():
        raise ScenarioError(f"scenario {str(name_or_path)!r} is a folder; give a scenario "
                            "file (.toml) or the name of a shipped one "
                            f"({', '.join(list_scenarios())})")
    if path.parent == Path(".") and path.suffix in ("", ".toml"):
        shipped = SCENARIO_DIR / f"{path.stem}.toml"
        if shipped.is_file():
            return shipped
    raise ScenarioError(
        f"scenario {str(name_or_path)!r} not found (neither a file nor a shipped scenario; "
        f"shipped: {', '.join(list_scenarios()) or 'none'})")


class Checker:
    """Type, range and reference checks of one document (see the module docstring).

    Parameters
    ----------
    label : str
        Prefix of every message, e.g. the file name ``speed_profile.toml``.
    names : dict of str to str, optional
        How to show a field in messages, by its dotted name: ``{"stop_time": "--stop-time"}``
        makes a command-line override name its option. Fields not listed show as themselves.
    """

    def __init__(self, label, names=None):
        self.label = label
        self.names = dict(names or {})

    @classmethod
    def of(cls, check):
        """``check`` itself if it is a Checker, else a Checker labelled ``check`` (a str)."""
        return check if isinstance(check, Checker) else cls(str(check))

    def fail(self, msg):
        """Raise :class:`ScenarioError` ``"<label>: <msg>"``."""
        raise ScenarioError(f"{self.label}: {msg}")

    def name(self, key, where=""):
        """How field ``where.key`` is shown in messages."""
        full = f"{where}.{key}" if where else key
        return self.names.get(full, full)

    @staticmethod
    def hint(name, candidates):
        """``" (did you mean 'a', 'b'?)"`` for close matches of ``name``, else ``""``."""
        return _hint(name, candidates)

    def unknown_keys(self, table, allowed, where=""):
        """Fail on the first key of ``table`` not in ``allowed``, with close matches."""
        for key in table:
            if key not in allowed:
                prefix = f"{where}." if where else ""
                self.fail(f"unknown key '{prefix}{key}'{_hint(key, allowed)}; allowed keys"
                          f"{' in [' + where + ']' if where else ''}: {', '.join(sorted(allowed))}")

    def table(self, doc, key, where="", usage=None, what="a table", default=None):
        """``doc[key]`` if it is a table (dict), ``default`` if absent.

        The failure reads ``"<name> must be a table: <usage>"`` if ``usage`` is given, else
        ``"<name> = <value>: must be <what>"``.
        """
        if key not in doc:
            return default
        value = doc[key]
        if not isinstance(value, dict):
            name = self.name(key, where)
            self.fail(f"{name} must be a table: {usage}" if usage is not None else
                      f"{name} = {value!r}: must be {what}")
        return value

    def number(self, table, key, where="", default=None, required=False, unit=None,
               positive=False, minimum=None, below=None):
        """``table[key]`` as a finite float (``default`` if absent and not ``required``).

        ``positive`` asks for > 0, ``minimum`` for >= minimum, ``below`` for < below; the
        message says what is allowed (``must be > 0``, ``must be in [0, 0.1)``). Booleans,
        strings, nan and inf are refused. ``unit`` is named in the missing-key message.
        """
        if not self._present(table, key, where, required, f"a number, {unit}" if unit
                             else "a number"):
            return default
        value = table[key]
        name = self.name(key, where)
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            self.fail(f"{name} = {value!r}: must be a number")
        if not math.isfinite(value):
            self.fail(f"{name} = {value!r}: must be finite")
        value = float(value)
        if (positive and not value > 0) or (minimum is not None and not value >= minimum) \
                or (below is not None and not value < below):
            self.fail(f"{name} = {value!r}: must be {_range_text(positive, minimum, below)}")
        return value

    def integer(self, table, key, where="", default=None, required=False, minimum=None):
        """``table[key]`` as an int >= ``minimum`` (``default`` if absent)."""
        if not self._present(table, key, where, required, "an integer"):
            return default
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or \
                (minimum is not None and value < minimum):
            at_least = f" >= {minimum}" if minimum is not None else ""
            self.fail(f"{self.name(key, where)} = {value!r}: must be an integer{at_least}")
        return int(value)

    def boolean(self, table, key, where="", default=None):
        """``table[key]`` if it is true or false (``default`` if absent)."""
        if key not in table:
            return default
        value = table[key]
        if not isinstance(value, bool):
            self.fail(f"{self.name(key, where)} = {value!r}: must be true or false")
        return value

    def choice(self, table, key, allowed, default=None, where=""):
        """``table[key]`` if it is one of ``allowed`` (``default`` if absent; with no default
        a missing key fails as ``<name> = None: must be one of ...``)."""
        value = table.get(key, default)
        if isinstance(value, bool) or value not in allowed:
            self.fail(f"{self.name(key, where)} = {value!r}: must be one of "
                      f"{', '.join(repr(a) for a in allowed)}")
        return value

    def string(self, table, key, where="", default=None, required=False):
        """``table[key]`` if it is a string (``default`` if absent and not ``required``)."""
        if not self._present(table, key, where, required, "a string"):
            return default
        value = table[key]
        if not isinstance(value, str):
            self.fail(f"{self.name(key, where)} = {value!r}: must be a string")
        return value

    def reference(self, text, name):
        """``"role.variable"`` split in two; ``name`` is the field shown in the message."""
        if not isinstance(text, str) or text.count(".") != 1 or not all(text.split(".")):
            self.fail(f"{name} = {text!r}: must be a string 'role.variable'")
        return tuple(text.split("."))

    def role(self, role, roles, name, shown, quote=True):
        """Fail unless ``role`` is one of the scenario's ``roles`` (close matches listed)."""
        if role not in roles:
            what = f" '{role}'" if quote else ""
            self.fail(f"{name} = {shown!r}: unknown role{what}{_hint(role, roles)}; "
                      f"roles: {', '.join(roles)}")
        return role

    def _present(self, table, key, where, required, what):
        """Whether ``key`` is in ``table``; fails if it is not but is ``required``."""
        if key not in table and required:
            self.fail(f"missing required key '{where + '.' if where else ''}{key}' ({what})")
        return key in table


def _range_text(positive, minimum, below):
    """``> 0``, ``>= 1``, ``< 0.1``, ``in [0, 0.1)``: what :meth:`Checker.number` allows."""
    def short(x):                       # 0 rather than 0.0
        return int(x) if float(x).is_integer() else x
    low = ("(", ">", 0) if positive else ("[", ">=", minimum) if minimum is not None else None
    if low and below is not None:
        return f"in {low[0]}{short(low[2])}, {short(below)})"
    return f"< {short(below)}" if below is not None else f"{low[1]} {short(low[2])}"


# --- preconditions: one function per rule, callable from anywhere (Checker or label) ---

def require_stop_after_start(check, start_time, stop_time):
    """stop_time > start_time."""
    check = Checker.of(check)
    if not stop_time > start_time:
        stop, start = check.name("stop_time"), check.name("start_time")
        check.fail(f"{stop} {stop_time!r} is before {start} {start_time!r}: "
                   f"{stop} must be > {start}")


def require_step_in_window(check, step, start_time, stop_time):
    """The communication step fits in the window: step <= stop_time - start_time."""
    check = Checker.of(check)
    if step > stop_time - start_time:
        check.fail(f"{check.name('step')} = {step!r}: must not exceed "
                   f"{check.name('stop_time')} - {check.name('start_time')} = "
                   f"{stop_time - start_time!r}")


def require_margin_below_step(check, event_margin, step, stepping="events"):
    """0 < event_margin, and with event stepping (where the margin passes the psi crossing
    and the step caps it) event_margin < step; fixed stepping does not use the margin."""
    check = Checker.of(check)
    if stepping == "events" and not 0 < event_margin < step:
        check.fail(f"{check.name('event_margin')} = {event_margin!r}: must be > 0 and < "
                   f"{check.name('step')}")
    if not 0 < event_margin:
        check.fail(f"{check.name('event_margin')} = {event_margin!r}: must be > 0")


def require_event_plant(check, stepping, roles, plant_variables=None):
    """``stepping = 'events'`` needs a plant, and (once its model description is read) its
    ``psi`` and ``f``, which time the steps.

    Parameters
    ----------
    check : Checker or str
        Or the label (e.g. ``scenario.label``).
    stepping : str
    roles : collection of str
        The scenario's roles (``scenario.fmus``).
    plant_variables : collection of str, optional
        The plant FMU's variable names; None checks only that there is a plant.
    """
    check = Checker.of(check)
    if stepping != "events":
        return
    if "plant" not in roles:
        check.fail(f"{check.name('stepping')} = 'events' needs a [fmus.plant] (its psi and f "
                   "time the steps)")
    for var in ("psi", "f"):
        if plant_variables is not None and var not in plant_variables:
            check.fail(f"{check.name('stepping')} = 'events' needs 'plant.{var}'")


def require_controller_in_loop(check, roles, default_connections):
    """A plant and a reference without a controller would fly open loop, silently."""
    check = Checker.of(check)
    if default_connections and "plant" in roles and "reference" in roles \
            and "controller" not in roles:
        check.fail("the scenario has [fmus.plant] and [fmus.reference] but no "
                   "[fmus.controller]: the closed loop has no controller and the plant would "
                   "fly open loop. Add [fmus.controller] (check the spelling of the table "
                   "name); for a deliberate open-loop run set default_connections = false")


def require_bounds_plant(check, bounds, roles):
    """A divergence bound needs the plant whose outputs it bounds."""
    check = Checker.of(check)
    if "plant" in roles:
        return
    if bounds.max_speed is not None:
        check.fail("bounds.max_speed needs a [fmus.plant] (its vx, vz)")
    if bounds.max_chi_error_deg is not None:
        check.fail("bounds.max_chi_error_deg needs a [fmus.plant] (its chi)")


def require_inputs_connected_once(check, connections):
    """No FMU input has two sources."""
    check = Checker.of(check)
    seen = {}
    for conn in connections:
        key = (conn.dst_role, conn.dst_var)
        if key in seen:
            check.fail(f"input {conn.dst_role}.{conn.dst_var} is connected twice "
                       f"({seen[key]} and {conn})")
        seen[key] = conn


def require_disturbance_window(check, start_time, end_time):
    """A gust window ends no earlier than it starts (either may be unset: None)."""
    check = Checker.of(check)
    if start_time is not None and end_time is not None and end_time < start_time:
        check.fail(f"disturbance.end_time = {end_time!r}: must be >= "
                   f"disturbance.start_time = {start_time!r}")


def require_record_step_events(check, record_step, stepping, start_time, stop_time):
    """``record_step`` adds recording points to event stepping (with fixed stepping every
    communication point is recorded already); it must fit in the run."""
    check = Checker.of(check)
    if record_step is None:
        return
    if stepping != "events":
        check.fail(f"{check.name('record_step')} = {record_step!r}: only with stepping = "
                   "'events' (with fixed stepping every step is recorded; choose the step)")
    if record_step > stop_time - start_time:
        check.fail(f"{check.name('record_step')} = {record_step!r}: must not exceed "
                   f"stop_time - start_time = {stop_time - start_time:g}")


PRECONDITIONS = (require_stop_after_start, require_step_in_window, require_margin_below_step,
                 require_record_step_events, require_event_plant, require_controller_in_loop,
                 require_bounds_plant,
                 require_inputs_connected_once, require_disturbance_window)
"""tuple: every cross-field rule of a scenario, one function each."""


# --- the sections of a scenario file, one reader each ---

def _read_settings(check, doc):
    """The top-level settings that command-line overrides can change, with their rules."""
    start_time = check.number(doc, "start_time", default=0.0)
    stop_time = check.number(doc, "stop_time", required=True, unit="seconds")
    step = check.number(doc, "step", required=True, unit="seconds", positive=True)
    event_margin = check.number(doc, "event_margin", default=1e-9)
    require_stop_after_start(check, start_time, stop_time)
    require_step_in_window(check, step, start_time, stop_time)
    stepping = check.choice(doc, "stepping", STEPPINGS, "fixed")
    require_margin_below_step(check, event_margin, step, stepping)
    record_step = check.number(doc, "record_step", default=None, unit="seconds", positive=True)
    require_record_step_events(check, record_step, stepping, start_time, stop_time)
    algorithm = check.choice(doc, "algorithm", ALGORITHMS, "gauss-seidel")
    fmi_version = check.choice(doc, "fmi_version", FMI_VERSIONS, 2)
    if fmi_version == 3 and stepping == "events" and algorithm != "gauss-seidel":
        check.fail(f"{check.name('algorithm')} = {algorithm!r} with {check.name('fmi_version')} "
                   "= 3 and stepping = 'events': FMI 3.0 event stepping is Gauss-Seidel (the "
                   "plant returns at its crossing and the controller acts there in Event Mode)")
    return dict(start_time=start_time, stop_time=stop_time, step=step,
                event_margin=event_margin,
                event_slack=check.number(doc, "event_slack", default=1e-3, minimum=0,
                                         below=0.1),
                algorithm=algorithm, stepping=stepping, record_step=record_step,
                fmi_version=fmi_version)


def _read_name(check, doc, default):
    name = check.string(doc, "name", default=default)
    if not _ROLE_RE.fullmatch(name.replace("-", "_")):
        if "name" in doc:
            check.fail(f"name = {name!r}: must be letters, digits, '_' or '-' (used as a "
                       "directory)")
        fixed = re.sub(r"[^A-Za-z0-9_-]", "_", name)
        fixed = fixed if _ROLE_RE.fullmatch(fixed.replace("-", "_")) else f"s_{fixed}"
        check.fail(f"the scenario has no name = ..., and its file name {name!r} is no name: "
                   f"a name is letters, digits, '_' or '-' (used as a directory); add e.g. "
                   f'name = "{fixed}"')
    return name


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


def _fmu_dirs(fmu_dir):
    if fmu_dir is None:
        return []
    if isinstance(fmu_dir, (str, Path)):
        return [Path(fmu_dir)]
    return [Path(d) for d in fmu_dir]


FMU_DIR_ENV = "FWMAV_FMU_DIR"
"""str: the environment variable naming a folder of FMUs (the fifth place looked in)."""


def last_build_record():
    """pathlib.Path: the file in which ``fwmav-cosim build`` notes the folder it wrote
    (``$XDG_CACHE_HOME/fwmav-cosim/last_build`` or ``~/.cache/fwmav-cosim/last_build``)."""
    import os
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache) / "fwmav-cosim" / "last_build"


def fmu_search_path(base, fmu_dir=None):
    """Where an FMU named in a scenario is looked for, in order (docs/orchestrator.md,
    "Where the FMUs are found"): each ``--fmu-dir``, the scenario's own path (relative to
    its file: ``base``), ``./fmus``, ``$FWMAV_FMU_DIR``, the folder ``fwmav-cosim build``
    wrote last. Returns (how, folder or None) pairs; None means "the path as written"."""
    import os
    places = [(f"--fmu-dir {d}", d) for d in _fmu_dirs(fmu_dir)]
    places.append((f"the scenario's path (relative to {base})", None))
    places.append(("./fmus", Path.cwd() / "fmus"))
    if os.environ.get(FMU_DIR_ENV):
        places.append((f"${FMU_DIR_ENV}", Path(os.environ[FMU_DIR_ENV])))
    try:
        last = last_build_record().read_text().strip()
    except OSError:
        last = ""
    if last:
        places.append((f"where 'build' wrote last ({last_build_record()})", Path(last)))
    return places


BUILD_HINT = ("build them with 'fwmav-cosim build' (writes ./fmus; --dest DIR for another "
              "folder), or point to them with --fmu-dir DIR, --fmu ROLE=PATH or "
              f"${FMU_DIR_ENV}")


def _find_fmu(check, where, rel, base, fmu_dir, used=None):
    """Resolve ``path`` along :func:`fmu_search_path`: the first place that has it.
    ``used`` (a dict) collects which ``--fmu-dir`` supplied which file."""
    tried = []
    for how, folder in fmu_search_path(base, fmu_dir):
        candidate = (base / rel) if folder is None else folder / Path(rel).name
        if candidate.resolve().is_file():
            if used is not None and how.startswith("--fmu-dir"):
                used.setdefault(how, []).append(Path(rel).name)
            return candidate.resolve()
        tried.append(f"{how}: {candidate.resolve()}")
    check.fail(f"{where}.path = {rel!r}: FMU file not found (looked in order at "
               f"{'; '.join(tried)}); {BUILD_HINT}")


def _read_start(check, spec, where):
    start = check.table(spec, "start", where, what="a table of variable = value", default={})
    for var, value in start.items():
        if not isinstance(value, (bool, int, float, str)):
            check.fail(f"{where}.start.{var} = {value!r}: must be a float, integer, "
                       "boolean or string")
    return dict(start)


def _read_perturb(check, spec, where, start):
    perturb = check.table(spec, "perturb", where, what="a table of variable = offset",
                          default={})
    for var, value in perturb.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            check.fail(f"{where}.perturb.{var} = {value!r}: must be a number (an offset "
                       "added to the declared start value)")
        if var in start:
            check.fail(f"{where}.perturb.{var}: '{var}' is also in {where}.start; give "
                       "either a start value or an offset")
    return {var: float(value) for var, value in perturb.items()}


def _read_fmu(check, role, spec, base, fmu_dir, given=None, used=None):
    """One ``[fmus.<role>]`` table; ``given`` is the ``--fmu`` path for this role."""
    where = f"fmus.{role}"
    if not _ROLE_RE.fullmatch(role):
        check.fail(f"[{where}]: role names must be identifiers")
    if not isinstance(spec, dict):
        check.fail(f"{where} = {spec!r}: must be a table with 'path'")
    check.unknown_keys(spec, _FMU_KEYS, where)
    _check_role(check, role, spec, where)
    rel = check.string(spec, "path", where, required=True)
    path = _given_fmu(check, role, given) if given is not None else \
        _find_fmu(check, where, rel, base, fmu_dir, used)
    start = _read_start(check, spec, where)
    return FmuSpec(role, path, start, _read_perturb(check, spec, where, start))


def _given_fmu(check, role, path):
    """The FMU file ``--fmu ROLE=PATH`` names (relative to the current folder)."""
    path = Path(path)
    if path.suffix != ".fmu" or not path.is_file():
        check.fail(f"--fmu {role}={str(path)!r}: FMU file not found (a .fmu file, relative "
                   f"to the current folder {Path.cwd()})")
    return path.resolve()


def _read_fmus(check, doc, base, fmu_dir, fmu_paths, used):
    fmus_doc = doc.get("fmus")
    if not isinstance(fmus_doc, dict) or not fmus_doc:
        check.fail("missing required table [fmus] with at least one [fmus.<role>] "
                   f"(contract roles: {', '.join(CONTRACT)})")
    for role, path in fmu_paths.items():
        check.role(role, fmus_doc, "--fmu", f"{role}={path}")
    return {role: _read_fmu(check, role, spec, base, fmu_dir, fmu_paths.get(role), used)
            for role, spec in fmus_doc.items()}


def parse_assignment(check, text, option, separator="=", form=None):
    """``"NAME=VALUE"`` of a command-line option, split in two; fails naming the option and
    the form its help gives (``form``, e.g. ``ROLE=PATH``)."""
    if not isinstance(text, str) or separator not in text or not text.split(separator)[0]:
        check.fail(f"{option} {text!r}: must be {form or f'NAME{separator}VALUE'}")
    name, value = text.split(separator, 1)
    return name.strip(), value.strip()


def parse_value(text):
    """A ``--set`` value as a scenario file would give it: a TOML literal (1e3, 64, true,
    'text'), else the text itself (a String such as ``0:0, 2:1``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _apply_set(check, fmus, assignments):
    """``--set ROLE.VARIABLE=VALUE``: the start values, over those of the file (and in place
    of a ``perturb`` of the same variable)."""
    values = {}
    for text in assignments:
        ref, raw = parse_assignment(check, text, "--set", form="ROLE.VARIABLE=VALUE")
        if isinstance(ref, str) and "." not in ref:
            example = f"{'plant' if 'plant' in fmus else next(iter(fmus))}.{ref}"
            check.fail(f"--set {text!r}: name the role too, as ROLE.VARIABLE=VALUE, e.g. "
                       f"--set {example}={raw} (roles: {', '.join(fmus)})")
        role, var = check.reference(ref, f"--set {text!r}: the name")
        check.role(role, fmus, "--set", text)
        value = parse_value(raw)
        if not isinstance(value, (bool, int, float, str)):
            check.fail(f"--set {ref} = {raw!r}: must be a number, true/false or a string")
        if isinstance(value, float) and math.isinf(value) and "inf" not in raw.lower():
            check.fail(f"--set {ref} = {raw}: beyond a double's range (about 1.8e308), "
                       "it would be inf; must be finite")
        values[f"{role}.{var}"] = value
    for ref, value in values.items():
        role, var = ref.split(".")
        spec = fmus[role]
        fmus[role] = dataclasses.replace(
            spec, start={**spec.start, var: value},
            perturb={k: v for k, v in spec.perturb.items() if k != var})
    return values


def command_line_names(command_line):
    """How fields changed on the command line are named in messages
    (:class:`Checker` ``names``): ``fmus.plant.start.mass`` -> ``--set plant.mass``."""
    names = {}
    for ref in (command_line or {}).get("set", {}):
        role, var = ref.split(".")
        names[f"fmus.{role}.start.{var}"] = f"--set {ref}"
    return names


def _read_connection(check, i, conn, fmus):
    """One ``[[connections]]`` table, as a Connection."""
    where = f"connections[{i}]"
    if not isinstance(conn, dict):
        check.fail(f"{where} = {conn!r}: must be a table with 'from' and 'to'")
    check.unknown_keys(conn, _CONNECTION_KEYS, where)
    for key in ("from", "to"):
        if key not in conn:
            check.fail(f"{where}: missing key '{key}' ('role.variable')")
    src = check.reference(conn["from"], f"{where}.from")
    dst = check.reference(conn["to"], f"{where}.to")
    for ref, key in ((src, "from"), (dst, "to")):
        check.role(ref[0], fmus, f"{where}.{key}", conn[key])
    return Connection(*src, *dst)


def _read_connections(check, doc, fmus, default_connections):
    """The contract's closed loop (if enabled, between the roles present), then the extra
    ``[[connections]]``; an extra connection to an input replaces a default one (two extra
    ones to the same input are refused)."""
    defaults = [Connection(*c) for c in CLOSED_LOOP_CONNECTIONS
                if default_connections and c[0] in fmus and c[2] in fmus]
    extra = doc.get("connections", [])
    if not isinstance(extra, list):
        check.fail("connections must be an array of tables: [[connections]] from = "
                   "'role.var', to = 'role.var'")
    extra = [_read_connection(check, i, conn, fmus) for i, conn in enumerate(extra)]
    require_inputs_connected_once(check, extra)
    replaced = {(c.dst_role, c.dst_var) for c in extra}
    connections = [c for c in defaults if (c.dst_role, c.dst_var) not in replaced] + extra
    require_inputs_connected_once(check, connections)
    return connections


def _read_outputs(check, doc, fmus):
    """``[outputs] variables``, duplicates dropped; None (record the defaults) if absent."""
    out_doc = check.table(doc, "outputs", usage="[outputs] variables = ['role.var', ...]")
    if out_doc is None:
        return None
    check.unknown_keys(out_doc, _OUTPUT_KEYS, "outputs")
    variables = out_doc.get("variables")
    if variables is None:
        return None
    if not isinstance(variables, list) or not variables:
        check.fail(f"outputs.variables = {variables!r}: must be a non-empty list of "
                   "'role.variable' strings")
    for i, ref in enumerate(variables):
        role, _ = check.reference(ref, f"outputs.variables[{i}]")
        check.role(role, fmus, f"outputs.variables[{i}]", ref)
    return list(dict.fromkeys(variables))


def _read_bounds(check, doc, fmus):
    bounds_doc = check.table(doc, "bounds", default={},
                             usage="[bounds] max_speed = ..., max_chi_error_deg = ...")
    check.unknown_keys(bounds_doc, _BOUND_KEYS, "bounds")
    bounds = Bounds(*(check.number(bounds_doc, key, "bounds", positive=True)
                      for key in ("max_speed", "max_chi_error_deg")))
    require_bounds_plant(check, bounds, fmus)
    return bounds


def _read_disturbance(check, doc, fmus):
    dist_doc = check.table(doc, "disturbance", usage="[disturbance] wind_role = 'wind', "
                           "start_time = ..., end_time = ..., vx_tolerance = ...")
    if dist_doc is None:
        return None
    check.unknown_keys(dist_doc, _DISTURBANCE_KEYS, "disturbance")
    wind_role = check.string(dist_doc, "wind_role", "disturbance")
    if wind_role is not None:
        check.role(wind_role, fmus, "disturbance.wind_role", wind_role, quote=False)
    disturbance = dict(
        wind_role=wind_role,
        start_time=check.number(dist_doc, "start_time", "disturbance"),
        end_time=check.number(dist_doc, "end_time", "disturbance"),
        vx_tolerance=check.number(dist_doc, "vx_tolerance", "disturbance", default=0.02,
                                  positive=True))
    require_disturbance_window(check, disturbance["start_time"], disturbance["end_time"])
    return disturbance


def _read_montecarlo(check, doc):
    """The raw ``[montecarlo]`` table (its contents: :mod:`fwmav_cosim.campaign.plans`)."""
    return check.table(doc, "montecarlo", usage="[montecarlo] seed = ..., "
                       "[montecarlo.parameters] 'role.var' = { dist = ... } (docs/montecarlo.md)")


def _read_sensitivity(check, doc):
    """The raw ``[sensitivity]`` table (its contents: :mod:`fwmav_cosim.campaign.sensitivity`)."""
    return check.table(doc, "sensitivity", usage="[sensitivity] method = 'sobol' | 'morris', "
                       "[sensitivity.parameters] 'role.var' = { dist = ... } "
                       "(docs/sensitivity.md)")


def _read_toml(path):
    """The document of a scenario file; a UTF-8 byte-order mark (some Windows editors write
    one) is skipped, as TOML readers do not."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
        return tomllib.loads(data.removeprefix(b"\xef\xbb\xbf").decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path.name}: invalid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:   # TOML is UTF-8 (toml.io, "Spec")
        raise ScenarioError(f"{path}: not UTF-8 text (a TOML file is UTF-8): byte "
                            f"{exc.object[exc.start:exc.start + 1]!r} at offset {exc.start}: "
                            f"{exc.reason}") from exc


def _md_root(path):
    """The root element of an FMU file's modelDescription.xml, or None if unreadable."""
    import zipfile
    from xml.etree import ElementTree as ET
    try:
        with zipfile.ZipFile(path) as z:
            return ET.fromstring(z.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return None


def _token(root):
    """An FMI 2.0 guid or FMI 3.0 instantiationToken."""
    return None if root is None else root.get("guid") or root.get("instantiationToken")


def portable_of(root):
    """The guid (instantiation token) of the Python FMU a portable FMU was made from, as its
    modelDescription's ``PortableOf`` annotation says (docs/portable.md); None for any other
    FMU. That is how a portable build is known to be of the Python FMU beside it, not a
    leftover of another build."""
    if root is None:
        return None
    found = next(root.iter("PortableOf"), None)
    return found.get("of") if found is not None else None


def _portable_beside(path):
    """Where ``fwmav-cosim build`` writes the portable build of the FMU at ``path``."""
    folder = path.parent
    return (folder.parent / PORTABLE_FOLDER / FMI3_FOLDER if folder.name == FMI3_FOLDER
            else folder / PORTABLE_FOLDER) / path.name


def _python_beside(path):
    """The Python FMU a portable build at ``path`` (DIR/portable[/fmi3]/X.fmu) was made from."""
    folder = path.parent
    if folder.name == FMI3_FOLDER and folder.parent.name == PORTABLE_FOLDER:
        return folder.parent.parent / FMI3_FOLDER / path.name
    return folder.parent / path.name


def fmus_of_kind(check, fmus, kind, given=(), notes=None):
    """The FMU files of ``kind`` (:data:`FMU_KINDS`); a file named with ``--fmu`` (``given``)
    is taken as it is. Which FMU is a portable build, and of which Python FMU, is read from
    the modelDescriptions (:func:`portable_of`), not from folder names; a portable build that
    is not of the Python FMU beside it (a leftover of another build) is not flown: ``auto``
    flies the Python FMU and says so in ``notes``, ``portable`` fails."""
    if kind not in FMU_KINDS:
        check.fail(f"fmu_kind = {kind!r}: must be one of {', '.join(map(repr, FMU_KINDS))}")
    out = {}
    for role, spec in fmus.items():
        out[role] = spec
        if role in given:
            continue
        root = _md_root(spec.path)
        made_of = portable_of(root)
        if made_of is not None:                 # a portable FMU was found
            if kind != "python":
                continue
            python = _python_beside(spec.path)
            if _token(_md_root(python)) != made_of:
                check.fail(f"fmus.{role}: fmu_kind = 'python', but {spec.path} is a portable FMU "
                           f"and its Python FMU is not beside it (looked at {python}); "
                           f"{BUILD_HINT}")
            out[role] = dataclasses.replace(spec, path=python.resolve())
            continue
        if kind == "python":
            continue
        other = _portable_beside(spec.path)
        if other.is_file() and portable_of(_md_root(other)) == _token(root):
            out[role] = dataclasses.replace(spec, path=other.resolve())
            continue
        why = (f"{other} is the portable build of another build of it (rebuild)" if other.is_file()
               else f"there is no portable build of it (looked at {other})")
        if kind == "portable":
            check.fail(f"fmus.{role}: fmu_kind = 'portable', but {why}; the shipped models have "
                       f"one ({BUILD_HINT}); a Python FMU of your own has none: name it with "
                       "--fmu ROLE=PATH, or use --fmu-kind auto")
        if other.is_file() and notes is not None:
            notes.append(f"fmus.{role}: {spec.path} flies as it is: {why}")
    return out


def load_scenario(path, fmu_dir=None, fmu=None, set_values=None, fmu_kind="auto"):
    """Read and validate a scenario file (without opening the FMUs).

    Parameters
    ----------
    path : str or pathlib.Path
        A ``.toml`` file, or a shipped scenario's name (see :func:`resolve_scenario_path`).
    fmu_dir : str, pathlib.Path or list of them, optional
        Folders in which every FMU is looked up by the file name of its path, before the
        other places of :func:`fmu_search_path` (the scenario's own path, ``./fmus``,
        ``$FWMAV_FMU_DIR``, where ``build`` wrote last). None: only those.
    fmu : dict of str to path, or list of "ROLE=PATH" str, optional
        The FMU file of a role (``--fmu``), in place of the scenario's.
    set_values : list of str, optional
        ``"ROLE.VARIABLE=VALUE"`` start values (``--set``), over the file's; checked with
        the file's rules (and, by :func:`validate_against_fmus`, against the FMUs: unknown
        variable, type, range), messages naming ``--set ROLE.VARIABLE``.
    fmu_kind : str, optional
        ``auto`` (default), ``portable`` or ``python``: which form of each shipped FMU
        (:data:`FMU_KINDS`).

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
    check = Checker(path.name)
    doc = _read_toml(path)
    check.unknown_keys(doc, _TOP_KEYS)
    name = _read_name(check, doc, path.stem)
    description = check.string(doc, "description", default="")
    settings = _read_settings(check, doc)
    default_connections = check.boolean(doc, "default_connections", default=True)
    fmu_paths = _fmu_paths(check, fmu)
    used = {}
    fmus = _read_fmus(check, doc, path.parent, fmu_dir, fmu_paths, used)
    fmus = fmus_of_version(check, fmus, settings["fmi_version"], fmu_paths)
    kind_notes = []
    fmus = fmus_of_kind(check, fmus, fmu_kind, fmu_paths, kind_notes)
    command_line = {"notes": kind_notes} if kind_notes else {}
    if fmu_paths:
        command_line["fmu"] = {r: str(fmus[r].path) for r in fmu_paths}
    if set_values:
        command_line["set"] = _apply_set(check, fmus, set_values)
    unused = [how for how, _ in fmu_search_path(path.parent, fmu_dir)
              if how.startswith("--fmu-dir") and how not in used]
    if unused:
        command_line["notes"] = command_line.get("notes", []) + [
            f"{how}: none of the scenario's FMU files "
            f"({', '.join(sorted({s.path.name for s in fmus.values()}))}) is in it, so it "
            "changes nothing (FMUs are found by file name); name one role's FMU with "
            "--fmu ROLE=PATH" for how in unused]
    require_event_plant(check, settings["stepping"], fmus)
    require_controller_in_loop(check, fmus, default_connections)
    connections = _read_connections(check, doc, fmus, default_connections)
    outputs = _read_outputs(check, doc, fmus)
    bounds = _read_bounds(check, doc, fmus)
    disturbance = _read_disturbance(check, doc, fmus)
    montecarlo = _read_montecarlo(check, doc)
    sensitivity = _read_sensitivity(check, doc)
    return Scenario(name=name, source=path, fmus=fmus, connections=connections,
                    outputs=outputs, bounds=bounds, description=description,
                    disturbance=disturbance, montecarlo=montecarlo,
                    sensitivity=sensitivity,
                    command_line=command_line, **settings)


def fmu_fmi_version(path):
    """2 or 3: the FMI version an FMU file's modelDescription.xml declares (None: unreadable)."""
    import zipfile
    try:
        with zipfile.ZipFile(path) as z:
            head = z.read("modelDescription.xml")[:2000].decode("utf-8", "replace")
    except (OSError, KeyError, zipfile.BadZipFile):
        return None
    found = re.search(r'fmiVersion\s*=\s*"(\d)', head)
    return int(found.group(1)) if found else None


def fmus_of_version(check, fmus, version, given=()):
    """The FMU files of FMI ``version``: a shipped FMU's other build lies beside it
    (``fmus/X.fmu`` is FMI 2.0, ``fmus/fmi3/X.fmu`` FMI 3.0); a file named with ``--fmu``
    (``given``) is taken as it is (the master says if its version is not the run's)."""
    out = {}
    for role, spec in fmus.items():
        found = fmu_fmi_version(spec.path)
        if role in given or found in (None, version):
            out[role] = spec
            continue
        other = (spec.path.parent / FMI3_FOLDER / spec.path.name if version == 3
                 else spec.path.parent.parent / spec.path.name
                 if spec.path.parent.name == FMI3_FOLDER else None)
        if other is None or fmu_fmi_version(other) != version:
            check.fail(f"fmus.{role}: {spec.path} is an FMI {found}.0 FMU and "
                       f"{check.name('fmi_version')} = {version}, but there is no FMI "
                       f"{version}.0 build of it{f' at {other}' if other else ''}; "
                       f"{BUILD_HINT} (it builds both versions)")
        out[role] = dataclasses.replace(spec, path=other.resolve())
    return out


def _fmu_paths(check, fmu):
    """``--fmu`` as a dict role -> path (from a dict or a list of "ROLE=PATH")."""
    if fmu is None:
        return {}
    if isinstance(fmu, dict):
        return dict(fmu)
    return dict(parse_assignment(check, text, "--fmu", form="ROLE=PATH") for text in fmu)


OVERRIDABLE = ("algorithm", "stepping", "step", "stop_time", "event_margin", "event_slack",
               "record_step", "fmi_version")
"""tuple of str: the settings :func:`with_overrides` can change."""


def with_overrides(scenario, algorithm=None, step=None, stop_time=None, stepping=None,
                   event_margin=None, event_slack=None, record_step=None, fmi_version=None,
                   names=None):
    """A copy of a scenario with (command-line) overrides applied and checked.

    Each override goes through the same checks as the scenario file's value (type, nan,
    inf, range) and the same cross-field rules (stop after start, step within the window,
    event margin below the step, event stepping needs a plant).

    Parameters
    ----------
    scenario : Scenario
    algorithm, stepping : str, optional
        None keeps the scenario's value.
    fmi_version : int, optional
        2 or 3; the FMUs become their builds of that version (:func:`fmus_of_version`).
    step, stop_time, event_margin, event_slack, record_step : float, optional
        None keeps the scenario's value.
    names : dict of str to str, optional
        How each override is named in messages, e.g. ``{"stop_time": "--stop-time"}``
        (the command line); by default the scenario key.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Naming the override, its value and what is allowed.
    """
    given = {k: v for k, v in dict(algorithm=algorithm, step=step, stop_time=stop_time,
                                   stepping=stepping, event_margin=event_margin,
                                   event_slack=event_slack, record_step=record_step,
                                   fmi_version=fmi_version).items()
             if v is not None}
    check = Checker(f"{scenario.label} (with overrides)",
                    {k: v for k, v in (names or {}).items() if k in given})
    doc = {key: getattr(scenario, key) for key in ("start_time",) + OVERRIDABLE
           if getattr(scenario, key) is not None} | given
    settings = _read_settings(check, doc)
    require_event_plant(check, settings["stepping"], scenario.fmus)
    fmus = fmus_of_version(check, scenario.fmus, settings["fmi_version"],
                           scenario.command_line.get("fmu", {}))
    return dataclasses.replace(scenario, fmus=fmus, **settings)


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


class _Variables:
    """The FMUs' model variables by role, looked up with close-match hints."""

    def __init__(self, check, scenario, model_descriptions):
        self.check = check
        self.scenario = scenario
        self.by_role = {role: {v.name: v for v in md.modelVariables}
                        for role, md in model_descriptions.items()}

    def __call__(self, role, var, field_name, shown):
        variables = self.by_role[role]
        if var not in variables:
            self.check.fail(f"{field_name} = {shown!r}: unknown variable '{role}.{var}' in "
                            f"{self.scenario.fmus[role].path.name}{_hint(var, variables)}")
        return variables[var]


def _check_start_values(check, lookup, role, spec):
    for var, value in spec.start.items():
        name = check.name(var, f"fmus.{role}.start")
        v = lookup(role, var, name, value)
        if v.causality in ("output", "local", "independent") or v.variability == "constant":
            check.fail(f"{name} = {value!r}: '{role}.{var}' is a "
                       f"{v.variability} {v.causality} and cannot be given a start value "
                       "(only parameters and inputs can)")
        if not _value_matches(value, v.type):
            check.fail(f"{name} = {value!r}: '{role}.{var}' is declared "
                       f"{v.type} in the modelDescription, so the value must be "
                       f"{_PY_TYPES.get(v.type, ((), 'of type ' + v.type))[1]}")
        require_in_range(check, name, f"{role}.{var}", value, v)


def variable_range(variable):
    """(min, max) a model variable declares in its modelDescription, each None if absent."""
    def number(text):
        return None if text is None else float(text)
    return number(getattr(variable, "min", None)), number(getattr(variable, "max", None))


def require_in_range(check, name, ref, value, variable):
    """A start value within the variable's modelDescription ``min`` and ``max``.

    Parameters
    ----------
    check : Checker or str
    name : str
        The field shown (``fmus.plant.start.mass``, ``--set plant.mass``, a Monte Carlo
        parameter).
    ref : str
        ``role.variable``.
    value : float or int
    variable : fmpy ModelVariable
    """
    check = Checker.of(check)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return
    if not math.isfinite(value):        # NaN passes no min/max check: said on its own
        check.fail(f"{name} = {value!r}: {ref} must be a finite number (nan and inf are "
                   "refused, as the FMUs refuse them at fmi2SetReal / fmi3SetFloat64)")
    low, high = variable_range(variable)
    if (low is not None and not value >= low) or (high is not None and not value <= high):
        unit = f" {variable.unit}" if getattr(variable, "unit", None) else ""
        shown = f"[{'-inf' if low is None else repr(low)}, {'inf' if high is None else repr(high)}]"
        check.fail(f"{name} = {value!r}: {ref} is outside its range {shown}{unit} (the "
                   "modelDescription's min and max; docs/interface.md, \"Parameter ranges\")")


def _check_perturbations(check, lookup, role, spec):
    for var, value in spec.perturb.items():
        v = lookup(role, var, f"fmus.{role}.perturb.{var}", value)
        if v.type not in ("Real", "Integer") or v.causality not in ("parameter", "input"):
            check.fail(f"fmus.{role}.perturb.{var}: '{role}.{var}' is a {v.type} "
                       f"{v.causality}; only Real or Integer parameters and inputs can be "
                       "perturbed")
        if v.start is None:
            check.fail(f"fmus.{role}.perturb.{var}: '{role}.{var}' declares no start "
                       f"value to perturb; use fmus.{role}.start instead")
        base = float(v.start)
        require_in_range(check, f"fmus.{role}.perturb.{var} = {value!r}: the start value",
                         f"{role}.{var}",
                         base + value if v.type == "Real" else int(round(base + value)), v)


def _check_connection(check, lookup, conn):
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


def _check_outputs(check, lookup, outputs):
    for i, ref in enumerate(outputs):
        role, var = ref.split(".")
        if lookup(role, var, f"outputs.variables[{i}]", ref).type == "String":
            check.fail(f"outputs.variables[{i}] = {ref!r}: String variables cannot be recorded")


def _default_outputs(scenario, by_role):
    """Every contract output the FMUs have, and every output of a non-contract role."""
    recorded = []
    for role in scenario.fmus:
        if role in CONTRACT:
            names = [n for n in contract_outputs(role) if n in by_role[role]]
        else:
            names = [n for n, v in by_role[role].items()
                     if v.causality == "output" and v.type != "String"]
        recorded += [f"{role}.{n}" for n in names]
    return recorded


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
    check = Checker(scenario.label, command_line_names(scenario.command_line))
    lookup = _Variables(check, scenario, model_descriptions)
    for role, spec in scenario.fmus.items():
        _check_start_values(check, lookup, role, spec)
        _check_perturbations(check, lookup, role, spec)
    for conn in scenario.connections:
        _check_connection(check, lookup, conn)
    if scenario.outputs is None:
        return _default_outputs(scenario, lookup.by_role)
    _check_outputs(check, lookup, scenario.outputs)
    return list(scenario.outputs)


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
