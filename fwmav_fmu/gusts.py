"""Discrete gust profiles: the wind velocity (global frame, Z down) as a function of time.

Plain physics-free code: it knows nothing of FMI (the ``GustWind`` FMU is a thin adapter
over :class:`Gust`). Shapes:

- ``none``: no wind.
- ``step``: ``(amplitude_x, amplitude_z)`` from ``start_time`` on; held for ``duration``
  seconds, or for ever if ``duration`` is 0.
- ``one_minus_cosine``: ``A/2 (1 - cos(2 pi (t - start_time) / duration))`` for
  ``start_time <= t <= start_time + duration`` (``duration`` is the full gust length: the
  peak ``A`` comes at mid-gust), 0 outside.
"""
import math

from .errors import FwmavError

__all__ = ["SHAPES", "GustError", "Gust"]

SHAPES = ("none", "step", "one_minus_cosine")
"""tuple of str: the gust shapes."""


class GustError(FwmavError, ValueError):
    """A gust parameter that is not allowed; the message names it and the allowed values."""


class Gust:
    """A discrete gust.

    Parameters
    ----------
    shape : str
        One of :data:`SHAPES`.
    amplitude_x, amplitude_z : float
        Peak air velocity along global X (forward) and Z (down), m/s; finite.
    start_time : float
        When the gust starts, s; finite.
    duration : float
        s; ``step``: how long the step is held (0: for ever, else > 0);
        ``one_minus_cosine``: the full gust length (> 0); ignored for ``none``.

    Raises
    ------
    GustError
        On an unknown shape or a non-finite / out-of-range value.
    """

    def __init__(self, shape="none", amplitude_x=0.0, amplitude_z=0.0, start_time=0.0,
                 duration=0.0):
        if shape not in SHAPES:
            raise GustError(f"shape = {shape!r}: must be one of "
                            f"{', '.join(repr(s) for s in SHAPES)}")
        for name, value in (("amplitude_x", amplitude_x), ("amplitude_z", amplitude_z),
                            ("start_time", start_time), ("duration", duration)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise GustError(f"{name} = {value!r}: must be a finite number")
        if shape == "step" and duration < 0:
            raise GustError(f"duration = {duration!r} s: for a 'step' gust it must be >= 0 "
                            "(0: held for ever)")
        if shape == "one_minus_cosine" and not duration > 0:
            raise GustError(f"duration = {duration!r} s: for a 'one_minus_cosine' gust it must "
                            "be > 0 (the full gust length)")
        self.shape = shape
        self.amplitude = (float(amplitude_x), float(amplitude_z))
        self.start_time = float(start_time)
        self.duration = float(duration)

    @property
    def end_time(self):
        """float: when the gust is over, s (inf for a step held for ever, start for none)."""
        if self.shape == "none":
            return self.start_time
        if self.shape == "step" and self.duration == 0.0:
            return math.inf
        return self.start_time + self.duration

    def factor(self, t):
        """The gust's shape at time ``t`` (s): a number in [0, 1]."""
        tau = t - self.start_time
        if self.shape == "none" or tau < 0.0:
            return 0.0
        if self.shape == "step":
            return 1.0 if (self.duration == 0.0 or tau < self.duration) else 0.0
        if tau > self.duration:
            return 0.0
        return 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / self.duration))

    def wind(self, t):
        """(wind_x, wind_z) at time ``t``, m/s, global frame (Z down)."""
        k = self.factor(t)
        return self.amplitude[0] * k, self.amplitude[1] * k
