"""One FMU instance for the master: extraction, instantiation, FMI calls, log, teardown, for
FMI 2.0 and FMI 3.0 Co-Simulation FMUs alike (:func:`read_description` gives both the type
names of FMI 2.0, Real and Integer, so the rest of the orchestrator knows one set).

- Each FMU file is extracted once per process and the folder reused by every later run
  (keyed by path, size and modification time); the folders are removed at exit. While a
  folder is kept, its binary stays loaded (one handle of ours), so that fmpy's unload at
  ``freeInstance`` does not make the next run load and initialise it again.
- Every instance logs into its own :attr:`FmuInstance.log` (instantiated with
  ``loggingOn``): fmpy's native logger proxy keeps ONE Python logger for the whole process,
  the last one registered, so every instance registers the same router, which files each
  message under its instance name (the role).
- Every FMI call of the master goes through an instance (:meth:`FmuInstance.call`, the hot
  path's :meth:`FmuInstance.do_step` and :class:`exchange.RealPort`): a failure raises
  :class:`FmuCallError`, which names the instance. That is how a run knows which FMU failed.
- FMI 3.0: an instance logs through a callback of its own (FMI 3.0's logger has no varargs
  and no instance name); ``events`` instantiates it with ``eventModeUsed`` and
  ``earlyReturnAllowed`` (the plant then returns at its half-wingbeat crossings,
  :meth:`FmuInstance.do_step_events`).
"""

import atexit
import ctypes
import os
import shutil
import zipfile
from collections import deque
from ctypes import byref, c_double, c_int, c_void_p

from fmpy import calloc, extract, free, platform, sharedLibraryExtension
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

from .contract import contract_unit
from .description import by_file, fmi_major, read_description  # noqa: F401 - re-exported
from .errors import FmuStepError, ScenarioError
from .scenario import effective_start

__all__ = ["FmuInstance", "FmuCallError", "status_label", "variable_unit", "extracted",
           "release_process_resources", "read_description", "fmi_major"]

_TRUE = c_int(1)                # fmi2DoStep's noSetFMUStatePriorToCurrentPoint

_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


def status_label(status):
    """'OK', 'Warning', ... for an fmi2Status value."""
    return _STATUS[status] if 0 <= status < len(_STATUS) else str(status)


class FmuCallError(Exception):
    """An FMI call of one instance failed (status Error or worse, or an exception)."""

    def __init__(self, instance, message):
        super().__init__(message)
        self.instance = instance


def variable_unit(variables, role, name):
    """Unit of variable ``name`` in a model description's ``variables`` (by name): its own
    unit, its declared type's, else the contract's for ``role``, else ""."""
    var = variables.get(name)
    unit = getattr(var, "unit", None) if var is not None else None
    if not unit and var is not None and getattr(var, "declaredType", None) is not None:
        unit = getattr(var.declaredType, "unit", None)
    return unit or contract_unit(role, name) or ""


# ---- extraction, kept for the process ------------------------------------------------------

_EXTRACTED = {}
_PINNED = []

MAX_UNPACKED_BYTES = 1 << 30
"""An FMU whose zip entries declare more than this in all, unpacked, is refused before
extraction (:func:`check_archive`): ours unpack to about 3 MB (Python) and 0.3 MB (portable).
``$FWMAV_MAX_UNPACKED_BYTES`` (set by the command line's ``--max-unpacked-bytes``, and
inherited by the workers of a local cluster) replaces it."""
MAX_UNPACKED_ENV = "FWMAV_MAX_UNPACKED_BYTES"


def max_unpacked_bytes():
    """The limit of :func:`check_archive`: ``$FWMAV_MAX_UNPACKED_BYTES`` if set (a positive
    integer), else :data:`MAX_UNPACKED_BYTES`."""
    text = os.environ.get(MAX_UNPACKED_ENV)
    if not text:
        return MAX_UNPACKED_BYTES
    try:
        value = int(float(text))
    except (ValueError, OverflowError):     # not a number, inf
        value = 0
    if value <= 0:
        raise ScenarioError(f"${MAX_UNPACKED_ENV} = {text!r}: must be a positive number of "
                            "bytes, e.g. 2e9")
    return value
MAX_COMPRESSION_RATIO = 1000
RATIO_CHECKED_FROM = 4 << 20
"""An entry that unpacks to more than ``RATIO_CHECKED_FROM`` bytes at more than
``MAX_COMPRESSION_RATIO`` times its compressed size is refused too (a zip bomb's zeros)."""


def check_archive(path, max_bytes=None, max_ratio=None):
    """Refuse an FMU whose zip would unpack to more than ``max_bytes``, or holds an entry
    past ``RATIO_CHECKED_FROM`` bytes compressed more than ``max_ratio`` times, from the
    sizes its central directory declares (nothing is unpacked; None: the module's
    constants). ScenarioError (exit 2) with the sizes; an unreadable zip is left to the
    reader of the modelDescription."""
    max_bytes = max_unpacked_bytes() if max_bytes is None else max_bytes
    max_ratio = MAX_COMPRESSION_RATIO if max_ratio is None else max_ratio
    entries = _zip_entries(path)
    if entries is None:
        return
    total = sum(size for _, size, _ in entries)
    if total > max_bytes:
        raise ScenarioError(f"{path}: its {len(entries)} zip entries unpack to {total} bytes "
                            f"({total / 2**30:.3g} GiB), over the limit of {max_bytes} bytes "
                            f"({max_bytes / 2**30:.3g} GiB; --max-unpacked-bytes raises it): "
                            "not extracted")
    for filename, size, compressed in entries:
        if size > RATIO_CHECKED_FROM and size > max_ratio * max(compressed, 1):
            raise ScenarioError(f"{path}: zip entry {filename!r} unpacks to {size} "
                                f"bytes from {compressed}, a compression ratio of "
                                f"{size / max(compressed, 1):.0f}, over the limit "
                                f"of {max_ratio} (fwmav_cosim.fmu.MAX_COMPRESSION_RATIO): not "
                                "extracted")


_ZIP_ENTRIES = {}
"""(real path, size, mtime) -> (name, file size, compressed size) of each zip entry: a run
checks each FMU's archive (prepare() at every run read its central directory again: about
0.5 ms an FMU)."""


def _zip_entries(path):
    """The zip entries' (name, size, compressed size) as the central directory declares
    them, read once per process while the file is unchanged; None if it is no readable
    zip (left to the reader of the modelDescription)."""
    def read():
        with zipfile.ZipFile(path) as archive:
            return tuple((e.filename, e.file_size, e.compress_size) for e in archive.infolist())
    try:
        return by_file(_ZIP_ENTRIES, path, read)
    except (OSError, zipfile.BadZipFile):
        return None


def extracted(path):
    """The folder ``path`` is extracted to (once per process while the file is unchanged),
    after :func:`check_archive`."""
    stat = os.stat(path)
    key = (os.path.realpath(path), stat.st_size, stat.st_mtime_ns)
    folder = _EXTRACTED.get(key)
    if folder is None or not os.path.isdir(folder):
        check_archive(path)
        folder = extract(str(path))
        _EXTRACTED[key] = folder
        _pin_binary(folder)
    return folder


def _pin_binary(folder):
    binaries = os.path.join(folder, "binaries", platform)
    names = [n for n in os.listdir(binaries) if n.endswith(sharedLibraryExtension)] \
        if os.path.isdir(binaries) else []
    for name in names:
        try:
            _PINNED.append(ctypes.CDLL(os.path.join(binaries, name)))
        except OSError:
            pass                 # fmpy reports a binary that cannot load when it loads it


_PROTOTYPES = {}
"""(fmpy slave class, library path) -> (the pinned CDLL, fmpy's ``_functions``) of a
binary this process keeps loaded (:func:`_pin_binary`)."""


def _pinned(path):
    """The CDLL that keeps the binary at ``path`` loaded, or None."""
    path = os.path.abspath(path)
    for dll in _PINNED:
        if os.path.abspath(dll._name) == path:
            return dll
    return None


class _CachedPrototypes:
    """fmpy's slave whose FMI function prototypes are made once per pinned binary and
    class: fmpy's ``_loadFunctions`` inspects the signature of every API method at every
    instantiation (about 1.5 ms). A binary that is not pinned gets fmpy's own. The
    functions are those of the very same loaded library (a pinned binary is never
    unloaded, and fmpy's handle is the pinned one's: dlopen of a loaded library)."""

    def _loadFunctions(self):
        key = (type(self), os.path.abspath(self.dll._name))
        cached = _PROTOTYPES.get(key)
        if cached is not None and cached[0]._handle == self.dll._handle:
            self._functions = dict(cached[1])
            for name, function in self._functions.items():
                setattr(self.dll, name, function)   # what ``dll.<name>`` gives (CDLL caches so)
            return
        super()._loadFunctions()
        pinned = _pinned(self.dll._name)
        if pinned is not None and pinned._handle == self.dll._handle:
            _PROTOTYPES[key] = (pinned, dict(self._functions))


class FMU2SlaveCached(_CachedPrototypes, FMU2Slave):
    """fmpy's FMU2Slave with :class:`_CachedPrototypes` (the name: fmpy picks the API by it)."""


_SLAVE3 = []


def _slave3():
    if not _SLAVE3:
        from fmpy.fmi3 import FMU3Slave

        class FMU3SlaveCached(_CachedPrototypes, FMU3Slave):
            pass
        _SLAVE3.append(FMU3SlaveCached)
    return _SLAVE3[0]


def raw_function(slave, name):
    """The binary's function ``name`` of an fmpy slave, without ctypes argument types
    (restype int, the FMI status): for the hot path, whose callers pass prebuilt ctypes
    arguments of the exact C types (c_void_p, c_size_t, c_double, arrays)."""
    function = getattr(slave, "_functions", {}).get(name) or getattr(slave.dll, name)
    return ctypes.CFUNCTYPE(ctypes.c_int)(ctypes.cast(function, ctypes.c_void_p).value)


def extraction_folders():
    """(FMU path, extraction folder) of every FMU extracted in this process."""
    return [(path, folder) for (path, *_), folder in _EXTRACTED.items()]


@atexit.register
def release_process_resources():
    """Remove the FMU extraction folders kept for reuse (also run at interpreter exit)."""
    for folder in _EXTRACTED.values():
        shutil.rmtree(folder, ignore_errors=True)
    _EXTRACTED.clear()


# ---- log routing ----------------------------------------------------------------------------

_LOG_ROUTES = {}


def _route_log(component, instance_name, status, category, message):
    name = instance_name.decode("utf-8", "replace") if instance_name else ""
    target = _LOG_ROUTES.get(name)
    if target is not None:
        text = message.decode("utf-8", "replace") if message else ""
        target.log.append((status, f"[{status_label(status).upper()}] {text}"))


_LOG_ROUTER = fmi2CallbackLoggerTYPE(_route_log)


# ---- the instance ---------------------------------------------------------------------------

class FmuInstance:
    """One FMU of a run, in its role: the fmpy slave, value references, captured log.

    Parameters
    ----------
    spec : scenario.FmuSpec
    model_description : fmpy ModelDescription
    """

    def __init__(self, spec, model_description, events=False):
        self.role = spec.role
        self.path = spec.path
        self.spec = spec
        self.md = model_description
        self.fmi3 = fmi_major(model_description) == 3
        self.events = events and self.fmi3  # eventModeUsed and earlyReturnAllowed
        self.vars = {v.name: v for v in model_description.modelVariables}
        self.log = deque(maxlen=200)
        self.slave = None
        self.failed = False
        self.initialized = False        # past exitInitializationMode: terminate is allowed
        self._callbacks = None
        self._hot = None                # do_step's bound call (_bind_hot)

    def problem_log(self):
        """The FMU's warning-or-worse log messages, newest last."""
        return [text for status, text in self.log if status >= 1]

    def call(self, what, *args, **kwargs):
        """``slave.<what>(*args)`` through fmpy, which checks the status; a failure raises
        :class:`FmuCallError` naming this instance."""
        try:
            result = getattr(self.slave, what)(*args, **kwargs)
        except Exception as exc:
            self.failed = True
            raise FmuCallError(self, str(exc)) from exc
        if what in ("exitInitializationMode", "reset"):
            self.initialized = what == "exitInitializationMode"
        return result

    def open(self, start_time, stop_time):
        """Instantiate (logging on), set up the experiment, apply the scenario's start values.

        An instance kept from an earlier run (:meth:`close` with ``keep``) is reset with
        ``fmi2Reset`` instead, which gives a slave as fresh as a new instance's."""
        if self.slave is not None:
            self.log.clear()
            _LOG_ROUTES[self.role] = self
            self.call("reset")
        else:
            self._instantiate()
        self._experiment = (start_time, stop_time)
        if not self.fmi3:               # FMI 3.0: with fmi3EnterInitializationMode
            self.call("setupExperiment", startTime=start_time, stopTime=stop_time)
        for name, value in effective_start(self.spec, self.md).items():
            self.set(name, value)

    def enter_initialization(self):
        """``enterInitializationMode`` (FMI 3.0: with the experiment's start and stop)."""
        if self.fmi3:
            start, stop = self._experiment
            self.call("enterInitializationMode", startTime=start, stopTime=stop)
        else:
            self.call("enterInitializationMode")

    def _load(self, slave_class):
        """fmpy's slave of this FMU (its binary loaded), or FmuCallError."""
        md = self.md
        try:
            self.slave = slave_class(guid=md.guid, unzipDirectory=extracted(self.path),
                                     modelIdentifier=md.coSimulation.modelIdentifier,
                                     instanceName=self.role)
        except ScenarioError:           # refused before extraction (check_archive)
            self.failed = True
            raise
        except Exception as exc:
            self.failed = True
            raise FmuCallError(self, f"cannot load the FMU's binary: {exc}") from exc

    def _instantiate(self):
        if self.fmi3:
            return self._instantiate3()
        self._load(FMU2SlaveCached)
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
        self.call("instantiate", callbacks=callbacks, loggingOn=True)

    def exit_initialization(self):
        """``exitInitializationMode``; an FMI 3.0 instance with Event Mode then settles its
        discrete states and enters Step Mode (FMI 3.0 section 4.2.1)."""
        self.call("exitInitializationMode")
        if self.events:
            for _ in range(100):
                if not self.call("updateDiscreteStates")[0]:
                    break
            self.call("enterStepMode")

    def _instantiate3(self):
        self._load(_slave3())
        log = self.log

        def log_message(env, status, category, message):
            text = message.decode("utf-8", "replace") if message else ""
            log.append((status, f"[{status_label(status).upper()}] {text}"))
        self.call("instantiate", loggingOn=True, eventModeUsed=self.events,
                  earlyReturnAllowed=self.events, logMessage=log_message)

    def set(self, name, value):
        """Set one variable of any type (start values, non-Real connections)."""
        var = self.vars[name]
        vr = [var.valueReference]
        if self.fmi3:
            setter = {"Real": "setFloat64", "Integer": "setInt32", "Enumeration": "setInt64",
                      }.get(var.type, f"set{var.type}")     # setFloat32, setInt64, setString ...
            kind = var.type.rstrip("0123456789")                  # Float32 -> Float
            convert = {"Real": float, "Float": float, "Integer": int, "Int": int, "UInt": int,
                       "Enumeration": int, "Boolean": bool}.get(kind, str)
            self.call(setter, vr, [convert(value)])
        elif var.type == "Real":
            self.call("setReal", vr, [float(value)])
        elif var.type in ("Integer", "Enumeration"):
            self.call("setInteger", vr, [int(value)])
        elif var.type == "Boolean":
            self.call("setBoolean", vr, [bool(value)])
        else:
            self.call("setString", vr, [str(value)])

    def get(self, name):
        """One variable of any non-String type, as a float."""
        var = self.vars[name]
        vr = [var.valueReference]
        if self.fmi3:
            getter = {"Real": "getFloat64", "Integer": "getInt32", "Enumeration": "getInt64",
                      }.get(var.type, f"get{var.type}")     # getFloat32, getInt64, getBoolean
        else:
            getter = {"Real": "getReal", "Integer": "getInteger", "Enumeration": "getInteger",
                      "Boolean": "getBoolean"}[var.type]
        return float(self.call(getter, vr)[0])

    def do_step(self, t, h):
        """``fmi2DoStep(t, h)`` through the raw binding (the hot path); an FMI 3.0 FMU steps
        with :meth:`do_step_events`, which must reach ``t + h``."""
        if self.fmi3:
            _, reached = self.do_step_events(t, h)
            if reached != t + h:
                self.failed = True
                raise FmuCallError(self, f"fmi3DoStep(t = {t:.9g}, h = {h:.6g}) returned early "
                                         f"at {reached:.9g} s, though it steps to its end here")
            return
        slave = self.slave
        hot = self._hot
        if hot is None or hot[0] is not slave:   # an fmpy slave is instantiated once
            hot = self._bind_hot(slave)
        status = hot[1](hot[2], c_double(t), c_double(h), _TRUE)
        if status > 1:
            self.failed = True
            raise FmuCallError(self, f"fmi2DoStep(t = {t:.9g}, h = {h:.6g}) returned status "
                                     f"{status} ({status_label(status)})")

    def _bind_hot(self, slave):
        """(slave, fmi2DoStep without argument types, the instance pointer) for do_step."""
        self._hot = (slave, raw_function(slave, "fmi2DoStep"), c_void_p(slave.component))
        return self._hot

    def do_step_events(self, t, h):
        """``fmi3DoStep(t, h)``: (eventHandlingNeeded, the time reached: lastSuccessfulTime
        if the FMU returned early, else t + h)."""
        flags = self._step_flags
        status = self.slave.dll.fmi3DoStep(self.slave.component, t, h, True, *flags[1])
        if status > 1:
            self.failed = True
            raise FmuCallError(self, f"fmi3DoStep(t = {t:.9g}, h = {h:.6g}) returned status "
                                     f"{status} ({status_label(status)})")
        event, _, early, last = flags[0]
        if flags[2].value:              # terminateSimulation
            self.failed = True
            raise FmuCallError(self, f"fmi3DoStep(t = {t:.9g}) asked to terminate the simulation")
        return bool(event.value), (last.value if early.value else t + h)

    @property
    def _step_flags(self):
        flags = getattr(self, "_flags", None)
        if flags is None:
            from fmpy.fmi3 import fmi3Boolean, fmi3Float64
            values = (fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64())
            flags = self._flags = (values, [byref(v) for v in values], values[1])
        return flags

    def handle_event(self):
        """FMI 3.0 Event Mode at an event: enter it, update the discrete states until they
        settle, back to Step Mode (raw calls: the hot path of event stepping, once a half
        wingbeat per FMU)."""
        if not self.events:
            return
        dll, c = self.slave.dll, self.slave.component
        flags = getattr(self, "_update_flags", None)
        if flags is None:
            from fmpy.fmi3 import fmi3Boolean, fmi3Float64
            values = [fmi3Boolean() for _ in range(5)] + [fmi3Float64()]
            flags = self._update_flags = (values[0], [byref(v) for v in values])
        self._raw("fmi3EnterEventMode", dll.fmi3EnterEventMode(c))
        for _ in range(100):
            self._raw("fmi3UpdateDiscreteStates", dll.fmi3UpdateDiscreteStates(c, *flags[1]))
            if not flags[0].value:          # discreteStatesNeedUpdate
                break
        self._raw("fmi3EnterStepMode", dll.fmi3EnterStepMode(c))

    def _raw(self, what, status):
        if status > 1:
            self.failed = True
            raise FmuCallError(self, f"{what} returned status {status} ({status_label(status)})")

    def step_error(self, t, exc):
        """The :class:`FmuStepError` for a failure ``exc`` of this instance at ``t``."""
        detail = str(exc)
        log = self.problem_log()
        if log:
            detail += "\nFMU log:\n" + "\n".join(log[-20:])
        return FmuStepError(self.role, self.path, t, detail)

    def close(self, keep=False):
        """Terminate (unless the instance failed), free it and unload its binary.

        FMI 2.0 allows ``fmi2FreeInstance`` in any state, after ``fmi2Error`` too (FMI 3.0
        likewise ``fmi3FreeInstance``); an FMU
        whose terminate or free raises is left behind, reported by nothing more.
        ``keep``: a healthy instance is only terminated, for :meth:`open` to reset it;
        returns whether it was kept. An instance still in initialisation mode (another FMU
        failed first) is not terminated (FMI 2.0 allows ``fmi2Terminate`` only after
        ``fmi2ExitInitializationMode``): kept as it is (``fmi2Reset`` is allowed there), or
        freed.
        """
        if self.slave is not None and self.slave.component is not None:
            if not self.failed and self.initialized:
                try:
                    self.slave.terminate()
                    if keep:
                        return True
                except Exception:
                    pass
            elif not self.failed and keep:
                # healthy but not initialised (another FMU failed before its turn, e.g. a
                # start value refused): fmi2Reset is allowed from here too
                return True
            try:
                self.slave.freeInstance()       # fmi2FreeInstance, then fmpy unloads the binary
            except Exception:
                pass
        elif self.slave is not None:
            self.slave.freeLibrary()            # instantiate failed: only unload
        self.slave = None
        self.initialized = False
        if _LOG_ROUTES.get(self.role) is self:
            del _LOG_ROUTES[self.role]
        return False
