"""The export layer seen from a Python host (fmpy, through the master's own FmuInstance):
what its value cache answers, what a failed reset leaves, what a slave's odd status becomes,
how messages are escaped, what start values read back, and that its C compiles with every
warning on. The C-host side (threads, illegal calls, reloads, odd paths) is in
tests/test_native_layer.py. The tests that take ``kind`` run on the Python FMUs (fmus/) and
on the portable ones (fmus/portable/: the same API file over the C back end); the others are
about the Python bridge.
"""
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fmu_harness import errors, open_fmu
from fwmav_fmu.slaves import native

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = ROOT / "fmus"
FMU_DIRS = {"python": FMU_DIR, "portable": FMU_DIR / "portable"}
NAMES = ("FwmavPlant", "FwmavController", "TrimController", "FixedGainController",
         "FwmavSampledLQR", "SpeedReference", "GustWind")


def test_the_library_compiles_with_every_warning_an_error(tmp_path):
    command = native.compile_command(tmp_path / "layer.so", ["-Werror"])
    run = subprocess.run(command, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


@pytest.mark.parametrize("kind", FMU_DIRS)
@pytest.mark.parametrize("name", [n for n in NAMES if n != "SpeedReference"])  # it has no Real
def test_start_values_of_the_model_description_are_the_fmus_own_to_the_last_bit(name, kind):
    """A host that applies the XML start values must run the same trajectory as one that
    leaves the defaults: each start attribute parses to exactly the value the FMU holds."""
    path = FMU_DIRS[kind] / f"{name}.fmu"
    if not path.is_file():
        pytest.skip(f"{path} not built (run build.py)")
    inst = open_fmu(path)
    try:
        starts = {v.name: float(v.start) for v in inst.md.modelVariables
                  if v.type == "Real" and v.start is not None}
        assert starts
        values = inst.call("getReal", [inst.vars[n].valueReference for n in starts])
        mismatched = {n: (s, v) for (n, s), v in zip(starts.items(), values) if s != v}
        assert not mismatched
    finally:
        inst.close()


@pytest.mark.parametrize("kind", FMU_DIRS)
def test_a_hash_in_a_message_is_doubled_as_fmi_2_0_says(kind):
    """FMI 2.0 section 2.1.5: '#' starts a value reference in a log message; the FMU's own
    text (here a bad profile echoed back) must carry '##'."""
    path = FMU_DIRS[kind] / "SpeedReference.fmu"
    if not path.is_file():
        pytest.skip(f"{path} not built (run build.py)")
    inst = open_fmu(path, start={"profile": "0:0, 1:#5"})
    try:
        with pytest.raises(Exception):
            inst.call("exitInitializationMode")
        logged = errors(inst)
        assert any("1:##5" in text for text in logged), logged
        assert not any("1:#5" in text.replace("##", "") for text in logged), logged
    finally:
        inst.close()


# ---- a probe FMU: an output computed from an input, a failing second construction --------

PROBE = '''
import os

from pythonfmu import Fmi2Causality, Fmi2Slave, Real

MADE = [0]


class Probe(Fmi2Slave):
    """y = 2 u, computed when read; the slave object after the first fails to build when
    PROBE_FAIL_AFTER_FIRST is set; terminate answers 4, which is not an FMI 2.0 status a
    slave may give."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        MADE[0] += 1
        if MADE[0] > 1 and os.environ.get("PROBE_FAIL_AFTER_FIRST"):
            raise RuntimeError("slave number %d cannot be made" % MADE[0])
        self.u = 0.0
        self.steps = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("y", causality=Fmi2Causality.output,
                                    getter=lambda: 2.0 * self.u))
        self.register_variable(Real("steps", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        self.steps += 1
        return True

    def terminate(self):
        return 4
'''


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    from fwmav_fmu.slaves.packaging import install_export_layer
    folder = tmp_path_factory.mktemp("probe")
    (folder / "Probe.py").write_text(textwrap.dedent(PROBE))
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", "Probe.py", "-d", "out"],
                   cwd=folder, check=True, capture_output=True, timeout=300)
    fmu = folder / "out" / "Probe.fmu"
    _declare_range(fmu, "u", -10.0, 10.0)
    install_export_layer(fmu)
    return fmu


def _declare_range(fmu, name, low, high):
    """Give variable ``name`` a min and max in the FMU's modelDescription (pythonfmu's Real
    takes none)."""
    import zipfile
    from xml.etree import ElementTree as ET
    with zipfile.ZipFile(fmu) as zin:
        entries = {i.filename: zin.read(i.filename) for i in zin.infolist()}
    root = ET.fromstring(entries["modelDescription.xml"])
    real = next(sv for sv in root.iter("ScalarVariable") if sv.get("name") == name).find("Real")
    real.set("min", repr(low))
    real.set("max", repr(high))
    entries["modelDescription.xml"] = ET.tostring(root, xml_declaration=True, encoding="UTF-8")
    with zipfile.ZipFile(fmu, "w") as zout:
        for entry, data in entries.items():
            zout.writestr(entry, data)


def _in_step_mode(fmu):
    inst = open_fmu(fmu)
    inst.call("exitInitializationMode")
    return inst


def test_an_output_computed_from_an_input_is_read_fresh_after_a_set(probe):
    """pythonfmu's ModelStructure does not say the output is independent of the input, so a
    get after a set (no step between) asks the slave again instead of answering the cache."""
    inst = _in_step_mode(probe)
    try:
        u, y = inst.vars["u"].valueReference, inst.vars["y"].valueReference
        inst.call("setReal", [u], [3.0])
        assert inst.call("getReal", [y, u]) == [6.0, 3.0]
        inst.do_step(0.0, 0.1)
        inst.call("setReal", [u], [-1.5])
        assert inst.call("getReal", [y]) == [-3.0]
    finally:
        inst.close()


def test_a_value_outside_the_declared_range_is_refused_naming_the_variable_and_range(probe):
    inst = _in_step_mode(probe)
    try:
        u = inst.vars["u"].valueReference
        inst.call("setReal", [u], [10.0])                  # the bound itself is allowed
        with pytest.raises(Exception, match="status 3"):
            inst.call("setReal", [u], [10.5])
        assert any("u = 10.5 is outside its range [-10, 10]" in t for t in errors(inst)), errors(inst)
        assert inst.call("getReal", [u]) == [10.0]         # the refused value was not taken
    finally:
        inst.close()


def test_values_set_before_a_step_reach_the_slave_in_that_step(probe):
    inst = _in_step_mode(probe)
    try:
        steps = inst.vars["steps"].valueReference
        for k in range(3):
            inst.do_step(0.1 * k, 0.1)
        assert inst.call("getReal", [steps]) == [3.0]
    finally:
        inst.close()


def test_a_slave_status_that_is_not_an_fmi_status_is_an_error_with_a_message(probe):
    inst = _in_step_mode(probe)
    try:
        with pytest.raises(Exception, match="status 3"):
            inst.call("terminate")
        assert any("returned 4, which is not an FMI status" in text for text in errors(inst)), \
            errors(inst)
    finally:
        inst.slave.freeInstance()
        inst.slave = None


PROBE_RESET = """if True:
    import os, sys
    sys.path.insert(0, {tests!r})
    from fmu_harness import open_fmu, errors
    inst = open_fmu({fmu!r})
    inst.call("exitInitializationMode")
    inst.do_step(0.0, 0.1)
    os.environ["PROBE_FAIL_AFTER_FIRST"] = "1"
    try:
        inst.call("reset")
        print("reset: ok")
    except Exception as exc:
        print("reset: refused")
    for what, args in (("doStep", (0.0, 0.1)), ("setupExperiment", ()),
                       ("getReal", ([inst.vars["steps"].valueReference],))):
        try:
            inst.call(what, *args)
            print(what + ": ok")
        except Exception:
            print(what + ": refused")
    print("log:", " | ".join(errors(inst)))
    inst.slave.freeInstance()
    print("freed")
"""


def test_a_failed_reset_leaves_an_instance_that_refuses_to_step(probe):
    """The old slave is not kept: stepping, setting up and reading the slave are refused,
    with a message that says what to do; freeing works."""
    run = subprocess.run([sys.executable, "-c", PROBE_RESET.format(tests=str(Path(__file__).parent),
                                                                    fmu=str(probe))],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    out = run.stdout
    assert "reset: refused" in out and "doStep: refused" in out, out
    assert "setupExperiment: refused" in out and "freed" in out, out
    assert "slave number 2 cannot be made" in out, out
    assert "fmi2DoStep: not allowed in state 'error'" in out, out


TWO_THREADS = """if True:
    import sys, threading
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path = sys.argv[1]
    md = read_model_description(path)
    folder = extract(path)
    vr = [v.valueReference for v in md.modelVariables if v.name == "psi"]
    barrier, results = threading.Barrier(2), {}
    def fly(k):
        slave = FMU2Slave(guid=md.guid, unzipDirectory=folder, instanceName=f"plant{k}",
                          modelIdentifier=md.coSimulation.modelIdentifier)
        barrier.wait()
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        for i in range(200):
            slave.doStep(i * 1e-3, 1e-3)
        results[k] = slave.getReal(vr)[0]
        slave.terminate()
        slave.freeInstance()
    threads = [threading.Thread(target=fly, args=(k,)) for k in range(2)]
    for t in threads: t.start()
    for t in threads: t.join()
    print(results[0], results[1])
"""


@pytest.mark.parametrize("kind", FMU_DIRS)
def test_two_python_threads_instantiate_and_fly_one_fmu_at_once(kind):
    """The first load of one FMU from two Python threads at once (it deadlocked 1 in 6 runs:
    a lock of ours was waited for with the GIL held). Six fresh processes."""
    path = FMU_DIRS[kind] / "FwmavPlant.fmu"
    if not path.is_file():
        pytest.skip(f"{path} not built (run build.py)")
    for _ in range(6):
        run = subprocess.run([sys.executable, "-c", TWO_THREADS, str(path)],
                             capture_output=True, text=True, timeout=120)   # a run takes ~2 s
        assert run.returncode == 0, run.stderr[-3000:]
        first, second = map(float, run.stdout.split())
        assert first == second and first > 0.2 * 24 * 2 * 3.14     # both flew 0.2 s alike


REENTRY = """if True:
    import signal, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    def make(path, name):
        md = read_model_description(path)
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), instanceName=name,
                        modelIdentifier=md.coSimulation.modelIdentifier)
        fmu.instantiate(); fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode(); fmu.exitInitializationMode()
        return fmu

    plant, reference = make(sys.argv[1], "plant"), make(sys.argv[2], "reference")
    calls = 0

    def handler(signum, frame):      # runs inside the plant's Python, on the stepping thread
        global calls
        state = reference.getFMUstate()
        reference.freeFMUstate(state)
        calls += 1

    signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, 0.0003, 0.0003)
    t = 0.0
    for k in range(3000):
        plant.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
        t += 1e-3
    signal.setitimer(signal.ITIMER_REAL, 0)
    print(calls)
"""


def test_a_signal_handler_may_call_another_fmu_from_inside_a_call():
    """A Python host's signal handler (or finaliser, or logger) runs inside the slave's Python
    on the thread that is in the layer's entry queue, and calls another FMU through ctypes:
    that thread enters again, it must not wait for itself (it hung on the first step)."""
    run = subprocess.run([sys.executable, "-c", REENTRY, str(FMU_DIR / "FwmavPlant.fmu"),
                          str(FMU_DIR / "SpeedReference.fmu")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-3000:]
    assert int(run.stdout.split()[-1]) > 10, run.stdout    # the handler did run, many times


def test_fmu_states_the_host_did_not_free_go_with_the_instance():
    import gc
    inst = open_fmu(FMU_DIR / "SpeedReference.fmu")
    inst.call("exitInitializationMode")
    for _ in range(3):
        inst.call("getFMUstate")                    # never freed by the host
    gc.collect()
    alive = sum(type(o).__name__ == "_State" for o in gc.get_objects())
    assert alive >= 3
    inst.slave.freeInstance()
    inst.slave = None
    gc.collect()
    assert sum(type(o).__name__ == "_State" for o in gc.get_objects()) == alive - 3


# ---- what the layer does for the fwmav slaves: a reset restarts the slave in place, the
# outputs are checked on the values read after the step -----------------------------------

NON_FINITE_AFTER = '''

_advance = {name}.advance


def _advance_then_break(self, t, h):
    _advance(self, t, h)
    if t >= 0.05:
        self.vx_ref = float("inf")


{name}.advance = _advance_then_break
'''


def _with_script_tail(fmu, out, tail):
    """A copy of ``fmu`` at ``out`` whose slave script ends with ``tail``."""
    import zipfile
    name = fmu.stem
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == f"resources/{name}.py":
                data += tail.format(name=name).encode()
            zout.writestr(info, data)
    return out


@pytest.mark.parametrize("version", (2, 3))
def test_a_non_finite_output_after_a_step_is_an_error_naming_it(version, tmp_path):
    """The layer checks the outputs on the values it reads after the step (the slave's own
    check only when their sum is not finite): a reference whose vx_ref becomes inf at
    t = 0.05 s steps until then, and that step is fmiXError with the slave's message."""
    fmu = (FMU_DIR if version == 2 else FMU_DIR / "fmi3") / "SpeedReference.fmu"
    broken = _with_script_tail(fmu, tmp_path / "SpeedReference.fmu", NON_FINITE_AFTER)
    inst = open_fmu(broken)
    try:
        inst.call("exitInitializationMode")
        for k in range(5):
            inst.do_step(0.01 * k, 0.01)
        with pytest.raises(Exception, match="status 3"):
            inst.do_step(0.05, 0.01)
        said = [t for t in errors(inst) if "output vx_ref = inf is not finite" in t]
        assert len(said) == 1, errors(inst)                 # once: the layer's, not twice
    finally:
        inst.close()


@pytest.mark.parametrize("version", (2, 3))
@pytest.mark.parametrize("kind", ("python", "portable"))
def test_after_a_refused_step_the_outputs_read_as_the_model_has_them(kind, version):
    """A step refused for a non-finite output: fmiXGetReal then answers the value the log
    line names, in both kinds (the error state allows it, for debugging). The Python FMU
    answered the value before the step, the portable one the step's."""
    folder = FMU_DIR if kind == "python" else FMU_DIR / "portable"
    fmu = (folder if version == 2 else folder / "fmi3") / "SpeedReference.fmu"
    inst = open_fmu(fmu, start={"profile": "0:1e308, 1:-1e308"})
    try:
        inst.call("exitInitializationMode")
        assert inst.get("vx_ref") == 1e308
        with pytest.raises(Exception, match="status 3"):
            inst.do_step(0.0, 0.25)          # 1e308 - 0.25 * 2e308 overflows to -inf
        assert any("output vx_ref = -inf is not finite" in t for t in errors(inst)), errors(inst)
        assert inst.get("vx_ref") == -math.inf
    finally:
        inst.close()


@pytest.mark.parametrize("version", (2, 3))
@pytest.mark.parametrize("name", ("FwmavPlant", "FwmavController", "SpeedReference",
                                  "GustWind"))
def test_a_restarted_slave_equals_a_new_one(name, version):
    """fmi2Reset restarts a fwmav slave in place (SlaveCore.restart) instead of making it
    again: after a flight, its attributes equal those of a slave just made with the same
    arguments (all but the guid), and no container of the flight is one of the restarted
    slave's; the registry is its own, bound to it."""
    import json
    import tempfile
    import zipfile
    from fwmav_fmu.slaves import adapters, base, fmi3_base
    laws = {"FwmavController": adapters.ScheduledLaw}
    adapter = {"FwmavPlant": adapters.PlantAdapter, "SpeedReference": adapters.ReferenceAdapter,
               "GustWind": adapters.GustAdapter}.get(name, adapters.ControllerAdapter)
    family = base.ThinSlave if version == 2 else fmi3_base.ThinSlave3
    bases = ((laws[name],) if name in laws else ()) + (adapter, family)
    cls = type(name, bases, {})
    fmu = (FMU_DIR if version == 2 else FMU_DIR / "fmi3") / f"{name}.fmu"
    with tempfile.TemporaryDirectory() as tmp, zipfile.ZipFile(fmu) as z:
        z.extractall(tmp)
        resources = str(Path(tmp) / "resources")
        kwargs = dict(instance_name="x", resources=resources)
        slave = cls(**kwargs)
        made = slave.as_made()
        slave.setup_experiment(0.0)
        slave.enter_initialization_mode()
        slave.exit_initialization_mode()
        for k in range(30):
            assert slave.do_step(0.01 * k, 0.01) is not False
        flown = dict(slave.__dict__)
        slave.restart(made)
        fresh = cls(**kwargs)
        a, b = dict(slave.__dict__), dict(fresh.__dict__)
        assert a.keys() == b.keys()
        for key in a:
            if key in ("guid", "vars"):
                continue
            assert type(a[key]) is type(b[key]), key
            if key == "_output_values":
                continue            # an attrgetter: equal by what it reads
            assert json.dumps(a[key], default=str) == json.dumps(b[key], default=str), key
        assert [v.name for v in a["vars"].values()] == [v.name for v in b["vars"].values()]
        assert all(v.getter() == getattr(slave, v.name) for v in a["vars"].values()
                   if v.getter is not None)
        for key, value in flown.items():
            if isinstance(value, (list, dict, set)) and key != "vars":
                assert slave.__dict__.get(key) is not value, key
        # and it flies as the new one does
        for s in (slave, fresh):
            s.setup_experiment(0.0)
            s.enter_initialization_mode()
            s.exit_initialization_mode()
            for k in range(30):
                s.do_step(0.01 * k, 0.01)
        outputs = [n for n, c, *_ in slave._table if c == "output"]
        assert [getattr(slave, n) for n in outputs] == [getattr(fresh, n) for n in outputs]


def test_a_slave_with_its_own_output_check_keeps_it_in_its_step():
    """The layer takes over the outputs' check only from a class whose check is SlaveCore's:
    a class with a check of its own (say a range) keeps running it in do_step."""
    from fwmav_fmu.slaves import adapters, base

    class OwnCheck(adapters.ReferenceAdapter, base.ThinSlave):
        def check_outputs(self):
            super().check_outputs()

    class Plain(adapters.ReferenceAdapter, base.ThinSlave):
        pass
    assert Plain.outputs_check_can_move() is True
    assert OwnCheck.outputs_check_can_move() is False
    assert Plain.restarts_in_place() is True
