"""The stepping loop (fwmav_cosim.master) and the results (fwmav_cosim.results), on toy FMUs."""

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import load_fixture_builder

from fwmav_cosim.cli import main
from fwmav_cosim.master import event_step, gauss_seidel_order, run_scenario
from fwmav_cosim.metrics import tracking_metrics, wingbeat_average
from fwmav_cosim.results import write_results
from fwmav_cosim.scenario import load_scenario, with_overrides

builder = load_fixture_builder()
toy_fmus = builder.toy_fmus

OUTPUTS = ("[outputs]\nvariables = ['plant.vx', 'plant.vz', 'plant.chi', 'plant.psi', "
           "'plant.f', 'controller.n_updates', 'controller.f']")


@pytest.fixture(scope="module")
def closed_loop(toy_fmus, tmp_path_factory):
    """Runs of the toy closed loop (2 s) by (algorithm, step) and in events mode."""
    path = builder.write_scenario(tmp_path_factory.mktemp("closed_loop"), toy_fmus,
                                  body=OUTPUTS)
    sc = load_scenario(path)
    runs = {}
    for alg in ("gauss-seidel", "jacobi"):
        for h in (1e-3, 5e-4):
            runs[alg, h] = run_scenario(with_overrides(sc, algorithm=alg, step=h))
    runs["events"] = run_scenario(with_overrides(sc, stepping="events", step=0.02))
    runs["events_slack"] = runs["events"].scenario.event_slack
    runs["events-jacobi"] = run_scenario(with_overrides(sc, stepping="events", step=0.02,
                                                        algorithm="jacobi"))
    return runs


def test_gauss_seidel_order():
    assert gauss_seidel_order(["plant", "controller", "reference", "wind"]) == \
        ["controller", "plant", "reference", "wind"]


def test_runs_complete_on_the_fixed_grid(closed_loop):
    run = closed_loop["gauss-seidel", 1e-3]
    assert run.status == "completed" and run.n_steps == 2000
    np.testing.assert_allclose(run.time, np.arange(2001) * 1e-3, rtol=0, atol=1e-12)
    # the toy loop tracks: vx_mean near 1 m/s at the end of the ramp to 1 m/s
    assert abs(run.column("plant.vx_mean")[-1] - 1.0) < 0.1


def test_gauss_seidel_and_jacobi_differ_by_a_one_step_delay(closed_loop):
    diffs = {}
    for h in (1e-3, 5e-4):
        gs, ja = closed_loop["gauss-seidel", h], closed_loop["jacobi", h]
        # the controller samples the same plant outputs at the same instants in both ...
        n = np.argmax(gs.column("controller.n_updates") > 3)
        np.testing.assert_array_equal(gs.column("controller.n_updates")[:n + 1],
                                      ja.column("controller.n_updates")[:n + 1])
        # ... and the plant gets each command one step later with Jacobi
        diffs[h] = np.max(np.abs(gs.column("plant.vx") - ja.column("plant.vx")))
    assert 0 < diffs[1e-3] < 5e-3
    assert 0.4 < diffs[5e-4] / diffs[1e-3] < 0.6  # the delay effect halves with the step


def test_event_stepping_hits_the_crossings(closed_loop):
    run = closed_loop["events"]
    assert run.status == "completed"
    psi = run.column("plant.psi")
    f = run.column("plant.f")
    # Gauss-Seidel: every communication point but the stop time is just past a multiple of
    # pi, by the margin plus the slack (a fraction event_slack of the half wingbeat), plus
    # the relative change of f at the update that started the step (below 1e-4 here)
    slack = closed_loop["events_slack"]
    past = np.mod(psi[1:-1], math.pi)
    df = np.abs(np.diff(f))[:-1] / f[1:-1]
    assert np.max(df) < 1e-4
    assert np.all(past <= (slack + 1e-4) * math.pi * 1.01 + 2 * math.pi * f[1:-1] * 2.5e-9)
    assert np.all(past > 0)
    crossings = math.floor(psi[-1] / math.pi)
    # the controller acts on each crossing at the next communication point (none after
    # the stop time)
    last_seen = math.floor(psi[-2] / math.pi)
    assert run.column("controller.n_updates")[-1] == last_seen
    # one step per half wingbeat (+ the final one), a few more where f fell by more than
    # the slack at an update (then a short step reaches the crossing)
    assert crossings <= run.n_steps <= 1.1 * crossings + 1
    # Jacobi: an event step then a settle step per half wingbeat, exactly on the crossing
    ja_psi = closed_loop["events-jacobi"].column("plant.psi")
    ja_f = closed_loop["events-jacobi"].column("plant.f")
    assert np.all(np.mod(ja_psi[1:-1], math.pi) <= 2 * math.pi * ja_f[1:-1] * 2.5e-9)
    assert closed_loop["events-jacobi"].n_steps == 2 * crossings + 1
    # Jacobi in event mode only delays commands by the settle step
    # (GS acts up to the slack later): the wingbeat means agree crossing by crossing
    ja = closed_loop["events-jacobi"]

    def by_crossing(r):
        half = np.floor(r.column("plant.psi") / math.pi).astype(int)
        first = np.flatnonzero(np.diff(half) > 0) + 1
        return dict(zip(half[first], r.column("plant.vx_mean")[first]))
    gs_means, ja_means = by_crossing(run), by_crossing(ja)
    common = sorted(set(gs_means) & set(ja_means))
    assert len(common) > 100
    assert max(abs(gs_means[k] - ja_means[k]) for k in common) < 1e-4


def test_event_stepping_is_the_limit_of_fixed_stepping(closed_loop):
    ev = closed_loop["events"].column("plant.vx_mean")[-1]
    err = {h: abs(closed_loop["gauss-seidel", h].column("plant.vx_mean")[-1] - ev)
           for h in (1e-3, 5e-4)}
    assert err[5e-4] < err[1e-3] < 2e-3


def test_event_step_formula():
    f, psi, margin = 25.0, 0.1, 1e-9
    assert event_step(psi, f, 1.0, margin) == pytest.approx(
        (math.pi - psi) / (2 * math.pi * f) + margin, rel=1e-12)
    assert event_step(psi, f, 1.0, margin, slack=1e-3) == pytest.approx(
        (math.pi - psi) / (2 * math.pi * f) * 1.001 + margin, rel=1e-12)
    assert event_step(3 * math.pi + 1e-6, f, 1.0, margin) == pytest.approx(
        (math.pi - 1e-6) / (2 * math.pi * f) + margin, rel=1e-9)
    assert event_step(psi, f, 1e-3, margin) == 1e-3
    assert event_step(psi, 0.0, 1e-3, margin) == 1e-3


def test_wingbeat_average_of_periodic_signal():
    f = 25.0
    t = np.linspace(0.0, 0.5, 5001)
    psi = 2 * math.pi * f * t
    avg = wingbeat_average(t, psi, 0.3 + np.sin(psi) + 0.5 * np.cos(2 * psi))
    assert np.all(np.isnan(avg[t < 1 / f - 1e-9]))
    np.testing.assert_allclose(avg[t > 1 / f + 1e-9], 0.3, atol=1e-5)


def test_wingbeat_average_matches_plant_means(closed_loop):
    run = closed_loop["gauss-seidel", 5e-4]
    avg = wingbeat_average(run.time, run.column("plant.psi"), run.column("plant.vx"))
    mean = run.column("plant.vx_mean")
    updated = np.nonzero(np.diff(mean))[0][4:] + 1  # samples just after a new plant mean
    assert np.max(np.abs(avg[updated] - mean[updated])) < 1e-3


def test_fmu_failure_gives_partial_results(toy_fmus, tmp_path, capsys):
    body = "[fmus.plant.start]\nfail_at = 0.25\n" + OUTPUTS
    path = builder.write_scenario(tmp_path, toy_fmus, name="failing", stop_time=1.0,
                                  body=body)
    run = run_scenario(load_scenario(path))
    assert run.status == "failed"
    assert run.error.role == "plant" and run.error.path.endswith("ToyFwmavPlant.fmu")
    assert run.error.time == pytest.approx(0.25)
    assert "injected failure at t=0.250000" in run.error.detail  # pythonfmu traceback via log
    assert run.time[-1] == pytest.approx(0.25)
    code = main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet", "--no-plots"])
    assert code == 1
    assert "FMU 'plant'" in capsys.readouterr().err
    rows = np.loadtxt(tmp_path / "out" / "failing" / "results.csv", delimiter=",", skiprows=1)
    assert rows.shape[0] == 251 and rows[-1, 0] == pytest.approx(0.25)
    summary = json.loads((tmp_path / "out" / "failing" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["failed_fmu"]["role"] == "plant"
    assert summary["end_time"] == pytest.approx(0.25)


def test_bounds_end_the_run_as_diverged(toy_fmus, tmp_path):
    body = "[bounds]\nmax_speed = 0.5\n"
    path = builder.write_scenario(tmp_path, toy_fmus, name="bounded", body=body)
    code = main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet", "--no-plots"])
    assert code == 0  # diverged is a run status, not an error
    summary = json.loads((tmp_path / "out" / "bounded" / "summary.json").read_text())
    assert summary["status"] == "diverged"
    assert "exceeds bounds.max_speed = 0.5 m/s" in summary["message"]
    assert 0.5 < summary["end_time"] < 2.0


def test_start_values_perturbations_and_constant_reference(toy_fmus, tmp_path):
    body = ("[fmus.plant.perturb]\nu_start = 0.05\nchi_start = 0.1\n"
            "[fmus.controller.start]\nvx_ref = 0.5\n")
    path = builder.write_scenario(tmp_path, toy_fmus, stop_time=0.1, body=body,
                                  roles=("plant", "controller"))
    run = run_scenario(load_scenario(path))
    assert run.column("plant.u")[0] == 0.05
    assert run.column("plant.chi")[0] == pytest.approx(math.radians(70) + 0.1, abs=1e-15)
    # the unconnected input, read back from the controller (fmi2GetReal) at every point,
    # holds its start value; and the controller acted on it: chi_ref = 70 - 20 * 0.5 deg
    assert np.all(run.column("controller.vx_ref") == 0.5)
    np.testing.assert_allclose(np.degrees(run.column("controller.chi_ref")), 60.0, rtol=1e-12)


def test_extra_connection(toy_fmus, tmp_path):
    body = ("[[connections]]\nfrom = 'reference.vx_ref'\nto = 'plant.wind_x'\n"
            "[outputs]\nvariables = ['plant.wind_x', 'reference.vx_ref', 'plant.vx']")
    path = builder.write_scenario(tmp_path, toy_fmus, stop_time=1.0, body=body)
    sc = load_scenario(path)
    run = run_scenario(sc)
    # the plant's input, read back from the plant (fmi2GetReal), is its source's value
    np.testing.assert_array_equal(run.column("plant.wind_x"), run.column("reference.vx_ref"))
    assert run.columns[:3] == ["plant.wind_x", "reference.vx_ref", "plant.vx"]
    assert run.column("plant.wind_x")[-1] > 0
    # and the plant flew it (du/dt has + 0.5 wind_x): the same run without the connection
    # is identical while vx_ref = 0 (t <= 0.5 s), then slower (the tail wind pushes the plant)
    kept = [c for c in sc.connections if str(c) != "reference.vx_ref -> plant.wind_x"]
    assert len(kept) == len(sc.connections) - 1
    without = run_scenario(dataclasses.replace(sc, connections=kept))
    assert without.column("plant.wind_x").max() == 0.0
    calm = run.time <= 0.5
    np.testing.assert_array_equal(run.column("plant.vx")[calm], without.column("plant.vx")[calm])
    assert run.column("plant.vx")[-1] - without.column("plant.vx")[-1] > 0.01


def test_results_files(closed_loop, tmp_path):
    run = closed_loop["gauss-seidel", 1e-3]
    target = write_results(run, tmp_path)
    assert target == tmp_path / "toy"
    header = (target / "results.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time [s]"
    assert "plant.vx [m/s]" in header and "plant.chi [rad]" in header
    assert "controller.n_updates" in header  # not in the contract: no unit
    data = np.loadtxt(target / "results.csv", delimiter=",", skiprows=1)
    assert data.shape == (2001, len(header))
    summary = json.loads((target / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["n_steps"] == 2000
    assert summary["real_time_factor"] > 0
    m = summary["metrics"]
    assert m["source"].startswith("plant wingbeat means")
    late = run.time >= 1.0
    err = run.column("plant.vx_mean")[late] - run.column("reference.vx_ref")[late]
    assert m["max_abs_vx_error"] == pytest.approx(np.max(np.abs(err)), rel=1e-12)
    chi_err = np.degrees(run.column("plant.chi_mean") - run.column("controller.chi_ref"))[late]
    assert m["max_abs_chi_error_deg"] == pytest.approx(np.max(np.abs(chi_err)), rel=1e-12)
    assert m["max_abs_vx_error"] == tracking_metrics(run)["max_abs_vx_error"]
    assert 0 < m["rms_vx_error"] <= m["max_abs_vx_error"]
    for png in ("controls.png", "tracking.png"):
        assert (target / png).stat().st_size > 10_000


def test_cli_run_and_help(toy_fmus, tmp_path, capsys):
    path = builder.write_scenario(tmp_path, toy_fmus, name="cli", stop_time=0.2)
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--stepping", "events",
                 "--step", "0.02", "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert f"results written to {tmp_path / 'o' / 'cli'}" in out
    summary = json.loads((tmp_path / "o" / "cli" / "summary.json").read_text())
    assert summary["stepping"] == "events" and summary["step"] == 0.02
    for cmd in ([], ["run"], ["check-fmu"], ["export-ssp"], ["list"]):
        with pytest.raises(SystemExit) as info:
            main(cmd + ["--help"])
        assert info.value.code == 0
    assert "usage: python -m fwmav_cosim" in capsys.readouterr().out
    assert main(["list"]) == 0
    assert "speed_profile" in capsys.readouterr().out
    assert main(["run", "no_such_scenario"]) == 2
    assert "not found" in capsys.readouterr().err


def test_failure_during_initialisation_names_the_fmu(toy_fmus, tmp_path):
    path = builder.write_scenario(tmp_path, toy_fmus, name="bad_profile", profile="garbage")
    run = run_scenario(load_scenario(path))
    assert run.status == "failed" and run.error.role == "reference"
    # pythonfmu 0.7 logs no traceback for exceptions in exit_initialization_mode (it does
    # for do_step), so only the FMI function is known here
    assert "fmi2ExitInitializationMode failed" in run.error.detail
    assert run.time.size == 0
    target = write_results(run, tmp_path / "out")
    assert (target / "results.csv").read_text().startswith("time [s],")
    assert json.loads((target / "summary.json").read_text())["status"] == "failed"
