"""GustWind FMU: a discrete gust (step or 1-cosine) as wind_x, wind_z (global frame, Z
down). A thin adapter over :class:`fwmav_fmu.gusts.Gust`."""
from pathlib import Path

import fwmav_boot

fwmav_boot.activate(Path(__file__).parent)

from fwmav_fmu.slaves.base import ThinSlave  # noqa: E402
from fwmav_fmu.slaves.interface import WIND, WIND_SHAPE  # noqa: E402

PARAMETERS = ("amplitude_x", "amplitude_z", "start_time", "duration")


class GustWind(ThinSlave):
    description = "Discrete gust (step or 1-cosine): air velocity in the global frame, Z down"

    def __init__(self, **kwargs):
        super().__init__(WIND, **kwargs)
        self.register_string_parameter(WIND_SHAPE, self.config.get("shape", "none"))
        self.gust = None
        self.experiment_start = 0.0

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.experiment_start = float(start_time)

    def initialize(self):
        from fwmav_fmu.gusts import Gust, GustError
        self.require_finite(PARAMETERS)
        try:
            self.gust = Gust(self.shape, *(getattr(self, n) for n in PARAMETERS))
        except GustError as exc:
            self.fail(str(exc))
        self.wind_x, self.wind_z = self.gust.wind(self.experiment_start)

    def advance(self, t, h):
        self.started = True
        self.wind_x, self.wind_z = self.gust.wind(t + h)

    def _core_state(self):
        return None
