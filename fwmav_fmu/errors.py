"""Typed exceptions of the physics package."""

__all__ = ["FwmavError", "DataFileError", "TrimError", "ScheduleError"]


class FwmavError(Exception):
    """Base class of every error raised by :mod:`fwmav_fmu`."""


class DataFileError(FwmavError, ValueError):
    """A vehicle, coefficient or schedule file is missing, malformed or out of range.

    The message names the file and the field.
    """


class TrimError(FwmavError, RuntimeError):
    """The periodic-orbit trim search did not converge; ``residual`` is the best reached."""

    def __init__(self, message, residual=float("nan")):
        super().__init__(message)
        self.residual = residual


class ScheduleError(FwmavError, ValueError):
    """A gain schedule is empty, inconsistent, or asked for something it cannot give."""
