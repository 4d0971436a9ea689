"""Faults and bad input: property-based inputs and parameters to every FMU (an FMU steps
with finite outputs or answers fmi2Error with a message naming a variable, never crashes),
random scenario files (ScenarioError or success, nothing else), warnings through the FMI
logger, an FMU failing mid-run, 200 instantiate/free cycles without growth, and the same
scenario twice giving bit-identical results."""
import gc
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fmu_harness import FmuCallError, errors, open_fmu, real_outputs, warnings

from fwmav_cosim.errors import ScenarioError
from fwmav_cosim.master import run_scenario
from fwmav_cosim.scenario import load_scenario, with_overrides

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = ROOT / "fmus"
REAL = ("FwmavPlant", "FwmavController", "SpeedReference", "GustWind")
pytestmark = pytest.mark.skipif(not all((FMU_DIR / f"{n}.fmu").is_file() for n in REAL),
                                reason="real FMUs (with GustWind) not built: run build.py")

SETTINGS = settings(max_examples=30, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])

NASTY = st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, -1e3, 1e3, 5e-324])
VALUES = st.one_of(NASTY, st.floats(min_value=-50.0, max_value=50.0, allow_nan=False))


def _open(name, instance_name=None):
    """An instance of ``fmus/<name>.fmu`` in initialization mode (the one test harness)."""
    return open_fmu(FMU_DIR / f"{name}.fmu", instance_name)


def _names_a_variable(messages, fmu):
    text = "\n".join(messages)
    return any(re.search(rf"(^|[\s'(,]){re.escape(n)}'? = ", text) for n in fmu.vars)


def _check_step(fmu, t=0.0, h=0.02):
    """Step once: OK with finite outputs, or fmi2Error with a message naming a variable."""
    fmu.log.clear()                  # this step's messages only
    try:
        fmu.do_step(t, h)
    except FmuCallError:
        new = errors(fmu)
        assert new and _names_a_variable(new, fmu), list(fmu.log)
        return False
    out = real_outputs(fmu)
    assert all(math.isfinite(v) for v in out.values()), out
    return True


def _set_finite(fmu, name, value):
    """fmi2SetReal: True if taken; NaN and infinities are refused at the set (issue 26,
    item 4), with fmi2Error naming the variable, and nothing else is."""
    try:
        fmu.set(name, value)
        return True
    except FmuCallError:
        assert not math.isfinite(value), (name, value, list(fmu.log))
        assert any(re.search(rf"\b{name} = \S+: must be a finite number", m)
                   for m in errors(fmu)), list(fmu.log)
        return False


# ---- inputs: one instance per FMU, restored from a saved state before each example -------

@pytest.fixture(scope="module")
def running():
    """Plant and controller, initialised and stepped once, with their saved states."""
    plant, ctl = _open("FwmavPlant", "plant"), _open("FwmavController", "ctl")
    for f in (plant, ctl):
        f.call("exitInitializationMode")
        f.do_step(0.0, 0.01)
    saved = {"plant": (plant, plant.call("getFMUstate")), "ctl": (ctl, ctl.call("getFMUstate"))}
    yield saved
    for f, state in saved.values():
        f.call("freeFMUstate", state)
        f.close()


PLANT_INPUTS = ("f", "phi0", "alpha0", "wind_x", "wind_z")
CONTROLLER_INPUTS = ("vx_ref", "u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean", "vz_mean",
                     "psi")


@SETTINGS
@given(data=st.data())
def test_plant_inputs_never_crash(running, data):
    plant, state = running["plant"]
    plant.call("setFMUstate", state)       # allowed after fmi2Error (FMI 2.0 state machine)
    chosen = data.draw(st.dictionaries(st.sampled_from(PLANT_INPUTS), VALUES, min_size=1))
    taken = [_set_finite(plant, name, value) for name, value in chosen.items()]
    ok = all(taken) and _check_step(plant, 0.01, 0.02)
    bad = {n: v for n, v in chosen.items() if not math.isfinite(v) or (n == "f" and v <= 0)}
    if bad:
        assert not ok, chosen                        # NaN, inf or f <= 0: always refused
        assert any(re.search(rf"\b{n} = ", m) for n in bad for m in errors(plant))


@SETTINGS
@given(data=st.data())
def test_controller_inputs_never_crash(running, data):
    ctl, state = running["ctl"]
    ctl.call("setFMUstate", state)
    chosen = data.draw(st.dictionaries(st.sampled_from(CONTROLLER_INPUTS), VALUES, min_size=1))
    taken = [_set_finite(ctl, name, value) for name, value in chosen.items()]
    ok = all(taken) and _check_step(ctl, 0.01, 0.02)
    bad = [n for n, v in chosen.items() if not math.isfinite(v)]
    if bad:
        assert not ok
        assert any(re.search(rf"\b{n} = ", m) for n in bad for m in errors(ctl))


# ---- parameters: a fresh instance per example, freed after a failed initialisation too --

PLANT_PARAMETERS = ("mass", "Iyy", "x_hinge", "z_hinge", "aero_scale", "phi_amp", "alpha_amp",
                    "C_alpha", "u_start", "w_start", "q_start", "chi_start", "psi_start", "f")


def _initialise(fmu):
    """exitInitializationMode: True if OK; else the error must name a variable."""
    try:
        fmu.call("exitInitializationMode")
        return True
    except FmuCallError:
        assert errors(fmu) and _names_a_variable(errors(fmu), fmu), list(fmu.log)
        return False


def _set_in_range(fmu, name, value):
    """fmi2Set*: True if taken; False if refused, which it must be only for a value outside
    the modelDescription's min and max (issue 18) or not finite (issue 26), with fmi2Error
    naming the variable."""
    try:
        fmu.set(name, value)
        return True
    except FmuCallError:
        if not math.isfinite(value):
            return _set_finite(fmu, name, value)
        var = fmu.vars[name]
        low = float(var.min) if var.min is not None else -math.inf
        high = float(var.max) if var.max is not None else math.inf
        assert not low <= value <= high, (name, value, list(fmu.log))
        assert any(re.search(rf"\b{name} = .* is outside its range", m) for m in errors(fmu))
        return False


@settings(SETTINGS, max_examples=20)
@given(chosen=st.dictionaries(st.sampled_from(PLANT_PARAMETERS), VALUES, min_size=1, max_size=3),
       steps=st.sampled_from([100, 0, -2, 3, 2]))
def test_plant_parameters_never_crash(chosen, steps):
    plant = _open("FwmavPlant", "plant")
    try:
        if not all(_set_in_range(plant, n, v) for n, v in {**chosen,
                                                            "steps_per_beat": steps}.items()):
            return                      # refused at the set, naming it: the instance is done
        if _initialise(plant):
            _check_step(plant, 0.0, 0.01)
        else:
            # refused only for a value that breaks a rule: finite, > 0 (lenient: not every
            # parameter must be), phi_amp in (0, pi/2) rad, steps_per_beat even and >= 2
            assert any(not math.isfinite(v) or v <= 0 for v in chosen.values()) or \
                not 0 < chosen.get("phi_amp", 1.0) < math.pi / 2 or \
                steps != 100 and (steps < 2 or steps % 2), (chosen, steps, list(plant.log))
    finally:
        plant.close()


def test_smallest_phi_amp_is_refused_naming_it():
    plant = _open("FwmavPlant", "plant")
    try:
        # below the modelDescription's min: refused at the set (issue 18), naming phi_amp
        assert not _set_in_range(plant, "phi_amp", 5e-324)
    finally:
        plant.close()


@settings(SETTINGS, max_examples=20)
@given(shape=st.sampled_from(["none", "step", "one_minus_cosine", "", "Step", "gust"]),
       chosen=st.dictionaries(st.sampled_from(["amplitude_x", "amplitude_z", "start_time",
                                               "duration"]), VALUES, max_size=4))
def test_wind_parameters_never_crash(shape, chosen):
    wind = _open("GustWind", "wind")
    try:
        wind.set("shape", shape)
        if not all([_set_finite(wind, name, value) for name, value in chosen.items()]):
            return                      # NaN or inf: refused at the set, naming it
        if _initialise(wind):
            assert shape in ("none", "step", "one_minus_cosine")
            for k in range(3):
                assert _check_step(wind, 0.5 * k, 0.5)
        elif all(math.isfinite(v) for v in chosen.values()):
            assert any(("shape = " in m and "must be one of" in m) or "duration = " in m
                       for m in errors(wind)), list(wind.log)
        else:
            assert any("must be a finite number" in m for m in errors(wind)), list(wind.log)
    finally:
        wind.close()


@settings(SETTINGS, max_examples=20)
@given(profile=st.one_of(st.text(max_size=30),
                         st.lists(st.tuples(VALUES, VALUES), max_size=4).map(
                             lambda pts: ", ".join(f"{t!r}:{v!r}" for t, v in pts))))
def test_reference_profile_never_crashes(profile):
    ref = _open("SpeedReference", "ref")
    try:
        ref.set("profile", profile)
        if _initialise(ref):
            assert _check_step(ref, 0.0, 0.5)
        else:
            assert any("profile = " in m for m in errors(ref)), list(ref.log)
    finally:
        ref.close()


def test_controller_warns_through_the_fmi_logger_outside_the_schedule():
    ctl = _open("FwmavController", "ctl")
    ctl.set("vx_ref", 2.5)
    ctl.call("exitInitializationMode")
    for k in range(3):
        ctl.do_step(0.01 * k, 0.01)
    warned = warnings(ctl)                                # fmi2Warning
    assert len(warned) == 1, list(ctl.log)                # once, not every step
    assert "vx_ref = 2.5 m/s outside the schedule [0, 1] m/s" in warned[0]
    ctl.close()


def test_fmus_stepping_on_threads_keep_their_warnings_and_the_hosts_apart():
    """Three controllers outside their schedule step on three Python threads while the
    host's own thread warns in a loop (the GIL switched every microsecond). Each instance
    logs its one warning, the host sees every warning it issued, and none of the host's
    reaches an FMU's log. (The slaves used ``warnings.catch_warnings`` per step, which is
    process-wide: host warnings issued during a step on another thread were taken for the
    FMU's, about a fifth of them in this test.)"""
    import sys
    import threading
    import warnings as py_warnings
    filters, show = list(py_warnings.filters), py_warnings.showwarning
    controllers = [_open("FwmavController", f"ctl{k}_") for k in range(3)]
    for k, ctl in enumerate(controllers):
        ctl.set("vx_ref", 2.5 + k)
        ctl.call("exitInitializationMode")
    barrier, failures, steps = threading.Barrier(len(controllers) + 1), [], {}

    def fly(ctl):
        try:
            barrier.wait()
            for i in range(1000):
                ctl.do_step(0.002 * i, 0.002)       # raises FmuCallError if not fmi2OK
            steps[ctl.spec.role] = i + 1
        except Exception as exc:                    # noqa: BLE001 (reported below)
            failures.append(exc)
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=fly, args=(c,)) for c in controllers]
        for th in threads:
            th.start()
        with py_warnings.catch_warnings(record=True) as host:
            py_warnings.simplefilter("always")
            barrier.wait()
            issued = 0
            while any(th.is_alive() for th in threads):
                py_warnings.warn(f"the host's warning {issued}")
                issued += 1
            for th in threads:
                th.join(120)
    finally:
        sys.setswitchinterval(interval)
    try:
        assert failures == [] and sorted(steps.values()) == [1000] * 3
        assert issued > 0 and len(host) == issued
        for k, ctl in enumerate(controllers):
            warned = warnings(ctl)
            assert len(warned) == 1, warned[:3]
            assert f"vx_ref = {2.5 + k:g} m/s outside the schedule" in warned[0]
        assert py_warnings.filters == filters and py_warnings.showwarning is show
    finally:
        for ctl in controllers:
            ctl.close()


def test_plant_warns_once_when_J_leaves_the_table():
    plant = _open("FwmavPlant", "plant")
    plant.call("exitInitializationMode")
    plant.set("wind_x", -8.0)                             # |vx - wind_x| / tip speed > 1
    for k in range(3):
        plant.do_step(0.01 * k, 0.01)
    warned = warnings(plant)
    assert len(warned) == 1 and "advance ratio J = " in warned[0], list(plant.log)
    assert "outside the coefficient table's range [0, 1]" in warned[0]
    plant.close()


# ---- the orchestrator: an FMU failing mid-run, determinism ---------------------------------

def test_plant_failing_mid_run_is_reported_with_partial_results(tmp_path):
    from fwmav_cosim.cli import main
    text = (ROOT / "fwmav_cosim" / "scenarios" / "gust_step_hover.toml").read_text()
    text = text.replace("amplitude_x = 0.3", "amplitude_x = nan").replace(
        "stop_time = 10.0", "stop_time = 2.0")
    (tmp_path / "nan_gust.toml").write_text(text.replace('name = "gust_step_hover"',
                                                         'name = "nan_gust"'))
    # a NaN amplitude is refused before anything runs (exit 2; the FMUs refuse it at the
    # set too); a step gust of negative duration by the wind FMU at initialisation
    code = main(["run", str(tmp_path / "nan_gust.toml"), "--fmu-dir", str(FMU_DIR), "--out",
                 str(tmp_path), "--quiet", "--no-plots"])
    assert code == 2 and not (tmp_path / "nan_gust").exists()
    (tmp_path / "bad_gust.toml").write_text(text.replace("amplitude_x = nan", "amplitude_x = 0.3")
                                            .replace("duration = 0.0", "duration = -1.0")
                                            .replace('name = "gust_step_hover"',
                                                     'name = "bad_gust"'))
    code = main(["run", str(tmp_path / "bad_gust.toml"), "--fmu-dir", str(FMU_DIR), "--out",
                 str(tmp_path), "--quiet", "--no-plots"])
    s = json.loads((tmp_path / "bad_gust" / "summary.json").read_text())
    assert code == 1 and s["status"] == "failed" and s["failed_fmu"]["role"] == "wind"
    assert s["failed_fmu"]["time"] == 0.0
    # a huge headwind from t = 1 s makes the plant's state non-finite: the plant fails
    text = text.replace("amplitude_x = nan", "amplitude_x = -1e6").replace(
        "start_time = 3.0", "start_time = 1.0").replace("[bounds]", "[bounds.off]")
    text = text.replace("[bounds.off]\nmax_speed = 5.0\nmax_chi_error_deg = 90.0\n", "")
    (tmp_path / "huge_gust.toml").write_text(text.replace('name = "gust_step_hover"',
                                                          'name = "huge_gust"'))
    code = main(["run", str(tmp_path / "huge_gust.toml"), "--fmu-dir", str(FMU_DIR), "--out",
                 str(tmp_path), "--quiet", "--no-plots"])
    s = json.loads((tmp_path / "huge_gust" / "summary.json").read_text())
    assert code == 1 and s["status"] == "failed", s["message"]
    assert s["failed_fmu"]["role"] == "plant" and 1.0 <= s["failed_fmu"]["time"] < 1.1
    assert "non-finite" in s["failed_fmu"]["detail"]
    data = np.loadtxt(tmp_path / "huge_gust" / "results.csv", delimiter=",", skiprows=1)
    assert data[-1, 0] == pytest.approx(s["failed_fmu"]["time"]) and data[-1, 0] > 1.0


def test_same_scenario_twice_is_bit_identical():
    sc = with_overrides(load_scenario("gust_cosine_hover", fmu_dir=FMU_DIR, fmu_kind="python"), stop_time=4.5)
    a, b = run_scenario(sc), run_scenario(sc)
    assert a.status == b.status == "completed"
    assert a.columns == b.columns
    assert np.array_equal(a.time, b.time) and np.array_equal(a.data, b.data)
    assert np.ptp(a.column("plant.vx_mean")) > 0.01          # the gust did act


# ---- 200 instantiate/free cycles -----------------------------------------------------------

def _rss_bytes():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096


def test_200_instantiate_free_cycles_do_not_grow():
    """The master's instance lifecycle (load, instantiate with logging, initialise, step,
    terminate, free and unload), 200 times under one instance name, as Monte Carlo runs do:
    the process's memory, its gc-tracked Python objects (after a full collection) and its
    modules do not grow with the cycles (what would make later cycles slower, without a
    clock in the test; 0 objects measured over the last 150 cycles, and one list kept per
    cycle fails it)."""
    rss, held = [], {}
    for cycle in range(200):
        plant = open_fmu(FMU_DIR / "FwmavPlant.fmu", "cycle", unique=False)
        plant.call("exitInitializationMode")
        plant.do_step(0.0, 0.01)
        plant.close()
        rss.append(_rss_bytes())
        if cycle in (49, 199):
            gc.collect()
            held[cycle] = (len(gc.get_objects()), len(sys.modules))
    growth = np.median(rss[-50:]) - np.median(rss[:50])
    assert growth < 20e6, f"RSS grew by {growth / 1e6:.1f} MB over 150 cycles"
    (objects_before, modules_before), (objects_after, modules_after) = held[49], held[199]
    assert objects_after - objects_before < 150, \
        f"{objects_after - objects_before} more Python objects after 150 more cycles"
    assert modules_after == modules_before, (modules_before, modules_after)


# ---- random scenario files ---------------------------------------------------------------

def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v).replace("inf", "inf") if not (isinstance(v, float) and math.isnan(v)) \
            else "nan"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def _toml(doc):
    lines = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in doc.items()]
    return "\n".join(lines) + "\n"


KEYS = st.sampled_from(["name", "description", "start_time", "stop_time", "step", "algorithm",
                        "stepping", "event_margin", "event_slack", "default_connections",
                        "fmus", "outputs", "connections", "bounds", "disturbance",
                        "montecarlo", "plant", "controller", "reference", "wind", "path",
                        "start", "perturb", "variables", "from", "to", "max_speed",
                        "max_chi_error_deg", "wind_role", "vx_tolerance", "end_time"]) | \
    st.text(min_size=1, max_size=8)
SCALARS = st.one_of(st.booleans(), st.integers(-2**63, 2**63 - 1),
                    st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from(["gauss-seidel", "jacobi", "events", "fixed", "plant.vx",
                                     "wind.wind_x", "plant.wind_x", "../../fmus/FwmavPlant.fmu",
                                     "plant", ""]),
                    st.text(max_size=12))
TREES = st.recursive(SCALARS, lambda kids: st.lists(kids, max_size=3) |
                     st.dictionaries(KEYS, kids, max_size=4), max_leaves=12)


def _valid_doc():
    return {"stop_time": 1.0, "step": 0.01, "fmus": {
        "plant": {"path": "../../fmus/FwmavPlant.fmu"},
        "controller": {"path": "../../fmus/FwmavController.fmu"},
        "wind": {"path": "../../fmus/GustWind.fmu", "start": {"shape": "step"}}},
        "connections": [{"from": "wind.wind_x", "to": "plant.wind_x"}]}


@st.composite
def scenario_docs(draw):
    doc = _valid_doc()
    for _ in range(draw(st.integers(1, 4))):
        # walk into the document and replace, add or delete something
        node = doc
        while isinstance(node, dict) and node and draw(st.booleans()):
            key = draw(st.sampled_from(sorted(node)))
            if isinstance(node[key], (dict, list)) and node[key]:
                node = node[key] if isinstance(node[key], dict) else node[key][0]
            else:
                break
        if isinstance(node, dict):
            action = draw(st.sampled_from(["set", "set", "delete"]))
            if action == "delete" and node:
                del node[draw(st.sampled_from(sorted(node)))]
            else:
                node[draw(KEYS)] = draw(TREES)
    return doc


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(doc=st.one_of(scenario_docs(), st.dictionaries(KEYS, TREES, max_size=6)),
       garbage=st.sampled_from(["", "", "", "[[", "x = ", "= 1", "\x00"]))
def test_random_scenario_files_load_or_raise_scenario_error(tmp_path, doc, garbage):
    # inside the scenario folder so the relative FMU paths resolve
    path = tmp_path / "random.toml"
    text = _toml(doc) + garbage
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        sc = load_scenario(path, fmu_dir=FMU_DIR, fmu_kind="python")
    except ScenarioError as exc:
        assert str(exc).startswith("random.toml: ") or "not found" in str(exc), str(exc)
        return
    assert sc.stop_time > sc.start_time and sc.step > 0
