"""fwmav_fmu.diagnostics: the physics' warnings go to the collector of their own thread
(an FMU's slave) or are ordinary UserWarnings; nothing process-wide changes."""
import threading
import warnings

import numpy as np
import pytest

from fwmav_fmu import diagnostics


def test_outside_a_collector_a_warning_is_a_userwarning_at_the_callers_line():
    def physics():
        diagnostics.warn("clamped", stacklevel=2)
    with pytest.warns(UserWarning, match="clamped") as record:
        physics()                                   # stacklevel=2: this line
    assert record[0].filename == __file__


def test_a_collector_takes_warnings_and_numpy_errors_of_its_block_only():
    with diagnostics.collecting() as caught:
        diagnostics.warn("first")
        with np.errstate(over="ignore"):             # an inner numpy choice still holds
            np.float64(1e308) * 10.0
        np.float64(1e308) * 10.0
        np.float64(0.0) / np.float64(0.0)
        np.float64(1e-308) * 1e-308                 # underflow: ignored, as numpy's default
        with diagnostics.collecting() as inner:
            diagnostics.warn("inner")
    assert caught == ["first", "floating-point overflow in the physics",
                      "floating-point invalid value in the physics"]
    assert inner == ["inner"]
    with pytest.warns(UserWarning, match="after"):
        diagnostics.warn("after")


def test_a_collector_on_one_thread_leaves_the_others_alone():
    entered, release, caught = threading.Event(), threading.Event(), {}

    def slave():
        with diagnostics.collecting() as mine:
            entered.set()
            release.wait(10)
            diagnostics.warn("the slave's")
        caught["slave"] = mine
    thread = threading.Thread(target=slave)
    filters = list(warnings.filters)
    thread.start()
    entered.wait(10)
    try:
        with pytest.warns(UserWarning, match="the host's"):
            diagnostics.warn("the host's")          # while the slave collects
        with pytest.warns(RuntimeWarning, match="overflow"):
            np.float64(1e308) * 10.0                # numpy's default here: a warning
    finally:
        release.set()
        thread.join(10)
    assert caught["slave"] == ["the slave's"]
    assert warnings.filters == filters
