"""Toy controller honouring the controller contract (docs/interface.md), for orchestrator tests.

Updates f, phi0, alpha0 once every half wingbeat (when the psi input has crossed a multiple of
pi) from the wingbeat means, and counts its updates in the extra output ``n_updates``.
"""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Real

_CHI0 = math.radians(70.0)


class ToyFwmavController(Fmi2Slave):
    author = "orchestrator tests"
    description = "toy controller with the FwmavController interface"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.vx_ref = 0.0
        self.u_mean = self.w_mean = self.q_mean = self.vx_mean = self.vz_mean = self.psi = 0.0
        self.chi_mean = _CHI0
        for name in ("vx_ref", "u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean", "vz_mean",
                     "psi"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        self.f, self.phi0, self.alpha0, self.chi_ref = 30.0, 0.0, 0.0, _CHI0
        self.n_updates = 0.0
        for name in ("f", "phi0", "alpha0", "chi_ref", "n_updates"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        self._k_last = 0
        self._integral = 0.0

    def exit_initialization_mode(self):
        self._k_last = math.floor(self.psi / math.pi + 1e-9)
        self.chi_ref = _CHI0 - math.radians(20.0) * self.vx_ref

    def do_step(self, current_time, step_size):
        k = math.floor(self.psi / math.pi + 1e-9)
        if k > self._k_last:
            self._k_last = k
            self.n_updates += 1.0
            self.chi_ref = _CHI0 - math.radians(20.0) * self.vx_ref
            err = self.vx_ref - self.vx_mean
            self._integral += 0.3 * err * 0.5 / max(self.f, 1.0)
            self.alpha0 = 0.125 * self.vx_ref + 0.2 * err + self._integral
            self.f = 30.0 + 2.0 * self.w_mean
            phi0_trim = 6.0 * (self.chi_ref - _CHI0) / 40.0
            self.phi0 = phi0_trim + 0.1 * (self.chi_ref - self.chi_mean) - 0.01 * self.q_mean
        return True
