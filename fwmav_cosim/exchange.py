"""Moving values between the FMUs of a run, and reading what is recorded: one path, used for
initialisation and stepping alike.

Per instance, one ``fmi2GetReal`` (FMI 3.0: ``fmi3GetFloat64``) reads its connected Real outputs and its recorded Real
outputs (:meth:`Exchange.fetch`); per connected (source, destination) pair of instances, one
``fmi2SetReal`` writes the destination's inputs (:meth:`Exchange.push`). Both go through
raw ctypes calls into buffers prepared once (:class:`RealPort`). Recorded inputs are read
back from their FMU (one more ``fmi2GetReal`` per instance that has any), so a recorded
column is always what the FMU holds. Connections and records of other types (rare) go
through fmpy, one value at a time.
"""

import math
from collections import deque
from ctypes import c_double, c_size_t, c_uint, c_void_p, sizeof

import numpy as np

from .fmu import FmuCallError, raw_function, status_label

__all__ = ["RealPort", "Actuation", "Exchange"]


class Actuation:
    """What the plant receives of the controller's commands, for stability margins measured
    by flight (``fwmav-cosim evaluate``, :mod:`margins`): ``u0 + gain (u - u0)`` of each
    command u the controller issues, reaching the plant ``delay`` s after it was issued (a
    transport delay in the exchange path; the plant's step is cut where a command arrives,
    so the delay is exact under event stepping).

    Parameters
    ----------
    gain : float
        Factor on the command's deviation from ``offset`` (1: the command as issued).
    delay : float
        s, >= 0. Until the first command arrives the plant flies ``offset`` (u0) where it is
        given, else the command written at initialisation.
    offset : dict of str to float, optional
        u0 of each of the plant's connected command inputs (``f``, ``phi0``, ``alpha0``);
        needed when ``gain != 1``.
    """

    def __init__(self, gain=1.0, delay=0.0, offset=None):
        if not math.isfinite(gain):
            raise ValueError(f"actuation gain = {gain!r}: must be finite")
        if not (math.isfinite(delay) and delay >= 0):
            raise ValueError(f"actuation delay = {delay!r} s: must be finite and >= 0")
        self.gain, self.delay = float(gain), float(delay)
        self.offset = {k: float(v) for k, v in (offset or {}).items()}


class RealPort:
    """Real variables of one instance read or written with one raw ``fmi2GetReal`` /
    ``fmi2SetReal`` call into a preallocated buffer (``values``, a numpy view).

    ``buffer``: a ctypes double array of ``len(names)`` to use (a slice of a larger one,
    :class:`Exchange`'s), else one of its own. The call goes through the binary's function
    without ctypes argument types, with every argument prebuilt (the instance pointer, the
    count): fmpy's prototypes convert each pointer argument at each call (``from_param``),
    about 2 us of a 2.6 us ``fmi2GetReal``. Bound to the instance's slave at the first call
    after it changed (a new instance)."""

    def __init__(self, inst, names, write=False, buffer=None):
        self.inst = inst
        self.names = list(names)
        self.n = len(self.names)
        self.vrs = (c_uint * self.n)(*[inst.vars[v].valueReference for v in self.names])
        self.buffer = (c_double * self.n)() if buffer is None else buffer
        self.values = np.ctypeslib.as_array(self.buffer) if self.n else np.zeros(0)
        self.write = write
        self._slave = None              # the slave _args are bound to
        self._call = self._args = None

    def _bind(self, slave):
        fmi3 = self.inst.fmi3
        name = ("fmi3SetFloat64" if self.write else "fmi3GetFloat64") if fmi3 \
            else ("fmi2SetReal" if self.write else "fmi2GetReal")
        self._call = raw_function(slave, name)
        count = c_size_t(self.n)
        self._args = (c_void_p(slave.component), self.vrs, count, self.buffer) + \
            ((count,) if fmi3 else ())   # FMI 3.0: Float64, with nValues
        self._slave = slave

    def __call__(self):
        if self.n:
            slave = self.inst.slave
            if slave is not self._slave:    # an fmpy slave is instantiated once (fmu.py)
                self._bind(slave)
            status = self._call(*self._args)
            if status > 1:
                self.inst.failed = True
                what = ("fmi3SetFloat64" if self.write else "fmi3GetFloat64") if self.inst.fmi3 \
                    else ("fmi2SetReal" if self.write else "fmi2GetReal")
                raise FmuCallError(self.inst, f"{what}({', '.join(self.names)}) returned status "
                                              f"{status} ({status_label(status)})")
        return self.values


class Exchange:
    """The connections and the recorded columns of a run.

    Parameters
    ----------
    instances : dict of str to fmu.FmuInstance
        By role.
    connections : list of scenario.Connection
    recorded : list of str
        ``role.variable`` columns of :meth:`row`.
    also_read : dict of str to list of str, optional
        More Real outputs to read with each instance's :meth:`fetch` (e.g. the plant's
        ``psi`` for event stepping), available through :meth:`output`.
    actuation : Actuation, optional
        Gain and delay on the controller's commands to the plant (None: as issued, at once).
        With a delay, :attr:`clock` is the time the commands pushed are issued at (the
        step policy sets it), and :meth:`deliver` writes those that have arrived.
    """

    def __init__(self, instances, connections, recorded, also_read=None, actuation=None):
        self.instances = instances
        reads, recorded_inputs = self._plan_columns(connections, recorded, also_read)
        self._make_read_ports(reads, recorded_inputs)
        direct = self._make_write_ports(connections, actuation)
        self._actuate_ports(actuation)
        # push(): per role, its write ports and what each needs
        self._pushes = {role: [(port, index, id(port) in direct, self._actuated.get(id(port)))
                               for port, index in ports] for role, ports in self.writes.items()}
        self._other_from = {role: [c for c in self.other_connections if c.src_role == role]
                            for role in instances}

    def _is_real(self, role, var):
        return self.instances[role].vars[var].type == "Real"

    def _plan_columns(self, connections, recorded, also_read):
        """The outputs to read per role (connected sources, ``also_read``, recorded outputs),
        the recorded inputs per role, and ``_columns``: (kind, role, index) per recorded
        column, kind "output" or "input" (index: position in that role's list) or "other"
        (a non-Real, read by name)."""
        reads = {role: [] for role in self.instances}

        def read(role, var):
            if var not in reads[role]:
                reads[role].append(var)
        for c in connections:
            if self._is_real(c.src_role, c.src_var):
                read(c.src_role, c.src_var)
        for role, names in (also_read or {}).items():
            for var in names:
                read(role, var)
        recorded_inputs = {role: [] for role in self.instances}
        self._columns = []
        for ref in recorded:
            role, var = ref.split(".")
            if not self._is_real(role, var):
                self._columns.append(("other", role, var))
            elif self.instances[role].vars[var].causality == "input":
                recorded_inputs[role].append(var)
                self._columns.append(("input", role, len(recorded_inputs[role]) - 1))
            else:
                read(role, var)
                self._columns.append(("output", role, reads[role].index(var)))
        return reads, recorded_inputs

    def _make_read_ports(self, reads, recorded_inputs):
        """The read ports, each filling a slice of one buffer, so that :meth:`row` gathers
        the recorded Real columns with one index."""
        layout = [("output", role, names) for role, names in reads.items()] + \
            [("input", role, names) for role, names in recorded_inputs.items() if names]
        self._all = (c_double * max(1, sum(len(names) for *_, names in layout)))()
        ports, offsets, offset = {}, {}, 0
        for kind, role, names in layout:
            view = (c_double * len(names)).from_buffer(self._all, offset * sizeof(c_double))
            ports[(kind, role)] = RealPort(self.instances[role], names, buffer=view)
            offsets[(kind, role)] = offset
            offset += len(names)
        self.read = {role: ports[("output", role)] for role in reads}
        self.inputs_read = {role: ports[("input", role)]
                            for role, names in recorded_inputs.items() if names}
        self._index = {(role, var): k for role, port in self.read.items()
                       for k, var in enumerate(port.names)}   # (role, output) -> position
        self._all_values = np.ctypeslib.as_array(self._all)
        self._real_columns = np.array([i for i, (k, _, _) in enumerate(self._columns)
                                       if k != "other"], dtype=np.intp)
        self._positions = np.array([offsets[(k, role)] + j for k, role, j in self._columns
                                    if k != "other"], dtype=np.intp)
        self._all_real = len(self._real_columns) == len(self._columns)
        self._other = [(i, role, var) for i, (k, role, var) in enumerate(self._columns)
                       if k == "other"]

    def _make_write_ports(self, connections, actuation):
        """One write port per (source, destination) pair of Real connections (the others
        are copied by name); returns the ids of the ports whose values are a run of their
        source's read port (and that no actuation changes): they are written from there,
        so their push is the call alone."""
        self.writes = {role: [] for role in self.instances}
        self.other_connections = []
        pairs = {}
        for c in connections:
            if self._is_real(c.src_role, c.src_var) and self._is_real(c.dst_role, c.dst_var):
                pairs.setdefault((c.src_role, c.dst_role), []).append(c)
            else:
                self.other_connections.append(c)
        self._written = {}              # (role, input) -> (port, position): its last value
        direct = set()
        for (src, dst), conns in pairs.items():
            index = np.array([self.read[src].names.index(c.src_var) for c in conns])
            first = int(index[0])
            is_run = (list(index) == list(range(first, first + len(index)))
                      and not (actuation is not None and (src, dst) == ("controller", "plant")))
            view = (c_double * len(index)).from_buffer(self.read[src].buffer,
                                                       first * sizeof(c_double)) if is_run else None
            port = RealPort(self.instances[dst], [c.dst_var for c in conns], write=True, buffer=view)
            if is_run:
                direct.add(id(port))
            self.writes[src].append((port, index))
            for k, c in enumerate(conns):
                self._written[(dst, c.dst_var)] = (port, k)
        return direct

    def _actuate_ports(self, actuation):
        """The controller -> plant ports the actuation applies to: port id -> u0 vector."""
        self.actuation = actuation
        self.clock = 0.0
        self.delaying = False           # on after initialisation (start_delay)
        self._pending = deque()         # (arrival time, port, command), by arrival
        self._actuated, self._last_issued = {}, {}
        if actuation is None:
            return
        for port, _ in self.writes.get("controller", []):
            if port.inst.role != "plant":
                continue
            missing = [v for v in port.names if v not in actuation.offset]
            if actuation.gain != 1.0 and missing:
                raise ValueError(f"actuation gain {actuation.gain:g} needs the steady command "
                                 f"u0 of plant.{', plant.'.join(missing)}")
            self._actuated[id(port)] = np.array([actuation.offset.get(v, 0.0)
                                                 for v in port.names])

    def start_delay(self):
        """After initialisation: from now on commands reach the plant ``delay`` later; until
        the first arrives, the plant flies u0 (the loop's steady command, where given)."""
        self.delaying = True
        if not self.delayed:
            return
        for port_id, u0 in self._actuated.items():
            port = next(p for p, _ in self.writes["controller"] if id(p) == port_id)
            if all(v in self.actuation.offset for v in port.names):
                port.values[:] = u0
                port()

    @property
    def delayed(self):
        """True if commands reach the plant later than they are issued."""
        return bool(self._actuated) and self.actuation.delay > 0

    def next_arrival(self):
        """When the next issued command reaches the plant (s), or None."""
        return self._pending[0][0] if self._pending else None

    def deliver(self, t):
        """Write to the plant the commands that have arrived by ``t``."""
        tol = 1e-12 * max(1.0, abs(t))
        while self._pending and self._pending[0][0] <= t + tol:
            _, port, command = self._pending.popleft()
            port.values[:] = command
            port()

    def fetch(self, role):
        """Read the instance's exchanged and recorded Real outputs (one call)."""
        self.read[role]()

    def push(self, role):
        """Write the instance's last fetched outputs to the inputs connected to them
        (through the actuation for the controller's commands to the plant)."""
        values = self.read[role].values
        for port, index, direct, u0 in self._pushes[role]:
            if u0 is None:
                if not direct:          # else its buffer is where the values were read to
                    port.values[:] = values[index]
                port()
                continue
            gain = self.actuation.gain
            command = values[index].copy() if gain == 1.0 else u0 + gain * (values[index] - u0)
            if not (self.delaying and self.actuation.delay > 0):
                port.values[:] = command
                port()
                continue
            last = self._last_issued.get(id(port))
            if last is None or not np.array_equal(last, command):   # a new command
                self._last_issued[id(port)] = command
                self._pending.append((self.clock + self.actuation.delay, port, command))
        for c in self._other_from[role]:
            self.instances[c.dst_role].set(c.dst_var, self.instances[role].get(c.src_var))

    def transfer(self, role):
        """:meth:`fetch`, then :meth:`push`."""
        self.read[role]()
        self.push(role)

    def output(self, role, var):
        """The last fetched value of a read output (see ``also_read``), a float."""
        return self.read[role].buffer[self._index[(role, var)]]

    def input(self, role, var):
        """The value of a Real input (a float): the last one written to it if it is
        connected, else read from the FMU."""
        written = self._written.get((role, var))
        if written is not None:
            port, k = written
            return port.buffer[k]
        return self.instances[role].get(var)

    def row(self):
        """The recorded columns now: outputs as last fetched, inputs read back."""
        for port in self.inputs_read.values():
            port()
        if self._all_real:
            return self._all_values[self._positions]
        out = np.empty(len(self._columns))
        out[self._real_columns] = self._all_values[self._positions]
        for i, role, var in self._other:
            out[i] = self.instances[role].get(var)
        return out
