"""FwmavPlant FMU: aerodynamics + 3-DOF rigid body (docs/interface.md). A thin adapter over
:class:`fwmav_fmu.plant.Plant`; all physics lives in fwmav_fmu."""
from pathlib import Path

import fwmav_boot

fwmav_boot.activate(Path(__file__).parent)

from fwmav_fmu.slaves.base import ThinSlave  # noqa: E402
from fwmav_fmu.plant import SIMULATION_STEPS_PER_BEAT  # noqa: E402
from fwmav_fmu.slaves.interface import (PLANT, PLANT_INPUTS, PLANT_START,  # noqa: E402
                                        PLANT_STEPS_PER_BEAT, PLANT_VEHICLE)


class FwmavPlant(ThinSlave):
    description = "Hawkmoth-like flapping-wing MAV, longitudinal 3-DOF, quasi-steady blade elements"

    def __init__(self, **kwargs):
        super().__init__(PLANT, **kwargs)
        self.register_integer_parameter(PLANT_STEPS_PER_BEAT,
                                        self.config.get("start", {}).get("steps_per_beat",
                                                                         SIMULATION_STEPS_PER_BEAT))
        self.plant = None

    def initialize(self):
        from fwmav_fmu.errors import FwmavError
        from fwmav_fmu.params import load_model
        from fwmav_fmu.plant import Plant
        self.require_finite(PLANT_START + PLANT_VEHICLE + ("aero_scale",) + PLANT_INPUTS)
        if self.steps_per_beat < 2 or self.steps_per_beat % 2:
            self.fail(f"steps_per_beat = {self.steps_per_beat}: must be an even integer >= 2")
        if not self.aero_scale > 0:
            self.fail(f"aero_scale = {self.aero_scale!r}: must be > 0")
        try:
            model = load_model(self.resources_dir / self.config["vehicle"],
                               self.resources_dir / self.config["coefficients"],
                               aero_scale=self.aero_scale)
            model = model.with_(**{name: getattr(self, name) for name in PLANT_VEHICLE})
            self.plant = Plant(model, self.steps_per_beat)
        except FwmavError as exc:
            self.fail(str(exc))
        self.plant.reset([getattr(self, name) for name in PLANT_START])
        self.require_finite(PLANT_INPUTS)
        if not self.f > 0:
            self.fail(f"f = {self.f!r} Hz: the stroke frequency must be > 0")
        self._read_inputs()
        self._write_outputs()

    def _read_inputs(self):
        # checked by Plant.advance, whose message names the variable and the value
        p = self.plant
        p.controls[:] = (self.f, self.phi0, self.alpha0)
        p.wind[:] = (self.wind_x, self.wind_z)

    def advance(self, t, h):
        if not self.started:
            self.plant.time = self.plant.start_time = t
            self.started = True
        self._read_inputs()
        self.plant.advance(t + h)
        self._write_outputs()

    def _write_outputs(self):
        p = self.plant
        self.u, self.w, self.q, self.chi, self.x, self.z, self.psi = p.state.tolist()
        self.vx, self.vz = p.velocity()
        (self.u_mean, self.w_mean, self.q_mean, self.chi_mean,
         self.vx_mean, self.vz_mean) = p.means.tolist()
        self.X, self.Z, self.M, self.J = p.loads()

    def _core_state(self):
        return self.plant.get_state() if self.plant else None

    def _set_core_state(self, state):
        if state is not None:
            self.plant.set_state(state)
