"""The co-simulation master: fmpy ``FMU2Slave`` instances stepped in a loop.

Order of operations (FMI 2.0 Co-Simulation):

1. read every model description, check each contract role (:func:`contract.check_fmu`) and
   the scenario's variable references, before anything is instantiated;
2. extract each FMU once, instantiate it (``loggingOn``, a logger that keeps the FMU's
   messages, so pythonfmu tracebacks can be reported), ``setupExperiment``, apply the
   scenario's start values, ``enterInitializationMode``, propagate the connections
   (as many passes as there are FMUs, in the Gauss-Seidel order),
   ``exitInitializationMode`` and propagate once more;
3. step until the stop time, recording the outputs at each communication point;
4. ``terminate`` and ``freeInstance`` every FMU in ``finally`` (with ``run_scenario``'s
   ``instances``: ``terminate`` only, and the next run starts with ``fmi2Reset``).

Gauss-Seidel runs the FMUs in the order ``controller`` -> ``plant`` -> other roles
(``reference``, any extra FMU), each passing its outputs on after it steps. The controller
thus samples the plant's state and the reference at the start of a step, and the plant
integrates over the same step with the command computed from them: a sampled-data
controller without added delay (the plant has no direct feedthrough, so there is no
algebraic loop). Sources step last, so their values at t + h reach the others at the start
of the next step, not a step early.
Jacobi steps every FMU from the values exchanged at the start of the step and exchanges
after all have stepped, which delays every connection by one communication step (it is
what libcosim's fixed-step algorithm does).

``stepping = "events"`` steps to just past the plant's next psi crossing of a multiple of
pi, H = (k pi - psi) / (2 pi f) (1 + slack) + margin with k = floor(psi / pi) + 1 and f the
plant's current ``f`` input, capped by ``step`` and the stop time: one communication step a
half wingbeat. With Gauss-Seidel the controller's update at the start of the step reaches
the plant before it steps; ``event_slack`` (default 1e-3) lengthens the step so that the
crossing is passed even if that update lowered f (a lower f by more than the slack gives a
short extra step, still correct); the controller then acts at most a fraction ``slack`` of a
half wingbeat late. With Jacobi the command would reach the plant a whole step late, so each
event step is followed by a *settle* step of one margin, in which the command arrives; the
next H is computed with the f the plant will fly.
"""

import atexit
import math
import os
import shutil
import sys
import time as _time
from collections import deque
from ctypes import byref
from dataclasses import dataclass, field

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

from .contract import CONTRACT, check_fmu, contract_unit
from .errors import FmuStepError, ScenarioError
from .scenario import effective_start, validate_against_fmus

__all__ = ["RunResult", "prepare", "run_scenario", "gauss_seidel_order", "event_step",
           "release_process_resources"]

CHI_REF_HOVER = math.radians(70.0)
CHI_REF_SLOPE = math.radians(20.0)
"""chi_ref = 70 deg - 20 deg/(m/s) * vx_ref (INTERFACE.md, FwmavController.chi_ref)."""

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
        ``completed``, ``diverged`` or ``failed``.
    message : str
        Why the run ended (for ``diverged`` and ``failed``), else "".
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


def gauss_seidel_order(roles):
    """Gauss-Seidel stepping order: controller, then plant, then the other roles (sources).

    The controller samples its inputs at the start of a step and its outputs after
    ``doStep(t, h)`` are the command for [t, t + h]: the plant, stepped next, flies that
    step with it (a sampled-data controller without added delay). A source's outputs after
    ``doStep(t, h)`` are values at t + h; stepping sources last, every other FMU gets them
    at the start of its next step (a zero-order hold from the step's start, as Jacobi),
    rather than a step ahead of time.

    Parameters
    ----------
    roles : iterable of str

    Returns
    -------
    list of str
    """
    roles = list(roles)
    head = [r for r in ("controller", "plant") if r in roles]
    return head + [r for r in roles if r not in head]


def event_step(psi, f, max_step, margin, slack=0.0):
    """Length of the step that takes the plant just past its next crossing of k pi.

    Parameters
    ----------
    psi : float
        Current wing phase, rad.
    f : float
        Current stroke frequency, Hz; if not > 0 the step is ``max_step``.
    max_step : float
        Cap on the step, s.
    margin : float
        Added to the time to the crossing, s.
    slack : float, optional
        Relative lengthening of the time to the crossing (0: none).

    Returns
    -------
    float
        ``min(max_step, (k pi - psi) / (2 pi f) (1 + slack) + margin)`` with
        ``k = floor(psi/pi) + 1``.
    """
    if not (f > 0.0 and math.isfinite(psi)):
        return max_step
    k = math.floor(psi / math.pi) + 1
    return min(max_step, (k * math.pi - psi) / (2.0 * math.pi * f) * (1.0 + slack) + margin)


class _RealPort:
    """Real variables of one instance read or written with one raw ``fmi2GetReal`` /
    ``fmi2SetReal`` call into a preallocated buffer (``values``, a numpy view): the hot
    loop's fast path, without fmpy's per-call wrapper."""

    def __init__(self, inst, names, write=False):
        from ctypes import c_double, c_uint
        self.inst = inst
        self.names = list(names)
        n = len(self.names)
        self.n = n
        self.vrs = (c_uint * n)(*[inst.vars[v].valueReference for v in self.names])
        self.buffer = (c_double * n)()
        self.values = np.ctypeslib.as_array(self.buffer) if n else np.zeros(0)
        dll = inst.slave.dll
        self.call = dll.fmi2SetReal if write else dll.fmi2GetReal
        self.what = "fmi2SetReal" if write else "fmi2GetReal"

    def __call__(self):
        if self.n:
            status = self.call(self.inst.slave.component, self.vrs, self.n, self.buffer)
            if status > 1:
                raise RuntimeError(f"{self.what} returned status {status}")
        return self.values


_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


def _do_step(inst, t, h):
    status = inst.slave.dll.fmi2DoStep(inst.slave.component, t, h, 1)
    if status > 1:
        label = _STATUS[status] if status < len(_STATUS) else "?"
        raise RuntimeError(f"fmi2DoStep(t = {t:.9g}, h = {h:.6g}) returned status {status} ({label})")


class _FastLoop:
    """Per-step I/O with one read per instance (its connected and recorded Real outputs)
    and one write per connected (source, destination) pair of instances."""

    def __init__(self, instances, connections, recorded):
        real = lambda role, var: instances[role].vars[var].type == "Real"  # noqa: E731
        reads = {role: [] for role in instances}
        for c in connections:
            if real(c.src_role, c.src_var) and c.src_var not in reads[c.src_role]:
                reads[c.src_role].append(c.src_var)
        self.record_index = []
        for i, ref in enumerate(recorded):
            role, var = ref.split(".")
            if real(role, var) and instances[role].vars[var].causality != "input":
                if var not in reads[role]:
                    reads[role].append(var)
                self.record_index.append((i, role, reads[role].index(var)))
        self.read = {role: _RealPort(instances[role], names) for role, names in reads.items()}
        # writes: per (source, destination) instance pair
        self.writes = {role: [] for role in instances}
        self.slow = []          # non-Real connections: through fmpy, rarely used
        pairs = {}
        for c in connections:
            if not (real(c.src_role, c.src_var) and real(c.dst_role, c.dst_var)):
                self.slow.append(c)
                continue
            pairs.setdefault((c.src_role, c.dst_role), []).append(c)
        self.inputs = {}        # (role, var) -> (port, position): what was last written
        for (src, dst), conns in pairs.items():
            port = _RealPort(instances[dst], [c.dst_var for c in conns], write=True)
            index = np.array([self.read[src].names.index(c.src_var) for c in conns])
            self.writes[src].append((port, index))
            for k, c in enumerate(conns):
                self.inputs[(dst, c.dst_var)] = (port, k)
        # recorded inputs and non-Real variables: read through fmpy each time
        self.other = [(i, ref) for i, ref in enumerate(recorded)
                      if i not in {j for j, *_ in self.record_index}]
        self.instances = instances

    def fetch(self, role):
        return self.read[role]()

    def push(self, role):
        values = self.read[role].values
        for port, index in self.writes[role]:
            port.values[:] = values[index]
            port()
        for c in self.slow:
            if c.src_role == role:
                src, dst = self.instances[c.src_role], self.instances[c.dst_role]
                value = _Group(src, [c.src_var]).get(np.zeros(1))[0]
                dst.set(c.dst_var, value)

    def row(self, n_columns):
        row = np.empty(n_columns)
        for i, role, k in self.record_index:
            row[i] = self.read[role].values[k]
        for i, ref in self.other:
            role, var = ref.split(".")
            if (role, var) in self.inputs:
                port, k = self.inputs[(role, var)]
                row[i] = port.values[k]
            else:
                row[i] = _Group(self.instances[role], [var]).get(np.zeros(1))[0]
        return row


# fmpy's native logger proxy (it formats the variadic arguments ctypes cannot pass) keeps
# ONE Python logger for the whole process, the last one registered. So every instance
# registers the same router, which files each message under its instance name.
_LOG_ROUTES = {}


def _route_log(component, instance_name, status, category, message):
    name = instance_name.decode("utf-8", "replace") if instance_name else ""
    target = _LOG_ROUTES.get(name)
    if target is not None:
        target._logger(component, instance_name, status, category, message)


_LOG_ROUTER = fmi2CallbackLoggerTYPE(_route_log)


# Each FMU file is extracted once per process and the folder reused by every later run
# (keyed by path, size and modification time); the folders are removed at exit.
_EXTRACTED = {}


def _extracted(path):
    stat = os.stat(path)
    key = (os.path.realpath(path), stat.st_size, stat.st_mtime_ns)
    folder = _EXTRACTED.get(key)
    if folder is None or not os.path.isdir(folder):
        folder = extract(str(path))
        _EXTRACTED[key] = folder
    return folder


@atexit.register
def release_process_resources():
    """Remove the FMU extraction folders kept for reuse (also run at interpreter exit)."""
    for folder in _EXTRACTED.values():
        shutil.rmtree(folder, ignore_errors=True)
    _EXTRACTED.clear()


class _Instance:
    """One FMU: its slave, cached value references and captured log messages."""

    def __init__(self, spec, model_description):
        self.role = spec.role
        self.path = spec.path
        self.spec = spec
        self.md = model_description
        self.vars = {v.name: v for v in model_description.modelVariables}
        self.log = deque(maxlen=200)
        self.slave = None
        self.unzipdir = None
        self.instantiated = False
        self.failed = False
        self._callbacks = None

    def _logger(self, component, instance_name, status, category, message):
        label = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"][status] \
            if 0 <= status < 6 else str(status)
        text = message.decode("utf-8", "replace") if message else ""
        self.log.append((status, f"[{label}] {text}"))

    def problem_log(self):
        """The FMU's warning-or-worse log messages, newest last."""
        return [text for status, text in self.log if status >= 1]

    def open(self, start_time, stop_time):
        md = self.md
        if self.slave is not None:      # kept from an earlier run (run_scenario's `instances`)
            self.log.clear()
            _LOG_ROUTES[self.role] = self
            self.slave.reset()          # fmi2Reset: pythonfmu re-creates the Python slave
            self.slave.setupExperiment(startTime=start_time, stopTime=stop_time)
            for name, value in effective_start(self.spec, self.md).items():
                self.set(name, value)
            return
        self.unzipdir = _extracted(self.path)
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=self.unzipdir,
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName=self.role)
        callbacks = fmi2CallbackFunctions()
        _LOG_ROUTES[self.role] = self
        callbacks.logger = _LOG_ROUTER
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(callbacks))
        except Exception:  # no proxy: messages arrive unformatted, still useful
            pass
        self._callbacks = callbacks  # keep the ctypes callbacks alive
        self.slave.instantiate(callbacks=callbacks, loggingOn=True)
        self.instantiated = True
        self.slave.setupExperiment(startTime=start_time, stopTime=stop_time)
        for name, value in effective_start(self.spec, self.md).items():
            self.set(name, value)

    def set(self, name, value):
        var = self.vars[name]
        vr = [var.valueReference]
        if var.type == "Real":
            self.slave.setReal(vr, [float(value)])
        elif var.type in ("Integer", "Enumeration"):
            self.slave.setInteger(vr, [int(value)])
        elif var.type == "Boolean":
            self.slave.setBoolean(vr, [bool(value)])
        else:
            self.slave.setString(vr, [str(value)])

    def close(self, keep=False):
        # After fmi2Error/fmi2Fatal the FMI 2.0 standard allows no further call on the failed
        # instance (pythonfmu crashes the process on freeInstance after a fatal): it is
        # left allocated, and only its extraction directory is removed.
        # keep: terminate a healthy instance but keep it for fmi2Reset by the next run.
        if self.slave is not None and self.instantiated and not self.failed:
            try:
                self.slave.terminate()
            except Exception:
                keep = False
            if keep:
                return
            try:
                # fmi2FreeInstance without fmpy's dlclose of the binary: pythonfmu's binary
                # embeds Python objects, and unloading it can crash the interpreter later
                self.slave.fmi2FreeInstance(self.slave.component)
            except Exception:
                pass
        self.slave = None
        self.unzipdir = None            # the extraction is kept for later runs (_extracted)


class _Group:
    """Value references of one type on one instance, read or written in one call."""

    def __init__(self, inst, names):
        self.inst = inst
        self.names = list(names)
        self.by_type = {}
        for i, name in enumerate(self.names):
            var = inst.vars[name]
            t = "Integer" if var.type == "Enumeration" else var.type
            self.by_type.setdefault(t, ([], []))
            self.by_type[t][0].append(i)
            self.by_type[t][1].append(var.valueReference)

    def get(self, out):
        s = self.inst.slave
        for t, (idx, vrs) in self.by_type.items():
            values = {"Real": s.getReal, "Integer": s.getInteger,
                      "Boolean": s.getBoolean}[t](vrs)
            out[idx] = values
        return out


class _Link:
    """The connections leaving one instance, grouped by destination and type."""

    def __init__(self, src, conns, instances):
        self.src = _Group(src, [c.src_var for c in conns])
        self.conns = conns
        self.dst = []
        for i, c in enumerate(conns):
            dst = instances[c.dst_role]
            var = dst.vars[c.dst_var]
            self.dst.append((dst, var.type, var.valueReference, i))
        self.buffer = np.zeros(len(conns))
        self.latest = {}

    def fetch(self):
        self.src.get(self.buffer)
        for c, v in zip(self.conns, self.buffer):
            self.latest[(c.dst_role, c.dst_var)] = float(v)

    def push(self):
        for dst, t, vr, i in self.dst:
            v = self.buffer[i]
            if t == "Real":
                dst.slave.setReal([vr], [float(v)])
            elif t == "Boolean":
                dst.slave.setBoolean([vr], [bool(v)])
            else:
                dst.slave.setInteger([vr], [int(v)])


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
    mds, warnings = {}, []
    for role, spec in scenario.fmus.items():
        try:
            md = read_model_description(str(spec.path))
        except Exception as exc:
            raise ScenarioError(f"{scenario.label}: fmus.{role}.path: cannot read "
                                f"{spec.path}: {exc}") from exc
        if md.coSimulation is None:
            raise ScenarioError(f"{scenario.label}: fmus.{role}.path: {spec.path.name} has no "
                                "Co-Simulation interface")
        if role in CONTRACT:
            warnings += [f"{role} ({spec.path.name}): {p}" for p in check_fmu(spec.path, role, md)]
        mds[role] = md
    recorded = validate_against_fmus(scenario, mds)
    available = {f"{r}.{v.name}" for r, md in mds.items() for v in md.modelVariables
                 if v.type != "String"}
    recorded += [n for n in _ANALYSIS_VARIABLES if n in available and n not in recorded]
    if scenario.stepping == "events":
        for name in ("plant.psi", "plant.f"):
            if name not in available:
                raise ScenarioError(f"{scenario.label}: stepping = 'events' needs '{name}'")
    return mds, recorded, warnings


def _unit(md_vars, role, name):
    var = md_vars.get(name)
    unit = getattr(var, "unit", None) if var is not None else None
    if not unit and var is not None and getattr(var, "declaredType", None) is not None:
        unit = getattr(var.declaredType, "unit", None)
    return unit or contract_unit(role, name) or ""


class _Recorder:
    def __init__(self, instances, recorded):
        self.columns = list(recorded)
        self.groups = []
        by_role = {}
        for i, ref in enumerate(self.columns):
            role, var = ref.split(".")
            by_role.setdefault(role, ([], []))
            by_role[role][0].append(i)
            by_role[role][1].append(var)
        for role, (idx, names) in by_role.items():
            self.groups.append((np.array(idx), _Group(instances[role], names),
                                np.zeros(len(names))))
        self.units = [_unit(instances[r].vars, r, v)
                      for r, v in (c.split(".") for c in self.columns)]
        self.times, self.rows = [], []

    def record(self, t):
        row = np.empty(len(self.columns))
        for idx, group, buf in self.groups:
            row[idx] = group.get(buf)
        self.times.append(t)
        self.rows.append(row)
        return row


class _BoundsCheck:
    def __init__(self, bounds, columns):
        self.bounds = bounds
        self.columns = list(columns)
        ix = {c: i for i, c in enumerate(columns)}
        self.vx, self.vz, self.chi = ix.get("plant.vx"), ix.get("plant.vz"), ix.get("plant.chi")
        self.chi_ref = ix.get("controller.chi_ref")
        self.vx_ref = ix.get("reference.vx_ref", ix.get("controller.vx_ref"))

    def __call__(self, t, row):
        if not math.isfinite(row.sum()):        # one test for the common, finite case
            bad = [c for c, v in zip(self.columns, row) if not math.isfinite(v)]
            return f"non-finite recorded value at t = {t:.6g} s ({', '.join(bad)})"
        b = self.bounds
        if b.max_speed is not None and self.vx is not None and self.vz is not None:
            speed = math.hypot(row[self.vx], row[self.vz])
            if speed > b.max_speed:
                return (f"speed {speed:.4g} m/s exceeds bounds.max_speed = {b.max_speed:g} m/s "
                        f"at t = {t:.6g} s")
        if b.max_chi_error_deg is not None and self.chi is not None:
            if self.chi_ref is not None:
                chi_ref = row[self.chi_ref]
            elif self.vx_ref is not None:
                chi_ref = CHI_REF_HOVER - CHI_REF_SLOPE * row[self.vx_ref]
            else:
                chi_ref = CHI_REF_HOVER
            err = math.degrees(abs(row[self.chi] - chi_ref))
            if err > b.max_chi_error_deg:
                return (f"|chi - chi_ref| = {err:.4g} deg exceeds bounds.max_chi_error_deg = "
                        f"{b.max_chi_error_deg:g} deg at t = {t:.6g} s")
        return None


def _fmu_error(inst, t, exc):
    inst.failed = True
    log = inst.problem_log()
    detail = str(exc)
    if log:
        detail += "\nFMU log:\n" + "\n".join(log[-20:])
    return FmuStepError(inst.role, inst.path, t, detail)


def run_scenario(scenario, progress=False, prepared=None, instances=None):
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
        instantiating anew. An instance that failed is dropped from it. None: fresh
        instances, freed after the run.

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
    """
    mds, recorded, warnings = prepared if prepared is not None else prepare(scenario)
    kept = instances
    instances = {}
    for role, spec in scenario.fmus.items():
        inst = kept.pop(role, None) if kept is not None else None
        if inst is not None and (inst.path != spec.path or inst.md.guid != mds[role].guid):
            inst.close()
            inst = None
        if inst is None:
            inst = _Instance(spec, mds[role])
        inst.spec = spec
        instances[role] = inst
    if kept:                            # roles the scenario no longer has
        for inst in kept.values():
            inst.close()
        kept.clear()
    order = [instances[r] for r in gauss_seidel_order(instances)]
    links = {}
    for inst in order:
        conns = [c for c in scenario.connections if c.src_role == inst.role]
        if conns:
            links[inst.role] = _Link(inst, conns, instances)
    status, message, error, n_steps = "completed", "", None, 0
    t0 = scenario.start_time
    t = t0
    wall0 = _time.perf_counter()
    recorder = None
    bar = None
    current = None
    try:
        try:
            for inst in order:
                current = inst
                inst.open(scenario.start_time, scenario.stop_time)
            for inst in order:
                current = inst
                inst.slave.enterInitializationMode()
            for _ in range(len(order)):
                for inst in order:
                    current = inst
                    if inst.role in links:
                        links[inst.role].fetch()
                        links[inst.role].push()
            for inst in order:
                current = inst
                inst.slave.exitInitializationMode()
            for inst in order:
                current = inst
                if inst.role in links:
                    links[inst.role].fetch()
                    links[inst.role].push()
            recorder = _Recorder(instances, recorded)
            row = recorder.record(t)
        except Exception as exc:
            raise _fmu_error(current, t, exc) from exc
        bounds_check = _BoundsCheck(scenario.bounds, recorder.columns)
        reason = bounds_check(t, row)
        if reason:
            status, message = "diverged", reason
        events = scenario.stepping == "events"
        jacobi = scenario.algorithm == "jacobi"
        fast = _FastLoop(instances, scenario.connections, recorder.columns)
        for inst in order:              # fill the port buffers with the initial values
            current = inst
            fast.fetch(inst.role)
            fast.push(inst.role)
        if events:
            plant = instances["plant"]
            if "psi" not in fast.read["plant"].names:
                raise ScenarioError(f"{scenario.label}: stepping = 'events' needs plant.psi "
                                    "connected or recorded")
            psi_at = fast.read["plant"].names.index("psi")
            f_port = fast.inputs.get(("plant", "f"))
            f_read = None if f_port else _RealPort(plant, ["f"])
        n_fixed = max(1, int(round((scenario.stop_time - t0) / scenario.step)))
        if t0 + n_fixed * scenario.step < scenario.stop_time - 1e-9 * scenario.step:
            n_fixed += 1
        bar = _progress_bar(scenario, progress)
        settle = False
        n_columns = len(recorder.columns)
        while status == "completed" and t < scenario.stop_time:
            if events:
                current = plant
                try:
                    psi = fast.read["plant"].values[psi_at]
                    f = f_port[0].values[f_port[1]] if f_port else f_read()[0]
                except Exception as exc:
                    raise _fmu_error(plant, t, exc) from exc
                if jacobi:
                    # Jacobi: after a crossing, a settle step of one margin lets the controller
                    # act on it and its command reach the plant, so the next H is computed
                    # with the f the plant will fly
                    h = scenario.event_margin if settle else \
                        event_step(psi, f, scenario.step, scenario.event_margin)
                    settle = not settle and h < scenario.step
                else:
                    # Gauss-Seidel: the command computed at this step reaches the plant before
                    # it steps; the slack covers a lower f from that command
                    h = event_step(psi, f, scenario.step, scenario.event_margin,
                                   scenario.event_slack)
                t_next = t + h
                if t_next > scenario.stop_time - scenario.event_margin:
                    t_next = scenario.stop_time
            else:
                t_next = min(t0 + (n_steps + 1) * scenario.step, scenario.stop_time)
                if n_steps + 1 >= n_fixed:
                    t_next = scenario.stop_time
            h = t_next - t
            try:
                for inst in order:
                    current = inst
                    _do_step(inst, t, h)
                    if not jacobi:
                        fast.fetch(inst.role)
                        fast.push(inst.role)
                if jacobi:
                    for inst in order:
                        current = inst
                        fast.fetch(inst.role)
                    for inst in order:
                        current = inst
                        fast.push(inst.role)
                current = None
                n_steps += 1
                t = t_next
                row = fast.row(n_columns)
                recorder.times.append(t)
                recorder.rows.append(row)
            except Exception as exc:
                raise _fmu_error(current or order[0], t, exc) from exc
            if bar is not None:
                bar.update(h)
            reason = bounds_check(t, row)
            if reason:
                status, message = "diverged", reason
    except FmuStepError as exc:
        status, message, error = "failed", str(exc), exc
    finally:
        if bar is not None:
            bar.close()
        for inst in instances.values():
            inst.close(keep=kept is not None)
        if kept is not None:
            kept.update({r: inst for r, inst in instances.items() if inst.slave is not None})
    wall = _time.perf_counter() - wall0
    if recorder is None:
        columns, units = list(recorded), [""] * len(recorded)
        times, data = np.zeros(0), np.zeros((0, len(recorded)))
    else:
        columns, units = recorder.columns, recorder.units
        times = np.array(recorder.times)
        data = np.array(recorder.rows) if recorder.rows else np.zeros((0, len(columns)))
    return RunResult(scenario=scenario, columns=columns, units=units, time=times, data=data,
                     status=status, message=message, n_steps=n_steps, wall_time=wall,
                     error=error, warnings=warnings,
                     fmu_guids={r: md.guid for r, md in mds.items()})


def _progress_bar(scenario, enabled):
    if enabled is False:
        return None
    from tqdm import tqdm
    return tqdm(disable=None if enabled is None else False,
                total=scenario.stop_time - scenario.start_time, unit="s", file=sys.stderr,
                desc=scenario.name, leave=False,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s sim "
                           "[{elapsed}<{remaining}]")
