"""FwmavSampledLQR FMU: sampled-data LQR with integral action, designed on the periodic
half-wingbeat maps of the trim orbit (fwmav_fmu/sampled_lqr.py, Eqs. S5-S7). Honours the FwmavController contract (docs/interface.md)."""
from pathlib import Path

import fwmav_boot

fwmav_boot.activate(Path(__file__).parent)

from fwmav_fmu.slaves.controller_base import ControllerSlave  # noqa: E402


class FwmavSampledLQR(ControllerSlave):
    description = "sampled-data LQR on the periodic half-wingbeat model (sampled_lqr_schedule.json)"

    def load_schedule(self, path):
        from fwmav_fmu.sampled_lqr import SampledSchedule
        return SampledSchedule.from_json(path)

    def make_controller(self, schedule):
        from fwmav_fmu.sampled_lqr import SampledLQRController
        return SampledLQRController(schedule)
