"""numba's ``njit`` with an on-disk cache, or plain Python where numba is absent.

The numerical core (kinematics, blade elements, RK4) is written in scalar loops that
numba compiles to machine code (about 1 us per right-hand side with 16 nodes). Without
numba the same code runs as plain Python: correct, about 100 times slower. Set
``FWMAV_NO_NUMBA=1`` to force the pure-Python path.
"""
import os

__all__ = ["njit", "HAVE_NUMBA"]

try:
    if os.environ.get("FWMAV_NO_NUMBA"):
        raise ImportError("FWMAV_NO_NUMBA is set")
    import numba as _numba
    HAVE_NUMBA = True
except ImportError:          # pragma: no cover - exercised where numba is missing
    _numba = None
    HAVE_NUMBA = False


def njit(function):
    """Compile ``function`` with numba (nopython, cached, fastmath off) if available."""
    if _numba is None:
        return function
    return _numba.njit(cache=True, nogil=True)(function)
