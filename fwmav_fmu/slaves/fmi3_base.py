"""The FMI 3.0 family of the slaves: :class:`~.core.SlaveCore` over pythonfmu3's ``Fmi3Slave``
(Float64, Int32 and String ports, the independent variable ``time``). The export layer's FMI
3.0 API (``fmi3_functions.c``) calls these slaves through the same bridge as the FMI 2.0
ones; pythonfmu3's own native library is not used (docs/fmus.md, "FMI 3.0: the wingbeat as
an event any host can see")."""
from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32, String
from pythonfmu3.enums import Fmi3Status

from .core import SlaveCore


class RoundTripFloat64(Float64):
    """pythonfmu3's Float64, whose start value is written so that it reads back exactly
    (``repr``; pythonfmu3 writes ``%.16g``)."""

    def to_xml(self):
        element = super().to_xml()
        if self.start is not None:
            element.set("start", repr(float(self.start)))
        return element


class Fmi3Family:
    """How an FMI 3.0 slave (pythonfmu3) declares its ports and logs."""
    Real = Float64
    ERROR, WARNING = Fmi3Status.error, Fmi3Status.warning

    @staticmethod
    def real(name, causality, description, start):
        if causality == "output":
            return RoundTripFloat64(name, causality=Fmi3Causality.output, description=description,
                                    variability=Fmi3Variability.continuous)
        if causality == "input":
            return RoundTripFloat64(name, causality=Fmi3Causality.input, description=description,
                                    variability=Fmi3Variability.continuous, start=start)
        return RoundTripFloat64(name, causality=Fmi3Causality.parameter, description=description,
                                variability=Fmi3Variability.fixed, start=start)

    @staticmethod
    def integer_parameter(name, description, start):
        return Int32(name, causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                     description=description, start=start)

    @staticmethod
    def string_parameter(name, description, start):
        return String(name, causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                      description=description, start=start)


class ThinSlave3(SlaveCore, Fmi3Slave):
    """The FMI 3.0 family. The table's ports keep the value references of the FMI 2.0
    FMUs; the independent variable ``time`` (every FMI 3.0 model has one) follows them."""
    FAMILY = Fmi3Family

    def __init__(self, table, **kwargs):
        super().__init__(table, **kwargs)
        # pythonfmu3 sets these on the instance (None), hiding the classes' own
        for name in ("description", "author", "license"):
            setattr(self, name, getattr(type(self), name, None))
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       description="simulation time"))

    get_float64 = SlaveCore.get_real
    set_float64 = SlaveCore.set_real
