"""A controller that breaks the contract: it has no `q_mean` input and no `chi_ref` output."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class ToyBadController(Fmi2Slave):
    author = "orchestrator tests"
    description = "controller missing q_mean (contract check test)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name in ("vx_ref", "u_mean", "w_mean", "chi_mean", "vx_mean", "vz_mean", "psi"):
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        self.f, self.phi0, self.alpha0 = 30.0, 0.0, 0.0
        for name in ("f", "phi0", "alpha0"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
