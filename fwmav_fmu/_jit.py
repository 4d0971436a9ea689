"""numba's ``njit`` with an on-disk cache, or plain Python where numba is absent.

The numerical core (kinematics, blade elements, RK4) is written in scalar loops that
numba compiles to machine code (about 1 us per right-hand side with 16 nodes). Without
numba the same code runs as plain Python: correct, about 100 times slower. Set
``FWMAV_NO_NUMBA=1`` to force the pure-Python path.

numba invalidates a cached function when its own file changes, not when a function it
calls from another file does: editing aero.py would leave dynamics.advance compiled
against the old blade elements. So the cache folder is named by a hash of every module
of this package: any edit gives a fresh cache. It lives under ``$NUMBA_CACHE_DIR`` if set,
else ``~/.cache/fwmav-cosim/numba``.
"""
import hashlib
import os
from pathlib import Path

__all__ = ["njit", "HAVE_NUMBA", "SOURCE_STAMP"]


def _source_stamp() -> str:
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


SOURCE_STAMP = _source_stamp()

try:
    if os.environ.get("FWMAV_NO_NUMBA"):
        raise ImportError("FWMAV_NO_NUMBA is set")
    import numba as _numba
    HAVE_NUMBA = True
    _base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "fwmav-cosim", "numba")
    _numba.config.CACHE_DIR = os.path.join(_base, SOURCE_STAMP)
except ImportError:          # pragma: no cover - exercised where numba is missing
    _numba = None
    HAVE_NUMBA = False


def njit(function):
    """Compile ``function`` with numba (nopython, cached) if available."""
    if _numba is None:
        return function
    return _numba.njit(cache=True, nogil=True)(function)
