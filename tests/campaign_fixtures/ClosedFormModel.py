"""A test FMU whose outputs are closed-form functions of its parameters, to check the
sensitivity estimators through the campaign path (tests/test_sensitivity.py).

- ``ishigami`` = sin x1 + a sin^2 x2 + b x3^4 sin x1 (a = 7, b = 0.1), the Ishigami function;
- ``linear`` = 2 x1 - 3 x2 + 0.5 x3, a linear model (Morris's elementary effects are exact);
- ``x4`` enters neither: its indices must be zero.

The outputs are set at initialisation and at every step (one step is a whole "flight").
"""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

A, B = 7.0, 0.1
LINEAR = (2.0, -3.0, 0.5, 0.0)


class ClosedFormModel(Fmi2Slave):
    author = "fwmav-cosim tests"
    description = "closed-form test model: Ishigami and linear functions of x1..x4"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x1 = self.x2 = self.x3 = self.x4 = 0.0
        for name in ("x1", "x2", "x3", "x4"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        self.ishigami = self.linear = 0.0
        for name in ("ishigami", "linear"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def _evaluate(self):
        x = (self.x1, self.x2, self.x3, self.x4)
        self.ishigami = (math.sin(x[0]) + A * math.sin(x[1]) ** 2
                         + B * x[2] ** 4 * math.sin(x[0]))
        self.linear = sum(a * v for a, v in zip(LINEAR, x))

    def exit_initialization_mode(self):
        self._evaluate()

    def do_step(self, current_time, step_size):
        self._evaluate()
        return True
