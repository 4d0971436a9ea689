"""The physics' warnings, to whoever collects them in this thread, else Python's warnings.

The physics warns of a few things it clamps (a reference speed outside the schedule, an
advance ratio outside the coefficient table) with :func:`warn`. In-process (design, tests,
notebooks) that is an ordinary :class:`UserWarning`. An FMU's slave steps the physics under
:class:`collecting`, which gathers these warnings and numpy's floating-point errors for it
to log through the FMI logger.

Nothing global changes while collecting: the collector is a context variable and numpy's
error state is per thread (per context with numpy 2). (``warnings.catch_warnings``, which
the slaves used before, swaps the process-wide filters and ``showwarning``: a host thread's
warnings issued while an FMU stepped on another thread went into that FMU's log.)

So inside an FMU step: other libraries' Python warnings (numba, scipy) are no longer in the
FMU's log but go to the host's warnings; and numpy's error handling is the FMU's own
(overflow, invalid value and divide by zero logged as warnings), not whatever the host set
with ``np.seterr`` on that thread.
"""
import contextvars
import warnings

import numpy as np

__all__ = ["warn", "collecting"]

_collector = contextvars.ContextVar("fwmav_fmu_warnings", default=None)


def warn(message, stacklevel=1):
    """Warn ``message``: into the list of the enclosing :class:`collecting` of this thread,
    else as a :class:`UserWarning` (``stacklevel`` as for :func:`warnings.warn`, counted from
    the caller)."""
    sink = _collector.get()
    if sink is None:
        warnings.warn(message, UserWarning, stacklevel=stacklevel + 1)
    else:
        sink.append(str(message))


def _numpy_error(kind, flag):
    """numpy's error callback while collecting: into the enclosing collector's list."""
    sink = _collector.get()
    if sink is not None:
        sink.append(f"floating-point {kind} in the physics")


_ERRSTATE = dict(over="call", invalid="call", divide="call", under="ignore", call=_numpy_error)
try:        # numpy >= 2: the error state is a context variable holding an "extobj", made once
    from numpy._core._ufunc_config import _extobj_contextvar, _make_extobj
    _extobj = _make_extobj(**_ERRSTATE)
except Exception:       # numpy 1.x, or numpy's private helpers changed: np.errstate
    _extobj_contextvar = _extobj = None


class collecting:
    """``with collecting() as caught:`` the physics' warnings of the block, as strings in
    the list ``caught``, with numpy's overflow, invalid-value and divide-by-zero errors
    ("floating-point overflow in the physics"); underflow is ignored, as numpy's default.
    An inner ``np.errstate`` still wins. Nestable; only this thread (context) is affected.

    Every FMU call enters one (three times a communication step in speed_profile): with
    numpy >= 2 the error state is made once per process and entering is two context-variable
    sets (about 1 us; ``np.errstate`` rebuilt it at each call, 6 us with the collector)."""

    __slots__ = ("caught", "_token", "_errstate")

    def __enter__(self):
        self.caught = caught = []
        self._token = _collector.set(caught)
        if _extobj_contextvar is not None:
            self._errstate = _extobj_contextvar.set(_extobj)
        else:
            self._errstate = np.errstate(**_ERRSTATE)
            self._errstate.__enter__()
        return caught

    def __exit__(self, *exc):
        try:
            if _extobj_contextvar is not None:
                _extobj_contextvar.reset(self._errstate)
            else:
                self._errstate.__exit__(*exc)
        finally:
            _collector.reset(self._token)
        return False
