"""The native layer's corners of issue 26 (items 2, 3, 4, 8 and 10), on both kinds of FMU
(the Python FMUs of fmus/ and the portable C ones of fmus/portable/), FMI 2.0 and 3.0,
through their C API (the raw calls of tests/test_portable_fmus.py's :class:`Session`):

- an FMU state taken in any mode is set again after fmi2Reset / fmi3Reset, and the instance
  flies on exactly as after the state was taken (FMI 2.0 section 2.1.8, FMI 3.0 2.3.6);
- a step past the stop time defined in fmi2SetupExperiment / fmi3EnterInitializationMode is
  refused with one log line (FMI 2.0 section 2.1.6), to within 1e-12 of the stop time;
- a step's memory does not depend on its length (the plant's crossing rows: a ring);
- NaN and infinities are refused at fmi2SetReal / fmi3SetFloat64 for every Real parameter
  and input, naming the variable, as an out-of-range value is (nothing set, the state kept);
- on the command line: ``--set plant.f=nan``, a start value of nan or inf, a scenario file
  that is not UTF-8 and an FMU that would unpack to too much are exit 2, naming what.

Each test failed before the change it tests (the FMUs of that build:
``FWMAV_TEST_FMU_DIR=/tmp/before/fmus``).
"""
import json
import math
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from test_portable_fmus import (CONTROLLERS, FLIGHT_START, FMU_DIR, MODELS, OK, STEP, ERROR,
                                Session, fly, fmu_path)

KINDS = ("python", "portable")
VERSIONS = (2, 3)
CASES = [(k, v, m) for k in KINDS for v in VERSIONS for m in MODELS]
IDS = [f"{k}-fmi{v}-{m}" for k, v, m in CASES]

_missing = [str(fmu_path(k, v, m)) for k, v, m in CASES if not fmu_path(k, v, m).is_file()]
pytestmark = pytest.mark.skipif(bool(_missing), reason=f"FMUs not built ({len(_missing)} "
                                f"missing): run python build.py fmus")


# ---- item 2: an FMU state after Reset ---------------------------------------------------------

@pytest.mark.parametrize("kind,version,model", CASES, ids=IDS)
def test_a_state_taken_in_any_mode_is_set_after_reset(kind, version, model):
    """States taken in Instantiated (with the host's start values, Strings too), in
    Initialization Mode and in Step Mode, each set after a reset: fmiXOK, and the instance
    goes on as it went from there (the same numbers, bit for bit)."""
    s = Session(kind, version, model, start=FLIGHT_START.get(model))
    instantiated = s.get_state()
    assert s.enter_init() == OK, s.last
    initialization = s.get_state()
    assert s.exit_init() == OK, s.last
    first = fly(s, 0, 20)
    stepping = s.get_state()
    second = fly(s, 20, 20)
    assert np.ptp(np.vstack([first, second]), axis=0).max() > 0

    assert s.call("Reset") == OK, s.last
    assert s.set_state(stepping) == OK, s.last
    assert np.array_equal(fly(s, 20, 20), second)

    assert s.call("Reset") == OK, s.last
    assert s.set_state(initialization) == OK, s.last
    assert s.exit_init() == OK, s.last
    assert np.array_equal(fly(s, 0, 20), first)

    assert s.call("Reset") == OK, s.last
    assert s.set_state(instantiated) == OK, s.last           # the start values come back
    s.init()
    assert np.array_equal(fly(s, 0, 20), first)
    s.close()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("model", CONTROLLERS)
def test_an_fmi3_event_mode_state_is_set_after_reset(kind, model):
    """FMI 3.0 with Event Mode: a state taken in Event Mode (after
    fmi3ExitInitializationMode), set after fmi3Reset, is in Event Mode again."""
    s = Session(kind, 3, model, events=True)
    assert s.enter_init() == OK and s.exit_init() == OK, s.last
    event_mode = s.get_state()
    assert s.call("EnterStepMode") == OK, s.last
    first = fly(s, 0, 20)
    assert s.call("Reset") == OK, s.last
    assert s.set_state(event_mode) == OK, s.last
    assert s.call("EnterStepMode") == OK, s.last             # allowed in Event Mode only
    assert np.array_equal(fly(s, 0, 20), first)
    s.close()


# ---- item 3: the stop time, and a step's memory ------------------------------------------------

def _init_with_stop(s, stop):
    if s.version == 3:
        assert s.call("EnterInitializationMode", False, 0.0, 0.0, True, stop) == OK, s.last
    else:
        assert s.call("SetupExperiment", False, 0.0, 0.0, True, stop) == OK, s.last
        assert s.enter_init() == OK, s.last
    assert s.exit_init() == OK, s.last


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", ("FwmavPlant", "SpeedReference"))
def test_a_step_past_the_stop_time_is_refused(kind, version, model):
    """stopTime 0.01 s: steps to it are taken, one that would end past it (by more than
    1e-12 of it) is refused with one line naming both times, the instance still in Step Mode
    (a refusal changes nothing); an end past it by rounding only is taken. A state keeps
    its stop time; after a reset without one, the same step is taken."""
    s = Session(kind, version, model)
    _init_with_stop(s, 0.01)
    for k in range(4):
        assert s.step(k * STEP, STEP) == OK, s.last
    state = s.get_state()
    assert s.step(4 * STEP, 2 * STEP) == ERROR
    name = f"fmi{version}DoStep"
    assert len(s.last) == 1 and s.last[0].startswith(
        f"{name}: currentCommunicationPoint + communicationStepSize = 0.012 s is past the "
        "stop time 0.01 s defined in "), s.last
    assert s.step(4 * STEP, STEP + 1e-3 * STEP) == ERROR     # 2e-6 s past: refused
    assert s.step(4 * STEP, STEP * (1 + 1e-13)) == OK, s.last   # rounding: taken
    assert s.call("Terminate") == OK, s.last                # Step Mode, not error
    assert s.call("Reset") == OK
    assert s.set_state(state) == OK
    assert s.step(4 * STEP, 2 * STEP) == ERROR and "stop time 0.01 s" in s.last[0]
    assert s.call("Reset") == OK
    s.init()                                                # no stop time now
    for k in range(6):
        assert s.step(k * STEP, STEP) == OK, s.last
    s.close()


PEAK_OF_ADVANCE = """
import gc, json, sys, threading, tracemalloc
from fwmav_fmu.params import load_model
from fwmav_fmu.plant import Plant
model = load_model()
peaks, crossings = {}, {}
for length in (2.0, 200.0):
    plant = Plant(model)
    plant.advance(1e-3)                                     # compiled, buffers made
    gc.collect()
    gc.disable()
    tracemalloc.start()
    plant.advance(1e-3 + length)
    peaks[length] = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    gc.enable()
    crossings[length] = plant.half_wingbeats()
json.dump({"peaks": peaks, "crossings": crossings, "threads": threading.active_count()},
          sys.stdout)
"""


def test_a_plant_steps_memory_does_not_depend_on_its_length():
    """Plant.advance over 2 s and over 200 s: the same peak of traced memory, a few kB (the
    crossing rows were a buffer of 2 f dt rows: 2.7 PiB for fmi2DoStep(0, 1e12)); and the
    crossings, means and state are those of the same flight in short steps' lengths."""
    # tracemalloc counts every thread's allocations: measured in a fresh interpreter with one
    # thread, not in this one, where earlier tests' threads (log readers, dask) allocate too
    # (CI saw a window of 200 s take 1.3 kB more than one of 2 s that way)
    done = subprocess.run([sys.executable, "-c", PEAK_OF_ADVANCE], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    measured = json.loads(done.stdout)
    assert measured["threads"] == 1
    peaks = {float(k): v for k, v in measured["peaks"].items()}
    for length, crossings in measured["crossings"].items():
        assert crossings == pytest.approx(2 * 25.0 * float(length), abs=2)
    assert peaks[200.0] < 16_000 and peaks[200.0] <= peaks[2.0] + 1024, peaks
    from fwmav_fmu.params import load_model
    from fwmav_fmu.plant import Plant
    model = load_model()
    # one long call against the same flight in calls of 0.3 s: the history of the last
    # three crossings and the means are those the short calls leave
    long_, short = Plant(model), Plant(model)
    long_.advance(3.0)
    for k in range(1, 11):
        short.advance(0.3 * k)
    assert long_.half_wingbeats() == short.half_wingbeats() == 150
    np.testing.assert_allclose(np.array(long_.history), np.array(short.history), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(long_.means, short.means, rtol=1e-9, atol=1e-12)


# ---- item 4: non-finite values ---------------------------------------------------------------

@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model", ("FwmavPlant", *CONTROLLERS, "GustWind"))
def test_non_finite_values_are_refused_at_the_set_naming_the_variable(kind, version, model):
    """Every Real parameter and input, set to nan, inf and -inf (alone and second in a list
    after a good value): fmiXError and one line "<name> = nan: must be a finite number",
    nothing of the call set (the variable keeps its value), the state as it was (the
    initialisation then succeeds); inputs the same in Step Mode, and the next step works."""
    s = Session(kind, version, model)
    names = s.names(causalities=("input", "parameter"))
    inputs = s.names(causalities=("input",))
    assert names
    assert s.enter_init() == OK, s.last
    first = names[0]
    for when in ("initialization", "step"):
        for name in inputs if when == "step" else names:
            held = s.get_reals([name, first])
            for bad in (math.nan, math.inf, -math.inf):
                assert s.set_reals({name: bad}) == ERROR, (name, bad)
                assert len(s.last) == 1 and \
                    f"{name} = {bad!r}: must be a finite number" in s.last[0], s.last
                if name != first:
                    refs = {first: held[1] + 0.0, name: bad}
                    assert s.set_reals(refs) == ERROR, (name, bad)
                assert s.get_reals([name, first]) == held
        if when == "initialization":
            assert s.exit_init() == OK, s.last
            if s.inst.events:
                assert s.call("EnterStepMode") == OK
    assert s.step(0.0, STEP) == OK, s.last
    s.close()


# ---- the command line: items 4, 8, 10 ---------------------------------------------------------

def _main(args, capsys):
    from fwmav_cosim.cli import main
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_set_of_a_non_finite_value_is_exit_2_naming_it(value, tmp_path, capsys):
    """``--set plant.f=nan`` flew to exit 0 (f has no min/max, and NaN passes a range)."""
    code, err = _main(["run", "hover_disturbed", "--fmu-dir", FMU_DIR, "--set",
                       f"plant.f={value}", "--out", tmp_path], capsys)
    assert code == 2, err
    assert f"--set plant.f = {float(value)!r}: plant.f must be a finite number" in err


def test_a_scenario_start_value_of_inf_is_exit_2_naming_it(tmp_path, capsys):
    from fwmav_cosim.scenario import SCENARIO_DIR
    text = (SCENARIO_DIR / "hover_disturbed.toml").read_text()
    text = text.replace('name = "hover_disturbed"', 'name = "inf_start"')
    path = tmp_path / "inf_start.toml"
    path.write_text(text.replace("[fmus.plant.perturb]\n",
                                 "[fmus.plant.start]\nwind_z = -inf\n\n[fmus.plant.perturb]\n"))
    code, err = _main(["run", path, "--fmu-dir", FMU_DIR, "--out", tmp_path], capsys)
    assert code == 2, err
    assert "fmus.plant.start.wind_z = -inf: plant.wind_z must be a finite number" in err


def test_a_scenario_that_is_not_utf8_is_exit_2_naming_the_file_and_offset(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'name = "caf\xe9"\n')
    code, err = _main(["run", path, "--out", tmp_path], capsys)
    assert code == 2, err
    assert f"{path}: not UTF-8 text" in err and "at offset 11" in err
    assert "Traceback" not in err
    path.write_bytes(b"\xff\xfe")
    code, err = _main(["run", path, "--out", tmp_path], capsys)
    assert code == 2 and "at offset 0" in err, err


def _bomb(tmp_path, size, name="FwmavPlant.fmu"):
    """The portable plant with one more entry of ``size`` zeros (deflated: ~1/1030 of it)."""
    out = tmp_path / name
    with zipfile.ZipFile(fmu_path("portable", 2, "FwmavPlant")) as a, \
            zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as b:
        for e in a.infolist():
            b.writestr(e, a.read(e))
        with b.open("resources/zeros.bin", "w", force_zip64=True) as fh:
            chunk = bytes(1 << 20)
            for _ in range(size >> 20):
                fh.write(chunk)
    return out


def test_an_fmu_that_would_unpack_to_too_much_is_refused_before_extraction(tmp_path, capsys,
                                                                           monkeypatch):
    """An entry of 8 MiB of zeros (ratio ~1000) and, under a lowered limit, an FMU whose
    entries add up past it: exit 2 with the sizes, nothing extracted."""
    from fwmav_cosim import fmu
    bomb = _bomb(tmp_path, 8 << 20)
    extractions = []
    monkeypatch.setattr(fmu, "extract", lambda *a, **k: extractions.append(a) or 1 / 0)
    args = ["run", "hover_disturbed", "--fmu-dir", FMU_DIR,
            "--fmu", f"plant={bomb}", "--stop-time", "0.1", "--out", tmp_path]
    code, err = _main(args, capsys)
    assert code == 2, err
    assert "zip entry 'resources/zeros.bin' unpacks to 8388608 bytes from " in err
    assert "over the limit of 1000" in err
    monkeypatch.setattr(fmu, "MAX_COMPRESSION_RATIO", 10 ** 6)
    monkeypatch.setattr(fmu, "MAX_UNPACKED_BYTES", 4 << 20)
    code, err = _main(args, capsys)
    assert code == 2, err
    assert "unpack to " in err and "over the limit of 4194304 bytes" in err
    assert extractions == []
    with pytest.raises(Exception, match="over the limit"):
        fmu.extracted(bomb)                                  # the orchestrator's one way in
    assert extractions == []


def test_the_unpacked_limit_is_an_option(tmp_path, capsys, monkeypatch):
    """--max-unpacked-bytes lowers (or raises) the limit, for this process and, through
    $FWMAV_MAX_UNPACKED_BYTES, the workers it starts; a bad value of the variable is named."""
    from fwmav_cosim import fmu
    monkeypatch.delenv(fmu.MAX_UNPACKED_ENV, raising=False)   # restored after the test
    monkeypatch.setattr(fmu, "MAX_COMPRESSION_RATIO", 10 ** 6)
    bomb = _bomb(tmp_path, 8 << 20)
    args = ["run", "hover_disturbed", "--fmu-dir", FMU_DIR, "--fmu", f"plant={bomb}",
            "--stop-time", "0.1", "--out", tmp_path, "--no-plots", "--quiet"]
    code, err = _main(args + ["--max-unpacked-bytes", "4e6"], capsys)
    assert code == 2 and "over the limit of 4000000 bytes" in err, err
    assert "--max-unpacked-bytes raises it" in err
    code, err = _main(args + ["--max-unpacked-bytes", "2e9"], capsys)
    assert code == 0, err
    monkeypatch.setenv(fmu.MAX_UNPACKED_ENV, "lots")
    with pytest.raises(Exception, match="FWMAV_MAX_UNPACKED_BYTES = 'lots': must be a positive"):
        fmu.check_archive(bomb)
    monkeypatch.setenv(fmu.MAX_UNPACKED_ENV, "inf")      # was an OverflowError
    with pytest.raises(Exception, match="FWMAV_MAX_UNPACKED_BYTES = 'inf': must be a positive"):
        fmu.check_archive(bomb)
    monkeypatch.delenv(fmu.MAX_UNPACKED_ENV)
    # the option itself: not finite, or under a byte, is named as the option (was an
    # OverflowError traceback, and 0.5 blamed the variable, set to '0')
    for bad in ("inf", "0.5", "nan"):
        with pytest.raises(SystemExit) as stop:
            _main(args + ["--max-unpacked-bytes", bad], capsys)
        assert stop.value.code == 2
        assert f"--max-unpacked-bytes: {bad!r}: must be a finite number of bytes >= 1" \
            in capsys.readouterr().err
