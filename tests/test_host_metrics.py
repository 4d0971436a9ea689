"""fwmav-cosim metrics (issue 23, item 3): any host's result CSV scored as our own runs are.

The same trajectory written in each host's layout (names, separators, units, repeated event
rows, one file a component, String values unquoted) gives the metrics of our own run; real
outside hosts (libcosim's file observer, fmpy's CSV; ecos in tests/test_outside_hosts.py)
give our Jacobi run's metrics to their print precision; bad files end as exit 2 naming the
problem.
"""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fwmav_cosim.cli import main
from fwmav_cosim.host_results import HostResultError, parse_column, read_host_results
from fwmav_cosim.master import run_scenario
from fwmav_cosim.metrics import disturbance_metrics, tracking_metrics
from fwmav_cosim.scenario import load_scenario, with_overrides

ROOT = Path(__file__).resolve().parent.parent
built = pytest.mark.skipif(not (ROOT / "fmus" / "FwmavPlant.fmu").is_file(),
                           reason="the FMUs are not built (build.py)")
TRACKING = ("max_abs_vx_error", "rms_vx_error", "max_abs_vz", "rms_vz",
            "max_abs_chi_error_deg", "rms_chi_error_deg")
GUST = ("peak_vx_error", "peak_vx_error_time", "peak_vz", "peak_chi_error_deg",
        "recovery_time_after_start", "gust_start")


@pytest.fixture(scope="module")
def speed_profile():
    scenario = load_scenario("speed_profile")
    return scenario, run_scenario(scenario)


@pytest.fixture(scope="module")
def gust():
    scenario = load_scenario("gust_step_hover")
    return scenario, run_scenario(scenario)


def _write(path, header, rows, sep=",", fmt="{:.17g}"):
    with open(path, "w") as fh:
        fh.write(sep.join(header) + "\n")
        for row in rows:
            fh.write(sep.join(c if isinstance(c, str) else fmt.format(c) for c in row) + "\n")
    return path


def _columns(result, roles=None):
    """(name, values) of every recorded column, optionally of some roles only."""
    return [(c, result.data[:, i]) for i, c in enumerate(result.columns)
            if roles is None or c.split(".")[0] in roles]


def _same_metrics(got, want, keys=TRACKING, rel=1e-12):
    for k in keys:
        assert got[k] == pytest.approx(want[k], rel=rel, abs=1e-15), k


def test_header_cells_of_every_host():
    assert parse_column("plant.vx_mean [m/s]") == (["plant", "vx_mean"], "m/s")
    assert parse_column("plant::vx_mean[REAL]") == (["plant", "vx_mean"], "")
    assert parse_column('"vx_mean"') == (["vx_mean"], "")
    assert parse_column("speed_profile.root.plant.chi (deg)") == (
        ["speed_profile", "root", "plant", "chi"], "deg")
    assert parse_column(" Time ") == (["Time"], "")


@built
@pytest.mark.parametrize("layout", ["ecos", "omsimulator", "ours_full_precision"])
def test_one_file_layouts_give_our_metrics(speed_profile, tmp_path, layout):
    scenario, ours = speed_profile
    cols = _columns(ours)
    if layout == "ecos":
        header = ["iterations", "time"] + [c.replace(".", "::") + "[REAL]" for c, _ in cols]
        rows = [[float(i), t, *(v[i] for _, v in cols)] for i, t in enumerate(ours.time)]
        path = _write(tmp_path / "speed_profile.csv", header, rows, sep=", ")
    elif layout == "omsimulator":
        header = ["time"] + [f"speed_profile.root.{c}" for c, _ in cols]
        rows = [[t, *(v[i] for _, v in cols)] for i, t in enumerate(ours.time)]
        path = _write(tmp_path / "speed_profile_res.csv", header, rows)
    else:
        header = ["time [s]"] + [f"{c} [{u}]" if u else c for (c, _), u in zip(cols, ours.units)]
        rows = [[t, *(v[i] for _, v in cols)] for i, t in enumerate(ours.time)]
        path = _write(tmp_path / "results.csv", header, rows)
    result, notes = read_host_results([path], scenario)
    _same_metrics(tracking_metrics(result), tracking_metrics(ours))
    assert set(result.columns) == {c for c, _ in cols}


@built
def test_one_file_a_component_with_bare_names_and_unquoted_strings(speed_profile, tmp_path):
    """libcosim's file observer: <instance>_<date>.csv each, Time,StepCount, bare names, the
    reference's String profile written unquoted (its commas split the row)."""
    scenario, ours = speed_profile
    files = []
    for role in ("plant", "controller", "reference"):
        cols = _columns(ours, {role})
        header = ["Time", "StepCount"] + [c.split(".")[1] for c, _ in cols]
        rows = [[t, float(i), *(v[i] for _, v in cols)] for i, t in enumerate(ours.time)]
        if role == "reference":
            header.append("profile")
            rows = [r + ["0:0, 2:0, 6:1, 10:1, 14:0, 18:0"] for r in rows]
        files.append(_write(tmp_path / f"{role}_20261221_101010_123456.csv", header, rows))
    result, notes = read_host_results(files, scenario)
    _same_metrics(tracking_metrics(result), tracking_metrics(ours))
    assert "controller.vx_ref" in result.columns and "reference.vx_ref" in result.columns
    assert any("not read (text values): profile" in n for n in notes)
    assert any("role 'plant' (the file's name)" in n for n in notes)


@built
def test_repeated_event_rows_keep_the_row_after_the_event(speed_profile, tmp_path):
    """A host recording before and after each event writes two rows at one time: the first
    (here filled with values far off) must not count."""
    scenario, ours = speed_profile
    cols = _columns(ours)
    header = ["time"] + [c for c, _ in cols]
    rows = []
    for i, t in enumerate(ours.time):
        rows.append([t, *(v[i] + 5.0 for _, v in cols)])    # before the event: not the values
        rows.append([t, *(v[i] for _, v in cols)])
    path = _write(tmp_path / "events.csv", header, rows)
    result, notes = read_host_results([path], scenario)
    assert len(result.time) == len(ours.time)
    assert any(f"{len(ours.time)} rows at a repeated time" in n for n in notes)
    _same_metrics(tracking_metrics(result), tracking_metrics(ours))


@built
def test_units_in_headers_are_checked_and_degrees_converted(speed_profile, tmp_path):
    scenario, ours = speed_profile
    cols = [(c, v) for c, v in _columns(ours, {"plant", "reference", "controller"})
            if c.split(".")[1] in ("vx_mean", "vz_mean", "chi_mean", "psi", "vx_ref", "chi_ref")]
    unit = {"chi_mean": "deg", "psi": "rad", "vx_ref": "m/s", "chi_ref": "rad"}
    header = ["time [s]"] + [f"{c} [{unit.get(c.split('.')[1], 'm/s')}]" for c, _ in cols]
    rows = [[t, *((math.degrees(v[i]) if c.endswith("chi_mean") else v[i]) for c, v in cols)]
            for i, t in enumerate(ours.time)]
    path = _write(tmp_path / "deg.csv", header, rows)
    result, notes = read_host_results([path], scenario)
    _same_metrics(tracking_metrics(result), tracking_metrics(ours), rel=1e-9)
    assert any("converted from deg to rad" in n for n in notes)
    vx = next(i for i, h in enumerate(header) if h.startswith("plant.vx_mean"))
    header[vx] = header[vx].replace("[m/s]", "[km/h]")
    bad = _write(tmp_path / "kmh.csv", header, rows)
    with pytest.raises(HostResultError, match=r"is in 'km/h'.*declares vx_mean in 'm/s'"):
        read_host_results([bad], scenario)


@built
def test_vx_ref_from_the_scenario_profile_where_only_the_plant_was_recorded(speed_profile,
                                                                            tmp_path):
    """fmusim and fmpy write one FMU's variables with bare names: the role comes from the
    FMUs' declarations and vx_ref from the scenario's reference profile."""
    scenario, ours = speed_profile
    cols = _columns(ours, {"plant"})
    header = ['"time"'] + [f'"{c.split(".")[1]}"' for c, _ in cols]
    rows = [[t, *(v[i] for _, v in cols)] for i, t in enumerate(ours.time)]
    path = _write(tmp_path / "result.csv", header, rows)
    result, notes = read_host_results([path], scenario)
    assert any("the only role whose FMU has" in n and "'plant'" in n for n in notes)
    assert any("computed from the scenario's reference.profile" in n for n in notes)
    np.testing.assert_array_equal(result.column("reference.vx_ref"),
                                  ours.column("reference.vx_ref"))
    got = tracking_metrics(result)
    _same_metrics(got, tracking_metrics(ours), keys=TRACKING[:4])
    # without the controller's chi_ref (held over each half wingbeat) the contract's formula
    # of the continuous vx_ref is the reference: the ramps differ by up to 5 deg/s x 21 ms
    assert "chi_ref from the contract formula" in got["source"]
    assert abs(got["max_abs_chi_error_deg"] - tracking_metrics(ours)["max_abs_chi_error_deg"]) \
        < 0.15


@built
def test_gust_figures_from_another_layout(gust, tmp_path):
    scenario, ours = gust
    cols = _columns(ours)
    header = ["iterations", "time"] + [c.replace(".", "::") + "[REAL]" for c, _ in cols]
    rows = [[float(i), t, *(v[i] for _, v in cols)] for i, t in enumerate(ours.time)]
    path = _write(tmp_path / "gust.csv", header, rows, sep=", ")
    result, _ = read_host_results([path], scenario)
    got, want = disturbance_metrics(result), disturbance_metrics(ours)
    assert want["peak_vx_error"] is not None
    for k in GUST:
        assert got[k] == pytest.approx(want[k], rel=1e-12), k


@built
def test_libcosim_file_observer_scores_as_our_jacobi_run(tmp_path, capsys):
    """The real thing: libcosim flies the exported SSP at 1 ms and writes one CSV a
    component (6 significant digits); the metrics equal our Jacobi run's to that precision."""
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    ssp = tmp_path / "speed_profile.ssp"
    assert main(["export-ssp", "speed_profile", str(ssp), "--step", "1e-3"]) == 0
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp), step_size=1_000_000)
    execution.add_observer(CosimObserver.create_to_dir(str(tmp_path / "out")))
    assert execution.simulate_until(target_time=18_000_000_000)
    del execution
    files = sorted(str(p) for p in (tmp_path / "out").glob("*.csv"))
    assert len(files) == 3
    capsys.readouterr()
    assert main(["metrics", *files, "--scenario", "speed_profile",
                 "--out", str(tmp_path / "m.json")]) == 0
    got = json.loads((tmp_path / "m.json").read_text())["metrics"]
    scenario = with_overrides(load_scenario("speed_profile"), algorithm="jacobi", step=1e-3,
                              stepping="fixed")
    want = tracking_metrics(run_scenario(scenario))
    assert got["n_samples"] == want["n_samples"]
    # 6 significant digits: vx and vz (up to 1 m/s) to 5e-7 each, chi (1.2 rad) to 5e-6 rad
    # each, 2.9e-4 deg; an error of two printed values to twice that
    for k in TRACKING:
        assert got[k] == pytest.approx(want[k], abs=6e-4 if "chi" in k else 2e-6), k
    # and the lagging controller input was not what was scored: with it, vx differs
    result, _ = read_host_results(files, scenario)
    lagged = result.column("controller.vx_ref")
    assert np.max(np.abs(lagged - result.column("reference.vx_ref"))) > 1e-5


@built
def test_fmpy_csv_of_the_plant_alone(tmp_path, capsys):
    """fmpy's own result CSV (quoted bare names) of the plant flown alone at its trim."""
    from fmpy import simulate_fmu
    from fmpy.util import write_csv
    scenario = load_scenario("open_loop")
    res = simulate_fmu(str(scenario.fmus["plant"].path), stop_time=2.0, step_size=1e-3,
                       output_interval=1e-3, output=["vx_mean", "vz_mean", "chi_mean", "psi"])
    write_csv(str(tmp_path / "fmpy.csv"), res)
    assert main(["metrics", str(tmp_path / "fmpy.csv"), "--scenario", "open_loop",
                 "--out", str(tmp_path / "m.json")]) == 0
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["metrics"]["n_samples"] > 900
    assert any("computed from the scenario's reference.profile" in n for n in doc["notes"])
    # at its trim the plant holds the hover: errors small, against vx_ref = 0 from the profile
    assert doc["metrics"]["max_abs_vx_error"] == pytest.approx(
        np.max(np.abs(res["vx_mean"][(res["time"] >= 1.0) & (res["psi"] >= 2 * np.pi)])),
        rel=1e-9)


@pytest.mark.parametrize("content, message", [
    (b"a,b\n1,2\n", "no time column"),
    (b"time,plant.vx_mean\n", "a header and no rows"),
    (b"\xff\xfetime\n1\n", "not UTF-8 text"),
    (b"time,controller.f\n0,1\n1,2\n", "no column of the plant"),
    (b"time,plant.vx_mean\n0,x\n1,2\n", "not a number"),
    (b"time,plant.vx_mean\n1,0\n0,1\n", "not finite and non-decreasing"),
])
@built
def test_bad_files_are_exit_2_naming_the_problem(tmp_path, capsys, content, message):
    path = tmp_path / "bad.csv"
    path.write_bytes(content)
    assert main(["metrics", str(path), "--scenario", "speed_profile"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and str(path) in err


@built
def test_bare_names_of_no_single_role_ask_for_the_role(tmp_path, capsys):
    """vx_mean is the plant's output and the controller's input: the plant's file; names
    no single FMU declares: ROLE=FILE decides."""
    path = tmp_path / "outputs.csv"
    path.write_text("time,vx_mean,vz_mean,chi_mean\n0,0,0,1.2\n1,0.01,0,1.2\n")
    assert main(["metrics", str(path), "--scenario", "speed_profile"]) == 0
    assert "role 'plant' (the only role whose FMU has vx_mean, vz_mean, chi_mean as " \
        "outputs)" in capsys.readouterr().out
    path = tmp_path / "both.csv"
    path.write_text("time,vx_mean,profile_x\n0,0,0\n1,0.01,0\n")
    assert main(["metrics", str(path), "--scenario", "speed_profile"]) == 2
    err = capsys.readouterr().err
    assert "give the file as ROLE=" in err and "no FMU of the scenario declares all" in err
    assert main(["metrics", f"plant={path}", "--scenario", "speed_profile"]) == 0
    assert "given as plant=both.csv" in capsys.readouterr().out


@built
def test_missing_file_and_truncated_last_row(speed_profile, tmp_path, capsys):
    assert main(["metrics", str(tmp_path / "nope.csv"), "--scenario", "speed_profile"]) == 2
    assert "cannot read it" in capsys.readouterr().err
    scenario, ours = speed_profile
    cols = _columns(ours, {"plant", "reference", "controller"})
    header = ["time"] + [c for c, _ in cols]
    rows = [[t, *(v[i] for _, v in cols)] for i, t in enumerate(ours.time)]
    path = _write(tmp_path / "cut.csv", header, rows)
    with open(path, "a") as fh:                 # a host killed while writing a row
        fh.write("18.02,0.1,0.2")
    result, notes = read_host_results([path], scenario)
    assert len(result.time) == len(ours.time)
    assert any("the last row has 3 of" in n for n in notes)
    _same_metrics(tracking_metrics(result), tracking_metrics(ours))
