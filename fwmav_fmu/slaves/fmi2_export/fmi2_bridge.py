"""The Python half of the FMUs' export layer (``fmi2_export.c`` is the C half).

Shipped in every FMU's resources as ``fwmav_fmi2_bridge.py`` and loaded by the C layer under
a module name of its own binary. One :class:`Instance` per ``fmi2Instantiate``: it creates
the pythonfmu slave (the deepest ``Fmi2Slave`` subclass of the script named in
``resources/slavemodule.txt``), forwards each FMI call to it and turns the outcome into an
FMI status. Nothing here raises into C: a Python exception becomes ``fmi2Error`` and a
message naming the call and the exception, queued in :attr:`Instance.messages` as
``(status, category, text)`` tuples that the C layer hands to the host's logger after each
call.

An exception with a true ``fmi_logged`` attribute has been logged by the slave itself (the
fwmav slaves' ``fail`` names the variable and the value); it is not logged twice. Messages
of status warning or worse always reach the logger; others only with logging on (and, if the
host chose categories with fmi2SetDebugLogging, only in those categories).

fmi2DoStep, fmi2GetReal and fmi2SetReal, the calls of every communication step, go from C
straight to the slave's ``do_step``, ``get_real`` and ``set_real``; the bridge then only
reports their exceptions (:meth:`Instance.report`) and forwards their log messages.
Integers and Booleans cross the boundary as packed bytes: value references as ``uint32``,
values as ``int32`` (the types of fmi2TypesPlatform.h).
"""
import importlib.util
import inspect
import struct
import sys
import traceback
from pathlib import Path

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
_CATEGORY = {OK: "logAll", WARNING: "logStatusWarning", DISCARD: "logStatusDiscard",
             ERROR: "logStatusError", FATAL: "logStatusFatal"}

_classes = {}  # resources folder -> slave class (one module load per FMU extraction)


def load_slave_class(resources):
    """The slave class of the FMU whose resources are in ``resources``."""
    resources = str(resources)
    if resources in _classes:
        return _classes[resources]
    from pythonfmu import Fmi2Slave
    module_name = (Path(resources) / "slavemodule.txt").read_text().strip()
    script = Path(resources) / f"{module_name}.py"
    if resources not in sys.path:
        sys.path.insert(0, resources)       # the script's own imports (helpers it ships)
    # a module name of this extraction's own: two FMUs whose scripts share a file name
    # load side by side
    unique = f"_fmu_{module_name}_{abs(hash(resources)):x}"
    spec = importlib.util.spec_from_file_location(unique, script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[unique] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[unique]
        raise
    candidates = [obj for obj in vars(module).values()
                  if inspect.isclass(obj) and issubclass(obj, Fmi2Slave) and obj is not Fmi2Slave
                  and obj.__module__ == unique and not inspect.isabstract(obj)]
    if not candidates:
        raise ImportError(f"{script} defines no Fmi2Slave subclass")
    depth = max(len(c.__mro__) for c in candidates)
    deepest = [c for c in candidates if len(c.__mro__) == depth]
    if len(deepest) > 1:
        raise ImportError(f"{script}: more than one slave class at the same depth: "
                          f"{', '.join(c.__name__ for c in deepest)}")
    _classes[resources] = deepest[0]
    return deepest[0]


class Instance:
    """One FMU instance: the slave, its status mapping and its message queue."""

    def __init__(self, resources, instance_name, guid, visible, logging_on):
        self.messages = []
        self.logging_on = bool(logging_on)
        self.categories = None          # None: every category
        self.name = instance_name
        self.slave = None
        self.failed = True
        self._requests = {}             # value-reference bytes -> (list of ints, packer)
        try:
            self._class = load_slave_class(resources)
            self._kwargs = {"instance_name": instance_name, "resources": resources,
                            "visible": bool(visible)}
            self.slave = self._class(**self._kwargs)
            self.failed = False
        except BaseException as exc:    # noqa: BLE001 - reported to the host, never raised
            self._report("fmi2Instantiate", exc, hint=_environment_hint(exc))
        self._drain()

    # ---- messages
    def _queue(self, status, category, text):
        if status >= WARNING or (self.logging_on and
                                 (self.categories is None or category in self.categories)):
            self.messages.append((int(status), category or _CATEGORY.get(status, "logAll"), text))

    def _drain(self):
        slave = self.slave
        queue = getattr(slave, "log_queue", None) if slave is not None else None
        if queue:
            for msg in queue:
                self._queue(int(msg.status), msg.category, str(msg.msg))
            queue.clear()

    def _report(self, where, exc, hint=""):
        self._drain()
        if getattr(exc, "fmi_logged", False):
            return
        text = f"{where}: {type(exc).__name__}: {exc}{hint}"
        if not isinstance(exc, (ValueError, TypeError, KeyError, ImportError)):
            text += "\n" + "".join(traceback.format_exception(exc)).rstrip()
        self._queue(ERROR, "logStatusError", text)

    def report(self, where, exc, tb):
        """An exception of the slave's do_step, get_real or set_real, which the C layer
        calls directly (the hot path)."""
        self._report(where, exc if tb is None else exc.with_traceback(tb))

    def drain_slave(self):
        self._drain()

    def _status(self, where, fn, *args):
        try:
            result = fn(*args)
        except BaseException as exc:    # noqa: BLE001
            self._report(where, exc)
            return ERROR
        self._drain()
        return OK if result is None or result is True else (ERROR if result is False else int(result))

    # ---- FMI calls (each returns an int status, or bytes / None)
    def set_debug_logging(self, on, categories):
        self.logging_on = bool(on)
        self.categories = set(categories) if categories else None
        return OK

    def setup_experiment(self, start, stop, tolerance):
        return self._status("fmi2SetupExperiment", self.slave.setup_experiment, start, stop, tolerance)

    def enter_initialization_mode(self):
        return self._status("fmi2EnterInitializationMode", self.slave.enter_initialization_mode)

    def exit_initialization_mode(self):
        return self._status("fmi2ExitInitializationMode", self.slave.exit_initialization_mode)

    def terminate(self):
        return self._status("fmi2Terminate", self.slave.terminate)

    def reset(self):
        """fmi2Reset: a fresh slave object, as after fmi2Instantiate."""
        def fresh():
            self.slave = self._class(**self._kwargs)
        return self._status("fmi2Reset", fresh)

    def free(self):
        slave, self.slave = self.slave, None
        self._requests.clear()
        if slave is not None:
            queue = getattr(slave, "log_queue", None)
            if queue:
                self.slave = slave
                self._drain()
                self.slave = None
        return OK

    def _refs(self, vr_bytes):
        """Value references of a request and the packer of its int32 values (cached)."""
        entry = self._requests.get(vr_bytes)
        if entry is None:
            n = len(vr_bytes) // 4
            entry = self._requests[vr_bytes] = (list(struct.unpack(f"={n}I", vr_bytes)),
                                                struct.Struct(f"={n}i"))
        return entry

    def _get(self, where, getter, vr_bytes):
        refs, int32 = self._refs(vr_bytes)
        try:
            packed = int32.pack(*getter(refs))
        except BaseException as exc:    # noqa: BLE001
            self._report(where, exc)
            return None
        self._drain()
        return packed

    def _set(self, where, setter, convert, vr_bytes, values):
        refs, int32 = self._refs(vr_bytes)
        try:
            setter(refs, convert(int32, values))
        except BaseException as exc:    # noqa: BLE001
            self._report(where, exc)
            return ERROR
        self._drain()
        return OK

    def get_integer(self, vr_bytes):
        return self._get("fmi2GetInteger", self.slave.get_integer, vr_bytes)

    def get_boolean(self, vr_bytes):
        return self._get("fmi2GetBoolean", self.slave.get_boolean, vr_bytes)

    def get_string(self, vr_bytes):
        refs, _ = self._refs(vr_bytes)
        try:
            values = [str(v) for v in self.slave.get_string(refs)]
        except BaseException as exc:    # noqa: BLE001
            self._report("fmi2GetString", exc)
            return None
        self._drain()
        return values

    def set_integer(self, vr_bytes, value_bytes):
        return self._set("fmi2SetInteger", self.slave.set_integer, _integers, vr_bytes, value_bytes)

    def set_boolean(self, vr_bytes, value_bytes):
        return self._set("fmi2SetBoolean", self.slave.set_boolean, _booleans, vr_bytes, value_bytes)

    def set_string(self, vr_bytes, values):
        return self._set("fmi2SetString", self.slave.set_string, _strings, vr_bytes, values)

    def get_state(self):
        try:
            state = self.slave._get_fmu_state()
        except BaseException as exc:    # noqa: BLE001
            self._report("fmi2GetFMUstate", exc)
            return None
        self._drain()
        return _State(state)

    def set_state(self, state):
        return self._status("fmi2SetFMUstate", self.slave._set_fmu_state, state.value)


def _integers(int32, packed):
    return list(int32.unpack(packed))


def _booleans(int32, packed):
    return [bool(v) for v in int32.unpack(packed)]


def _strings(int32, values):
    return list(values)


class _State:
    """An FMU state handed to the host (never None, whatever the slave's state is)."""
    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value


def _environment_hint(exc):
    if isinstance(exc, ImportError):
        return (f" (the FMU runs in the Python at {sys.executable}, version "
                f"{sys.version.split()[0]}; set FWMAV_PYTHON to a Python executable that has "
                "the FMU's packages: numpy, scipy, numba, pythonfmu)")
    return ""
