"""The plant as a stateful integrator: what the FMU slave and in-process runs step.

It holds the state vector of :mod:`dynamics`, integrates it over any interval at constant
controls and wind, and keeps the means over the last completed wingbeat (psi from
(k-2) pi to k pi), renewed each time psi passes a multiple of pi (docs/interface.md). Until a
full wingbeat has been flown the means are those since the start (the instantaneous state
at the very start).
"""
from __future__ import annotations

import math

import numpy as np

from . import diagnostics
from .aero import wing_loads
from .dynamics import (GRID_STALLED, GRID_TOLERANCE, MEAN_NAMES, N_CROSSING_COLUMNS, N_STATE,
                       advance, global_velocity)
from .errors import FwmavError
from .params import Model

__all__ = ["Plant", "SIMULATION_STEPS_PER_BEAT"]

# RK4 steps a wingbeat when simulating flights: in the 18 s speed_profile closed loop, 64
# steps stay within 5e-6 m/s in vx and 1.5e-4 deg in chi of a converged (1600-step) run
# (bench/bench.py), 200 times inside the 1e-3 m/s / 0.05 deg accuracy target, at 0.64 of
# the cost of 100 steps. The trim search keeps 100 (trim.DEFAULT_STEPS_PER_BEAT).
SIMULATION_STEPS_PER_BEAT = 64


class Plant:
    """Integrates the vehicle; ``advance(t_end)`` at the held controls and wind.

    Parameters
    ----------
    model : vehicle, coefficient table, quadrature
    steps_per_beat : RK4 steps a wingbeat (even); see SIMULATION_STEPS_PER_BEAT
    """

    def __init__(self, model: Model, steps_per_beat: int = SIMULATION_STEPS_PER_BEAT):
        if steps_per_beat < 2 or steps_per_beat % 2:
            raise FwmavError(f"steps_per_beat = {steps_per_beat!r}: must be an even integer >= 2")
        self.model = model
        self.arrays = model.arrays()
        self._J_range = (float(model.table.J[0]), float(model.table.J[-1]))
        # J's denominator is the mean tip speed 4 phi_amp R f (Eq. 3): per Hz of f here
        self._tip_speed_per_hz = 4.0 * model.vehicle.phi_amp * model.vehicle.span
        self.steps_per_beat = int(steps_per_beat)
        self.controls = np.array([25.0, 0.0, math.pi / 2])
        self.wind = np.zeros(2)
        self._crossings = np.zeros((8, N_CROSSING_COLUMNS))
        self._loads = np.zeros(4)
        self._loads_valid = False
        self.reset(np.array([0.0, 0.0, 0.0, math.radians(70.0), 0.0, 0.0, 0.0]))

    def reset(self, state7, time=0.0):
        """Start from (u, w, q, chi, x, z, psi) at ``time``."""
        self.y = np.zeros(N_STATE)
        self.y[:7] = state7
        self.time = float(time)
        self.start_time = self.time
        # rows (t, psi, integrals) at the last crossings of a multiple of pi
        self.history = []
        u, w, q, chi = self.y[:4]
        self.means = np.array([u, w, q, chi, *global_velocity(u, w, chi)])
        self._clamp_warned = False
        self._loads_valid = False
        self._anchor = None     # (state, time, inputs) of the grid point before self.time
        self._crossings_flown = 0

    def advance(self, t_end):
        """Integrate to ``t_end`` (> time) at the held controls and wind.

        The RK4 grid is anchored in phase: a ``t_end`` between two grid points is reached by
        a shortened last step from the grid point before it, and that grid point's state is
        kept (``_anchor``). If the next call comes with the same controls and wind, it
        integrates on from the kept grid point, not from ``t_end``: a communication point
        at which no input changes (a recording point) then leaves the trajectory as it was
        without it, to rounding (the kept grid time is a sum of steps: about 1e-13 measured).
        Only a changed input starts the integration at ``t_end``.
        """
        f, phi0, alpha0 = self.controls.tolist()
        wind_x, wind_z = self.wind.tolist()
        if not (f * self._tip_speed_per_hz > 0 and math.isfinite(f + phi0 + alpha0 + wind_x + wind_z)):
            self._explain_bad_inputs(f, phi0, alpha0, wind_x, wind_z)
        if t_end - self.time <= 0:
            return
        inputs = (f, phi0, alpha0, wind_x, wind_z)
        self._rebase(inputs)
        omega = 2.0 * math.pi * f
        h_grid = 2.0 * math.pi / self.steps_per_beat
        psi = float(self.y[6])
        psi_end = psi + omega * (t_end - self.time)
        psi_grid = math.floor(psi_end / h_grid + GRID_TOLERANCE) * h_grid
        if psi_end - psi_grid <= GRID_TOLERANCE * h_grid:      # ends on a grid point
            self._integrate(t_end, f, phi0, alpha0, wind_x, wind_z)
            return
        if psi_grid > psi + GRID_TOLERANCE * h_grid:
            self._integrate(self.time + (psi_grid - psi) / omega, f, phi0, alpha0, wind_x, wind_z)
        y_grid, t_grid = self.y.copy(), self.time
        self._integrate(t_end, f, phi0, alpha0, wind_x, wind_z)
        self._anchor = (y_grid, t_grid, inputs, self.y.tobytes(), self.time)

    def _rebase(self, inputs):
        """Go back to the kept grid point if the inputs and the state are as the last call
        left them (:meth:`advance`)."""
        if self._anchor is not None:
            y_grid, t_grid, held, y_left, t_left = self._anchor
            # the same inputs, and the state as the last call left it (not reset or changed
            # from outside, e.g. a perturbation): integrate on from the grid point
            # (the state's bytes: an exact comparison, 20 times cheaper than array_equal)
            if inputs == held and self.time == t_left and self.y.tobytes() == y_left:
                self.y, self.time = y_grid.copy(), t_grid
            self._anchor = None

    def advance_to_crossing(self, t_end):
        """Integrate to ``t_end``, or stop at the next half-wingbeat crossing before it: the
        first time at which psi >= k pi (k pi is a grid point, so the crossing and its means
        are those of a step that ends there). Returns the time reached."""
        f, phi0, alpha0 = self.controls.tolist()
        wind_x, wind_z = self.wind.tolist()
        if not (f * self._tip_speed_per_hz > 0 and math.isfinite(f + phi0 + alpha0 + wind_x + wind_z)):
            self._explain_bad_inputs(f, phi0, alpha0, wind_x, wind_z)
        if t_end - self.time <= 0:
            return self.time
        self._rebase((f, phi0, alpha0, wind_x, wind_z))
        omega = 2.0 * math.pi * f
        psi, time = float(self.y[6]), self.time
        # the next multiple of pi as the grid point dynamics.advance lands on (k pi is grid
        # point k steps_per_beat / 2, computed as the integrator computes it)
        h_grid = 2.0 * math.pi / self.steps_per_beat
        half = self.steps_per_beat // 2
        target = ((math.floor(psi / h_grid + GRID_TOLERANCE) // half) + 1) * half * h_grid
        t_cross = time + (target - psi) / omega
        for _ in range(8):                  # the first double at which advance reaches k pi
            if psi + omega * (t_cross - time) >= target:
                break
            t_cross = math.nextafter(t_cross, math.inf)
        if t_cross >= t_end:
            self.advance(t_end)
            return self.time
        self.advance(t_cross)
        return self.time

    def half_wingbeats(self):
        """Number of half-wingbeat crossings (psi = k pi) flown since :meth:`reset`."""
        return self._crossings_flown

    def _integrate(self, t_end, f, phi0, alpha0, wind_x, wind_z):
        """The RK4 grid integration to ``t_end`` (:func:`dynamics.advance`), the crossings
        into ``history``, the means."""
        if t_end - self.time <= 0:
            return
        # the crossings ring (dynamics.advance): a step's memory does not depend on its
        # length (a buffer of 2 f dt rows was 2.7 PiB for a step of 1e12 s); the history
        # keeps the last 3 crossings, the ring the last 8
        n = advance(self.y, self.time, t_end, f, phi0, alpha0, wind_x, wind_z,
                    self.steps_per_beat, *self.arrays, self._crossings, self._loads)
        if n == GRID_STALLED:
            raise FwmavError(
                f"the RK4 phase grid stalls at psi = {float(self.y[6])!r} rad (a step from t = "
                f"{self.time:g} s): so far from psi = 0 the rounding of the grid points exceeds "
                f"the grid tolerance with steps_per_beat = {self.steps_per_beat} (fewer steps a "
                "wingbeat, or a reset of psi, help)")
        self._loads_valid = True
        self.time = float(t_end)
        if n:
            self._crossings_flown += n
            ring = self._crossings.shape[0]
            self.history = (self.history + [self._crossings[j % ring].copy()
                                            for j in range(max(0, n - 3), n)])[-3:]
            self._update_means()
        elif not self.history:
            self._running_means()
        if not math.isfinite(self.y[0] + self.y[1] + self.y[2] + self.y[3]):
            raise FwmavError(f"the state became non-finite at t = {self.time:g} s "
                             f"(u, w, q, chi = {self.y[:4].tolist()})")

    def time_to_next_crossing(self):
        """Time (s) until psi reaches the next multiple of pi at the held frequency."""
        psi = self.y[6]
        return ((math.floor(psi / math.pi) + 1) * math.pi - psi) / (2 * math.pi * self.controls[0])

    def _explain_bad_inputs(self, f, phi0, alpha0, wind_x, wind_z):
        if not (f > 0 and math.isfinite(f)):
            raise FwmavError(f"f = {f!r} Hz: the stroke frequency must be finite and > 0")
        if not f * self._tip_speed_per_hz > 0:
            v = self.model.vehicle
            raise FwmavError(f"phi_amp = {v.phi_amp!r} rad, f = {f!r} Hz: the mean tip speed "
                             f"4 phi_amp R f (R = {v.span!r} m) underflows to 0, so the advance "
                             "ratio J is undefined; phi_amp and f must be larger")
        for name, value in (("phi0", phi0), ("alpha0", alpha0), ("wind_x", wind_x),
                            ("wind_z", wind_z)):
            if not math.isfinite(value):
                raise FwmavError(f"{name} = {value!r}: must be finite")

    def _update_means(self):
        if len(self.history) >= 3:
            old, new = self.history[-3], self.history[-1]
            self.means = (new[2:] - old[2:]) / (new[0] - old[0])
        else:
            new = self.history[-1]
            if new[0] > self.start_time:
                self.means = new[2:] / (new[0] - self.start_time)

    def _running_means(self):
        if self.time > self.start_time:
            self.means = self.y[7:13] / (self.time - self.start_time)

    # ---- outputs
    @property
    def state(self):
        """(u, w, q, chi, x, z, psi)."""
        return self.y[:7]

    def velocity(self):
        return global_velocity(self.y[0], self.y[1], self.y[3])

    def loads(self):
        """X, Z, M (body axes) and J at the current state, with the inputs held over the
        last step (computed at the end of ``advance``; at the start, with the current ones)."""
        if not self._loads_valid:
            u, w, q, chi, _, _, psi = self.y[:7].tolist()
            f, phi0, alpha0 = self.controls.tolist()
            if not (f * self._tip_speed_per_hz > 0 and math.isfinite(f + phi0 + alpha0)):
                self._explain_bad_inputs(f, phi0, alpha0, *self.wind.tolist())
            self._loads[:] = wing_loads(u, w, q, chi, psi, f, phi0, alpha0, *self.wind.tolist(),
                                        *self.arrays)
            self._loads_valid = True
        X, Z, M, J = self._loads.tolist()
        if not self._clamp_warned and not self._J_range[0] <= J <= self._J_range[1]:
            diagnostics.warn(f"advance ratio J = {J:.3g} outside the coefficient table's "
                             f"range [{self._J_range[0]:g}, {self._J_range[1]:g}]: "
                             "coefficients clamped", stacklevel=2)
            self._clamp_warned = True
        return X, Z, M, J

    def mean_dict(self):
        return dict(zip(MEAN_NAMES, self.means.tolist()))

    # ---- state save / restore (FMI get/set FMU state)
    def get_state(self):
        anchor = None if self._anchor is None else tuple(
            a.copy() if isinstance(a, np.ndarray) else a for a in self._anchor)
        return (self.y.copy(), self.time, self.start_time, [h.copy() for h in self.history],
                self.means.copy(), self.controls.copy(), self.wind.copy(), self._loads.copy(),
                self._loads_valid, anchor, self._crossings_flown)

    def set_state(self, state):
        (y, self.time, self.start_time, history, means, controls, wind, loads, valid, anchor,
         self._crossings_flown) = state
        self.y, self.history, self.means = y.copy(), [h.copy() for h in history], means.copy()
        self.controls, self.wind = controls.copy(), wind.copy()
        self._loads, self._loads_valid = loads.copy(), valid
        self._anchor = None if anchor is None else tuple(
            a.copy() if isinstance(a, np.ndarray) else a for a in anchor)
