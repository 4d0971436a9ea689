"""speed_profile's FMI 3.0 FMUs in a native C host (tests/native_host/fmi3_host.c) with a bare
environment: early return at the plant's half-wingbeat crossings, the controller in Event
Mode. The host flies what the orchestrator's FMI 3.0 run flies, one communication point a
half wingbeat at psi = k pi; the orchestrator's FMI 2.0 event stepping converges to it as
its event_slack goes to 0.
"""
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FMI3_DIR = ROOT / "fmus" / "fmi3"
NATIVE_HOST = Path(__file__).resolve().parent / "native_host"
BARE_ENV = {"PATH": "/usr/bin:/bin"}        # the FMUs find their Python in fwmav_python.cfg
NAMES = ("FwmavPlant", "FwmavController", "SpeedReference")
MEAN_COLUMNS = ("plant.vx_mean", "plant.vz_mean", "plant.chi_mean")

sys.path.insert(0, str(NATIVE_HOST))
from wiring import write_wiring  # noqa: E402

missing = [n for n in NAMES if not (FMI3_DIR / f"{n}.fmu").is_file()]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"FMI 3.0 FMUs not built in {FMI3_DIR} "
                                f"(missing: {', '.join(missing)}); run build.py first")


@pytest.fixture(scope="module")
def fmi3_host(tmp_path_factory):
    gcc = shutil.which("gcc")
    if not gcc:
        pytest.skip("gcc is not installed: the FMI 3.0 C host test compiles fmi3_host.c with it")
    import fmpy
    exe = tmp_path_factory.mktemp("fmi3_host") / "fmi3_host"
    build = subprocess.run([gcc, "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror",
                            f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(exe),
                            str(NATIVE_HOST / "fmi3_host.c"), "-ldl"],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    return exe


def _scenario(**overrides):
    from fwmav_cosim.scenario import load_scenario, resolve_scenario_path, with_overrides
    scenario = load_scenario(resolve_scenario_path("speed_profile"), fmu_kind="python")
    return with_overrides(scenario, **overrides)


@pytest.fixture(scope="module")
def fmi3_run():
    """The orchestrator's FMI 3.0 run of speed_profile (early return at 50 ms)."""
    from fwmav_cosim.master import run_scenario
    result = run_scenario(_scenario(fmi_version=3))
    assert result.status == "completed", result.message
    return result


@pytest.fixture(scope="module")
def host_run(fmi3_host, fmi3_run, tmp_path_factory):
    """(the C host's rows, its stderr) for the same scenario and columns."""
    folder = tmp_path_factory.mktemp("fmi3_wiring")
    wiring = write_wiring(fmi3_run.scenario, folder, fmi3_run.columns, mode="events")
    run = subprocess.run([str(fmi3_host), str(wiring)], env=BARE_ENV, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    header, *lines = run.stdout.splitlines()
    assert header.split(",") == ["time"] + fmi3_run.columns
    return np.loadtxt(lines, delimiter=",", ndmin=2), run.stderr


def test_fmi3_host_equals_the_orchestrators_fmi3_run(fmi3_run, host_run):
    rows, _ = host_run
    assert rows.shape == (len(fmi3_run.time), 1 + len(fmi3_run.columns))
    np.testing.assert_array_equal(rows[:, 0], fmi3_run.time)
    for k, name in enumerate(fmi3_run.columns):
        np.testing.assert_allclose(rows[:, 1 + k], fmi3_run.data[:, k], rtol=0, atol=1e-9,
                                   err_msg=name)


def test_fmi3_host_communicates_once_a_half_wingbeat_at_the_crossings(fmi3_run, host_run):
    rows, stderr = host_run
    time, psi = rows[:, 0], rows[:, 1 + fmi3_run.columns.index("plant.psi")]
    assert time[-1] == fmi3_run.scenario.stop_time
    assert f"communication_points={len(rows)} " in stderr, stderr
    half_wingbeats = psi[-1] / math.pi
    # (b) the start, then at most one point a half wingbeat (and the stop time)
    assert len(rows) - 1 <= math.floor(half_wingbeats + 1e-9) + 1, (len(rows), half_wingbeats)
    # (c) every point but the first and the stop time is at a crossing psi = k pi
    k = np.round(psi[1:-1] / math.pi)
    np.testing.assert_allclose(psi[1:-1], k * math.pi, rtol=1e-9, atol=0)
    np.testing.assert_array_equal(k, np.arange(1, len(rows) - 1))  # none skipped, none twice


def _differences(run2, run3):
    """What differs between an FMI 2.0 and the FMI 3.0 event run: the tracking metrics and,
    row by row (both have one row a crossing; the stop row left out), the wingbeat means."""
    from fwmav_cosim.metrics import tracking_metrics
    m2, m3 = tracking_metrics(run2), tracking_metrics(run3)
    out = {key: abs(m2[key] - m3[key]) for key in m3 if key.startswith(("max_", "rms_"))}
    assert len(run2.time) == len(run3.time)
    for name in MEAN_COLUMNS:
        out[name] = float(np.max(np.abs(run2.column(name)[:-1] - run3.column(name)[:-1])))
    return out


def test_fmi2_event_stepping_converges_to_the_fmi3_run_as_the_slack_shrinks(fmi3_run):
    """FMI 2.0 event stepping acts event_slack (a fraction of a half wingbeat) after each
    crossing; FMI 3.0 at it. Ten times less slack, about ten times smaller differences."""
    from fwmav_cosim.master import run_scenario
    diffs = {}
    for slack in (1e-3, 1e-4):
        run2 = run_scenario(_scenario(event_slack=slack))
        assert run2.status == "completed", run2.message
        diffs[slack] = _differences(run2, fmi3_run)
    for key in diffs[1e-3]:
        print(f"{key:<24} slack 1e-3: {diffs[1e-3][key]:.3g}   1e-4: {diffs[1e-4][key]:.3g}   "
              f"ratio {diffs[1e-4][key] / diffs[1e-3][key]:.3f}")
    # the smooth measures shrink in proportion to the slack (ratio about 0.1); the maxima
    # of the metrics move between samples, so for them only a clear shrink is asserted
    for key in ("rms_vx_error", "rms_vz", "rms_chi_error_deg") + MEAN_COLUMNS:
        assert 0.05 < diffs[1e-4][key] / diffs[1e-3][key] < 0.2, (key, diffs)
    for key in ("max_abs_vx_error", "max_abs_vz", "max_abs_chi_error_deg"):
        assert diffs[1e-4][key] < 0.3 * diffs[1e-3][key], (key, diffs)
    assert diffs[1e-3]["plant.vx_mean"] > 1e-7        # they do differ: not the same run


def test_fmi3_host_fixed_mode_equals_the_orchestrators_fixed_fmi3_run(fmi3_host, tmp_path):
    """mode fixed: no early return, no Event Mode, every FMU a fixed step (2 s at 1 ms)."""
    from fwmav_cosim.master import run_scenario
    scenario = _scenario(fmi_version=3, stepping="fixed", step=1e-3, stop_time=2.0)
    reference = run_scenario(scenario)
    assert reference.status == "completed", reference.message
    columns = ["plant.vx_mean", "plant.psi", "controller.f"]
    wiring = write_wiring(scenario, tmp_path, columns, mode="fixed")
    run = subprocess.run([str(fmi3_host), str(wiring)], env=BARE_ENV, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    rows = np.loadtxt(run.stdout.splitlines()[1:], delimiter=",", ndmin=2)
    assert len(rows) == len(reference.time) == 2001
    np.testing.assert_allclose(rows[:, 0], reference.time, rtol=0, atol=1e-12)
    for k, name in enumerate(columns):
        np.testing.assert_allclose(rows[:, 1 + k], reference.column(name), rtol=0, atol=1e-9,
                                   err_msg=name)


def test_fmi3_host_reports_a_refused_call_and_exits_non_zero(fmi3_host, tmp_path):
    """A start value outside its range: fmi3SetFloat64 refuses, the host says so, exit 4."""
    from fmpy import read_model_description
    md = read_model_description(str(FMI3_DIR / "FwmavPlant.fmu"))
    mass = next(v for v in md.modelVariables if v.name == "mass")
    scenario = _scenario(fmi_version=3, stop_time=0.1)
    wiring = write_wiring(scenario, tmp_path, ["plant.psi"], mode="events")
    text = wiring.read_text().replace("\nconn ", f"\nstart 1 r {mass.valueReference} -1\nconn ", 1)
    wiring.write_text(text)
    run = subprocess.run([str(fmi3_host), str(wiring)], env=BARE_ENV, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 4, run.stderr[-3000:]
    assert "fmi3SetFloat64 of plant returned status 3" in run.stderr
    assert "mass = -1 is outside its range" in run.stderr
