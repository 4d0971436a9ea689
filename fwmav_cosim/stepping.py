"""The step policy: when the next communication point is, and in which order the FMUs step
and exchange (fixed or event stepping x Gauss-Seidel or Jacobi).

Gauss-Seidel runs the FMUs in the order ``controller`` -> ``plant`` -> other roles
(``reference``, any extra FMU), each passing its outputs on after it steps. The controller
thus samples the plant's state and the reference at the start of a step, and the plant
integrates over the same step with the command computed from them: a sampled-data
controller without added delay (the plant has no direct feedthrough, so there is no
algebraic loop). Sources step last, so their values at t + h reach the others at the start
of the next step, not a step early. Jacobi steps every FMU from the values exchanged at the
start of the step and exchanges after all have stepped, which delays every connection by
one communication step (it is what libcosim's fixed-step algorithm does).

``stepping = "events"`` steps to just past the plant's next psi crossing of a multiple of
pi (:func:`event_step`), capped by ``step`` and the stop time: one communication step a half
wingbeat. With Gauss-Seidel the controller's update at the start of the step reaches the
plant before it steps; ``event_slack`` (default 1e-3) lengthens the step so that the
crossing is passed even if that update lowered f (a lower f by more than the slack gives a
short extra step, still correct); the controller then acts at most a fraction ``slack`` of a
half wingbeat late. With Jacobi the command would reach the plant a whole step late, so each
event step is followed by a *settle* step of one margin, in which the command arrives; the
next H is computed with the f the plant will fly.

``record_step`` (event stepping only) adds communication points on a fixed grid
t0 + k record_step, so the instantaneous outputs are recorded within the wingbeat (the
paper's Fig. 6). The controller still acts at its half-wingbeat events, at the instants (to an ulp)
it would without ``record_step``: an event step's end is computed where the step starts, and
the grid points cut into it end where it would have (nothing between them changes psi's
rate: f changes only at the controller's updates).

The same crossing formula is ``fwmav_fmu.plant.Plant.time_to_next_crossing`` on the physics
side (the orchestrator imports nothing from ``fwmav_fmu``); a test checks they agree.

FMI 3.0 event stepping (``fmi_version = 3``, :meth:`StepPolicy.step`) predicts nothing: the
plant returns early from ``fmi3DoStep`` at its crossing (``lastSuccessfulTime``, where
psi = k pi) and asks for event handling. Each step steps the plant first, over at most
``step`` (and to the next ``record_step`` point), then the other FMUs to the time it
reached, then exchanges; at the start of the next step every FMU enters Event Mode, the
controller acts on the values of the crossing instant (``fmi3UpdateDiscreteStates``), its
command is exchanged and all return to Step Mode. The row recorded at the crossing is taken
before that update (the values just before the event, as with FMI 2.0, whose rows show the
command held over the step that ends there). One communication point a half wingbeat, and
the controller acts at the crossing itself, not ``slack`` after it.
"""

import math

__all__ = ["gauss_seidel_order", "event_step", "StepPolicy", "EVENT_READS", "step_plant"]

EVENT_READS = {"plant": ["psi"]}
"""Outputs the event policy reads at every step (besides the plant's ``f`` input)."""


def gauss_seidel_order(roles):
    """Gauss-Seidel stepping order: controller, then plant, then the other roles (sources).

    Parameters
    ----------
    roles : iterable of str

    Returns
    -------
    list of str
    """
    roles = list(roles)
    head = [r for r in ("controller", "plant") if r in roles]
    return head + [r for r in roles if r not in head]


def event_step(psi, f, max_step, margin, slack=0.0):
    """Length of the step that takes the plant just past its next crossing of k pi.

    Parameters
    ----------
    psi : float
        Current wing phase, rad.
    f : float
        Current stroke frequency, Hz; if not > 0 the step is ``max_step``.
    max_step : float
        Cap on the step, s.
    margin : float
        Added to the time to the crossing, s.
    slack : float, optional
        Relative lengthening of the time to the crossing (0: none).

    Returns
    -------
    float
        ``min(max_step, (k pi - psi) / (2 pi f) (1 + slack) + margin)`` with
        ``k = floor(psi/pi) + 1``.
    """
    if not (f > 0.0 and math.isfinite(psi)):
        return max_step
    k = math.floor(psi / math.pi) + 1
    return min(max_step, (k * math.pi - psi) / (2.0 * math.pi * f) * (1.0 + slack) + margin)


class StepPolicy:
    """Communication points and the stepping order of one run.

    Parameters
    ----------
    scenario : scenario.Scenario
    """

    def __init__(self, scenario):
        self.scenario = scenario
        self.events = scenario.stepping == "events"
        self.jacobi = scenario.algorithm == "jacobi"
        self.also_read = EVENT_READS if self.events else {}
        self.record_step = scenario.record_step if self.events else None
        self._settle = False
        self.early_return = scenario.stepping == "events" and \
            getattr(scenario, "fmi_version", 2) == 3
        self._pending_event = False
        self._target, self._crossing, self._target_settle = None, None, False
        self.last_was_record_point = False
        """bool: the last :meth:`next_time` was a ``record_step`` grid point cut into an
        event step (recorded, but not a point the run's own stepping would have)."""
        t0, step, stop = scenario.start_time, scenario.step, scenario.stop_time
        self._n_fixed = max(1, int(round((stop - t0) / step)))
        if t0 + self._n_fixed * step < stop - 1e-9 * step:
            self._n_fixed += 1

    def next_time(self, t, n_steps, exchange):
        """The communication point after ``t``, ``n_steps`` steps having been taken."""
        sc = self.scenario
        self.last_was_record_point = False
        if not self.events:
            t_next = min(sc.start_time + (n_steps + 1) * sc.step, sc.stop_time)
            return sc.stop_time if n_steps + 1 >= self._n_fixed else t_next
        if self._target is None:
            self._target, self._crossing, self._target_settle = self._event_target(t, exchange)
        t_next, settle = self._target, self._target_settle
        if self.record_step:
            grid = sc.start_time + (math.floor((t - sc.start_time) / self.record_step + 1e-9) + 1) \
                * self.record_step
            # only before the crossing: a point between the crossing and the step's end
            # (the slack) would let the controller act there, earlier than without it
            if grid < t_next - 1e-12 and grid < self._crossing:
                # a recording point cut into the event step; the step still ends where it
                # would without it (the target was computed at the step's start, and nothing
                # between changes psi's rate), so the controller acts at the same instants
                self.last_was_record_point = grid < sc.stop_time
                return min(grid, sc.stop_time)
        self._target = None
        self._settle = settle
        return sc.stop_time if t_next > sc.stop_time - sc.event_margin else t_next

    def _event_target(self, t, exchange):
        """Where the event step that starts at ``t`` ends, when psi crosses k pi in it (its
        end if it has no crossing), and the next settle flag."""
        sc = self.scenario
        psi = exchange.output("plant", "psi")
        f = exchange.input("plant", "f")
        settle = self._settle
        if self.jacobi:
            # after a crossing, a settle step of one margin lets the controller act on it
            # and its command reach the plant, so the next H uses the f the plant will fly
            h = sc.event_margin if settle else event_step(psi, f, sc.step, sc.event_margin)
            settle = not settle and h < sc.step
        else:
            h = event_step(psi, f, sc.step, sc.event_margin, sc.event_slack)
        crossing = t + event_step(psi, f, math.inf, 0.0) if f > 0 else t + h
        return t + h, min(crossing, t + h), settle

    def step(self, order, exchange, t, n_steps):
        """Take the communication step that starts at ``t`` (``n_steps`` taken so far):
        step every instance of ``order`` and exchange; returns the time reached."""
        if self.early_return:
            return self._early_return_step(order, exchange, t)
        t_next = self.next_time(t, n_steps, exchange)
        self.advance(order, exchange, t, t_next - t)
        return t_next

    def _early_return_step(self, order, exchange, t):
        """FMI 3.0: the event the last step ended at, then a step the plant may end early."""
        sc = self.scenario
        if self._pending_event:
            for inst in order:
                inst.handle_event()
            exchange.clock = t          # the commands of the event at t are issued at t
            for inst in order:
                exchange.transfer(inst.role)
            self._pending_event = False
        end = min(t + sc.step, sc.stop_time)
        grid = None
        if self.record_step:
            grid = sc.start_time + (math.floor((t - sc.start_time) / self.record_step + 1e-9) + 1) \
                * self.record_step
            end = min(end, grid)
        if sc.stop_time - end < sc.event_margin:
            end = sc.stop_time
        plant = next(inst for inst in order if inst.role == "plant")
        exchange.clock = t
        event, reached = step_plant(plant, exchange, t, end, early_return=True)
        for inst in order:
            if inst is not plant:
                inst.do_step(t, reached - t)
        for inst in order:
            exchange.transfer(inst.role)
        self._pending_event = event
        self.last_was_record_point = not event and grid is not None and reached == grid \
            and reached < sc.stop_time
        return reached

    def advance(self, order, exchange, t, h):
        """Step every instance of ``order`` over [t, t + h] and exchange, per the algorithm."""
        if self.jacobi:
            for inst in order:
                inst.do_step(t, h)
            for inst in order:
                exchange.fetch(inst.role)
            for inst in order:
                exchange.push(inst.role)
        else:
            exchange.clock = t          # the controller's commands hold from the step's start
            delayed = exchange.delayed
            for inst in order:
                if delayed and inst.role == "plant":
                    step_plant(inst, exchange, t, t + h)
                else:
                    inst.do_step(t, h)
                exchange.transfer(inst.role)


def step_plant(plant, exchange, t, end, early_return=False):
    """Step the plant from ``t`` to ``end``, cut where a delayed command arrives
    (:class:`exchange.Actuation`): the command is written there and the plant steps on.
    Returns (event, time reached): with ``early_return`` (FMI 3.0) the plant may stop at
    its crossing (event True) before ``end``."""
    exchange.deliver(t)
    while True:
        arrival = exchange.next_arrival() if exchange.delayed else None
        stop = end if arrival is None or arrival >= end else arrival
        if early_return:
            event, reached = plant.do_step_events(t, stop - t)
            if reached >= t + (stop - t):
                reached = stop          # not t + (stop - t), which may miss stop by an ulp
            if event or reached < stop:
                return event, reached
        else:
            plant.do_step(t, stop - t)
            event, reached = False, stop
        if stop == end:
            return event, reached
        t = reached
        exchange.deliver(t)
