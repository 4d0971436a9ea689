"""The references: the pitch reference chi_ref(U) (paper Eq. 7) and piecewise-linear
speed profiles 'time:value, time:value, ...'. No numba, no FMI: light enough for the
controller and reference FMUs."""
import math

import numpy as np

from .errors import FwmavError

__all__ = ["CHI_HOVER", "CHI_SLOPE", "chi_reference", "ProfileError", "Profile", "parse_profile"]

CHI_HOVER = math.radians(70.0)
CHI_SLOPE = math.radians(20.0)          # rad per (m/s)


def chi_reference(speed: float) -> float:
    """Reference body pitch chi_ref (rad) at forward speed U (m/s), paper Eq. 7:
    70 deg - 20 deg/(m/s) U."""
    return CHI_HOVER - CHI_SLOPE * speed


class ProfileError(FwmavError, ValueError):
    """A profile string that does not parse or whose times do not increase."""


class Profile:
    def __init__(self, times, values):
        self.times = np.asarray(times, float)
        self.values = np.asarray(values, float)

    def at(self, t: float) -> float:
        """Linear between breakpoints, held before the first and after the last."""
        return float(np.interp(t, self.times, self.values))


def parse_profile(text: str) -> Profile:
    """Parse 'time:value, ...' (s, m/s); times strictly increasing, values finite."""
    times, values = [], []
    items = [item.strip() for item in str(text).split(",") if item.strip()]
    if not items:
        raise ProfileError("empty profile: expected 'time:value, time:value, ...'")
    for item in items:
        parts = item.split(":")
        if len(parts) != 2:
            raise ProfileError(f"breakpoint {item!r}: expected 'time:value'")
        try:
            t, v = float(parts[0]), float(parts[1])
        except ValueError:
            raise ProfileError(f"breakpoint {item!r}: time and value must be numbers") from None
        if not (math.isfinite(t) and math.isfinite(v)):
            raise ProfileError(f"breakpoint {item!r}: must be finite")
        if times and t <= times[-1]:
            raise ProfileError(f"breakpoint {item!r}: time {t:g} not after {times[-1]:g}")
        times.append(t)
        values.append(v)
    return Profile(times, values)
