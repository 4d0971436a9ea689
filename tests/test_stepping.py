"""The event-step formula exists on both sides of the FMI boundary (the orchestrator imports
nothing from fwmav_fmu): orchestrator.stepping.event_step for the master and the bench,
fwmav_fmu.plant.Plant.time_to_next_crossing for the in-process loop. They must agree."""
import math

import numpy as np
import pytest

from fwmav_fmu.plant import Plant
from orchestrator.stepping import event_step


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
