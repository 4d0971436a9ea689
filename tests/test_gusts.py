"""Gusts: the physics-free profiles, the GustWind FMU (validate, units, values), the gust
scenarios through the orchestrator, and the disturbance figures on known signals."""
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fwmav_fmu.gusts import Gust, GustError
from fwmav_cosim.metrics import disturbance_metrics, gust_window, recovery_time

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = ROOT / "fmus"
REAL = ("FwmavPlant", "FwmavController", "SpeedReference", "GustWind")
needs_fmus = pytest.mark.skipif(not all((FMU_DIR / f"{n}.fmu").is_file() for n in REAL),
                                reason="real FMUs (with GustWind) not built: run build.py")


def test_step_and_one_minus_cosine_values():
    step = Gust("step", 0.3, -0.1, 2.0, 0.0)
    assert step.wind(1.999) == (0.0, 0.0)
    assert step.wind(2.0) == (0.3, -0.1) and step.wind(1e3) == (0.3, -0.1)
    assert step.end_time == math.inf
    pulse = Gust("step", 0.3, 0.0, 2.0, 1.0)
    assert pulse.wind(2.5)[0] == 0.3 and pulse.wind(3.0)[0] == 0.0
    cos = Gust("one_minus_cosine", 0.5, 0.2, 1.0, 2.0)
    assert cos.wind(1.0) == (0.0, 0.0)
    np.testing.assert_allclose(cos.wind(2.0), (0.5, 0.2), rtol=1e-15)       # peak mid-gust
    np.testing.assert_allclose(cos.wind(1.5), (0.25, 0.1), rtol=1e-12)
    np.testing.assert_allclose(cos.wind(3.0), (0.0, 0.0), atol=1e-16)
    assert cos.wind(3.0001) == (0.0, 0.0)
    assert Gust("none", 1.0, 1.0, 0.0, 1.0).wind(0.5) == (0.0, 0.0)


@pytest.mark.parametrize("kwargs,message", [
    (dict(shape="ramp"), "shape = 'ramp': must be one of 'none', 'step', 'one_minus_cosine'"),
    (dict(shape="step", amplitude_x=math.nan), "amplitude_x = nan: must be a finite number"),
    (dict(shape="step", duration=-1.0), "duration = -1.0 s: for a 'step' gust it must be >= 0"),
    (dict(shape="one_minus_cosine", duration=0.0), "must be > 0 (the full gust length)"),
    (dict(shape="step", start_time=math.inf), "start_time = inf"),
])
def test_bad_gust_parameters_are_named(kwargs, message):
    with pytest.raises(GustError) as info:
        Gust(**kwargs)
    assert message in str(info.value)


@pytest.fixture(scope="module")
def wind_fmu(tmp_path_factory):
    """GustWind built from this tree (subprocess: see tests/test_fmus.py's fmu_dir)."""
    out = tmp_path_factory.mktemp("wind")
    subprocess.run([sys.executable, "-c", "import sys; from fwmav_fmu.slaves.packaging import "
                    "build_wind_fmu; build_wind_fmu(sys.argv[1])", str(out)],
                   check=True, cwd=ROOT, capture_output=True)
    return out / "GustWind.fmu"


def test_wind_fmu_validates_with_units_and_descriptions(wind_fmu):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    from fwmav_fmu.slaves.interface import WIND
    assert validate_fmu(str(wind_fmu)) == []
    md = read_model_description(str(wind_fmu))
    variables = {v.name: v for v in md.modelVariables}
    for name, causality, unit, _ in WIND:
        assert variables[name].causality == causality and variables[name].unit == unit
        assert variables[name].description
    assert variables["shape"].type == "String" and variables["shape"].start == "none"
    assert sorted(u.variable.name for u in md.outputs) == ["wind_x", "wind_z"]


def test_wind_fmu_outputs_the_gust_at_the_step_end(wind_fmu):
    from fmpy import simulate_fmu
    r = simulate_fmu(str(wind_fmu), start_values=dict(shape="one_minus_cosine", amplitude_x=0.4,
                     amplitude_z=-0.2, start_time=1.0, duration=1.0), stop_time=3.0,
                     output_interval=0.125)
    g = Gust("one_minus_cosine", 0.4, -0.2, 1.0, 1.0)
    np.testing.assert_allclose(r["wind_x"], [g.wind(t)[0] for t in r["time"]], atol=1e-15)
    np.testing.assert_allclose(r["wind_z"], [g.wind(t)[1] for t in r["time"]], atol=1e-15)


def test_wind_fmu_rejects_a_bad_shape_with_its_name(wind_fmu):
    from fmpy import simulate_fmu
    messages = []
    with pytest.raises(Exception):
        simulate_fmu(str(wind_fmu), start_values=dict(shape="gusty"), stop_time=1.0,
                     logger=lambda *a: messages.append(a[-1].decode()), debug_logging=True)
    assert any("shape = 'gusty': must be one of" in m for m in messages), messages


# ---- disturbance figures on synthetic signals -------------------------------------------

class _FakeResult:
    def __init__(self, t, vx, wind, status="completed", disturbance=None):
        from fwmav_cosim.scenario import Bounds, Connection, FmuSpec, Scenario
        fmus = {r: FmuSpec(r, Path(f"{r}.fmu")) for r in ("plant", "controller", "wind")}
        self.scenario = Scenario(name="fake", source=None, start_time=0.0, stop_time=t[-1],
                                 step=0.01, algorithm="gauss-seidel", stepping="fixed",
                                 fmus=fmus, connections=[Connection("wind", "wind_x",
                                                                    "plant", "wind_x")],
                                 outputs=None, bounds=Bounds(), disturbance=disturbance)
        self.time = t
        zero = np.zeros_like(t)
        self.cols = {"plant.vx_mean": vx, "plant.vz_mean": zero, "plant.chi_mean":
                     np.full_like(t, math.radians(70)), "controller.vx_ref": zero,
                     "controller.chi_ref": np.full_like(t, math.radians(70)),
                     "wind.wind_x": wind}
        self.status = status
        self.end_time = t[-1]

    def column(self, name):
        return self.cols.get(name)


def test_peak_and_recovery_of_a_known_response():
    t = np.linspace(0, 10, 1001)
    wind = np.where((t >= 2.0) & (t < 4.0), 0.3, 0.0)
    # a response 0.2 exp(-(t-2)) after the start, -0.1 exp(-(t-4)/0.5) after the end
    vx = np.where(t >= 2, 0.2 * np.exp(-(t - 2)), 0) + np.where(t >= 4, -0.1 * np.exp(-(t - 4) / 0.5), 0)
    res = _FakeResult(t, vx, wind)
    start, end, _ = gust_window(res)
    assert start == pytest.approx(2.0) and end == pytest.approx(4.0)
    d = disturbance_metrics(res, tolerance=0.02)
    assert d["peak_vx_error"] == pytest.approx(0.2) and d["peak_vx_error_time"] == pytest.approx(2.0)
    # 0.2 exp(-tau) = 0.02 at tau = ln 10 = 2.303 s (within the 2 s gust? no: not recovered)
    assert d["recovery_time_after_start"] is None
    # after the end: 0.2 e^-2 e^-s - 0.1 e^(-2 s) crosses -0.02 ... computed directly
    tt = t[t >= 4.0]
    e = 0.2 * np.exp(-(tt - 2)) - 0.1 * np.exp(-(tt - 4) / 0.5)
    last_bad = tt[np.abs(e) > 0.02][-1]
    assert d["recovery_time_after_end"] == pytest.approx(last_bad - 4.0 + 0.01, abs=1e-9)
    assert d["peak_vz"] == 0.0
    # a lasting step: recovery after the start
    res = _FakeResult(t, np.where(t >= 2, 0.2 * np.exp(-(t - 2)), 0), np.where(t >= 2, 0.3, 0))
    d = disturbance_metrics(res, tolerance=0.02)
    assert d["gust_end"] is None and d["recovery_time_after_end"] is None
    assert d["recovery_time_after_start"] == pytest.approx(math.log(10), abs=0.011)


def test_recovery_time_edge_cases():
    t = np.arange(10.0)
    assert recovery_time(t, np.zeros(10), 0.1, 2, 9, True) == 0.0
    e = np.zeros(10)
    e[-1] = 1
    assert recovery_time(t, e, 0.1, 2, 9, True) is None        # still outside at the end
    e = np.zeros(10)
    e[4] = 1
    assert recovery_time(t, e, 0.1, 2, 9, True) == 3.0


def test_disturbance_table_timing_wins():
    t = np.linspace(0, 5, 501)
    res = _FakeResult(t, np.zeros_like(t), np.zeros_like(t),
                      disturbance=dict(wind_role=None, start_time=1.0, end_time=2.0,
                                       vx_tolerance=0.05))
    d = disturbance_metrics(res)
    assert (d["gust_start"], d["gust_end"], d["vx_tolerance"]) == (1.0, 2.0, 0.05)
    assert d["recovery_time_after_start"] == 0.0 and d["recovery_time_after_end"] == 0.0


# ---- the gust scenarios on the real FMUs -------------------------------------------------

@needs_fmus
def test_gust_scenario_reports_peak_and_recovery(tmp_path):
    import json
    from fwmav_cosim.cli import main
    code = main(["run", "gust_cosine_hover", "--fmu-dir", str(FMU_DIR), "--stop-time", "6",
                 "--out", str(tmp_path), "--quiet", "--no-plots"])
    assert code == 0
    s = json.loads((tmp_path / "gust_cosine_hover" / "summary.json").read_text())
    d = s["disturbance"]
    assert s["status"] == "completed"
    # the gust starts at the first communication point at or after 3 s (events: ~21 ms)
    assert 3.0 <= d["gust_start"] < 3.03 and 4.0 <= d["gust_end"] < 4.03
    assert d["pre_gust_max_abs_vx_error"] < 1e-6            # on the trim orbit before it
    assert 0.05 < abs(d["peak_vx_error"]) < 0.5             # a 0.5 m/s gust moves the vehicle
    assert d["recovery_time_after_end"] is not None and 0 < d["recovery_time_after_end"] < 2


@needs_fmus
def test_wind_reaches_the_plant_one_step_held():
    """Gauss-Seidel, sources last: over [t, t + h] the plant flies the wind at t."""
    from fwmav_cosim.master import run_scenario
    from fwmav_cosim.scenario import load_scenario, with_overrides
    sc = with_overrides(load_scenario("gust_step_hover", fmu_dir=FMU_DIR), stop_time=3.2)
    sc = dataclasses.replace(sc, outputs=["wind.wind_x", "plant.wind_x", "plant.vx"])
    run = run_scenario(sc)
    src, dst = run.column("wind.wind_x"), run.column("plant.wind_x")
    np.testing.assert_array_equal(dst, src)          # after each exchange the input = source
    first = np.flatnonzero(src > 0)[0]
    assert run.time[first] >= 3.0 and run.time[first - 1] < 3.0


def test_the_shipped_sensitivity_scenario_defines_its_peaks_at_zero_gust_too(tmp_path):
    """Issue 23, item 6: the Morris grid's bottom level, gust amplitude 0, had no gust to
    find in the recorded wind, so every peak metric was undefined there and the estimators
    gave no indices. The scenario now states the gust's window ([disturbance]), so a zero
    gust has peaks too: the deviations the loop has with no gust."""
    import json
    from fwmav_cosim.cli import main
    out = tmp_path / "zero"
    assert main(["run", "sensitivity_hover_gust", "--set", "wind.amplitude_x=0", "--out",
                 str(out), "--quiet", "--no-plots"]) == 0
    d = json.loads((out / "sensitivity_hover_gust" / "summary.json").read_text())["disturbance"]
    assert d["timing_source"] == "scenario [disturbance] table"
    assert (d["gust_start"], d["gust_end"]) == (1.5, 2.5)
    assert d["peak_vx_error"] is not None and abs(d["peak_vx_error"]) < 0.01
