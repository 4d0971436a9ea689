"""Ctrl-C during a campaign never lands inside a blocking dask client call.

distributed's ``utils.sync`` logs a NameError traceback from its event-loop thread when a
KeyboardInterrupt arrives before its coroutine has started (``cancel`` reads an unassigned
``future``). The campaign turns the first Ctrl-C into a flag checked between client calls
(:class:`fwmav_cosim.campaign.execute._CtrlC`), and the CLI's SIGTERM does what Ctrl-C
does; these tests press Ctrl-C while the main thread blocks in such a call."""
import logging
import os
import signal
import threading
import time

import pytest

from fwmav_cosim.campaign.execute import _CtrlC


@pytest.fixture(autouse=True)
def python_ctrl_c():
    """Python's own SIGINT handler, whatever this process inherited (a background job of a
    script starts with SIGINT ignored)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _press_ctrl_c_after(seconds, sent):
    def press():
        sent.append(time.monotonic())
        os.kill(os.getpid(), signal.SIGINT)
    timer = threading.Timer(seconds, press)
    timer.start()
    return timer


def test_first_ctrl_c_is_a_flag_the_second_raises():
    before = signal.getsignal(signal.SIGINT)
    with _CtrlC() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)                    # the handler runs in the main thread
        assert stop.pressed
        with pytest.raises(KeyboardInterrupt):
            stop.check()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
    assert signal.getsignal(signal.SIGINT) is before


def test_ctrl_c_inside_a_blocking_client_call_waits_for_the_check(caplog):
    """The loop is kept busy so that Ctrl-C lands in ``sync`` before its coroutine starts:
    without the flag, this logs the NameError traceback every time."""
    from dask.distributed import Client, LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        future = client.submit(time.sleep, 0.5, pure=False)
        client.loop.add_callback(time.sleep, 1.0)      # the event loop thread is busy
        sent = []
        with caplog.at_level(logging.ERROR), _CtrlC() as stop:
            timer = _press_ctrl_c_after(0.1, sent)
            try:
                client.gather(future)       # blocks in distributed's sync() meanwhile
                returned = time.monotonic()
            finally:
                timer.join()
            time.sleep(0.5)                 # what the loop does after the busy callback
            logged = [r for r in caplog.records if r.exc_info or "Traceback" in r.getMessage()]
            assert stop.pressed and sent[0] < returned     # pressed during the call
            with pytest.raises(KeyboardInterrupt):
                stop.check()
    assert logged == []


def test_not_installed_outside_the_main_thread():
    seen = {}

    def body():
        with _CtrlC() as stop:
            seen["previous"] = stop.previous
    thread = threading.Thread(target=body)
    thread.start()
    thread.join()
    assert seen == {"previous": None}


def _campaign_sent_sigterm():
    """A campaign's flag in place while this process is sent SIGTERM: pressed or not."""
    with _CtrlC() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
        return stop.pressed


def test_sigterm_in_the_cli_stops_a_campaign_also_where_ctrl_c_is_ignored():
    from fwmav_cosim.cli import _interruptible
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # a background job of a script
    assert _interruptible(_campaign_sent_sigterm, resume="unused") is True
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_sigterm_in_the_cli_does_what_ctrl_c_does():
    from fwmav_cosim.cli import _interruptible
    assert _interruptible(_campaign_sent_sigterm, resume="unused") is True
    with pytest.raises(KeyboardInterrupt):     # outside a campaign: SIGTERM raises at once
        _interruptible(lambda: (os.kill(os.getpid(), signal.SIGTERM), time.sleep(1.0)),
                       resume="unused")


def test_an_ignored_ctrl_c_stays_ignored():
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # restored by the python_ctrl_c fixture
    with _CtrlC() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        assert not stop.pressed
        stop.check()                                # nothing to raise
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
