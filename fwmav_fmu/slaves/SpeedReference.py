"""SpeedReference FMU: a piecewise-linear vx_ref(t) from a 'time:value, ...' string."""
from pathlib import Path

import fwmav_boot

fwmav_boot.activate(Path(__file__).parent)

from fwmav_fmu.slaves.base import ThinSlave  # noqa: E402
from fwmav_fmu.slaves.interface import REFERENCE, REFERENCE_PROFILE  # noqa: E402


class SpeedReference(ThinSlave):
    description = "Piecewise-linear reference forward speed"

    def __init__(self, **kwargs):
        super().__init__(REFERENCE, **kwargs)
        self.register_string_parameter(REFERENCE_PROFILE, self.config.get("profile", "0:0"))
        self.profile_points = None

    def initialize(self):
        from fwmav_fmu.reference import ProfileError, parse_profile
        try:
            self.profile_points = parse_profile(self.profile)
        except ProfileError as exc:
            self.fail(f"profile = {self.profile!r}: {exc}")
        self.vx_ref = self.profile_points.at(0.0)

    def advance(self, t, h):
        if not self.started:
            self.vx_ref = self.profile_points.at(t)
            self.started = True
        self.vx_ref = self.profile_points.at(t + h)

    def _core_state(self):
        return self.profile
