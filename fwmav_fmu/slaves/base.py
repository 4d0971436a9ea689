"""The FMI 2.0 family of the slaves: :class:`~.core.SlaveCore` over pythonfmu's
``Fmi2Slave``."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from .core import SlaveCore, SlaveError  # noqa: F401 - SlaveError: the slaves' error


class RoundTripReal(Real):
    """pythonfmu's Real, whose start value is written so that it reads back exactly
    (``repr``; pythonfmu writes ``%.16g``, so a host applying the XML start values would
    run about 1e-15 away from the FMU's own defaults)."""

    def to_xml(self):
        element = super().to_xml()
        if self.start is not None:
            element.find("Real").set("start", repr(float(self.start)))
        return element


class Fmi2Family:
    """How an FMI 2.0 slave (pythonfmu) declares its ports and logs."""
    Real = Real
    ERROR, WARNING = Fmi2Status.error, Fmi2Status.warning

    @staticmethod
    def real(name, causality, description, start):
        if causality == "output":
            return RoundTripReal(name, causality=Fmi2Causality.output, description=description,
                                 variability=Fmi2Variability.continuous)
        if causality == "input":
            return RoundTripReal(name, causality=Fmi2Causality.input, description=description,
                                 variability=Fmi2Variability.continuous, start=start)
        return RoundTripReal(name, causality=Fmi2Causality.parameter, description=description,
                             variability=Fmi2Variability.fixed, start=start)

    @staticmethod
    def integer_parameter(name, description, start):
        return Integer(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                       description=description, start=start)

    @staticmethod
    def string_parameter(name, description, start):
        return String(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                      description=description, start=start)


class ThinSlave(SlaveCore, Fmi2Slave):
    """The FMI 2.0 family: a :class:`SlaveCore` over pythonfmu's ``Fmi2Slave``."""
    FAMILY = Fmi2Family
