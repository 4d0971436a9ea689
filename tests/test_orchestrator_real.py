"""The orchestrator on the project's real FMUs in fmus/ (skipped if they are not built)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fwmav_cosim.cli import main
from fwmav_cosim.contract import check_fmu
from fwmav_cosim.master import run_scenario
from fwmav_cosim.scenario import load_scenario, with_overrides

FMU_DIR = Path(__file__).resolve().parent.parent / "fmus"
ROLES = {"FwmavPlant.fmu": "plant", "FwmavController.fmu": "controller",
         "SpeedReference.fmu": "reference", "TrimController.fmu": "controller",
         "FixedGainController.fmu": "controller"}
missing = [n for n in ROLES if not (FMU_DIR / n).is_file()]
pytestmark = pytest.mark.skipif(
    bool(missing), reason=f"real FMUs not built in {FMU_DIR} (missing: {', '.join(missing)}); "
                          "run build.py first")


@pytest.mark.parametrize("name", sorted(ROLES))
def test_real_fmus_honour_contract(name):
    # every variable of docs/interface.md, chi_ref (the controllers' optional output)
    # included, with the contract's causality, type and unit: no finding, not even a warning
    assert check_fmu(FMU_DIR / name, ROLES[name]) == []


def test_speed_profile_short_fixed_step(tmp_path):
    code = main(["run", "speed_profile", "--fmu-dir", str(FMU_DIR), "--stop-time", "0.3",
                 "--stepping", "fixed", "--step", "1e-3", "--out", str(tmp_path), "--quiet"])
    assert code == 0
    summary = json.loads((tmp_path / "speed_profile" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["n_steps"] == 300
    data = np.loadtxt(tmp_path / "speed_profile" / "results.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "speed_profile" / "results.csv").read_text().splitlines()[0]
    assert "plant.vx [m/s]" in header.split(",")
    # on the hover trim orbit with vx_ref = 0: the state stays near the trim
    vx = data[:, header.split(",").index("plant.vx_mean [m/s]")]
    after_first_wingbeat = data[:, 0] > 0.1
    assert np.max(np.abs(vx[after_first_wingbeat])) < 0.01
    assert (tmp_path / "speed_profile" / "tracking.png").is_file()


def test_speed_profile_events_tracks_the_ramp():
    sc = with_overrides(load_scenario("speed_profile", fmu_dir=FMU_DIR), stepping="events",
                        step=0.05, stop_time=5.0)
    run = run_scenario(sc)
    assert run.status == "completed"
    psi = run.column("plant.psi")
    # every point just past a crossing: by the slack (a fraction of a half wingbeat) and
    # the relative change of f at the update
    assert np.all(np.mod(psi[1:-1], math.pi) < (sc.event_slack + 5e-4) * math.pi)
    t, vx, ref = run.time, run.column("plant.vx_mean"), run.column("reference.vx_ref")
    late = t > 3.0
    assert np.max(np.abs(vx[late] - ref[late])) < 0.1  # vx follows the ramp 0 -> 1 m/s


def test_open_loop_diverges():
    sc = with_overrides(load_scenario("open_loop", fmu_dir=FMU_DIR), stepping="events",
                        step=0.05)
    run = run_scenario(sc)
    assert run.status == "diverged", run.message


@pytest.mark.parametrize("kind", ["python", "portable"])
def test_real_ssp_runs_in_libcosim_like_jacobi(tmp_path, kind):
    """The SSP of either kind of FMU (docs/portable.md) in libcosim: our Jacobi run's vx."""
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    from fwmav_cosim.ssp import export_ssp
    sc = with_overrides(load_scenario("speed_profile", fmu_dir=FMU_DIR, fmu_kind=kind),
                        stop_time=0.1, algorithm="jacobi", stepping="fixed", step=1e-3)
    assert all(("portable" in spec.path.parts) == (kind == "portable") for spec in sc.fmus.values())
    ssp = export_ssp(sc, tmp_path / "speed_profile.ssp")
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp), step_size=1_000_000)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    plant = execution.slave_index_from_instance_name("plant")
    refs = {x.name.decode(): x.reference for x in execution.slave_variables(plant)}
    vx = []
    for _ in range(100):
        assert execution.step()
        vx.append(observer.last_real_values(plant, [refs["vx"]])[0])
    ours = run_scenario(sc)
    assert np.max(np.abs(ours.column("plant.vx")[1:] - np.array(vx))) < 1e-9
