"""TrimController FMU: open loop: holds the scheduled trim controls, no feedback. Honours the FwmavController contract (docs/interface.md)."""
from pathlib import Path

import fwmav_boot

fwmav_boot.activate(Path(__file__).parent)

from fwmav_fmu.slaves.controller_base import ControllerSlave  # noqa: E402


class TrimController(ControllerSlave):
    description = "open loop: holds the scheduled trim controls, no feedback"

    def make_controller(self, schedule):
        from fwmav_fmu.control_law import ScheduledController
        return ScheduledController(schedule, feedback=False)
