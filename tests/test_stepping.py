"""The event-step formula exists on both sides of the FMI boundary (the orchestrator imports
nothing from fwmav_fmu): fwmav_cosim.stepping.event_step for the master and the bench,
fwmav_fmu.plant.Plant.time_to_next_crossing for the in-process loop. They must agree."""
import math

import numpy as np
import pytest

from fwmav_fmu.plant import Plant
from fwmav_cosim.stepping import event_step


@pytest.mark.parametrize("psi", [0.0, 1e-9, 0.5, math.pi - 1e-7, math.pi, 3 * math.pi + 0.25,
                                 123.456])
@pytest.mark.parametrize("f", [5.0, 24.03, 60.0])
def test_master_and_plant_agree_on_the_time_to_the_next_crossing(model, psi, f):
    plant = Plant(model)
    plant.reset(np.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0, psi]))
    plant.controls[:] = (f, 0.0, math.pi / 2)
    expected = plant.time_to_next_crossing()
    assert event_step(psi, f, math.inf, 0.0) == pytest.approx(expected, rel=1e-15, abs=1e-18)
    # and it is the time psi takes at 2 pi f to reach the next multiple of pi
    assert math.floor(psi / math.pi) + 1 == pytest.approx((psi + 2 * math.pi * f * expected) / math.pi)


FMU_DIR = __import__("pathlib").Path(__file__).resolve().parent.parent / "fmus"


@pytest.mark.skipif(not (FMU_DIR / "FwmavPlant.fmu").is_file(), reason="FMUs not built (build.py)")
def test_record_step_records_within_the_wingbeat_and_keeps_the_events():
    """record_step adds a 1 ms recording grid to event stepping; the controller still acts
    at the half-wingbeat events, at the same instants, and the flight is the same: the
    wingbeat means at the events are those of the events-only run (issue 18; before, the
    plant's RK4 steps cut at the extra points moved them by ~1e-5). A grid point between a
    psi crossing and its event step's end (the slack, ~2e-5 s) is left out."""
    from fwmav_cosim.master import run_scenario
    from fwmav_cosim.scenario import load_scenario, with_overrides
    base = with_overrides(load_scenario("speed_profile", fmu_dir=FMU_DIR), stop_time=4.0)
    events = run_scenario(base)
    fine = run_scenario(with_overrides(base, record_step=1e-3))
    assert events.status == fine.status == "completed"
    on_grid = np.abs(fine.time * 1e3 - np.round(fine.time * 1e3)) < 1e-6
    assert on_grid.sum() >= 0.99 * 4000 and (~on_grid).sum() >= 0.95 * len(events.time)
    # within a wingbeat the instantaneous vx swings (the plot's thin line): it is recorded
    vx = fine.column("plant.vx")[(fine.time > 1.0) & (fine.time < 1.05)]
    assert np.ptp(vx) > 0.05
    np.testing.assert_allclose(fine.time[fine.events], events.time, rtol=0, atol=1e-12)
    for name in ("plant.vx_mean", "plant.chi_mean"):
        np.testing.assert_allclose(fine.column(name)[fine.events], events.column(name),
                                   rtol=0, atol=1e-9, err_msg=name)
