"""FixedGainController FMU: LQR with the hover gains at every speed (trims still scheduled). Honours the FwmavController contract (docs/interface.md)."""
from pathlib import Path

import fwmav_boot

fwmav_boot.activate(Path(__file__).parent)

from fwmav_fmu.slaves.controller_base import ControllerSlave  # noqa: E402


class FixedGainController(ControllerSlave):
    description = "LQR with the hover gains at every speed (trims still scheduled)"

    def make_controller(self, schedule):
        from fwmav_fmu.control_law import ScheduledController
        return ScheduledController(schedule.restricted_to(0.0))
