"""The slaves, whatever the FMI version: thin adapters from the FMU ports of
:mod:`interface` to the physics in ``fwmav_fmu`` (all physics lives there).

Each adapter is mixed with a family in the slave script that the packaging writes for each
FMU (:mod:`.scripts`): ``class FwmavPlant(PlantAdapter, ThinSlave)`` for FMI 2.0,
``class FwmavPlant(PlantAdapter, ThinSlave3)`` for FMI 3.0.
"""
from .core import by_files
from .interface import (CONTROLLER, CONTROLLER_INPUTS, CONTROLLER_MEANS, PLANT, PLANT_INPUTS,
                        PLANT_START, PLANT_STEPS_PER_BEAT, PLANT_VEHICLE, REFERENCE,
                        REFERENCE_PROFILE, WIND, WIND_SHAPE)


_MODELS = {}
"""by_files cache of PlantAdapter.initialize: the vehicle model of (vehicle file, K(J) table),
unscaled; reading the vehicle TOML and the table took 1.1 ms of every run of a Monte Carlo
worker (whose aero_scale is sampled: the scale is applied to the kept model, not a key of
it). A Model is frozen; the plant copies what it integrates."""


class PlantAdapter:
    """FwmavPlant: aerodynamics + 3-DOF rigid body over :class:`fwmav_fmu.plant.Plant`.

    Its events are the half-wingbeat crossings psi = k pi, where the controllers act (paper
    Eq. 17): with ``stop_at_events`` (an FMI 3.0 host that allows early return) a step ends
    at the next one, at the first instant the plant's psi is >= k pi."""
    description = "Hawkmoth-like flapping-wing MAV, longitudinal 3-DOF, quasi-steady blade elements"
    CORE_OBJECTS = ("plant",)

    def __init__(self, **kwargs):
        self.plant = None
        super().__init__(PLANT, **kwargs)

    def register_extra_ports(self):
        from ..plant import SIMULATION_STEPS_PER_BEAT
        self.register_integer_parameter(PLANT_STEPS_PER_BEAT,
                                        self.config.get("start", {}).get("steps_per_beat",
                                                                         SIMULATION_STEPS_PER_BEAT))

    def initialize(self):
        from ..errors import FwmavError
        from ..params import load_model
        from ..plant import Plant
        self.require_finite(PLANT_START + PLANT_VEHICLE + ("aero_scale",) + PLANT_INPUTS)
        if self.steps_per_beat < 2 or self.steps_per_beat % 2:
            self.fail(f"steps_per_beat = {self.steps_per_beat}: must be an even integer >= 2")
        if not self.aero_scale > 0:
            self.fail(f"aero_scale = {self.aero_scale!r}: must be > 0")
        try:
            files = (self.resources_dir / self.config["vehicle"],
                     self.resources_dir / self.config["coefficients"])
            model = by_files(_MODELS, files, lambda: load_model(*files), limit=64)
            model = model.with_(aero_scale=float(self.aero_scale),
                                **{name: getattr(self, name) for name in PLANT_VEHICLE})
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
        controls, wind = self.plant.controls, self.plant.wind
        controls[0], controls[1], controls[2] = self.f, self.phi0, self.alpha0
        wind[0], wind[1] = self.wind_x, self.wind_z

    def advance(self, t, h):
        if not self.started:
            self.plant.time = self.plant.start_time = t
            self.started = True
        self._read_inputs()
        half_before = self.plant.half_wingbeats()
        if self.stop_at_events:
            end = self.plant.advance_to_crossing(t + h)
            if end < t + h:
                self.event_end = end
        else:
            self.plant.advance(t + h)
        self.event_passed = self.plant.half_wingbeats() > half_before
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


_SCHEDULES = {}
"""by_files cache of ControllerAdapter._schedule: the schedule of (file, load_schedule)."""


class ControllerAdapter:
    """The controllers over :class:`fwmav_fmu.control_law.HalfWingbeatClock` laws; a law
    mixin chooses the law with ``make_controller(schedule)``.

    The law acts when psi has passed a multiple of pi: at the start of a step (any host,
    any version), or in FMI 3.0 Event Mode (``update_discrete_states``) at the plant's
    crossing event, with the inputs of that instant."""
    CORE_OBJECTS = ("controller", "_chi_reference")

    def __init__(self, **kwargs):
        self.controller = None
        super().__init__(CONTROLLER, **kwargs)

    def make_controller(self, schedule):
        raise NotImplementedError

    def load_schedule(self, path):
        """The schedule file in the FMU's resources (default: ``gain_schedule.json``'s form)."""
        from ..control_law import GainSchedule
        return GainSchedule.from_json(path)

    def _schedule(self, path):
        """``load_schedule(path)``, parsed once per process while the file is unchanged: a
        slave is initialised again after every fmi2Reset (each run of a Monte Carlo worker),
        and the schedule's JSON took 5 ms of a 4 s hover run to parse."""
        import copy
        schedule = by_files(_SCHEDULES, (path,), lambda: self.load_schedule(path),
                            type(self).load_schedule, limit=64)
        # a shallow copy each: the tables are shared (read-only), a schedule's own state
        # (its warned-once flag for a speed outside it) is the instance's
        return copy.copy(schedule)

    def initialize(self):
        from ..errors import FwmavError
        from ..reference import chi_reference
        self.require_finite(CONTROLLER_INPUTS)
        try:
            schedule = self._schedule(self.resources_dir / self.config["schedule"])
        except FwmavError as exc:
            self.fail(str(exc))
        self.controller = self.make_controller(schedule)
        self.controller.reset(0.0, self.psi, self.vx_ref)
        self.f, self.phi0, self.alpha0 = self.controller.controls.tolist()
        self.chi_ref = chi_reference(self.vx_ref)
        self._chi_reference = chi_reference

    def advance(self, t, h):
        self.require_finite(CONTROLLER_INPUTS)
        if not self.started:
            self.controller.reset(t, self.psi, self.vx_ref)
            self.started = True
        self._act(t)

    def _act(self, t):
        sampled = self.controller.last_half
        self.controller.step(t, self.psi, self.values_of(CONTROLLER_MEANS), self.vx_ref)
        self.f, self.phi0, self.alpha0 = self.controller.controls.tolist()
        if self.controller.last_half != sampled:
            # renewed at the half-wingbeat sampling instants and held between, like the
            # commands: the recorded chi_ref does not depend on extra communication points
            self.chi_ref = self._chi_reference(self.vx_ref)

    def on_event(self):
        """At an event (FMI 3.0 Event Mode, at ``self.time``): act on the inputs of now."""
        self.require_finite(CONTROLLER_INPUTS)
        if self.started:
            self._act(self.time)
            self.check_outputs()

    def _core_state(self):
        return self.controller.get_state() if self.controller else None

    def _set_core_state(self, state):
        if state is not None:
            self.controller.set_state(state)


class ScheduledLaw:
    """FwmavController: gain-scheduled LQR with integral action (paper Eq. 17)."""
    description = "gain-scheduled LQR with integral action (paper Eq. 17)"

    def make_controller(self, schedule):
        from ..control_law import ScheduledController
        return ScheduledController(schedule)


class TrimLaw:
    """TrimController: open loop, the scheduled trim controls without feedback."""
    description = "open loop: holds the scheduled trim controls, no feedback"

    def make_controller(self, schedule):
        from ..control_law import ScheduledController
        return ScheduledController(schedule, feedback=False)


class FixedGainLaw:
    """FixedGainController: the hover gains at every speed (trims still scheduled)."""
    description = "LQR with the hover gains at every speed (trims still scheduled)"

    def make_controller(self, schedule):
        from ..control_law import ScheduledController
        return ScheduledController(schedule.restricted_to(0.0))


class SampledLaw:
    """FwmavSampledLQR: sampled-data LQR with integral action, designed on the periodic
    half-wingbeat maps of the trim orbit (fwmav_fmu/sampled_lqr.py, Eqs. S5-S7)."""
    description = "sampled-data LQR on the periodic half-wingbeat model (sampled_lqr_schedule.json)"

    def load_schedule(self, path):
        from ..sampled_lqr import SampledSchedule
        return SampledSchedule.from_json(path)

    def make_controller(self, schedule):
        from ..sampled_lqr import SampledLQRController
        return SampledLQRController(schedule)


class ReferenceAdapter:
    """SpeedReference: a piecewise-linear vx_ref(t) from a 'time:value, ...' string."""
    description = "Piecewise-linear reference forward speed"
    CORE_OBJECTS = ("profile_points",)

    def __init__(self, **kwargs):
        self.profile_points = None
        super().__init__(REFERENCE, **kwargs)

    def register_extra_ports(self):
        self.register_string_parameter(REFERENCE_PROFILE, self.config.get("profile", "0:0"))

    def initialize(self):
        from ..reference import ProfileError, parse_profile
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


GUST_PARAMETERS = ("amplitude_x", "amplitude_z", "start_time", "duration")


class GustAdapter:
    """GustWind: a discrete gust (step or 1-cosine) as wind_x, wind_z (global frame, Z
    down) over :class:`fwmav_fmu.gusts.Gust`."""
    description = "Discrete gust (step or 1-cosine): air velocity in the global frame, Z down"
    CORE_OBJECTS = ("gust", "experiment_start")

    def __init__(self, **kwargs):
        self.gust = None
        self.experiment_start = 0.0
        super().__init__(WIND, **kwargs)

    def register_extra_ports(self):
        self.register_string_parameter(WIND_SHAPE, self.config.get("shape", "none"))

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        super().setup_experiment(start_time)
        self.experiment_start = float(start_time)

    def initialize(self):
        from ..gusts import Gust, GustError
        self.require_finite(GUST_PARAMETERS)
        try:
            self.gust = Gust(self.shape, *(getattr(self, n) for n in GUST_PARAMETERS))
        except GustError as exc:
            self.fail(str(exc))
        self.wind_x, self.wind_z = self.gust.wind(self.experiment_start)

    def advance(self, t, h):
        self.started = True
        self.wind_x, self.wind_z = self.gust.wind(t + h)

    def _core_state(self):
        return None
