"""The controller FMUs' shared adapter over :class:`fwmav_fmu.control_law.ScheduledController`."""
from fwmav_fmu.slaves.base import ThinSlave
from fwmav_fmu.slaves.interface import CONTROLLER, CONTROLLER_INPUTS, CONTROLLER_MEANS


class ControllerSlave(ThinSlave):
    """Subclasses choose the law with ``make_controller(schedule)``."""

    def __init__(self, **kwargs):
        super().__init__(CONTROLLER, **kwargs)
        self.controller = None

    def make_controller(self, schedule):
        raise NotImplementedError

    def load_schedule(self, path):
        """The schedule file in the FMU's resources (default: ``gain_schedule.json``'s form)."""
        from fwmav_fmu.control_law import GainSchedule
        return GainSchedule.from_json(path)

    def initialize(self):
        from fwmav_fmu.errors import FwmavError
        from fwmav_fmu.reference import chi_reference
        self.require_finite(CONTROLLER_INPUTS)
        try:
            schedule = self.load_schedule(self.resources_dir / self.config["schedule"])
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
        sampled = self.controller.last_half
        self.controller.step(t, self.psi, [getattr(self, n) for n in CONTROLLER_MEANS], self.vx_ref)
        self.f, self.phi0, self.alpha0 = self.controller.controls.tolist()
        if self.controller.last_half != sampled:
            # renewed at the half-wingbeat sampling instants and held between, like the
            # commands: the recorded chi_ref does not depend on extra communication points
            self.chi_ref = self._chi_reference(self.vx_ref)

    def _core_state(self):
        return self.controller.get_state() if self.controller else None

    def _set_core_state(self, state):
        if state is not None:
            self.controller.set_state(state)
