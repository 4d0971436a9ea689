"""A long single run shows its progress (issue 26, item 10): a tqdm bar on a terminal; where
stderr is a log, one line with the share done and an estimate after 10 s of wall time, then
one a minute; nothing for a run that ends sooner."""
import types

import pytest

from fwmav_cosim import master


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


@pytest.fixture
def clock(monkeypatch):
    c = Clock()
    monkeypatch.setattr(master._time, "perf_counter", c)
    return c


def _scenario(stop):
    return types.SimpleNamespace(name="long_one", start_time=0.0, stop_time=stop)


def test_a_long_run_in_a_log_says_how_far_and_how_long(clock, capsys):
    p = master._LogProgress(_scenario(1e9))
    clock.now += 5.0
    p.update(1e3)
    assert capsys.readouterr().err == ""               # under 10 s: nothing yet
    clock.now += 5.0
    p.update(1e3)                                      # 2e3 of 1e9 s after 10 s
    err = capsys.readouterr().err
    assert "long_one: 0.0 % of 1e+09 s simulated after 10 s; about 57.9 d to go" in err
    clock.now += 30.0
    p.update(1e3)
    assert capsys.readouterr().err == ""               # the next line a minute later
    clock.now += 31.0
    p.update(5e8)
    assert "50.0 % of 1e+09 s simulated after 71 s; about 1.2 min to go" in \
        capsys.readouterr().err


def test_the_kind_of_progress_follows_the_terminal(monkeypatch):
    monkeypatch.setattr(master.sys.stderr, "isatty", lambda: False, raising=False)
    assert isinstance(master._progress_bar(_scenario(10.0), None), master._LogProgress)
    assert master._progress_bar(_scenario(10.0), False) is None
    bar = master._progress_bar(_scenario(10.0), True)
    assert not isinstance(bar, master._LogProgress)
    bar.close()
