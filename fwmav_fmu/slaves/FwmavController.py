"""FwmavController FMU: gain-scheduled LQR with integral action (paper Eq. 17). Honours the FwmavController contract (docs/interface.md)."""
from pathlib import Path

import fwmav_boot

fwmav_boot.activate(Path(__file__).parent)

from fwmav_fmu.slaves.controller_base import ControllerSlave  # noqa: E402


class FwmavController(ControllerSlave):
    description = "gain-scheduled LQR with integral action (paper Eq. 17)"

    def make_controller(self, schedule):
        from fwmav_fmu.control_law import ScheduledController
        return ScheduledController(schedule)
