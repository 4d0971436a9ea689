"""The FMUs' native layer, tested the way integrators break it (issue 15).

C host programs (tests/native_host/layer_host.c, call_cost.c; FMI 2.0 API only, so they test
whatever implementation is behind it) are compiled here and run in subprocesses, each under
a timeout, so that a crash is a signal and a hang a failure, never a stuck suite:

- two different FMUs instantiated at once on two threads, and one FMU twice at once, 20 runs
  each from a bare environment (``env -i PATH=/usr/bin:/bin``);
- a host that started a private libpython (``RTLD_LOCAL``) itself;
- ``PYTHONHOME=/nonexistent`` in the host's environment;
- illegal calls, each on a fresh instance: call sequences, causality and variability,
  communication points, NULL arrays, a wrong GUID, Model Exchange;
- resource locations with a space, a quote, ``%`` and a shell command in the folder name,
  with and without ``FWMAV_PYTHON``;
- 200 unload/reload cycles in a C host (flat memory after warm-up) and 100 in a Python host
  (no residue);
- the per-call cost program (a measurement: only checked to run and to parse).

The FMUs are taken from ``$FWMAV_TEST_FMU_DIR`` (default: fmus/), so the same tests run
against another build (``FWMAV_TEST_FMU_DIR=/tmp/fmus_before python -m pytest
tests/test_native_layer.py``), and from its ``portable/`` (the portable FMUs: the same FMI
API file over the C back end, no Python): every test that takes the ``fmus`` fixture runs on
both (ids ``python``, ``portable``; a kind that is not built is skipped). Value references
come from each modelDescription.xml.
"""
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = Path(os.environ.get("FWMAV_TEST_FMU_DIR", ROOT / "fmus"))
SOURCES = Path(__file__).resolve().parent / "native_host"
BARE_ENV = {"PATH": "/usr/bin:/bin"}     # what `env -i PATH=/usr/bin:/bin` leaves
TIMEOUT = 120                            # s per run; a normal run takes about 1 s
HANG_DEADLINE = 90                       # s; mode threads reports a hang (exit 124) first
RUNS = 20
PLANT, REFERENCE = "FwmavPlant", "SpeedReference"

missing = [n for n in (PLANT, REFERENCE) if not (FMU_DIR / f"{n}.fmu").is_file()]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"FMUs not built in {FMU_DIR} "
                                f"(missing: {', '.join(missing)}); run build.py first")


# ---- running the hosts ---------------------------------------------------------------------

@dataclass
class Outcome:
    code: int | None       # None: killed at the timeout
    stdout: str
    stderr: str

    def describe(self):
        if self.code is None:
            return f"timeout ({TIMEOUT} s)"
        if self.code < 0:
            return f"signal {signal.Signals(-self.code).name}"
        if self.code == 124:
            return "hang (exit 124)"
        return f"exit {self.code}"

    def tail(self, n=3000):
        return (f"[{self.describe()}]\n--- stdout\n{self.stdout[-n:]}\n"
                f"--- stderr\n{self.stderr[-n:]}")


def _text(data):
    if data is None:
        return ""
    return data.decode("utf-8", "replace") if isinstance(data, bytes) else data


def run(args, env=None, cwd=None, timeout=TIMEOUT):
    """Run a host program under a timeout; a hang comes back as code None."""
    try:
        p = subprocess.run([str(a) for a in args], env=BARE_ENV if env is None else env,
                           cwd=cwd, capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        return Outcome(None, _text(exc.stdout), _text(exc.stderr))
    return Outcome(p.returncode, _text(p.stdout), _text(p.stderr))


@dataclass
class Fmu:
    dir: Path
    md: object

    @property
    def id(self):
        return self.md.coSimulation.modelIdentifier

    def vr(self, name):
        return next(v.valueReference for v in self.md.modelVariables if v.name == name)

    def variables(self, type_=None, causality=None):
        return [v for v in self.md.modelVariables if (type_ is None or v.type == type_)
                and (causality is None or v.causality == causality)]

    def spec(self, folder=None):
        """layer_host's SPEC: DIR MODEL_IDENTIFIER GUID VR (VR: the first Real output)."""
        return [folder or self.dir, self.id, self.md.guid,
                self.variables("Real", "output")[0].valueReference]

    def config(self, key):
        """A key=value line of the FMU's resources/fwmav_python.cfg, or None."""
        cfg = self.dir / "resources" / "fwmav_python.cfg"
        text = cfg.read_text() if cfg.is_file() else ""
        match = re.search(rf"(?m)^{re.escape(key)}=(.*)$", text)
        return match.group(1).strip() if match and match.group(1).strip() else None


@pytest.fixture(scope="session")
def compiled(tmp_path_factory):
    """The host programs, built with -Wall -Wextra: {name: (executable, compiler stderr)}."""
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not cc:
        pytest.skip("no C compiler (cc or gcc): the native-layer tests need one")
    import fmpy
    out = tmp_path_factory.mktemp("hosts")
    built = {}
    for name in ("layer_host", "call_cost"):
        exe = out / name
        p = subprocess.run([cc, "-std=c11", "-O2", "-Wall", "-Wextra",
                            f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(exe),
                            str(SOURCES / f"{name}.c"), "-ldl", "-lpthread"],
                           capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        built[name] = (exe, p.stderr)
    return built


@pytest.fixture(scope="session")
def host(compiled):
    return compiled["layer_host"][0]


FMU_DIRS = {"python": FMU_DIR, "portable": FMU_DIR / "portable"}


@pytest.fixture(scope="session", params=list(FMU_DIRS))
def fmus(request, tmp_path_factory):
    from fmpy import extract, read_model_description
    folder = FMU_DIRS[request.param]
    absent = [n for n in (PLANT, REFERENCE) if not (folder / f"{n}.fmu").is_file()]
    if absent:
        pytest.skip(f"no {request.param} FMUs in {folder} (missing: {', '.join(absent)}); "
                    "run build.py")
    out = tmp_path_factory.mktemp(f"fmus_{request.param}")
    return {name: Fmu(Path(extract(str(folder / f"{name}.fmu"), unzipdir=str(out / name))),
                      read_model_description(str(folder / f"{name}.fmu")))
            for name in (PLANT, REFERENCE)}


def test_host_programs_compile_without_warnings(compiled):
    warnings = {name: err for name, (_, err) in compiled.items() if err.strip()}
    assert not warnings, warnings


# ---- threads -----------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["two-fmus", "one-fmu-twice"])
def test_concurrent_instantiation_on_two_threads_20_runs_all_exit_0(host, fmus, kind):
    """Two threads released by a barrier each instantiate, initialise, step, read and free:
    the plant and the reference (two binaries), or the plant twice (one binary, its first
    load in the process). No Python in the host."""
    first = fmus[PLANT]
    second = fmus[REFERENCE] if kind == "two-fmus" else first
    args = [host, "threads", HANG_DEADLINE, *first.spec(), *second.spec()]
    with ThreadPoolExecutor(max_workers=2) as pool:
        outcomes = list(pool.map(lambda _: run(args), range(RUNS)))
    tally = Counter(o.describe() for o in outcomes)
    failures = [o for o in outcomes if o.code != 0]
    assert not failures, (f"{len(failures)}/{RUNS} runs failed: {dict(tally)}; first "
                          f"failure:\n{failures[0].tail()}")


# ---- Python already in the host, or a poisoned environment --------------------------------

def test_a_host_that_started_a_private_libpython_runs_the_fmu(host, fmus):
    """dlopen(libpython, RTLD_LOCAL), Py_InitializeEx(0), PyEval_SaveThread() by the host:
    the layer cannot see Python's symbols, but the interpreter is running."""
    plant = fmus[PLANT]
    if not (plant.config("libpython") and plant.config("executable")):
        pytest.skip("the FMU's resources/fwmav_python.cfg names no libpython and executable "
                    "(a portable FMU starts no Python)")
    outcome = run([host, "private-python", *plant.spec()])
    assert outcome.code == 0 and "host: done" in outcome.stdout, outcome.tail()


def test_pythonhome_nonexistent_does_not_end_the_host(host, fmus):
    """Either NULL after exactly one log line, or a working instance (a Python started
    isolated from PYTHON* variables); the host goes on in both cases."""
    outcome = run([host, "run", "--null-ok", *fmus[PLANT].spec()],
                  env={**BARE_ENV, "PYTHONHOME": "/nonexistent"})
    assert outcome.code == 0, outcome.tail()
    if "instance: NULL" in outcome.stdout:
        assert "loglines: 1\n" in outcome.stdout, outcome.tail()
    else:
        assert "host: done" in outcome.stdout, outcome.tail()


# ---- illegal calls, each on a fresh instance ---------------------------------------------

STATE_CASES = [
    "legal-control",                     # the same host, legal calls only: must pass
    "exit-init-without-enter",
    "enter-init-in-step-mode",
    "setup-in-step-mode",
    "step-after-terminate",
    "set-real-output",                   # vx; then fmi2GetReal(vx) is the FMU's value
    "set-fixed-real-in-step-mode",       # mass = 1e300
    "set-fixed-integer-in-step-mode",    # steps_per_beat = 3
    "step-repeating-t0",
    "step-jumping-ahead",                # from t = 10 s at 1 ms
    "step-before-init",                  # and not an AttributeError text
    "wrong-guid",
    "model-exchange",
]
TYPES = ("real", "integer", "boolean", "string")
NULL_CASES = [f"null-{d}-{t}-{w}" for d in ("get", "set") for t in TYPES for w in ("vr", "value")]


def _null_case_target(fmus, case):
    """The FMU and the variable of a NULL-array case: one of the call's type that the call
    may use in initialization mode (a setter: an input or a parameter), so that the NULL is
    the only fault. No FMU has a Boolean: those cases use the plant's first variable (the
    call is then wrong twice; either way it must be fmi2Error with a log line)."""
    _, direction, type_, _ = case.split("-")
    fmi_type = type_.capitalize()
    causalities = ("input", "parameter") if direction == "set" else ("output", "parameter")
    for name in (PLANT, REFERENCE):
        for v in fmus[name].variables(fmi_type):
            if v.causality in causalities:
                return fmus[name], v.valueReference
    return fmus[PLANT], fmus[PLANT].md.modelVariables[0].valueReference


@pytest.mark.parametrize("case", STATE_CASES + NULL_CASES)
def test_an_illegal_call_is_fmi2Error_with_a_log_line_naming_the_function(host, fmus, case):
    if case.startswith("null-"):
        fmu, vr = _null_case_target(fmus, case)
        keys = [f"vr={vr}"]
    else:
        fmu = fmus[PLANT]
        keys = [f"{name}={fmu.vr(name)}" for name in ("vx", "psi", "mass", "steps_per_beat")]
    outcome = run([host, "illegal", case, *fmu.spec(), *keys])
    assert outcome.code == 0 and "host: PASS" in outcome.stdout, outcome.tail()


# ---- resource locations --------------------------------------------------------------------

ODD_FOLDERS = ["with space", "quote'q", "pct%41x", "x';touch PWNED;'y"]


def _python_executable(plant):
    return plant.config("executable") or sys.executable


@pytest.mark.parametrize("fwmav_python", [False, True], ids=["recorded-python", "FWMAV_PYTHON"])
@pytest.mark.parametrize("folder", ODD_FOLDERS)
def test_an_fmu_in_a_folder_with_odd_characters_runs(host, fmus, tmp_path, folder, fwmav_python):
    """The FMU extracted into the folder, instantiated with its file:// URI (RFC 3986
    percent-encoding); FWMAV_PYTHON set to the build's Python makes the layer ask that Python
    about itself. Nothing may run the folder name as a command."""
    plant = fmus[PLANT]
    shutil.copytree(plant.dir, tmp_path / folder)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    env = {**BARE_ENV, **({"FWMAV_PYTHON": _python_executable(plant)} if fwmav_python else {})}
    outcome = run([host, "run", *plant.spec(tmp_path / folder)], env=env, cwd=cwd)
    pwned = [str(p) for p in tmp_path.rglob("PWNED")]
    assert not pwned, f"the folder name ran as a shell command: {pwned}\n{outcome.tail()}"
    assert outcome.code == 0 and "host: done" in outcome.stdout, outcome.tail()


@pytest.mark.parametrize("folder", ["with space", "pct%41x"])
def test_a_plain_path_resource_location_is_taken_as_it_is(host, fmus, tmp_path, folder):
    """Not a URI: '/tmp/x/with space/resources' (no %-decoding of a path)."""
    plant = fmus[PLANT]
    shutil.copytree(plant.dir, tmp_path / folder)
    outcome = run([host, "run", "--plain-path", *plant.spec(tmp_path / folder)], cwd=tmp_path)
    assert outcome.code == 0 and "host: done" in outcome.stdout, outcome.tail()


# ---- unload and reload ---------------------------------------------------------------------

# kB per cycle allowed between cycles 100 and 200, once the interpreter's own caches and
# allocator arenas have warmed up (over cycles 10-100 the growth is 2-4 times larger and
# varies from run to run). Measured: the layer before issue 15 grew 63 kB/cycle with dlclose
# each cycle (the bridge module and a new slave class of every load stayed alive, and the
# slave script ran again), 2.3 kB/cycle with the binary kept loaded; this layer 4.9 kB/cycle
# in both modes (the slave script runs again at each first instance, as its modules are
# released with the last one; valgrind: nothing definitely lost). 16 kB is 4x below the leak
# of a reload and 3x above what is left, so it catches any per-reload residue of a slave's
# size without failing on allocator noise.
RSS_GROWTH_LIMIT_KB = 16
RELOAD_CYCLES = 200


@pytest.mark.parametrize("unload", [True, False], ids=["dlclose-each-cycle", "kept-loaded"])
def test_200_instantiate_free_cycles_keep_memory_flat(host, fmus, unload):
    args = [host, "reload", RELOAD_CYCLES, *([] if unload else ["--keep-loaded"]),
            *fmus[PLANT].spec()]
    outcome = run(args, timeout=600)
    assert outcome.code == 0, outcome.tail()
    rss = {int(c): int(kb) for c, kb in re.findall(r"rss cycle=(\d+) kB=(\d+)", outcome.stdout)}
    half = RELOAD_CYCLES // 2
    per_cycle = (rss[RELOAD_CYCLES] - rss[half]) / (RELOAD_CYCLES - half)
    assert per_cycle <= RSS_GROWTH_LIMIT_KB, (
        f"VmRSS grows {per_cycle:.1f} kB per cycle between cycles {half} and {RELOAD_CYCLES} "
        f"(cycle 1: {rss[1]} kB, {half}: {rss[half]} kB, {RELOAD_CYCLES}: {rss[RELOAD_CYCLES]} kB)")


PYTHON_HOST = r"""if True:
    import gc, json, sys
    from fmpy.fmi2 import FMU2Slave
    folder, guid, model, cycles = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    path_before = list(sys.path)

    def residue():
        gc.collect()
        classes = [o for o in gc.get_objects() if isinstance(o, type) and o.__name__ == model
                   and any(b.__name__ == "Fmi2Slave" for b in o.__mro__[1:])]
        modules = [o for o in gc.get_objects() if type(o) is type(sys)
                   and o.__name__.startswith("fwmav_bridge")]
        return {"sys_modules_bridge": sum(n.startswith("fwmav_bridge") for n in sys.modules),
                "sys_modules_slave": sum(n.startswith("_fmu_") for n in sys.modules),
                "alive_bridge_modules": len(modules), "alive_slave_classes": len(classes),
                "alive_slaves": sum(type(o) in classes for o in gc.get_objects()),
                "sys_path_added": [p for p in sys.path if p not in path_before],
                "sys_path_equal": sys.path == path_before}

    for k in range(1, cycles + 1):
        slave = FMU2Slave(guid=guid, unzipDirectory=folder, modelIdentifier=model,
                          instanceName=f"instance{k}")
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        for i in range(3):
            slave.doStep(i * 1e-3, 1e-3)
        slave.terminate()
        slave.freeInstance()            # fmi2FreeInstance, then fmpy unloads the binary
        del slave
        if k in (1, cycles):
            print(json.dumps({"cycle": k, **residue()}), flush=True)
"""


def test_100_reloads_in_a_python_host_leave_no_residue(fmus):
    """fmpy's FMU2Slave instantiated, flown and freed (binary unloaded) 100 times: after the
    last free no bridge or slave module in sys.modules, no slave class or slave alive, at most
    one bridge module alive (not one per load), sys.path as before the first load."""
    plant = fmus[PLANT]
    p = subprocess.run([sys.executable, "-c", PYTHON_HOST, str(plant.dir), plant.md.guid,
                        plant.id, "100"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    first, last = [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]
    assert last["cycle"] == 100, p.stdout
    residue = [key for key in ("sys_modules_bridge", "sys_modules_slave", "alive_slave_classes",
                               "alive_slaves") if last[key]]
    if last["alive_bridge_modules"] > 1:     # one kept for the process would do; one per load not
        residue.append("alive_bridge_modules")
    if not last["sys_path_equal"]:
        residue.append("sys_path_equal")
    assert not residue, (f"residue after the last free: {', '.join(residue)}\n"
                         f"after cycle 1: {json.dumps(first)}\nafter cycle 100: {json.dumps(last)}")


# ---- the per-call cost (a measurement; bench code runs call_cost with the default N) -------

def call_cost_args(plant, calls=None, repeats=None):
    """call_cost's arguments for the plant: fmi2GetReal of every Real output, fmi2SetReal of
    every Real input."""
    outputs = [v.valueReference for v in plant.variables("Real", "output")]
    inputs = [v.valueReference for v in plant.variables("Real", "input")]
    args = [*plant.spec()[:3], "--get", ",".join(map(str, outputs)),
            "--set", ",".join(map(str, inputs))]
    if calls:
        args += ["--calls", calls]
    if repeats:
        args += ["--repeats", repeats]
    return args


def parse_call_cost(stdout):
    """[{'function': 'fmi2GetReal', 'nvr': '19', 'thread': 'starting', 'median_ns': ...}, ...]"""
    return [dict(kv.split("=", 1) for kv in line.split()[1:])
            for line in stdout.splitlines() if line.startswith("cost ")]


def test_the_call_cost_program_runs_and_reports_four_figures(compiled, fmus):
    plant = fmus[PLANT]
    outcome = run([compiled["call_cost"][0], *call_cost_args(plant, calls=2000, repeats=3)])
    assert outcome.code == 0, outcome.tail()
    figures = parse_call_cost(outcome.stdout)
    n_out = len(plant.variables("Real", "output"))
    n_in = len(plant.variables("Real", "input"))
    assert [(f["function"], int(f["nvr"]), f["thread"]) for f in figures] == [
        ("fmi2GetReal", n_out, "starting"), ("fmi2GetReal", n_out, "other"),
        ("fmi2SetReal", n_in, "starting"), ("fmi2SetReal", n_in, "other")], outcome.stdout
    assert all(0 < float(f["median_ns"]) < 1e9 for f in figures), outcome.stdout
