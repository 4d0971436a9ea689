"""The FMI 3.0 Co-Simulation FMUs (fmus/fmi3/): the same models as the FMI 2.0 ones, the
plant's half-wingbeat crossings as early returns and events, and the FMI 3.0 layer
(fmi3_functions.c over the shared core) checked the way integrators break it: calls in the
wrong order, NULL and wrong-sized arrays, the wrong token or API version, several threads,
unload and reload. The C host with early return is tests/test_fmi3_host.py. The tests that
take ``folder3`` run on the Python FMUs (fmus/fmi3/) and on the portable ones
(fmus/portable/fmi3/: the same API file over the C back end, no Python).
"""
import ctypes
import json
import math
import os
import subprocess
import sys
import threading
from ctypes import byref, c_bool, c_double, c_uint32, c_void_p
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FMU2 = ROOT / "fmus"
FMU3 = ROOT / "fmus" / "fmi3"
FMU3_DIRS = {"python": FMU3, "portable": ROOT / "fmus" / "portable" / "fmi3"}
NAMES = ("FwmavPlant", "FwmavController", "TrimController", "FixedGainController",
         "FwmavSampledLQR", "SpeedReference", "GustWind")
OK, ERROR = 0, 3


@pytest.fixture(params=list(FMU3_DIRS))
def folder3(request):
    """The FMI 3.0 FMUs of one kind (ids python, portable)."""
    return FMU3_DIRS[request.param]


def fmu3(name, folder=FMU3):
    path = Path(folder) / f"{name}.fmu"
    if not path.is_file():
        pytest.skip(f"{path} not built (python build.py)")
    return path


class Fmu3:
    """One FMI 3.0 instance through fmpy's binding, with raw access to the C functions and
    the instance's log."""

    def __init__(self, path, events=False, token=None, name="probe"):
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave
        self.md = read_model_description(str(path))
        self.dir = extract(str(path))
        self.log = []
        self.slave = FMU3Slave(guid=token or self.md.guid, unzipDirectory=self.dir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier,
                               instanceName=name)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}

        def log_message(env, status, category, message):
            self.log.append((status, message.decode()))
        self.slave.instantiate(loggingOn=True, eventModeUsed=events, earlyReturnAllowed=events,
                               logMessage=log_message)
        self.dll, self.c = self.slave.dll, self.slave.component

    def raw(self, function, *args):
        """The status of a raw call (fmpy's wrapper would raise)."""
        return getattr(self.dll, function)(self.c, *args)

    def errors(self):
        return [text for status, text in self.log if status >= ERROR]

    def init(self, start=0.0, stop=1.0):
        self.slave.enterInitializationMode(startTime=start, stopTime=stop)
        self.slave.exitInitializationMode()

    def step(self, t, h):
        flags = [c_bool(), c_bool(), c_bool(), c_double()]
        status = self.raw("fmi3DoStep", c_double(t), c_double(h), c_bool(True),
                          *[byref(f) for f in flags])
        return status, flags[0].value, flags[2].value, flags[3].value

    def get(self, *names):
        return self.slave.getFloat64([self.vr[n] for n in names])

    def close(self):
        self.slave.freeInstance()


# ---- the model descriptions ------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validates_every_fmi3_fmu_clean(name, folder3):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmu3(name, folder3))) == []


@pytest.mark.parametrize("name", NAMES)
def test_fmi3_fmu_has_the_fmi2_fmus_variables_units_and_ranges(name, folder3):
    """Same model names and variables: value references, causality, units, min/max and
    start values carry over; FMI 3.0 adds only the independent variable time."""
    from fmpy import read_model_description
    md3 = read_model_description(str(fmu3(name, folder3)))
    path2 = folder3.parent / f"{name}.fmu"
    if not path2.is_file():
        pytest.skip(f"{path2} not built")
    md2 = read_model_description(str(path2))
    assert md3.fmiVersion == "3.0" and md3.modelName == md2.modelName
    types = {"Real": "Float64", "Integer": "Int32", "String": "String", "Boolean": "Boolean"}
    v3 = {v.name: v for v in md3.modelVariables}
    assert set(v3) == {v.name for v in md2.modelVariables} | {"time"}
    assert v3["time"].causality == "independent"
    for v in md2.modelVariables:
        w = v3[v.name]
        assert (w.valueReference, w.causality, w.type) == (v.valueReference, v.causality,
                                                          types[v.type]), v.name
        assert (w.unit, w.min, w.max) == (v.unit, v.min, v.max), v.name
        assert str(w.start) == str(v.start), v.name
    assert md3.coSimulation.hasEventMode
    assert (md3.description, md3.author) == (md2.description, md2.author)
    # only the plant returns early (at its crossings), and it says so
    assert md3.coSimulation.mightReturnEarlyFromDoStep == (name == "FwmavPlant")


# ---- early return and Event Mode --------------------------------------------------------

def test_plant_returns_early_at_every_half_wingbeat_crossing_in_fmpy(folder3):
    """fmpy's simulate_fmu(early_return_allowed=True): besides its output grid, a row at
    every crossing psi = k pi (two a wingbeat), each at psi = k pi to the grid's 1e-12."""
    from fmpy import simulate_fmu
    path = fmu3("FwmavPlant", folder3)
    r = simulate_fmu(str(path), stop_time=0.3, output_interval=0.05, early_return_allowed=True,
                     output=["psi", "vx"])
    psi = r["psi"] / math.pi
    on_grid = np.isclose(r["time"] / 0.05, np.round(r["time"] / 0.05), atol=1e-9)
    crossings = psi[~on_grid]
    assert np.allclose(crossings, np.round(crossings), rtol=0, atol=1e-12 * psi[-1])
    # each crossing once, in order, none missed (none falls on the 50 ms grid here)
    assert np.array_equal(np.round(crossings), np.arange(1, math.floor(psi[-1]) + 1))
    plain = simulate_fmu(str(path), stop_time=0.3, output_interval=0.05, output=["psi"])
    assert len(plain) == 7                                      # no early return: the grid


def test_event_mode_in_fmpy_gives_the_same_plant_as_plain_steps(folder3):
    """use_event_mode=True with early return: the events change nothing in the plant alone
    (its inputs are held): psi and vx on the output grid equal a plain run's to 1e-12."""
    from fmpy import simulate_fmu
    path = fmu3("FwmavPlant", folder3)
    ev = simulate_fmu(str(path), stop_time=0.2, output_interval=0.05, early_return_allowed=True,
                      use_event_mode=True, output=["psi", "vx"])
    plain = simulate_fmu(str(path), stop_time=0.2, output_interval=0.05, output=["psi", "vx"])
    grid = np.isin(np.round(ev["time"], 12), np.round(plain["time"], 12))
    # one row per grid point (fmpy may record an event row twice: keep the last)
    _, last = np.unique(np.round(ev["time"][grid], 12)[::-1], return_index=True)
    rows = ev[grid][::-1][last]
    assert np.allclose(rows["vx"], plain["vx"], rtol=0, atol=1e-12)
    assert np.allclose(rows["psi"], plain["psi"], rtol=1e-14)


def test_step_without_early_return_runs_to_its_end_past_crossings(folder3):
    inst = Fmu3(fmu3("FwmavPlant", folder3))
    try:
        inst.init()
        status, event, early, last = inst.step(0.0, 0.05)
        assert (status, early, event, last) == (OK, False, False, 0.05)
        assert inst.get("psi")[0] > 2 * math.pi                 # two crossings passed
    finally:
        inst.close()


def test_with_events_the_step_stops_at_the_crossing_and_asks_for_event_handling(folder3):
    inst = Fmu3(fmu3("FwmavPlant", folder3), events=True)
    try:
        inst.init()
        assert inst.raw("fmi3EnterStepMode") == OK              # from Event Mode
        status, event, early, last = inst.step(0.0, 0.05)
        psi = inst.get("psi")[0]
        assert (status, event, early) == (OK, True, True)
        assert psi >= math.pi and psi - math.pi < 1e-12
        assert 0 < last < 0.05
        # a step may not start in Event Mode's stead: DoStep before the event is handled
        assert inst.raw("fmi3EnterEventMode") == OK
        status, *_ = inst.step(last, 0.05)
        assert status == ERROR and "not allowed in state 'event mode'" in inst.errors()[-1]
        flags = [c_bool() for _ in range(5)] + [c_double()]
        assert inst.raw("fmi3UpdateDiscreteStates", *[byref(f) for f in flags]) == OK
        assert inst.raw("fmi3EnterStepMode") == OK
        status, event, early, last2 = inst.step(last, 0.05)
        assert (status, event, early) == (OK, True, True)
        assert abs(inst.get("psi")[0] - 2 * math.pi) < 1e-12
    finally:
        inst.close()


# ---- the state machine and the arguments ------------------------------------------------

def test_calls_in_the_wrong_order_are_refused_naming_the_state(folder3):
    inst = Fmu3(fmu3("FwmavPlant", folder3))
    try:
        status, *_ = inst.step(0.0, 0.01)
        assert status == ERROR and "fmi3DoStep: not allowed in state 'instantiated'" in inst.errors()[-1]
        assert inst.raw("fmi3ExitInitializationMode") == ERROR
        assert inst.raw("fmi3UpdateDiscreteStates", *[None] * 6) == ERROR
        inst.init()
        assert inst.raw("fmi3EnterEventMode") == ERROR          # eventModeUsed was false
        assert "eventModeUsed = false" in inst.errors()[-1]
        assert inst.raw("fmi3EnterInitializationMode", c_bool(False), c_double(0), c_double(0),
                        c_bool(False), c_double(0)) == ERROR
        status, *_ = inst.step(0.0, 0.01)
        assert status == OK                                     # refusals changed nothing
        assert inst.raw("fmi3Terminate") == OK
        status, *_ = inst.step(0.01, 0.01)
        assert status == ERROR and "'terminated'" in inst.errors()[-1]
    finally:
        inst.close()


def test_bad_arguments_are_refused_and_leave_the_instance_working(folder3):
    inst = Fmu3(fmu3("FwmavPlant", folder3))
    vr = (c_uint32 * 1)(inst.vr["u"])
    value = (c_double * 1)(1.0)
    try:
        assert inst.raw("fmi3SetFloat64", vr, 1, value, 1) == ERROR          # an output
        assert "u (value reference" in inst.errors()[-1] and "output" in inst.errors()[-1]
        mass = (c_uint32 * 1)(inst.vr["mass"])
        assert inst.raw("fmi3SetFloat64", mass, 1, (c_double * 1)(1000.0), 1) == ERROR
        assert "mass = 1000 is outside its range" in inst.errors()[-1]
        assert inst.raw("fmi3GetFloat64", vr, 1, value, 2) == ERROR           # nValues
        assert "nValues = 2, but nValueReferences = 1" in inst.errors()[-1]
        assert inst.raw("fmi3GetFloat64", None, 1, value, 1) == ERROR
        assert inst.raw("fmi3GetFloat64", (c_uint32 * 1)(999), 1, value, 1) == ERROR
        assert "does not exist" in inst.errors()[-1]
        spb = (c_uint32 * 1)(inst.vr["steps_per_beat"])
        assert inst.raw("fmi3GetFloat64", spb, 1, value, 1) == ERROR
        assert "steps_per_beat, of type Int32, not Float64" in inst.errors()[-1]
        assert inst.raw("fmi3GetFloat32", vr, 1, (ctypes.c_float * 1)(), 1) == ERROR
        assert "no Float32 variables" in inst.errors()[-1]
        inst.init()
        assert inst.raw("fmi3SetFloat64", mass, 1, (c_double * 1)(1e-3), 1) == ERROR
        assert "fixed parameter: set it before fmi3ExitInitializationMode" in inst.errors()[-1]
        assert inst.raw("fmi3GetFloat64", None, 1, (c_double * 1)(), 1) == ERROR
        assert inst.errors()[-1].endswith(
            "fmi3GetFloat64: valueReferences is NULL with nValueReferences = 1")
        assert inst.raw("fmi3SetFloat64", mass, 1, None, 1) == ERROR
        assert inst.errors()[-1].endswith("values is NULL with nValueReferences = 1")
        null_flags = inst.raw("fmi3DoStep", c_double(0), c_double(0.01), c_bool(True),
                              None, None, None, None)
        assert null_flags == ERROR and "is NULL" in inst.errors()[-1]
        status, *_ = inst.step(0.5, 0.01)                        # not where it is
        assert status == ERROR and "currentCommunicationPoint = 0.5" in inst.errors()[-1]
        status, *_ = inst.step(0.0, 0.0)
        assert status == ERROR and "communicationStepSize = 0" in inst.errors()[-1]
        status, *_ = inst.step(0.0, 0.01)
        assert status == OK
        assert inst.get("psi")[0] > 0
    finally:
        inst.close()


def test_instantiation_checks_the_token_the_interface_and_the_version(folder3):
    from fmpy import extract, read_model_description
    path = fmu3("FwmavPlant", folder3)
    with pytest.raises(Exception, match="Failed to instantiate"):
        Fmu3(path, token="{not-this-fmu}")
    md = read_model_description(str(path))
    folder = extract(str(path))
    lib = ctypes.CDLL(os.path.join(folder, "binaries", "x86_64-linux", "FwmavPlant.so"))
    logged = []
    LOG = ctypes.CFUNCTYPE(None, c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
    log = LOG(lambda env, status, category, message: logged.append(message.decode()))
    lib.fmi3InstantiateModelExchange.restype = c_void_p
    resources = (os.path.join(folder, "resources") + "/").encode()
    assert not lib.fmi3InstantiateModelExchange(b"me", md.guid.encode(), resources, False,
                                                True, None, log)
    assert "Co-Simulation only" in logged[-1]
    lib.fmi3InstantiateCoSimulation.restype = c_void_p
    instance = lib.fmi3InstantiateCoSimulation(b"cs", md.guid.encode(), None, False, True,
                                               False, False, None, 0, None, log, None)
    if folder3 != FMU3:
        # a portable FMU reads no file (docs/portable.md): any resourcePath, NULL too
        assert instance, logged
        lib.fmi3FreeInstance.argtypes = [c_void_p]
        lib.fmi3FreeInstance(instance)
        assert not hasattr(lib, "fmi2Instantiate")      # its version's API only
        return
    assert not instance
    assert "resourcePath is NULL" in logged[-1]
    # the FMI 2.0 entry points of the same binary refuse an FMI 3.0 FMU
    lib.fmi2Instantiate.restype = c_void_p
    assert not lib.fmi2Instantiate(b"v2", 1, md.guid.encode(), b"file://" + resources, None,
                                   False, False)


def test_the_fmi3_api_refuses_an_fmi2_fmu():
    from fmpy import extract, read_model_description
    path = FMU2 / "FwmavPlant.fmu"
    if not path.is_file():
        pytest.skip("FMI 2.0 FMUs not built")
    md = read_model_description(str(path))
    folder = extract(str(path))
    lib = ctypes.CDLL(os.path.join(folder, "binaries", "linux64", "FwmavPlant.so"))
    logged = []
    LOG = ctypes.CFUNCTYPE(None, c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
    log = LOG(lambda env, status, category, message: logged.append(message.decode()))
    lib.fmi3InstantiateCoSimulation.restype = c_void_p
    resources = (os.path.join(folder, "resources") + "/").encode()
    assert not lib.fmi3InstantiateCoSimulation(b"cs", md.guid.encode(), resources, False, True,
                                               False, False, None, 0, None, log, None)
    assert "this is an FMI 2.0 FMU" in logged[-1]


# ---- threads, reloads -------------------------------------------------------------------

def _fly(path, steps, results, key):
    inst = Fmu3(path, events=True, name=f"t{key}")
    try:
        inst.init(stop=10.0)
        inst.raw("fmi3EnterStepMode")
        t, rows = 0.0, []
        for _ in range(steps):
            status, event, early, t_new = inst.step(t, 0.05)
            assert status == OK
            t = t_new
            rows.append((t, *inst.get("psi", "vx", "chi")))
            if event:
                inst.raw("fmi3EnterEventMode")
                inst.raw("fmi3UpdateDiscreteStates", *[None] * 6)
                inst.raw("fmi3EnterStepMode")
        results[key] = np.array(rows)
    finally:
        inst.close()


def test_instances_stepping_in_four_threads_at_once_fly_as_one_alone(folder3):
    """ctypes releases the GIL in each call: the layer's entry queue, thread states and
    per-instance caches carry four threads at once; each flies the same as a lone run."""
    path = fmu3("FwmavPlant", folder3)
    alone = {}
    _fly(path, 60, alone, 0)
    results = {}
    threads = [threading.Thread(target=_fly, args=(path, 60, results, k)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(120)
    assert sorted(results) == [0, 1, 2, 3]
    for rows in results.values():
        assert np.array_equal(rows, alone[0])


def test_instantiate_and_free_twenty_times_leaves_the_interpreter_as_it_was(folder3):
    """Each free of the last instance releases what the FMU loaded (bridge, slave module,
    its sys.path entry); a fresh extraction each time (a new binary copy)."""
    path = fmu3("SpeedReference", folder3)
    path_before = list(sys.path)
    for k in range(20):
        inst = Fmu3(path, name=f"r{k}")
        inst.init()
        assert inst.step(0.0, 0.5)[0] == OK
        inst.close()
    assert sys.path == path_before
    assert not [n for n in sys.modules if n.startswith("_fmu_SpeedReference")]


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_simulate_of_each_fmi3_fmu_exits_0_ten_times(name, tmp_path):
    """``fmpy simulate`` (its command line) ten times, each a fresh process."""
    path = fmu3(name)
    codes = []
    for k in range(10):
        run = subprocess.run([sys.executable, "-c", "from fmpy.cli import main; main()",
                              "simulate", str(path),
                              "--stop-time", "0.1", "--output-file", str(tmp_path / f"{k}.csv")],
                             capture_output=True, text=True, timeout=120)
        codes.append(run.returncode)
        assert run.returncode == 0, run.stdout + run.stderr
    assert codes == [0] * 10


# ---- the orchestrator --------------------------------------------------------------------

def _metrics(fmi_version, slack=None, stop=None):
    from fwmav_cosim.master import run_scenario
    from fwmav_cosim.metrics import tracking_metrics
    from fwmav_cosim.scenario import load_scenario, with_overrides
    sc = with_overrides(load_scenario("speed_profile", fmu_kind="python"), fmi_version=fmi_version,
                        event_slack=slack, stop_time=stop)
    result = run_scenario(sc)
    assert result.status == "completed", result.message
    return result, tracking_metrics(result)


def test_orchestrator_fmi3_run_is_the_limit_of_fmi2_event_stepping_as_the_slack_goes_to_0():
    """The FMI 3.0 run acts at each crossing; the FMI 2.0 event stepping acts ``event_slack``
    of a half wingbeat after it. Same communication points (one a half wingbeat); the
    metrics of FMI 2.0 approach the FMI 3.0 ones in proportion to the slack."""
    fmu3("FwmavPlant")
    r3, m3 = _metrics(3, stop=8.0)
    r2, m2 = _metrics(2, stop=8.0)
    r2s, m2s = _metrics(2, slack=1e-4, stop=8.0)
    assert r3.n_steps == r2.n_steps == r2s.n_steps
    psi = r3.column("plant.psi")[1:-1] / math.pi
    assert np.allclose(psi, np.round(psi), rtol=0, atol=1e-12 * psi[-1])   # at the crossings
    keys = [k for k, v in m3.items() if isinstance(v, float) and k != "from_time"]
    far = max(abs(m2[k] - m3[k]) for k in keys if "deg" not in k)
    near = max(abs(m2s[k] - m3[k]) for k in keys if "deg" not in k)
    assert near < 1e-6                                  # m/s metrics, slack 1e-4
    assert near < far / 5                               # about 10x smaller, slack 10x smaller
    chi_far = max(abs(m2[k] - m3[k]) for k in keys if "deg" in k)
    chi_near = max(abs(m2s[k] - m3[k]) for k in keys if "deg" in k)
    assert chi_near < chi_far / 5 and chi_near < 1e-4


def _first_crossing_time(path):
    inst = Fmu3(path, events=True, name="probe0")
    try:
        inst.init()
        inst.raw("fmi3EnterStepMode")
        status, event, early, last = inst.step(0.0, 0.05)
        assert (status, event, early) == (OK, True, True)
        return last
    finally:
        inst.close()


def test_an_early_return_is_reported_when_the_host_is_a_little_ahead_of_the_fmu(folder3):
    """A host whose communication point is within the tolerance ahead of the FMU's time
    (here 9e-10 s) with the crossing in between: the step returns early at the crossing, not
    as a full step whose outputs would be the crossing's."""
    path = fmu3("FwmavPlant", folder3)
    tc = _first_crossing_time(path)
    inst = Fmu3(path, events=True)
    try:
        inst.init()
        inst.raw("fmi3EnterStepMode")
        status, event, early, last = inst.step(0.0, tc - 5e-10)
        assert (status, event, early) == (OK, False, False)
        status, event, early, last = inst.step(last + 9e-10, 0.01)
        assert (status, event, early) == (OK, True, True)
        assert last == pytest.approx(tc, abs=1e-15)
        assert inst.get("psi")[0] == pytest.approx(math.pi, rel=1e-12)
    finally:
        inst.close()


def test_a_step_ending_within_the_grid_tolerance_below_a_crossing_counts_it_for_plant_and_controller(folder3):
    """A step that ends 4e-13 s before psi = pi is on the grid point (the plant's tolerance):
    the plant counts the crossing and hands over psi on it, and the controllers' clock sees
    the crossing too (one half wingbeat, not none)."""
    from fwmav_fmu.control_law import HalfWingbeatClock
    path = fmu3("FwmavPlant", folder3)
    tc = _first_crossing_time(path)
    inst = Fmu3(path, events=True)
    try:
        inst.init()
        inst.raw("fmi3EnterStepMode")
        status, event, early, last = inst.step(0.0, tc - 4e-13)
        assert (status, event) == (OK, True)
        psi = inst.get("psi")[0]
        clock = HalfWingbeatClock()
        clock._start_clock(0.0, 0.0)
        assert clock._half(psi) == 1
    finally:
        inst.close()


# ---- a user's own FMI 3.0 controller ------------------------------------------------------

USER_CONTROLLER3 = '''
import json
import math
from pathlib import Path

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64

INPUTS = ("vx_ref", "u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean", "vz_mean", "psi")
OUTPUTS = ("f", "phi0", "alpha0", "chi_ref")


class HoldTrim3(Fmi3Slave):
    """Holds the hover trim; counts its updates (one per half wingbeat, in Event Mode)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        trim = json.loads((Path(self.resources) / "trim.json").read_text())
        self.time = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        for name in INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Float64(name, causality=Fmi3Causality.input,
                                           variability=Fmi3Variability.continuous, start=0.0))
        self.f, self.phi0, self.alpha0 = trim["f"], trim["phi0"], trim["alpha0"]
        self.chi_ref = math.radians(70.0)
        for name in OUTPUTS:
            self.register_variable(Float64(name, causality=Fmi3Causality.output,
                                           variability=Fmi3Variability.continuous))
        self.updates = 0.0
        self.register_variable(Float64("updates", causality=Fmi3Causality.output,
                                       variability=Fmi3Variability.discrete))
        self.last_half = 0

    def do_step(self, current_time, step_size):
        self.time = current_time + step_size
        return True
{update}
'''

UPDATE = '''
    def update_discrete_states(self):
        half = math.floor(self.psi / math.pi + 1e-11)
        if half > self.last_half:
            self.last_half = half
            self.updates += 1
            self.chi_ref = math.radians(70.0 - 20.0 * self.vx_ref)
'''


def _package_user_controller(tmp_path, with_events):
    from fwmav_fmu.slaves.packaging import package_script
    schedule = json.loads((ROOT / "fmus" / "design" / "gain_schedule.json").read_text())
    hover = min(schedule["points"], key=lambda p: abs(p["speed"]))
    (tmp_path / "trim.json").write_text(json.dumps(hover["trim"]))
    script = tmp_path / "HoldTrim3.py"
    script.write_text(USER_CONTROLLER3.format(update=UPDATE if with_events else ""))
    return package_script(script, tmp_path / "out", project_files=[tmp_path / "trim.json"])


def test_a_users_fmi3_controller_is_packaged_with_our_layer_and_acts_in_event_mode(tmp_path):
    """package-controller on a pythonfmu3 Fmi3Slave script: an FMI 3.0 FMU with our native
    layer, the contract's units, Event Mode (it defines update_discrete_states); flown in
    place of the controller with early return, it acts once a half wingbeat."""
    from fmpy import read_model_description
    from fwmav_cosim.contract import check_fmu
    from fwmav_cosim.master import run_scenario
    from fwmav_cosim.scenario import load_scenario, with_overrides
    fmu3("FwmavPlant")
    fmu = _package_user_controller(tmp_path, with_events=True)
    md = read_model_description(str(fmu))
    assert md.fmiVersion == "3.0" and md.coSimulation.hasEventMode
    import zipfile
    names = zipfile.ZipFile(fmu).namelist()
    assert "binaries/x86_64-linux/HoldTrim3.so" in names and not any(n.startswith("sources/") for n in names)
    assert not [p for p in check_fmu(fmu, "controller") if p.severity == "error"]
    import dataclasses
    sc = with_overrides(load_scenario("hover_disturbed", fmu={"controller": str(fmu)}, fmu_kind="python"),
                        fmi_version=3, stop_time=1.0)
    sc = dataclasses.replace(sc, outputs=["plant.psi", "controller.updates"])
    result = run_scenario(sc)
    assert result.status in ("completed", "diverged"), result.message
    half_wingbeats = math.floor(result.column("plant.psi")[-1] / math.pi)
    assert result.n_steps == half_wingbeats + 1            # one point a half wingbeat, then the stop
    # the row at crossing k is taken before its Event Mode update: k - 1 updates; at the
    # stop, every crossing's
    updates = result.column("controller.updates")
    assert np.array_equal(updates[1:-1], np.arange(half_wingbeats))
    assert updates[-1] == half_wingbeats


def test_a_users_fmi3_controller_without_event_mode_is_refused_for_event_stepping(tmp_path):
    from fmpy import read_model_description
    from fwmav_cosim.errors import ScenarioError
    from fwmav_cosim.master import prepare, run_scenario
    from fwmav_cosim.scenario import load_scenario, with_overrides
    fmu3("FwmavPlant")
    fmu = _package_user_controller(tmp_path, with_events=False)
    assert not read_model_description(str(fmu)).coSimulation.hasEventMode
    sc = with_overrides(load_scenario("hover_disturbed", fmu={"controller": str(fmu)}, fmu_kind="python"),
                        fmi_version=3, stop_time=0.2)
    with pytest.raises(ScenarioError, match="has no Event Mode"):
        prepare(sc)
    fixed = with_overrides(sc, stepping="fixed", step=1e-3)
    assert run_scenario(fixed).status == "completed"


def test_a_warning_at_an_event_goes_to_the_fmi_log(folder3):
    """The controller acting in Event Mode on a reference outside its schedule logs the
    physics' warning once, with status warning, naming the event (fwmav_fmu.diagnostics)."""
    ctl = Fmu3(fmu3("FwmavController", folder3), events=True)
    try:
        ctl.init(stop=1.0)
        ctl.raw("fmi3EnterStepMode")
        vrs = (ctypes.c_uint32 * 2)(ctl.vr["psi"], ctl.vr["vx_ref"])
        for k in range(1, 4):           # half-wingbeat crossings at t = 0.02, 0.04, 0.06 s
            assert ctl.step(0.02 * (k - 1), 0.02)[0] == OK
            assert ctl.raw("fmi3SetFloat64", vrs, 2, (c_double * 2)(k * math.pi, 2.5), 2) == OK
            assert ctl.raw("fmi3EnterEventMode") == OK
            assert ctl.raw("fmi3UpdateDiscreteStates", *[None] * 6) == OK
            assert ctl.raw("fmi3EnterStepMode") == OK
        warned = [text for status, text in ctl.log if status == 1]
        assert len(warned) == 1, ctl.log
        assert "event at t = 0.04 s: reference speed vx_ref = 2.5 m/s outside the schedule" \
            in warned[0]
    finally:
        ctl.close()
