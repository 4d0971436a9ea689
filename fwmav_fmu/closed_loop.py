"""The closed loop in-process: plant + scheduled controller + reference, no FMI.

The same physics and control-law objects the FMUs wrap, stepped the way the orchestrator
steps the FMUs (controller first, then the plant, Gauss-Seidel), either at a fixed
communication step or from one half-wingbeat update to the next ("events"). Used by the
benchmark (the cost of FMI is the ratio of the two) and by tests.
"""
from __future__ import annotations

import numpy as np

from .control_law import GainSchedule, ScheduledController
from .params import Model
from .plant import SIMULATION_STEPS_PER_BEAT, Plant
from .reference import Profile

__all__ = ["run_closed_loop", "EVENT_MARGIN"]

EVENT_MARGIN = 1e-9      # s past each half-wingbeat crossing, so the crossing is really passed
COLUMNS = ("time", "vx", "vz", "chi", "vx_mean", "vz_mean", "chi_mean", "f", "phi0", "alpha0", "psi")


def run_closed_loop(model: Model, schedule: GainSchedule, profile: Profile, stop_time: float,
                    start_state, step: float = 1e-3, stepping: str = "fixed",
                    feedback: bool = True, steps_per_beat: int = SIMULATION_STEPS_PER_BEAT,
                    controller=None):
    """Simulate and return a dict of arrays (keys ``COLUMNS``) at the communication points.

    Parameters
    ----------
    start_state : (u, w, q, chi, x, z, psi) at t = 0
    step : communication step (fixed), or the largest step (events), s
    stepping : "fixed" or "events" (step to just past each crossing of a multiple of pi)
    feedback : False runs the trim controller (open loop)
    controller : another controller object with ``ScheduledController``'s interface (e.g.
        ``sampled_lqr.SampledLQRController``); ``schedule`` and ``feedback`` are then unused
    """
    if stepping not in ("fixed", "events"):
        raise ValueError(f"stepping = {stepping!r}: use 'fixed' or 'events'")
    plant = Plant(model, steps_per_beat)
    plant.reset(np.asarray(start_state, float))
    if controller is None:
        controller = ScheduledController(schedule, feedback=feedback)
    controller.reset(0.0, plant.state[6], profile.at(0.0))
    plant.controls[:] = controller.controls
    rows = []
    t = 0.0
    n_fixed = int(round(stop_time / step))
    k = 0
    while t < stop_time - 1e-12:
        controller.step(t, plant.state[6], plant.means, profile.at(t))
        plant.controls[:] = controller.controls
        if stepping == "fixed":
            k += 1
            t_next = stop_time if k >= n_fixed else k * step
        else:
            t_next = min(t + plant.time_to_next_crossing() + EVENT_MARGIN, t + step, stop_time)
        plant.advance(t_next)
        t = t_next
        vx, vz = plant.velocity()
        rows.append((t, vx, vz, plant.state[3], plant.means[4], plant.means[5], plant.means[3],
                     *plant.controls, plant.state[6]))
    data = np.array(rows)
    return {name: data[:, i] for i, name in enumerate(COLUMNS)}
