"""How a command ends when it is stopped or cannot write: Ctrl-C in the middle of a run
writes what was flown and exits 130, with the Python FMUs too (the host's interrupt lands in
their Python, which the export layer passes back to the host once the call's log lines are
out); a reader that has gone (``| head``) leaves the command's own exit code; a standard
output that cannot be written is said and is exit 1; an output folder or file that cannot
take the results is refused before the work (exit 2, naming the option), and ``plot``
refuses a results file it cannot read, naming why."""
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fwmav_cosim import master
from fwmav_cosim.errors import RunInterrupted
from fwmav_cosim.scenario import load_scenario, with_overrides

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "fmus"

pytestmark = pytest.mark.skipif(not (FMU_DIR / "FwmavPlant.fmu").is_file()
                                or not (FMU_DIR / "portable" / "FwmavPlant.fmu").is_file(),
                                reason="FMUs not built (python build.py)")

# the run, with SIGINT sent to the process DELAY s after its flight has started (Python's
# own SIGINT handler installed: a job a shell starts in the background inherits SIGINT
# ignored, and then neither the signal nor the layer's hand-back would reach the run)
INTERRUPTED_RUN = """
import os, signal, sys, threading
signal.signal(signal.SIGINT, signal.default_int_handler)
from fwmav_cosim import master
from fwmav_cosim.cli import entry
fly = master._Flight.fly
def fly_then_ctrl_c(self, *args, **kwargs):
    threading.Timer(float(os.environ["DELAY"]), os.kill, (os.getpid(), signal.SIGINT)).start()
    return fly(self, *args, **kwargs)
master._Flight.fly = fly_then_ctrl_c
sys.argv = ["fwmav-cosim"] + sys.argv[1:]
entry()
"""


def _cli(args, env=None, **kwargs):
    return subprocess.run([sys.executable, "-c", INTERRUPTED_RUN, *args], cwd=ROOT, text=True,
                          env={**os.environ, **(env or {})}, **kwargs)


@pytest.mark.parametrize("kind,version", [("python", 2), ("python", 3), ("portable", 2)])
def test_ctrl_c_in_a_run_writes_what_was_flown_and_exits_130(kind, version, tmp_path):
    done = _cli(["run", "speed_profile", "--stepping", "fixed", "--step", "1e-4",
                 "--fmu-kind", kind, "--fmi-version", str(version), "--out", str(tmp_path),
                 "--no-plots"], env={"DELAY": "1.5"}, capture_output=True, timeout=600)
    assert done.returncode == 130, done.stderr[-3000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    assert "interrupted (Ctrl-C) at t = " in done.stderr
    assert f"results written to {tmp_path / 'speed_profile'}" in done.stdout
    summary = json.loads((tmp_path / "speed_profile" / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    with open(tmp_path / "speed_profile" / "results.csv") as fh:
        rows = list(csv.reader(fh))[1:]
    times = [float(r[0]) for r in rows]
    # flown for a while, not to the end (18 s at 1e-4 s takes far longer than 1.5 s)
    assert len(times) > 10 and 0.0 < times[-1] < 18.0
    assert times == sorted(times)


@pytest.fixture
def ctrl_c_handled():
    """Python's SIGINT handler for the test (whatever the suite inherited), and a stray
    KeyboardInterrupt a failure of the test, not the end of the test session."""
    import signal
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    except KeyboardInterrupt:
        pytest.fail("a KeyboardInterrupt got out of the run")
    finally:
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_inside_a_python_fmu_stops_the_run_not_fails_it(monkeypatch, ctrl_c_handled):
    """The interrupt raised inside the plant's own Python (where a Ctrl-C mostly lands):
    the run ends as ``interrupted`` with its rows, not as the plant's failure (the layer
    used to drop it there, or the host's logger callback swallowed it)."""
    scenario = with_overrides(load_scenario("speed_profile", fmu_dir=FMU_DIR, fmu_kind="python"),
                              stop_time=2.0)
    master.run_scenario(with_overrides(scenario, stop_time=0.1))
    # the plant's adapter class in the fwmav_fmu its FMU runs: the host's import if the
    # build has its content, else the build's own, loaded by the run above (and kept)
    calls = []
    for name, module in list(sys.modules.items()):
        top = name.split(".")[0]
        if name.endswith(".slaves.adapters") and (top == "fwmav_fmu"
                                                  or top.startswith("_fwmav_fmu_")):
            def advance_then_ctrl_c(self, t, h, advance=module.PlantAdapter.advance):
                calls.append(t)
                if len(calls) == 40:
                    raise KeyboardInterrupt
                return advance(self, t, h)
            monkeypatch.setattr(module.PlantAdapter, "advance", advance_then_ctrl_c)
    try:
        with pytest.raises(RunInterrupted) as stop:
            master.run_scenario(scenario)
    except KeyboardInterrupt as exc:            # not RunInterrupted: a failure of the test
        pytest.fail(f"{type(exc).__name__} instead of RunInterrupted")
    result = stop.value.result
    assert len(calls) == 40
    assert result.status == "interrupted" and result.error is None
    assert 30 < len(result.time) < 45 and result.time[-1] < 2.0
    assert "interrupted (Ctrl-C) at t = " in result.message
    # one interrupt, handed back once: nothing more is pending
    try:
        total = 0
        for i in range(100000):
            total += i
    except KeyboardInterrupt:
        pytest.fail("a second interrupt was pending after the run")
    import copy
    import pickle
    assert copy.copy(stop.value).result is result         # it carries the run, not text
    assert pickle.loads(pickle.dumps(stop.value)).result.status == "interrupted"


def test_a_reader_that_has_gone_leaves_the_exit_code(tmp_path):
    """`run ... | head -0` of a run that fails: exit 1 (the run's), not 0."""
    proc = subprocess.Popen([sys.executable, "-c", INTERRUPTED_RUN, "run", "speed_profile",
                             "--stop-time", "0.3", "--out", str(tmp_path), "--no-plots",
                             "--set", "reference.profile=garbage"], cwd=ROOT,
                            env={**os.environ, "DELAY": "1000"}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()                 # the reader is gone before the command writes
    err = proc.stderr.read()
    assert proc.wait(timeout=300) == 1, err[-3000:]
    assert "Traceback" not in err and "failed" in err


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
def test_a_standard_output_that_cannot_be_written_is_said_and_exit_1():
    with open("/dev/full", "w") as full:
        done = subprocess.run([sys.executable, "-c", INTERRUPTED_RUN, "list"], cwd=ROOT,
                              env={**os.environ, "DELAY": "1000"}, stdout=full,
                              stderr=subprocess.PIPE, text=True, timeout=300)
    assert done.returncode == 1, done.stderr[-3000:]
    assert "error: cannot write to the standard output: [Errno 28]" in done.stderr
    assert "Traceback" not in done.stderr


# ---- outputs that cannot take the results: refused before the work, exit 2 --------------

def _refused(capsys, argv, expected):
    from fwmav_cosim.cli import main
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err, err


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "afile"
    path.write_text("hi\n")
    return path


def test_a_run_or_campaign_whose_out_is_a_file_is_refused_before_it_flies(capsys, a_file):
    # before: NotADirectoryError after the flight, its results lost
    _refused(capsys, ["run", "speed_profile", "--stop-time", "0.3", "--no-plots", "--out",
                      str(a_file)], f"--out {a_file}: it is a file, not a folder")
    _refused(capsys, ["run", "speed_profile", "--stop-time", "0.3", "--no-plots", "--out",
                      str(a_file / "sub")], f"--out {a_file / 'sub'}: {a_file} is a file")
    taken = a_file.parent / "taken"
    (taken).mkdir()
    (taken / "speed_profile").write_text("")       # the run's own folder is a file: it flew
    _refused(capsys, ["run", "speed_profile", "--stop-time", "0.3", "--no-plots", "--out",
                      str(taken)], f"--out {taken / 'speed_profile'}: it is a file")
    _refused(capsys, ["montecarlo", "montecarlo_hover", "--runs", "2", "--workers", "1",
                      "--no-plots", "--out", str(a_file)], "it is a file, not a folder")
    _refused(capsys, ["cross-check", "--dest", str(a_file), "--fmu-dir", str(FMU_DIR),
                      "--model", "FwmavPlant", "--fmi-version", "2"],
             f"--dest {a_file}: it is a file, not a folder")


def test_an_output_file_in_a_folder_or_in_a_file_is_refused(capsys, a_file, tmp_path):
    _refused(capsys, ["export-ssp", "speed_profile", str(tmp_path)],
             "a folder; give a file name, e.g. speed_profile.ssp")
    _refused(capsys, ["export-ssp", "speed_profile", str(a_file / "x.ssp")],
             f"its folder {a_file}: it is a file, not a folder")
    results = tmp_path / "ok.csv"
    results.write_text("time [s],plant.vx [m/s]\n0,1\n1,2\n")
    _refused(capsys, ["plot", str(results), "plant.vx", "--out", str(a_file / "x.png")],
             "it is a file, not a folder")
    _refused(capsys, ["plot", str(results), "plant.vx", "--out", str(tmp_path / "p.txt")],
             "format 'txt' is not one matplotlib writes")
    _refused(capsys, ["metrics", str(results), "--scenario", "speed_profile", "--out",
                      str(a_file / "m.json")], "it is a file, not a folder")
    from fwmav_cosim.cli import main
    assert main(["plot", str(results), "plant.vx", "--out", str(tmp_path / "new" / "p.png")]) == 0
    assert (tmp_path / "new" / "p.png").is_file()          # its folder made, as metrics does


@pytest.mark.parametrize("content,expected", [
    (b"time [s],plant.vx [m/s]\n", "a header and no rows: nothing to plot"),
    (b"time [s],plant.vx [m/s]\n0,abc\n1,2\n", "line 2, column 2: 'abc' is not a number"),
    (b"time [s],plant.vx [m/s]\n0,1\n\n1,x\n", "line 4, column 2: 'x' is not a number"),
    (b"\xff\xfe\n", "not UTF-8 text (byte 0)"),
    (b"time [s],plant.vx [m/s]\n0,1,2\n", "line 2 has 3 fields where the header has 2"),
])
def test_plot_refuses_a_results_file_it_cannot_read_naming_why(capsys, tmp_path, content,
                                                               expected):
    """A run that fails at its start writes a header and no rows: plot said IndexError."""
    path = tmp_path / "results.csv"
    path.write_bytes(content)
    _refused(capsys, ["plot", str(path), "plant.vx"], expected)


# ---- inputs that are the wrong kind of thing: named as what they are ---------------------

def test_a_folder_where_a_file_goes_is_named_a_folder(capsys, tmp_path):
    folder = tmp_path / "dir.fmu"
    folder.mkdir()
    # before: "not found", "no such FMU file", fmpy's "failed to load .../modelDescription.xml"
    _refused(capsys, ["run", str(tmp_path)], "is a folder; give a scenario file (.toml)")
    _refused(capsys, ["check-fmu", str(folder), "--role", "controller"],
             "a folder, not an FMU file (give the .fmu archive)")
    _refused(capsys, ["evaluate", str(folder), "--quick"],
             "a folder, not an FMU file (give the .fmu archive)")
    _refused(capsys, ["package-controller", str(tmp_path)], "a folder; give a .py file")


def test_metrics_names_an_unknown_role_as_such(capsys, tmp_path):
    results = tmp_path / "ok.csv"
    results.write_text("time [s],plant.vx [m/s]\n0,1\n1,2\n")
    # before: "foo=...: cannot read it (No such file or directory)"
    _refused(capsys, ["metrics", f"foo={results}", "--scenario", "speed_profile"],
             "'foo' is no role of the scenario (its roles: plant, controller, reference)")


def test_a_set_value_beyond_a_double_is_named_as_typed(capsys, tmp_path):
    _refused(capsys, ["run", "speed_profile", "--set", "plant.mass=1e400", "--out",
                      str(tmp_path)], "--set plant.mass = 1e400: beyond a double's range")


def test_a_scenario_with_a_utf8_byte_order_mark_is_read(tmp_path):
    """Some Windows editors write one; it was 'invalid TOML: Invalid statement (at line 1,
    column 1)'."""
    source = (ROOT / "fwmav_cosim" / "scenarios" / "speed_profile.toml").read_text()
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + source.replace("../../fmus/", f"{FMU_DIR}/").encode())
    assert load_scenario(path).name == "speed_profile"
