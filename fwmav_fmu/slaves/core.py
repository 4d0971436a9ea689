"""What the slaves share, whatever the FMI version: port registration from :mod:`interface`,
input checks, the FMU-state round trip, and messages that name the variable and the value.
A family mixes :class:`SlaveCore` with its pythonfmu slave class: :mod:`.base` (FMI 2.0,
pythonfmu) and :mod:`.fmi3_base` (FMI 3.0, pythonfmu3); the slaves (:mod:`.adapters`) know
neither."""
import copy
import json
import math
import operator
import os
from pathlib import Path

from ..diagnostics import collecting


def by_files(cache, paths, make, *extra, limit=256):
    """``make()``, kept in ``cache`` while the files ``paths`` are unchanged (the path as given,
    and the file: device and inode, as ``os.stat`` follows links, size, modification time
    and status-change time, which an extraction that sets the modification time from the
    zip still renews on POSIX; one stat a file, where resolving the real path took four) and
    ``extra`` is the same: a slave is initialised again at every run of a Monte Carlo worker,
    and what it reads from its resources need not be. Made afresh, raising its own error,
    when a file cannot be looked at; errors are not kept."""
    try:
        key = tuple((os.fspath(p), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns,
                     st.st_ctime_ns) for p in paths for st in (os.stat(p),)) + extra
    except (OSError, TypeError, ValueError):
        return make()
    value = cache.get(key)
    if value is None:
        value = make()
        if len(cache) >= limit:
            cache.clear()
        cache[key] = value
    return value


_TEXTS = {}
"""by_files cache: the slave's configuration file's text."""


def _file_text(path):
    """The text of the file ``path`` (read once per process while it is unchanged), or None
    if there is none."""
    if not os.path.exists(path):
        return None
    return by_files(_TEXTS, (path,), Path(path).read_text)


_SCALARS = frozenset((float, int, str, bool, type(None)))


def _fresh(value):
    """``value`` with every list, dict and set in it (and in its tuples) a new one; anything else
    is shared (numbers, strings, paths, functions: what a slave holds as made). Cheaper than
    ``copy.deepcopy``, which took 0.4 ms of a slave's reset."""
    kind = type(value)
    if kind is list:
        return [v if type(v) in _SCALARS else _fresh(v) for v in value]
    if kind is dict:
        return {k: v if type(v) in _SCALARS else _fresh(v) for k, v in value.items()}
    if kind in _SCALARS:
        return value
    if kind is set:
        return set(value)
    if isinstance(value, (list, dict, set)):       # a subclass (OrderedDict ...): as it is made
        return copy.deepcopy(value)
    if kind is tuple and any(isinstance(v, (list, dict, set)) for v in value):
        return tuple(_fresh(v) for v in value)      # (a tuple's own tuples are shared)
    return value


_GETTERS = {}
"""tuple of attribute names -> its attrgetter (SlaveCore.values_of)."""


def _own(cls, names, method):
    """True if each of the methods ``names`` of ``cls`` that it has is ``method``."""
    return all(getattr(cls, name, method) is method for name in names)


class SlaveError(Exception):
    """Bad input or parameter: logged as fmi2Error with the variable and value."""

    fmi_logged = True   # already logged by SlaveCore.fail: the export layer adds nothing


class SlaveCore:
    """Registers the ports of a variable table; subclasses implement ``initialize`` and
    ``advance(t, h)`` and list their internal state objects in ``_core_state``. Mixed with
    a family (``FAMILY``: how ports are declared) and that family's pythonfmu slave class.

    Events (FMI 3.0): a slave whose model has events (the plant's half-wingbeat crossings)
    sets ``event_end`` in ``advance`` to the time its step stopped at (``stop_at_events``,
    set by the export layer when the host allows early return, asks it to stop there) and
    ``event_passed`` when the step ended at or passed one."""

    author = "fwmav-cosim"
    license = "MIT"
    FAMILY = None
    stop_at_events = False
    outputs_checked_by_layer = False
    """True when the export layer checks the outputs after each step itself (on the values
    it reads then: the bridge's ``get_reals``), calling :meth:`check_outputs` only if one may
    not be finite; else :meth:`do_step` checks them."""

    def __init__(self, table, **kwargs):
        super().__init__(**kwargs)
        self.resources_dir = Path(self.resources) if self.resources else Path(__file__).parent
        self._require_resources()
        text = _file_text(os.path.join(self.resources_dir, "fwmav_config.json"))
        self.config = json.loads(text) if text is not None else {}
        starts = self.config.get("start", {})
        self._table = tuple(table)          # as made, shared by restart (_fresh)
        self._real_cache = {}
        self.event_end, self.event_passed = None, False
        self.time = 0.0
        for name, causality, _unit, description in table:
            start = float(starts.get(name, 0.0))
            setattr(self, name, start)
            self.register_variable(self.FAMILY.real(name, causality, description, start))
        self.started = False
        self._outputs = tuple(name for name, causality, *_ in table if causality == "output")
        # all outputs in one C call (check_outputs runs after every step)
        self._output_values = operator.attrgetter(*self._outputs) if len(self._outputs) > 1 else None
        self.register_extra_ports()

    # ---- fmi2Reset / fmi3Reset: the slave as it was made, without making it again (the
    # export layer's reset; a Monte Carlo worker resets every instance before each run, and
    # making the four slaves again took 0.9 ms of a 4 s hover run)
    _REGISTRY = ("vars",)
    """Attributes shared by the slave and its copies as made: pythonfmu's variable registry,
    whose getters and setters are bound to this object and never change after ``__init__``."""

    def as_made(self):
        """What :meth:`restart` needs to make this slave again as it is now (call it right
        after making the slave, and after any attribute its maker sets)."""
        return self._copied(self.__dict__)

    def _copied(self, attributes):
        registry = self._REGISTRY
        return {name: value if type(value) in _SCALARS or name in registry else _fresh(value)
                for name, value in attributes.items()}

    def restart(self, made):
        """Every attribute back to ``made`` (:meth:`as_made`), containers copied (:func:`_fresh`:
        a list, dict or set of the last run is never the next run's): the slave is then
        equal to a new one made with the same arguments, but for ``guid``, which stays.
        Refused, the slave as it was, if its resources folder is gone (as making it is)."""
        self._require_resources()
        fresh = self._copied(made)          # first: a failure leaves the slave as it was
        state = self.__dict__
        last_run = dict(state)              # its objects go after the swap, not during it
        state.clear()
        state.update(fresh)
        del last_run

    @classmethod
    def restarts_in_place(cls):
        """True: the export layer may reset a slave of this class with :meth:`restart`."""
        return True

    @classmethod
    def outputs_check_can_move(cls):
        """True if the outputs' check is this class's :meth:`check_outputs`, which the export
        layer may then run on the values it reads after a step (``outputs_checked_by_layer``);
        a class with a check of its own keeps it in :meth:`do_step`."""
        return _own(cls, ("check_outputs",), SlaveCore.check_outputs)

    def _require_resources(self):
        if self.resources and not os.path.isdir(self.resources_dir):
            self.fail(f"the FMU's resources folder {self.resources_dir} does not exist (the "
                      "folder the FMU was extracted to was deleted or moved since: extract the "
                      "FMU again)")

    def register_extra_ports(self):
        """The adapter's ports beyond its table (an Integer or String parameter), registered
        right after the table's: the value references are the same in every family."""

    def register_integer_parameter(self, spec, start):
        name, _, _, description = spec
        setattr(self, name, int(start))
        self.register_variable(self.FAMILY.integer_parameter(name, description, int(start)))

    def register_string_parameter(self, spec, start):
        name, _, _, description = spec
        setattr(self, name, str(start))
        self.register_variable(self.FAMILY.string_parameter(name, description, str(start)))

    # ---- value access: pythonfmu's get_real/set_real look each variable up and call its
    # getter; the master asks for the same lists of value references at every step, so the
    # attribute names are resolved once per list (all Real ports here read attributes)
    def _real_names(self, vrs):
        key = tuple(vrs)
        names = self._real_cache.get(key)
        if names is None:
            for vr in key:
                if not isinstance(self.vars[vr], self.FAMILY.Real):
                    raise TypeError(f"Variable with valueReference={vr} is not of type Real!")
            names = [self.vars[vr].local_name for vr in key]
            getter = operator.attrgetter(*names) if len(names) > 1 else None
            self._real_cache[key] = names = (names, getter)
        return names

    def real_reader(self, vrs):
        """A callable of a slave of this class giving the values behind the Reals ``vrs``
        as a tuple, unconverted (the export layer packs them as doubles after every call;
        :meth:`get_real` converts each with ``float``, which packing does alike). None if
        the class answers Reals otherwise (its own ``get_real`` / ``get_float64``)."""
        if not _own(type(self), ("get_real", "get_float64"), SlaveCore.get_real):
            return None
        names, getter = self._real_names(vrs)
        if getter is not None:
            return getter
        name = names[0] if names else None
        return (lambda slave: (getattr(slave, name),)) if names else (lambda slave: ())

    def real_writer(self, vrs):
        """A callable ``writer(slave, values)`` of a slave of this class that sets the Reals
        ``vrs`` to ``values``, as :meth:`set_real` does (the export layer hands over the
        values the host set before every call). None if the class sets Reals otherwise."""
        if not _own(type(self), ("set_real", "set_float64"), SlaveCore.set_real):
            return None
        names, _ = self._real_names(vrs)
        pairs = tuple(names)

        def writer(slave, values):
            for name, value in zip(pairs, values):
                setattr(slave, name, value)
        return writer

    def get_real(self, vrs):
        names, getter = self._real_names(vrs)
        if getter is None:
            return [float(getattr(self, name)) for name in names]
        return [float(v) for v in getter(self)]

    def set_real(self, vrs, values):
        names, _ = self._real_names(vrs)
        for name, value in zip(names, values):
            setattr(self, name, value)

    def values_of(self, names):
        """The attributes ``names`` of the slave, as a tuple (one attrgetter per tuple of
        names, made once per process: the controller reads its inputs at every step)."""
        try:
            getter = _GETTERS.get(names)
        except TypeError:               # not a tuple: no getter kept
            return tuple(getattr(self, name) for name in names)
        if getter is None:
            getter = _GETTERS[names] = (operator.attrgetter(*names) if len(names) > 1 else
                                        (lambda slave: tuple(getattr(slave, n) for n in names)))
        return getter(self)

    # ---- checks and messages
    def fail(self, message):
        self.log(f"{self.instance_name}: {message}", status=self.FAMILY.ERROR, category="logStatusError")
        raise SlaveError(message)

    def require_finite(self, names):
        values = self.values_of(names)
        try:
            if math.isfinite(sum(values)):
                return                          # the common case, in one test
        except TypeError:
            pass
        for name, value in zip(names, values):
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                self.fail(f"{name} = {value!r}: must be a finite number")

    def warn(self, message):
        """Log ``message`` with status fmi2Warning (the step still succeeds)."""
        self.log(f"{self.instance_name}: warning: {message}", status=self.FAMILY.WARNING,
                 category="logStatusWarning")

    def _relay(self, caught, where):
        # the physics' warnings (a reference outside the schedule, J outside the coefficient
        # table, a floating-point error: fwmav_fmu.diagnostics) become FMI log messages with
        # status warning
        for message in caught:
            self.warn(f"{where}{message}")

    def check_outputs(self):
        """fmi2Error unless every Real output is finite (a finite but absurd input can
        overflow the computation; the importer must not receive NaN or inf)."""
        values = (self._output_values(self) if self._output_values is not None
                  else [getattr(self, name) for name in self._outputs])
        if math.isfinite(sum(values)):
            return
        for name, value in zip(self._outputs, values):
            if not math.isfinite(value):
                self.fail(f"output {name} = {value!r} is not finite: an input or parameter "
                          "is out of the range the model can compute")

    # ---- FMI calls
    def exit_initialization_mode(self):
        with collecting() as caught:
            try:
                self.initialize()
                self.check_outputs()
            except SlaveError:
                raise
            except Exception as exc:                      # a physics error: name it, then fail
                self.fail(f"initialisation failed: {exc}")
            finally:
                self._relay(caught, "initialisation: ")

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.time = float(start_time)

    def update_discrete_states(self):
        """An event (FMI 3.0 Event Mode, at ``self.time``): ``on_event``, its warnings logged."""
        with collecting() as caught:
            try:
                self.on_event()
            finally:
                if caught:
                    self._relay(caught, f"event at t = {self.time:g} s: ")

    def on_event(self):
        """What a slave does at an event; nothing by default."""

    def do_step(self, current_time, step_size):
        self.event_end, self.event_passed = None, False
        if not step_size > 0:
            self.log(f"{self.instance_name}: step_size = {step_size!r}: must be > 0",
                     status=self.FAMILY.ERROR, category="logStatusError")
            return False
        with collecting() as caught:
            try:
                self.advance(current_time, step_size)
                if not self.outputs_checked_by_layer:
                    self.check_outputs()
            except SlaveError:
                return False
            except Exception as exc:
                self.log(f"{self.instance_name}: t = {current_time:g} s: {exc}",
                         status=self.FAMILY.ERROR, category="logStatusError")
                return False
            finally:
                if caught:
                    self._relay(caught, f"t = {current_time:g} s: ")
        self.time = self.event_end if self.event_end is not None else current_time + step_size
        return True

    # ---- FMU states (FMI 2.0 section 2.1.8, FMI 3.0 section 2.3.6): a state taken in any
    # mode is set again in any mode, also after fmi2Reset / fmi3Reset, which gives the
    # instance its slave as made (restart, bridge.py): the state carries the physics objects that
    # ``initialize`` built (``CORE_OBJECTS``), not only their dynamic state
    CORE_OBJECTS = ()
    """Attributes holding what ``initialize`` builds from the parameters (the plant, the
    law, a parsed profile), None before. A state holds them by reference: they change
    after initialisation only through ``_core_state`` / ``_set_core_state``, which copy."""

    def _core_state(self):
        return {}

    def _set_core_state(self, state):
        pass

    def _state_names(self):
        # the table's Reals and the Integer / String parameters (register_extra_ports)
        return [name for name, *_ in self._table] + [v.local_name for v in self.vars.values()
                                                     if not isinstance(v, self.FAMILY.Real)]

    def _get_fmu_state(self):
        values = {name: getattr(self, name) for name in self._state_names()}
        return {"values": copy.deepcopy(values), "started": self.started, "time": self.time,
                "objects": {name: getattr(self, name, None) for name in self.CORE_OBJECTS},
                "core": copy.deepcopy(self._core_state())}

    def _set_fmu_state(self, state):
        for name, value in copy.deepcopy(state["values"]).items():
            setattr(self, name, value)
        for name, obj in state["objects"].items():
            setattr(self, name, obj)
        self.started, self.time = state["started"], state["time"]
        self._set_core_state(copy.deepcopy(state["core"]))
