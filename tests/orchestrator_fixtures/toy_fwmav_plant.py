"""Toy plant honouring the plant contract (docs/interface.md), for orchestrator tests.

Not the vehicle model: a stable linear toy with a wingbeat-periodic forcing, so that the
wingbeat means and the psi crossings behave like the real plant's. vx = u and vz = w (toy).
A parameter ``fail_at`` (s, default -1 = never) makes ``do_step`` raise once the
communication time reaches it, to test the master's error path.
"""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

_MEAN_NAMES = ("u", "w", "q", "chi", "vx", "vz")
_CHI0 = math.radians(70.0)
_DT_MAX = 1e-3


class ToyFwmavPlant(Fmi2Slave):
    author = "orchestrator tests"
    description = "toy plant with the FwmavPlant interface"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.f, self.phi0, self.alpha0, self.wind_x, self.wind_z = 30.0, 0.0, 0.0, 0.0, 0.0
        for name in ("f", "phi0", "alpha0", "wind_x", "wind_z"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        self.u_start = self.w_start = self.q_start = 0.0
        self.chi_start = _CHI0
        self.x_start = self.z_start = self.psi_start = 0.0
        self.fail_at = -1.0
        for name in ("u_start", "w_start", "q_start", "chi_start", "x_start", "z_start",
                     "psi_start", "fail_at"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        self.u = self.w = self.q = self.vx = self.vz = self.x = self.z = self.psi = 0.0
        self.chi = _CHI0
        self.X = self.Z = self.M = self.J = 0.0
        for name in ("u", "w", "q", "chi", "vx", "vz", "x", "z", "psi", "X", "Z", "M", "J"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        for name in _MEAN_NAMES:
            setattr(self, name + "_mean", 0.0)
            self.register_variable(Real(name + "_mean", causality=Fmi2Causality.output))
        self._acc_cur = [0.0] * 4
        self._acc_prev = [0.0] * 4
        self._t_cur = 0.0
        self._t_prev = 0.0
        self._k_last = 0

    def exit_initialization_mode(self):
        self.u, self.w, self.q, self.chi = self.u_start, self.w_start, self.q_start, self.chi_start
        self.x, self.z, self.psi = self.x_start, self.z_start, self.psi_start
        self._k_last = math.floor(self.psi / math.pi)
        self._outputs()
        for name in _MEAN_NAMES:
            setattr(self, name + "_mean", getattr(self, name))

    def _deriv(self, y, psi):
        u, w, q, chi = y[0], y[1], y[2], y[3]
        du = -0.5 * u + 4.0 * self.alpha0 + 0.5 * self.wind_x + 0.3 * math.sin(psi)
        dw = -0.5 * w - 0.2 * (self.f - 30.0) + 0.5 * self.wind_z + 0.3 * math.cos(psi)
        dq = -3.0 * q - 6.0 * (chi - _CHI0) + 40.0 * self.phi0 + 5.0 * math.sin(psi)
        return [du, dw, dq, q, u, w, u, w, q, chi]

    def _rk4(self, dt):
        y0 = [self.u, self.w, self.q, self.chi, self.x, self.z, 0.0, 0.0, 0.0, 0.0]
        om = 2.0 * math.pi * self.f
        k1 = self._deriv(y0, self.psi)
        k2 = self._deriv([a + 0.5 * dt * b for a, b in zip(y0, k1)], self.psi + 0.5 * dt * om)
        k3 = self._deriv([a + 0.5 * dt * b for a, b in zip(y0, k2)], self.psi + 0.5 * dt * om)
        k4 = self._deriv([a + dt * b for a, b in zip(y0, k3)], self.psi + dt * om)
        y = [a + dt / 6.0 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(y0, k1, k2, k3, k4)]
        self.u, self.w, self.q, self.chi, self.x, self.z = y[:6]
        for i in range(4):
            self._acc_cur[i] += y[6 + i]
        self._t_cur += dt
        self.psi += om * dt

    def _close_half_wingbeat(self):
        total = self._t_prev + self._t_cur
        means = [(a + b) / total for a, b in zip(self._acc_prev, self._acc_cur)]
        self.u_mean, self.w_mean, self.q_mean, self.chi_mean = means
        self.vx_mean, self.vz_mean = self.u_mean, self.w_mean
        self._acc_prev, self._t_prev = self._acc_cur, self._t_cur
        self._acc_cur, self._t_cur = [0.0] * 4, 0.0

    def _outputs(self):
        self.vx, self.vz = self.u, self.w
        self.X, self.Z, self.M = -0.5 * self.u, -0.5 * self.w, -3.0 * self.q
        self.J = 0.0

    def do_step(self, current_time, step_size):
        if 0.0 <= self.fail_at <= current_time:
            raise RuntimeError(f"toy plant: injected failure at t={current_time:.6f}")
        remaining = step_size
        om = 2.0 * math.pi * self.f
        while remaining > 1e-15:
            dt = min(_DT_MAX, remaining)
            if om > 0.0:
                t_cross = ((self._k_last + 1) * math.pi - self.psi) / om
                if t_cross <= dt:
                    self._rk4(t_cross)
                    self._k_last += 1
                    self.psi = self._k_last * math.pi
                    self._close_half_wingbeat()
                    remaining -= t_cross
                    continue
            self._rk4(dt)
            remaining -= dt
        self._outputs()
        return True
