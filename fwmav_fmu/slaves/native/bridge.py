"""The Python half of the FMUs' export layer (the C half: ``fmi2_functions.c`` over the core
in ``instance.c``, ``model.c`` and ``python_runtime.c``).

Shipped in every FMU's resources as ``fwmav_bridge.py`` and loaded by the C layer under
a module name of its own binary (never put into ``sys.modules``). One :class:`Instance` per
``fmi2Instantiate``: it creates the pythonfmu slave (the deepest ``Fmi2Slave`` subclass of the
script named in ``resources/slavemodule.txt``), forwards each FMI call to it and turns the
outcome into an FMI status. Nothing here raises into C but a KeyboardInterrupt (below): a
Python exception becomes ``fmi2Error`` and a message naming the call and the exception,
queued in :attr:`Instance.messages` as ``(status, category, text)`` tuples that the C layer
hands to the host's logger after each call.

An exception with a true ``fmi_logged`` attribute has been logged by the slave itself (the
fwmav slaves' ``fail`` names the variable and the value); it is not logged twice. Messages
of status warning or worse always reach the logger; others only with logging on (and, if the
host chose categories with fmi2SetDebugLogging, only in those categories).

Reals. The C layer keeps every Real of the instance (value references in ``real_vrs``) and
asks for all of them, as packed doubles, after each call (:meth:`Instance.get_reals`, and
:meth:`Instance.step`, which also takes the values the host set since the last call).
Integers and Booleans cross the boundary as packed bytes: value references as ``uint32``,
values as ``int32`` (the types of fmi2TypesPlatform.h).

The interpreter stays clean. The slave script's folder (the FMU's resources) goes at the
*end* of ``sys.path`` while the FMU is loaded, so the host's own packages win over copies the
FMU ships (pythonfmu's builder bundles ``pythonfmu``); :func:`release`, called by the C layer
when the binary's last instance is freed, removes that entry and the modules the load imported
from the resources folder. A KeyboardInterrupt (a Python host's Ctrl-C, raised wherever its
main thread is when it comes, in here too) is the one exception that goes through to C: the
C layer answers fmi2Error for the call, logs "interrupted", and raises it again in the host
once the call's log lines are out (``fw_pass_interrupt``), so the host stops as on any Ctrl-C.
"""
import importlib.util
import inspect
import io
import math
import os
import pickle
import struct
import sys
import traceback
from pathlib import Path

OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3
_FMI_STATUS = (OK, WARNING, DISCARD, ERROR)
_CATEGORY = {OK: "logAll", WARNING: "logStatusWarning", DISCARD: "logStatusDiscard",
             ERROR: "logStatusError"}

API = {
    2: {"base": ("pythonfmu", "Fmi2Slave"), "get_real": "get_real", "set_real": "set_real",
        "get_integer": "get_integer", "set_integer": "set_integer",
        "names": {}},
    3: {"base": ("pythonfmu3", "Fmi3Slave"), "get_real": "get_float64", "set_real": "set_float64",
        "get_integer": "get_int32", "set_integer": "set_int32",
        "names": {"fmi2Instantiate": "fmi3InstantiateCoSimulation",
                  "fmi2SetupExperiment": "fmi3EnterInitializationMode",
                  "fmi2GetReal": "fmi3GetFloat64", "fmi2SetReal": "fmi3SetFloat64",
                  "fmi2GetInteger": "fmi3GetInt32", "fmi2SetInteger": "fmi3SetInt32",
                  "fmi2GetFMUstate": "fmi3GetFMUState", "fmi2SetFMUstate": "fmi3SetFMUState",
                  "fmi2SerializeFMUstate": "fmi3SerializeFMUState",
                  "fmi2DeSerializeFMUstate": "fmi3DeserializeFMUState"}},
}
"""FMI major version -> the slave base class and the slave methods of each call; ``names``:
the version's name of a call (messages say ``fmi3GetFloat64`` to an FMI 3.0 host)."""

_classes = {}  # resources folder -> slave class (one module load per FMU extraction)
_loaded = {}   # resources folder -> names of the modules its load put into sys.modules


def fs_path(text):
    """The resources folder the C layer hands over (its UTF-8 bytes decoded as UTF-8, a byte
    that is not UTF-8 as a lone surrogate: never through the host's locale) as this
    interpreter's file-system text: the same text when the file-system encoding is UTF-8
    (an interpreter the layer started runs in UTF-8 mode), else the text that encodes back
    to the folder's bytes. Applied once, where the text comes in from C."""
    text = str(text)
    if sys.getfilesystemencoding().lower().replace("-", "") == "utf8":
        return text
    return os.fsdecode(text.encode("utf-8", "surrogateescape"))


def _inside(path, folder):
    try:
        return os.path.commonpath([os.path.realpath(path), folder]) == folder
    except (TypeError, ValueError):
        return False


def load_slave_class(resources, fmi_version=2):
    """The slave class of the FMU whose resources are in ``resources``."""
    resources = str(resources)
    if resources in _classes:
        return _classes[resources]
    if resources not in sys.path:
        sys.path.append(resources)          # the script's own helpers; the host's packages first
    package, base_name = API[fmi_version]["base"]
    Fmi2Slave = getattr(importlib.import_module(package), base_name)
    module_name = (Path(resources) / "slavemodule.txt").read_text().strip()
    script = Path(resources) / f"{module_name}.py"
    # a module name of this extraction's own: two FMUs whose scripts share a file name
    # load side by side
    unique = f"_fmu_{module_name}_{abs(hash(resources)):x}"
    spec = importlib.util.spec_from_file_location(unique, script)
    module = importlib.util.module_from_spec(spec)
    before = set(sys.modules)
    sys.modules[unique] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(unique, None)
        raise
    finally:
        # one copy of sys.modules (one C call under the GIL): _inside gives up the GIL
        # (realpath), and another thread may meanwhile release what it loaded (a KeyError
        # here, 1 run in 15 of two FMUs instantiated at once on two threads)
        added = [(name, m) for name, m in sys.modules.copy().items() if name not in before]
        folder = os.path.realpath(resources)
        _loaded.setdefault(resources, set()).update(
            name for name, m in added
            if name == unique or _inside(getattr(m, "__file__", None), folder))
    candidates = [obj for obj in vars(module).values()
                  if inspect.isclass(obj) and issubclass(obj, Fmi2Slave) and obj is not Fmi2Slave
                  and obj.__module__ == unique and not inspect.isabstract(obj)]
    if not candidates:
        raise ImportError(f"{script} defines no {base_name} subclass")
    depth = max(len(c.__mro__) for c in candidates)
    deepest = [c for c in candidates if len(c.__mro__) == depth]
    if len(deepest) > 1:
        raise ImportError(f"{script}: more than one slave class at the same depth: "
                          f"{', '.join(c.__name__ for c in deepest)}")
    _classes[resources] = deepest[0]
    return deepest[0]


def release(resources):
    """The FMU's last instance is gone: take out of the interpreter what loading it put in
    (the slave class, the modules its load imported from ``resources``, its ``sys.path``
    entry). Modules another FMU loaded stay, even from this folder. ``resources`` as the C
    layer hands it over (:func:`fs_path`)."""
    resources = fs_path(resources)
    _classes.pop(resources, None)
    for name in _loaded.pop(resources, ()):
        sys.modules.pop(name, None)
    while resources in sys.path:
        sys.path.remove(resources)
    sys.path_importer_cache.pop(resources, None)


def discard():
    """The C layer drops this module (its binary's last instance is gone, :func:`release`
    has run): take the methods out of its classes, so that they and their code go by
    reference counting. A class object is always in a cycle (its ``__mro__`` holds it), so
    it waits for the gc's next full collection, and its dict, the methods and their code
    with it. The C layer then clears the module's namespace. Only for a module no instance
    of which is left."""
    for cls in (Instance, _StateUnpickler, _State):
        for name, value in list(vars(cls).items()):
            if inspect.isfunction(value):
                delattr(cls, name)


class Instance:
    """One FMU instance: the slave, its status mapping and its message queue.

    ``real_vrs``: the value references of all the FMU's Reals as packed ``uint32``, the
    order of every packed vector of Reals the C layer sends and receives."""

    def __init__(self, resources, instance_name, visible, logging_on, real_vrs, fmi_version=2,
                 stop_at_events=0):
        self.messages = []
        self.fmi3 = fmi_version == 3
        self._api = API[fmi_version]
        self._stop_at_events = bool(stop_at_events)
        self.logging_on = bool(logging_on)
        self.categories = None          # None: every category
        self.name = instance_name
        self.slave = None
        self.failed = True
        self._stamp, self._package = "-", None
        self._requests = {}             # value-reference bytes -> (list of ints, packer)
        n = len(real_vrs) // 4
        self._real_vrs = list(struct.unpack(f"={n}I", real_vrs))
        self._reals = struct.Struct(f"={n}d")
        self._reader = None             # (slave, its reader of all Reals or None): get_reals
        self._writes = {}               # value-reference bytes -> (refs, unpacker, slave, writer)
        self._made = None               # SlaveCore.as_made of the slave: reset restarts it
        try:
            resources = fs_path(resources)
            self._class = load_slave_class(resources, fmi_version)
            self._stamp = _fmu_build_stamp(resources)
            self._package = _package_of(self._class)
            self._kwargs = {"instance_name": instance_name, "resources": resources,
                            "visible": bool(visible)}
            self.slave = self._make_slave()
            self.failed = False
        except BaseException as exc:    # noqa: BLE001 - reported to the host, never raised
            self._report_unmade("fmi2Instantiate", exc, _environment_hint(exc, fmi_version))
        self._drain()

    def _report_unmade(self, where, exc, hint=""):
        """Making the slave failed: as :meth:`_report`, but a slave's own message
        (``SlaveCore.fail``, ``fmi_logged``) went to the log queue of a slave that never
        was, so it is said here."""
        if getattr(exc, "fmi_logged", False):
            self._drain()
            self._queue(ERROR, "logStatusError", f"{self.name}: {exc}")
        else:
            self._report(where, exc, hint=hint)

    def _make_slave(self):
        slave = self._class(**self._kwargs)
        if self._stop_at_events:
            slave.stop_at_events = True
        if self._bind_reader(slave)[1] is not None and _says(slave, "outputs_check_can_move"):
            slave.outputs_checked_by_layer = True   # by get_reals(after_step=True)
        # how it was made, for reset (SlaveCore.as_made; None: reset makes a new one)
        self._made = slave.as_made() if _says(slave, "restarts_in_place") else None
        return slave

    def _method(self, call):
        """The slave's method for ``call`` (``get_real`` ...) in this FMU's FMI version."""
        return getattr(self.slave, self._api[call])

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
                status = int(msg.status)
                self._queue(status if status in _FMI_STATUS else ERROR, msg.category, str(msg.msg))
            queue.clear()

    def _report(self, where, exc, hint=""):
        if isinstance(exc, KeyboardInterrupt):   # Ctrl-C in a Python host: through to C
            raise exc
        self._drain()
        if getattr(exc, "fmi_logged", False):
            return
        where = self._api["names"].get(where, where.replace("fmi2", "fmi3") if self.fmi3 else where)
        text = f"{where}: {type(exc).__name__}: {exc}{hint}"
        # the message of a bad value or a missing package says it all; anything else (a
        # KeyError included: its message is only the key) comes with its traceback
        if not isinstance(exc, (ValueError, TypeError, ImportError)):
            text += "\n" + "".join(traceback.format_exception(exc)).rstrip()
        self._queue(ERROR, "logStatusError", text)

    def _status(self, where, fn, *args):
        try:
            result = fn(*args)
        except BaseException as exc:    # noqa: BLE001
            self._report(where, exc)
            return ERROR
        self._drain()
        if result is None or result is True:
            return OK
        if result is False:
            return ERROR
        if result in _FMI_STATUS and not isinstance(result, bool):
            return int(result)
        if self.fmi3 and isinstance(result, tuple) and hasattr(result, "status"):
            return self._status(where, lambda: result.status)     # pythonfmu3's step result
        self._queue(ERROR, "logStatusError", f"{where}: the slave returned {result!r}, which is "
                    "not an FMI status (0 ok, 1 warning, 2 discard, 3 error)")
        return ERROR

    # ---- Reals: every one, packed in real_vrs order
    def _bind_reader(self, slave):
        """(slave, its reader of all Reals or None), kept for get_reals."""
        make = getattr(slave, "real_reader", None)
        self._reader = (slave, make(tuple(self._real_vrs)) if make else None)
        return self._reader

    def get_reals(self, after_step=False):
        """All Reals as packed doubles, or None (the reason queued).

        A slave with ``real_reader`` (the fwmav slaves, :class:`~fwmav_fmu.slaves.core.SlaveCore`)
        gives a reader of the attributes behind all its Reals, made once per slave, whose
        values are packed as they are (struct converts them as ``float()`` does); if that
        fails, ``get_real`` answers (or says why). ``after_step``: the slave left its check
        of the outputs to this read (``outputs_checked_by_layer``), done on the values read:
        one sum, and the slave's own ``check_outputs`` (which names the output) only if that
        sum is not finite."""
        slave = self.slave
        reader = self._reader
        if reader is None or reader[0] is not slave:
            reader = self._bind_reader(slave)
        check = after_step and getattr(slave, "outputs_checked_by_layer", False)
        if reader[1] is not None:
            try:
                values = reader[1](slave)
                packed = self._reals.pack(*values)
                # every input and parameter is finite (refused at the set): a sum that is
                # not means an output is not, or the sum overflowed; the slave says which
                check = check and not math.isfinite(sum(values))
            except KeyboardInterrupt:   # the host's Ctrl-C: through (module docstring)
                raise
            except BaseException:       # noqa: BLE001 - get_real says what is wrong
                values = None
            if values is not None:
                return packed if not check or self._outputs_pass(slave) else None
        if check and not self._outputs_pass(slave):
            return None
        try:
            return self._reals.pack(*self._method("get_real")(self._real_vrs))
        except BaseException as exc:    # noqa: BLE001
            self._report("fmi2GetReal", exc)
            return None

    def _outputs_pass(self, slave):
        """The slave's check of its outputs after a step (``check_outputs``), its refusal
        queued: True if they pass."""
        try:
            slave.check_outputs()
        except BaseException as exc:    # noqa: BLE001
            self._report("fmi2DoStep", exc)
            return False
        return True

    def _apply(self, vr_bytes, value_bytes):
        """The Reals the host set: with the slave's ``real_writer`` for these value
        references where it has one (made once per slave and request), else ``set_real``."""
        slave = self.slave
        entry = self._writes.get(vr_bytes)
        if entry is None or entry[2] is not slave:
            n = len(vr_bytes) // 4
            if len(self._writes) > 64:
                self._writes.clear()
            refs = struct.unpack(f"={n}I", vr_bytes)
            make = getattr(slave, "real_writer", None)
            entry = self._writes[vr_bytes] = (refs, struct.Struct(f"={n}d"), slave,
                                              make(refs) if make is not None else None)
        if entry[3] is not None:
            entry[3](slave, entry[1].unpack(value_bytes))
        else:
            self._method("set_real")(list(entry[0]), list(entry[1].unpack(value_bytes)))

    def set_reals(self, vr_bytes, value_bytes):
        """The Reals the host set since the last call (fmi2SetReal)."""
        return self._status("fmi2SetReal", self._apply, vr_bytes, value_bytes)

    def step(self, t, h, vr_bytes, value_bytes):
        """fmi2DoStep / fmi3DoStep: the values set since the last call, the step, then all
        Reals packed (None if any of it failed, the reason queued); FMI 3.0: then the time
        reached and the event flag (module docstring)."""
        slave = self.slave
        try:
            if vr_bytes is not None:
                self._apply(vr_bytes, value_bytes)
            done = slave.do_step(t, h)
        except BaseException as exc:    # noqa: BLE001
            self._report("fmi2DoStep", exc)
            return None
        if slave.log_queue:
            self._drain()
        if not self.fmi3:                   # False: the slave logged why
            return None if done is False else self.get_reals(after_step=True)
        event = bool(getattr(slave, "event_passed", False))
        if isinstance(done, tuple) and hasattr(done, "status"):
            event = event or bool(done.eventHandlingNeeded)
            done = int(done.status) < ERROR
        if done is False:               # the slave logged why
            return None
        reals = self.get_reals(after_step=True)
        if reals is None:
            return reals
        end = getattr(slave, "event_end", None)
        return reals + _TAIL.pack(t + h if end is None else float(end), 1.0 if event else 0.0)

    def update_discrete_states(self):
        """fmi3UpdateDiscreteStates: the slave's Event Mode (nothing if it has none), then all
        Reals packed as after a step (None if it failed, the reason queued)."""
        update = getattr(self.slave, "update_discrete_states", None)
        if update is not None and self._status("fmi3UpdateDiscreteStates", update) >= ERROR:
            return None
        return self.get_reals()

    # ---- FMI calls (each returns an int status, or bytes / None)
    def set_debug_logging(self, on, categories):
        self.logging_on = bool(on)
        self.categories = set(categories) if categories else None
        return OK

    def setup_experiment(self, start, stop, tolerance):
        if self.fmi3:                   # pythonfmu3's Fmi3Slave.setup_experiment(start_time)
            return self._status("fmi2SetupExperiment", self.slave.setup_experiment, start)
        return self._status("fmi2SetupExperiment", self.slave.setup_experiment, start, stop, tolerance)

    def enter_initialization_mode(self):
        return self._status("fmi2EnterInitializationMode", self.slave.enter_initialization_mode)

    def exit_initialization_mode(self):
        return self._status("fmi2ExitInitializationMode", self.slave.exit_initialization_mode)

    def terminate(self):
        return self._status("fmi2Terminate", self.slave.terminate)

    def reset(self):
        """fmi2Reset: the slave as after fmi2Instantiate: restarted in place where it can
        be (``SlaveCore.restart``: equal to a new one), else a new slave object; none if
        making it fails (the C layer then refuses every call but fmi2Reset and
        fmi2FreeInstance)."""
        if self.slave is not None and self._made is not None:
            self._drain()               # the last run's messages, before they are dropped
            try:
                self.slave.restart(self._made)
            except BaseException as exc:    # noqa: BLE001
                self._report("fmi2Reset", exc)
                _dispose(self.slave)
                self.slave = self._made = self._reader = None
                return ERROR
            self._requests.clear()
            self._writes.clear()
            return OK
        old, self.slave = self.slave, None
        try:
            self.slave = self._make_slave()
        except BaseException as exc:    # noqa: BLE001
            self.slave = old            # for its log queue only
            self._report_unmade("fmi2Reset", exc)
            self.slave = None
            return ERROR
        self._requests.clear()
        self._writes.clear()
        self._drain()
        _dispose(old)
        return OK

    def free(self):
        if self.slave is not None:
            self._drain()
        _dispose(self.slave)
        self.slave = self._made = self._reader = None
        self._writes.clear()
        self._requests.clear()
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
        return self._get("fmi2GetInteger", self._method("get_integer"), vr_bytes)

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
        return self._set("fmi2SetInteger", self._method("set_integer"), _integers, vr_bytes,
                         value_bytes)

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

    # ---- serialized FMU states: the C layer writes the blob's header (serial.c) and asks
    # for the slave state's bytes: a small header of this bridge's, then the state pickled
    def _refuse(self, call, why):
        where = self._api["names"].get(call, call.replace("fmi2", "fmi3") if self.fmi3 else call)
        self._queue(ERROR, "logStatusError", f"{where}: refused: {why}")

    def serialize_state(self, state):
        """The bytes of an FMU state (``get_state``'s), or None (the reason queued)."""
        try:
            body = pickle.dumps(state.value, protocol=4)
        except BaseException as exc:    # noqa: BLE001
            self._report("fmi2SerializeFMUstate", exc)
            return None
        return _serial_header(self._class.__name__, self._stamp) + body

    def deserialize_state(self, data):
        """The FMU state of ``serialize_state``'s bytes, or None (the reason queued). The C
        layer has checked the blob's header (model, build, size, checksum): only a blob of
        this FMU's build is unpickled, and only classes of fwmav_fmu, numpy and plain Python
        data are rebuilt."""
        call = "fmi2DeSerializeFMUstate"
        why = _serial_mismatch(data, self._class.__name__, self._stamp)
        if why:
            self._refuse(call, why)
            return None
        try:
            body = io.BytesIO(data[_SERIAL_HEAD.size + _serial_text_size(data):])
            value = _StateUnpickler(body, self._package).load()
        except KeyboardInterrupt:       # the host's Ctrl-C: through (module docstring)
            raise
        except BaseException as exc:    # noqa: BLE001
            self._refuse(call, f"its state does not unpickle: {type(exc).__name__}: {exc}")
            return None
        if not (isinstance(value, dict) and {"values", "started", "time", "objects", "core"} <= set(value)):
            self._refuse(call, "its state is not a slave state of these FMUs")
            return None
        return _State(value)


def _says(slave, question):
    """The slave class's answer to ``question`` (a classmethod of SlaveCore: what the layer
    may do for it), False for a class that has no such method."""
    ask = getattr(type(slave), question, None)
    try:
        return callable(ask) and ask() is True
    except Exception:                   # noqa: BLE001 - not ours to ask
        return False


def _dispose(slave):
    """Break the reference cycles pythonfmu makes in every slave, so that a freed slave goes
    at once, by reference counting, not at the next full collection of the host's gc (a C
    host's interpreter may run none for thousands of instances: about 2 kB kept a freed
    plant until then). ``register_variable`` gives each variable a getter and a setter,
    lambdas whose closure holds the variable and the slave: slave -> vars -> variable ->
    lambda -> slave. Only those references are dropped; the slave object is otherwise left
    as it was (a slave of the host's own script may still be referenced elsewhere)."""
    variables = getattr(slave, "vars", None) if slave is not None else None
    if not isinstance(variables, dict):
        return
    try:
        for var in variables.values():
            if getattr(var, "getter", None) is not None:
                var.getter = None
            if getattr(var, "setter", None) is not None:
                var.setter = None
    except Exception:   # noqa: BLE001 - a slave of a host's script: at worst the gc frees it
        pass


def _integers(int32, packed):
    return list(int32.unpack(packed))


def _booleans(int32, packed):
    return [bool(v) for v in int32.unpack(packed)]


def _strings(int32, values):
    return list(values)


_SERIAL_HEAD = struct.Struct("<4sII")
"""The bridge's part of a serialized state: b"FWPY", its format version, the length of the
text that follows ("<slave class>\n<fwmav_fmu build stamp or ->"), then the pickle."""
_SERIAL_VERSION = 1


def _fmu_build_stamp(resources):
    """The stamp of the fwmav_fmu build an FMU ships and runs (fwmav_boot), or "-" (an FMU
    made without fwmav_fmu: a user's pythonfmu controller)."""
    try:
        return (Path(resources) / "fwmav_fmu" / "_stamp.txt").read_text().strip() or "-"
    except OSError:
        return "-"


def _is_package_name(top):
    """``fwmav_fmu`` (the host's own import) or ``_fwmav_fmu_<stamp>`` (an FMU's build)."""
    return top == "fwmav_fmu" or top.startswith("_fwmav_fmu_")


def _package_of(cls):
    """The name under which the slave class's fwmav_fmu build is imported, or None."""
    for klass in cls.__mro__:
        top = klass.__module__.split(".")[0]
        if _is_package_name(top):
            return top
    return None


def _serial_header(class_name, stamp):
    text = f"{class_name}\n{stamp}".encode()
    return _SERIAL_HEAD.pack(b"FWPY", _SERIAL_VERSION, len(text)) + text


def _serial_text_size(data):
    return _SERIAL_HEAD.unpack_from(data)[2]


def _serial_mismatch(data, class_name, own):
    """Why ``data`` is not a state this slave class and fwmav_fmu build (stamp ``own``) can
    read, or None."""
    if len(data) < _SERIAL_HEAD.size:
        return "its Python part is shorter than its header"
    magic, version, size = _SERIAL_HEAD.unpack_from(data)
    if magic != b"FWPY" or version != _SERIAL_VERSION:
        return f"its Python part has magic {magic!r} version {version}, not b'FWPY' {_SERIAL_VERSION}"
    if size > len(data) - _SERIAL_HEAD.size:
        return "its Python part is shorter than its header"
    try:
        theirs, stamp = data[_SERIAL_HEAD.size:_SERIAL_HEAD.size + size].decode().split("\n")
    except ValueError:
        return "its Python part's header is not readable"
    if theirs != class_name:
        return f"it is a state of {theirs}, this FMU is {class_name}"
    if stamp != own:
        return (f"it was made by an FMU of fwmav_fmu build {stamp}, this FMU is of build "
                f"{own}: the objects of the state are another build's")
    return None


_SAFE_BUILTINS = frozenset({"complex", "set", "frozenset", "slice", "range", "bytearray",
                            "float", "int", "bool", "str", "bytes", "list", "dict", "tuple",
                            "object"})


class _StateUnpickler(pickle.Unpickler):
    """Rebuilds only fwmav_fmu's classes and functions, numpy's arrays and plain data: a
    blob is trusted like the FMU itself (its header matched this build), this refuses only
    what no state of ours holds. fwmav_fmu's classes are those of this FMU's build, under
    the name it is imported as in this process (``package``): the process that made the
    blob may have imported the same build under the other name (fwmav_boot)."""

    def __init__(self, file, package):
        super().__init__(file)
        self.package = package

    def find_class(self, module, name):
        top = module.split(".")[0]
        if _is_package_name(top):
            if self.package is None:
                raise pickle.UnpicklingError(f"{module}.{name}: this FMU runs no fwmav_fmu")
            return super().find_class(self.package + module[len(top):], name)
        if (top == "numpy" or (module == "builtins" and name in _SAFE_BUILTINS)
                or (module == "copyreg" and name == "_reconstructor")
                or (module == "collections" and name == "OrderedDict")):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"{module}.{name} is not a class of an FMU state")


class _State:
    """An FMU state handed to the host (never None, whatever the slave's state is)."""
    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value


_TAIL = struct.Struct("=2d")


def _environment_hint(exc, fmi_version=2):
    if isinstance(exc, ImportError):
        return (f" (the FMU runs in the Python at {sys.executable}, version "
                f"{sys.version.split()[0]}; set FWMAV_PYTHON to a Python executable that has "
                f"the FMU's packages: numpy, scipy, numba, {API[fmi_version]['base'][0]})")
    return ""
