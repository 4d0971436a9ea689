"""The co-simulation master: runs a scenario's FMUs to its stop time.

Order of operations (FMI 2.0 Co-Simulation):

1. :func:`prepare`: read every model description, check each contract role
   (:func:`contract.check_fmu`) and the scenario's variable references, before anything is
   instantiated;
2. instantiate every FMU (:class:`fmu.FmuInstance`: extracted once per process, logging on,
   its messages kept), ``setupExperiment``, the scenario's start values,
   ``enterInitializationMode``, propagate the connections (as many passes as there are
   FMUs, in the Gauss-Seidel order), ``exitInitializationMode`` and propagate once more
   (:class:`exchange.Exchange`, the same exchange path as the steps);
3. step until the stop time (:class:`stepping.StepPolicy`: fixed or event stepping,
   Gauss-Seidel or Jacobi), recording the columns at each communication point and checking
   the bounds;
4. ``terminate`` and ``freeInstance`` every FMU in ``finally`` (with ``run_scenario``'s
   ``instances``: ``terminate`` only, and the next run starts with ``fmi2Reset``).

Any failed FMI call raises :class:`fmu.FmuCallError`, which names its instance: the run
ends ``failed`` with the data up to the last good communication point.
"""

import math
import sys
import time as _time
from dataclasses import dataclass, field

import numpy as np
from .contract import CONTRACT, check_fmu
from .errors import FmuStepError, RunInterrupted, ScenarioError
from .exchange import Exchange
from .fmu import (FmuCallError, FmuInstance, check_archive, fmi_major, read_description,
                  release_process_resources, variable_unit)
from .metrics import chi_reference
from .scenario import require_event_plant, validate_against_fmus
from .stepping import StepPolicy, event_step, gauss_seidel_order

__all__ = ["RunResult", "prepare", "run_scenario", "gauss_seidel_order", "event_step",
           "release_process_resources"]

# variables recorded in addition to the scenario's outputs when the FMUs have them: the
# metrics, the plots and the divergence bounds need them
_ANALYSIS_VARIABLES = [
    "plant.vx", "plant.vz", "plant.chi", "plant.psi", "plant.vx_mean", "plant.vz_mean",
    "plant.chi_mean", "controller.f", "controller.phi0", "controller.alpha0",
    "controller.chi_ref", "controller.vx_ref", "reference.vx_ref",
]


@dataclass
class RunResult:
    """What a run produced; complete up to the last successful communication point.

    Parameters
    ----------
    scenario : Scenario
        The scenario that was run (with overrides applied).
    columns : list of str
        ``role.variable`` names of the recorded columns.
    units : list of str
        Unit of each column ("" if unknown).
    time : numpy.ndarray
        Communication points, s, shape (n,).
    data : numpy.ndarray
        Recorded values, shape (n, len(columns)).
    status : str
        ``completed``, ``diverged``, ``failed`` or ``interrupted`` (Ctrl-C: carried by
        :class:`~fwmav_cosim.errors.RunInterrupted`).
    message : str
        Why the run ended (for ``diverged``, ``failed`` and ``interrupted``), else "".
    n_steps : int
        Number of communication steps taken.
    wall_time : float
        Seconds of wall-clock time for initialisation and stepping.
    error : FmuStepError or None
        The failure, for status ``failed``.
    warnings : list of str
        Contract warnings and other notes.
    fmu_guids : dict of str to str
        GUID of each role's FMU.
    fmu_needs_tool : dict of str to bool
        Each role's FMU's ``needsExecutionTool``: True for the Python FMUs (they need a
        Python), False for the portable ones (docs/portable.md).
    data_notes : list of str
        ``"<FMU file>: <its description>"`` of each FMU whose modelDescription says it runs
        on stand-in data (its description mentions "stand-in"): the figures carry it.
    events : numpy.ndarray or None
        Per recorded row, True if it is a communication point of the run's own stepping
        (every row, except the extra ``record_step`` grid points); the metrics use these
        rows only, so they do not depend on what else is recorded. None: every row.
    """

    scenario: object
    columns: list
    units: list
    time: np.ndarray
    data: np.ndarray
    status: str
    message: str = ""
    n_steps: int = 0
    wall_time: float = 0.0
    error: FmuStepError | None = None
    warnings: list = field(default_factory=list)
    fmu_guids: dict = field(default_factory=dict)
    fmu_needs_tool: dict = field(default_factory=dict)
    data_notes: list = field(default_factory=list)
    events: np.ndarray | None = None

    def column(self, name):
        """Values of column ``name`` (``role.variable``), or None if it was not recorded."""
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            return None

    @property
    def end_time(self):
        """float: the last recorded communication point, s."""
        return float(self.time[-1]) if len(self.time) else self.scenario.start_time


def prepare(scenario):
    """Read the FMUs' model descriptions and check them before anything runs.

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    model_descriptions : dict of str to ModelDescription
        By role.
    recorded : list of str
        ``role.variable`` columns to record.
    warnings : list of str
        Contract warnings, prefixed with the role.

    Raises
    ------
    ContractError
        If an FMU in a contract role breaks the contract.
    ScenarioError
        If the scenario references variables the FMUs do not have, or has wrong types.
    """
    mds, warnings = {}, list(scenario.command_line.get("notes", []))
    for role, spec in scenario.fmus.items():
        check_archive(spec.path)        # a zip bomb: refused before anything unpacks it
        try:
            md = read_description(spec.path)
        except Exception as exc:
            raise ScenarioError(f"{scenario.label}: fmus.{role}.path: cannot read "
                                f"{spec.path}: {exc}") from exc
        if md.coSimulation is None:
            raise ScenarioError(f"{scenario.label}: fmus.{role}.path: {spec.path.name} has no "
                                "Co-Simulation interface")
        if role in CONTRACT:
            warnings += [f"{role} ({spec.path.name}): {p}" for p in check_fmu(spec.path, role, md)]
        mds[role] = md
    require_fmi_version(scenario, mds)
    recorded = validate_against_fmus(scenario, mds)
    available = {f"{r}.{v.name}" for r, md in mds.items() for v in md.modelVariables
                 if v.type != "String"}
    recorded += [n for n in _ANALYSIS_VARIABLES if n in available and n not in recorded]
    require_event_plant(scenario.label, scenario.stepping, scenario.fmus,
                        plant_variables={v.name for v in mds["plant"].modelVariables}
                        if "plant" in mds else None)
    return mds, recorded, warnings


class _BoundsCheck:
    def __init__(self, bounds, columns):
        self.bounds = bounds
        self.columns = list(columns)
        ix = {c: i for i, c in enumerate(columns)}
        self.vx, self.vz, self.chi = ix.get("plant.vx"), ix.get("plant.vz"), ix.get("plant.chi")
        self.chi_ref = ix.get("controller.chi_ref")
        self.vx_ref = ix.get("reference.vx_ref", ix.get("controller.vx_ref"))

    def __call__(self, t, row):
        values = row.tolist()           # floats: the same values, cheaper arithmetic
        # the common case without numpy (its first reduction after the FMUs stepped took
        # 2 to 3 us): a Euclidean norm below 1e300 means every value is finite and below
        # 1e300, whose sum cannot overflow in any order, so numpy's test would pass too
        if not math.hypot(*values) < 1e300:
            if not math.isfinite(np.add.reduce(row)):   # one test for the finite case
                bad = [c for c, v in zip(self.columns, row) if not math.isfinite(v)]
                return f"non-finite recorded value at t = {t:.6g} s ({', '.join(bad)})"
        b = self.bounds
        row = values
        if b.max_speed is not None and self.vx is not None and self.vz is not None:
            speed = math.hypot(row[self.vx], row[self.vz])
            if speed > b.max_speed:
                return (f"speed {speed:.4g} m/s exceeds bounds.max_speed = {b.max_speed:g} m/s "
                        f"at t = {t:.6g} s")
        if b.max_chi_error_deg is not None and self.chi is not None:
            if self.chi_ref is not None:
                chi_ref = row[self.chi_ref]
            else:
                chi_ref = chi_reference(row[self.vx_ref] if self.vx_ref is not None else 0.0)
            err = math.degrees(abs(row[self.chi] - chi_ref))
            if err > b.max_chi_error_deg:
                return (f"|chi - chi_ref| = {err:.4g} deg exceeds bounds.max_chi_error_deg = "
                        f"{b.max_chi_error_deg:g} deg at t = {t:.6g} s")
        return None


def require_fmi_version(scenario, mds):
    """Every FMU of a run is of the scenario's FMI version (``fmi_version``), and with FMI
    3.0 and event stepping each has Event Mode (the controllers act there)."""
    for role, md in mds.items():
        version = fmi_major(md)
        if version != scenario.fmi_version:
            raise ScenarioError(
                f"{scenario.label}: fmus.{role}: {scenario.fmus[role].path.name} is an FMI "
                f"{version}.0 FMU, but the run is FMI {scenario.fmi_version}.0 (fmi_version = "
                f"{scenario.fmi_version}; every FMU of a run has the run's version: "
                f"{'--fmi-version 3 finds the FMI 3.0 builds in fmus/fmi3/' if version == 2 else 'give fmi_version = 3 or --fmi-version 3'})")
        if version == 3 and scenario.stepping == "events" and \
                not getattr(md.coSimulation, "hasEventMode", False):
            raise ScenarioError(
                f"{scenario.label}: fmus.{role}: {scenario.fmus[role].path.name} has no Event "
                "Mode (hasEventMode is false): FMI 3.0 event stepping updates the FMUs in Event "
                "Mode at the plant's half-wingbeat crossings; fly it with stepping = 'fixed'")


def _initialise(scenario, order, exchange):
    """Instantiate and initialise every FMU, and propagate the connections."""
    for inst in order:
        inst.open(scenario.start_time, scenario.stop_time)
    for inst in order:
        inst.enter_initialization()
    for _ in range(len(order)):
        for inst in order:
            exchange.transfer(inst.role)
    for inst in order:
        inst.exit_initialization()
    for inst in order:
        exchange.transfer(inst.role)


def _instances(scenario, mds, kept):
    """The run's FMU instances: those ``kept`` from an earlier run of the same FMU files,
    new ones for the others; kept instances the scenario does not use are freed."""
    instances = {}
    for role, spec in scenario.fmus.items():
        inst = kept.pop(role, None) if kept is not None else None
        if inst is not None and (inst.path != spec.path or inst.md.guid != mds[role].guid):
            inst.close()
            inst = None
        if inst is not None and inst.events != (scenario.stepping == "events" and inst.fmi3):
            inst.close()                # instantiated for the other stepping (FMI 3.0)
            inst = None
        if inst is None:
            inst = FmuInstance(spec, mds[role], events=scenario.stepping == "events")
        inst.spec = spec
        instances[role] = inst
    for inst in (kept or {}).values():
        inst.close()
    if kept:
        kept.clear()
    return instances


class _Flight:
    """The communication points a run has recorded: times, rows (:meth:`Exchange.row`) and
    whether each is a point of the run's own stepping (not a ``record_step`` point cut
    into an event step); ``t`` and ``n_steps`` where it is."""

    def __init__(self, t0):
        self.times, self.rows, self.events = [], [], []
        self.t, self.n_steps = t0, 0

    def record(self, exchange, event):
        self.rows.append(exchange.row())
        self.times.append(self.t)
        self.events.append(event)

    def arrays(self, width):
        """``time``, ``data`` and ``events`` of the result: as many of each as of the
        others (a Ctrl-C may land between a record's appends)."""
        n = min(len(self.rows), len(self.times), len(self.events))
        return dict(time=np.array(self.times[:n]),
                    data=np.array(self.rows[:n]) if n else np.zeros((0, width)),
                    events=np.array(self.events[:n], dtype=bool))

    def fly(self, stop_time, policy, order, exchange, bounds, bar):
        """Step to ``stop_time``, recording each point: None, or the reason a bound was
        exceeded (at the last point recorded)."""
        reason = bounds(self.t, self.rows[-1])
        while reason is None and self.t < stop_time:
            t_next = policy.step(order, exchange, self.t, self.n_steps)
            self.n_steps, self.t = self.n_steps + 1, t_next
            self.record(exchange, not policy.last_was_record_point)
            if bar is not None:
                bar.update(self.times[-1] - self.times[-2])
            reason = bounds(self.t, self.rows[-1])
        return reason


def run_scenario(scenario, progress=False, prepared=None, instances=None, actuation=None):
    """Run a scenario to its stop time (or until an FMU fails or a bound is exceeded).

    Parameters
    ----------
    scenario : Scenario
    progress : bool or None, optional
        Show a tqdm progress bar on stderr: True always, None only if stderr is a TTY,
        False never.
    prepared : tuple, optional
        The result of :func:`prepare`; None means call it.
    instances : dict, optional
        A dict the caller keeps across runs of scenarios with the same FMU files (e.g. a
        Monte Carlo worker), initially empty: after the run it holds the healthy instances,
        terminated but not freed, and the next run resets them (``fmi2Reset``) instead of
        instantiating anew. An instance that failed is freed and dropped from it. None:
        fresh instances, freed after the run.
    actuation : exchange.Actuation, optional
        A gain and a transport delay on the controller's commands to the plant (the
        margins by flight of ``evaluate``); a delay needs Gauss-Seidel. None: as issued.

    Returns
    -------
    RunResult
        With status ``completed``, ``diverged`` (a bound was exceeded; not an error) or
        ``failed`` (an FMU returned an error; ``error`` says which FMU, when and why).
        In every case the data up to the last good communication point.

    Raises
    ------
    ContractError, ScenarioError
        From :func:`prepare`, before anything is instantiated.
    RunInterrupted
        On Ctrl-C during the run, with the result up to there (status ``interrupted``).
    """
    mds, recorded, warnings = prepared if prepared is not None else prepare(scenario)
    kept = instances
    instances = _instances(scenario, mds, kept)
    order = [instances[r] for r in gauss_seidel_order(instances)]
    policy = StepPolicy(scenario)
    if actuation is not None and actuation.delay > 0 and policy.jacobi:
        raise ScenarioError(f"{scenario.label}: a command delay needs algorithm = "
                            "'gauss-seidel' (Jacobi delays every connection by a step already)")
    exchange = Exchange(instances, scenario.connections, recorded, also_read=policy.also_read,
                        actuation=actuation)
    flight = _Flight(scenario.start_time)
    wall0 = _time.perf_counter()
    try:
        status, message, error = _fly(scenario, order, exchange, flight, policy, recorded,
                                      progress)
    finally:
        for role, inst in instances.items():
            if inst.close(keep=kept is not None):
                kept[role] = inst
    result = RunResult(scenario=scenario, columns=list(recorded),
                       units=[variable_unit(instances[r].vars, r, v)
                              for r, v in (c.split(".") for c in recorded)],
                       **flight.arrays(len(recorded)), status=status, message=message,
                       n_steps=flight.n_steps, wall_time=_time.perf_counter() - wall0,
                       error=error, warnings=warnings,
                       fmu_guids={r: md.guid for r, md in mds.items()},
                       fmu_needs_tool={r: bool(md.coSimulation
                                               and md.coSimulation.needsExecutionTool)
                                       for r, md in mds.items()},
                       data_notes=stand_in_notes(scenario, mds))
    if status == "interrupted":
        raise RunInterrupted(result)
    return result


def _fly(scenario, order, exchange, flight, policy, recorded, progress):
    """Initialise and fly the run into ``flight``: (status, message, error)."""
    bar = None
    try:
        try:
            _initialise(scenario, order, exchange)
            exchange.start_delay()
            flight.record(exchange, True)
            bar = _progress_bar(scenario, progress)
            reason = flight.fly(scenario.stop_time, policy, order, exchange,
                                _BoundsCheck(scenario.bounds, recorded), bar)
            return ("completed", "", None) if reason is None else ("diverged", reason, None)
        except FmuCallError as exc:     # (an interrupt in here is caught outside)
            error = exc.instance.step_error(flight.t, exc)
            return "failed", str(error), error
    except KeyboardInterrupt:
        # also when it reaches us just after an FMU's step that it cut short (a Python FMU
        # passes the host's Ctrl-C on and answers fmi2Error): the run was interrupted
        return "interrupted", f"interrupted (Ctrl-C) at t = {flight.t:.6g} s", None
    finally:
        if bar is not None:
            bar.close()


def stand_in_notes(scenario, model_descriptions):
    """``"<FMU file>: <description>"`` of every FMU whose description mentions stand-in data."""
    return [f"{scenario.fmus[r].path.name}: {md.description}"
            for r, md in model_descriptions.items()
            if md.description and "stand-in" in md.description.lower()]


class _LogProgress:
    """Progress of a long run where stderr is no terminal (a log, a CI job): nothing for a
    run that ends within :data:`LOG_AFTER_S`; past it one line with the share done and an
    estimate of the time to go, then one every :data:`LOG_EVERY_S`."""

    LOG_AFTER_S, LOG_EVERY_S = 10.0, 60.0

    def __init__(self, scenario):
        self.name, self.total = scenario.name, scenario.stop_time - scenario.start_time
        self.done, self.started = 0.0, _time.perf_counter()
        self.next_line = self.started + self.LOG_AFTER_S

    def update(self, simulated):
        self.done += simulated
        now = _time.perf_counter()
        if now < self.next_line or self.total <= 0:
            return
        self.next_line = now + self.LOG_EVERY_S
        share = min(self.done / self.total, 1.0)
        wall = now - self.started
        left = wall * (1.0 - share) / share if share > 0 else math.inf
        print(f"{self.name}: {100 * share:.1f} % of {self.total:g} s simulated after "
              f"{wall:.0f} s; about {_duration(left)} to go", file=sys.stderr, flush=True)

    def close(self):
        pass


def _duration(seconds):
    if not math.isfinite(seconds):
        return "an unknown time"
    for unit, size in (("d", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= size:
            return f"{seconds / size:.1f} {unit}"
    return f"{seconds:.0f} s"


def _progress_bar(scenario, enabled):
    """A tqdm bar (``enabled`` True, or None and stderr a terminal), the log lines of
    :class:`_LogProgress` (None and stderr no terminal), or nothing (False)."""
    if enabled is False:
        return None
    if enabled is None and not sys.stderr.isatty():
        return _LogProgress(scenario)
    from tqdm import tqdm
    return tqdm(disable=None if enabled is None else False,
                total=scenario.stop_time - scenario.start_time, unit="s", file=sys.stderr,
                desc=scenario.name, leave=False,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s sim "
                           "[{elapsed}<{remaining}]")
