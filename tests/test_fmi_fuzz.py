"""A seeded fuzzer of the FMUs' FMI 2.0 and FMI 3.0 Co-Simulation APIs (issue 26).

tests/native_host/fuzz_fmi.c, compiled here, dlopen()s an FMU's binary from its extracted
folder and makes random sequences of calls with random arguments (NULL arrays and
pointers, unknown value references, NaN, infinities, huge and negative values, steps of
every start and length, FMU states, serialisation, Reset, Terminate, calls after Terminate
and after an error), checking each answer and the state after it against the state machine
(FMI 2.0 section 4.2.4, FMI 3.0 section 4.2 with Event Mode) and the layer's rules
(docs/other-tools.md, "Every call is checked"). Sequences run in a child process per batch,
each call under an alarm: a crash or a hang is counted, with the seed and the sequence to
replay (``fuzz_fmi SPEC --seed S --first K --sequences 1 --trace``).

Every FMU: the 7 models x FMI 2.0 / 3.0 x Python / portable. The portable FMUs also run
under a build with ``-fsanitize=address,undefined`` (if the compiler has it); the Python
FMUs run under the plain build (an ASan host that starts an interpreter with numpy and
numba reports their allocations, not ours).

Sizes: FWMAV_FUZZ_SEQUENCES (sequences per FMU and build for the portable FMUs; a fifth of
it for the Python FMUs, whose calls cost a thousand times more; default 500) and
FWMAV_FUZZ_SEED (default 26). By hand, e.g.
``FWMAV_FUZZ_SEQUENCES=5000 python -m pytest tests/test_fmi_fuzz.py -s``.
"""
import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from test_portable_fmus import MODELS, fmu_path

ROOT = Path(__file__).resolve().parent.parent
SOURCE = Path(__file__).resolve().parent / "native_host" / "fuzz_fmi.c"
BARE_ENV = {"PATH": "/usr/bin:/bin"}
SEQUENCES = int(os.environ.get("FWMAV_FUZZ_SEQUENCES", "500"))
SEED = int(os.environ.get("FWMAV_FUZZ_SEED", "26"))
PYTHON_SHARE = 5                 # the Python FMUs run SEQUENCES / PYTHON_SHARE sequences
KINDS = ("python", "portable")
VERSIONS = (2, 3)
CASES = [(k, v, m) for k in KINDS for v in VERSIONS for m in MODELS]
IDS = [f"{k}-fmi{v}-{m}" for k, v, m in CASES]

_missing = [str(fmu_path(k, v, m)) for k, v, m in CASES if not fmu_path(k, v, m).is_file()]
pytestmark = pytest.mark.skipif(bool(_missing), reason=f"FMUs not built ({len(_missing)} "
                                f"missing): run python build.py fmus")

COUNT_KEYS = ("sequences", "strict", "calls", "ok", "warnings", "refusals", "model_errors",
              "unknown", "null_instances", "steps", "violations", "crashes", "hangs")
TOTALS = {}                      # (kind, build) -> summed counts, printed at the end


def _compile(cc, out, sanitize):
    import fmpy
    flags = ["-fsanitize=address,undefined", "-fno-omit-frame-pointer", "-g", "-O1"] \
        if sanitize else ["-O2"]
    p = subprocess.run([cc, "-std=c11", "-Wall", "-Wextra", "-Werror", *flags,
                        f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(out),
                        str(SOURCE), "-ldl", "-lm"], capture_output=True, text=True)
    return p


@pytest.fixture(scope="session")
def fuzzers(tmp_path_factory):
    """{"plain": exe, "asan": exe or None}"""
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not cc:
        pytest.skip("no C compiler (cc or gcc): the fuzzer needs one")
    out = tmp_path_factory.mktemp("fuzz")
    plain = _compile(cc, out / "fuzz_fmi", sanitize=False)
    assert plain.returncode == 0 and not plain.stderr.strip(), plain.stderr
    asan = _compile(cc, out / "fuzz_fmi_asan", sanitize=True)
    built = {"plain": out / "fuzz_fmi", "asan": out / "fuzz_fmi_asan" if asan.returncode == 0
             else None}
    if built["asan"]:                        # a toolchain without libasan links but fails here
        probe = subprocess.run([str(built["asan"])], capture_output=True, text=True)
        if probe.returncode != 2:
            built["asan"] = None
    return built


def _bound(v, key):
    x = getattr(v, key, None)
    if x is None and getattr(v, "declaredType", None) is not None:
        x = getattr(v.declaredType, key, None)
    return "-" if x is None else repr(float(x))


TYPE_CODES = {"Real": "r", "Float64": "r", "Integer": "i", "Int32": "i", "Boolean": "b",
              "String": "s"}


def write_spec(kind, version, model, folder):
    """The fuzzer's SPEC of an FMU extracted into `folder` (the format: fuzz_fmi.c)."""
    from fmpy import extract, read_model_description
    path = fmu_path(kind, version, model)
    unzipped = Path(extract(str(path), unzipdir=str(folder / "fmu")))
    md = read_model_description(str(path))
    cs = md.coSimulation
    token = md.guid if version == 2 else md.instantiationToken
    lines = [f"fmi {version}", f"dir {unzipped}", f"id {cs.modelIdentifier}", f"token {token}",
             f"serialize {int(bool(cs.canSerializeFMUstate))}",
             f"eventmode {int(bool(getattr(cs, 'hasEventMode', False)))}",
             f"earlyreturn {int(bool(getattr(cs, 'mightReturnEarlyFromDoStep', False)))}",
             f"resources {int(kind == 'python')}"]
    for v in md.modelVariables:
        code = TYPE_CODES.get(v.type)
        if code is None:
            continue
        start = v.start
        if code == "s" or start is None:
            start_text = "-" if start is None else "x"
        elif code == "b":
            start_text = "1" if str(start).lower() in ("true", "1") else "0"
        else:
            start_text = repr(float(start))
        lo, hi = (("-", "-") if code in "sb" else (_bound(v, "min"), _bound(v, "max")))
        lines.append(f"var {v.valueReference} {code} {v.causality} {v.variability} "
                     f"{lo} {hi} {start_text}")
    spec = folder / "spec.txt"
    spec.write_text("\n".join(lines) + "\n")
    return spec


def parse_counts(stdout):
    match = re.search(r"^fuzz: .*$", stdout, re.M)
    assert match, stdout[-3000:]
    fields = dict(kv.split("=", 1) for kv in match.group(0).split()[1:])
    return {k: int(fields[k]) for k in COUNT_KEYS}


def run_fuzzer(exe, spec, sequences, seed, env=None, timeout=600, calls=40):
    p = subprocess.run([str(exe), str(spec), "--seed", str(seed), "--sequences",
                        str(sequences), "--calls", str(calls), "--call-timeout", "60"],
                       env=env or BARE_ENV, capture_output=True, text=True, timeout=timeout)
    return p, parse_counts(p.stdout)


def _report(p):
    bad = [line for line in p.stdout.splitlines()
           if line.startswith(("VIOLATION", "CRASH", "HANG"))]
    return "\n".join(bad[:20]) + f"\n--- stderr\n{p.stderr[-3000:]}"


@pytest.mark.parametrize("kind,version,model", CASES, ids=IDS)
def test_fuzzed_fmi_calls_never_crash_hang_or_break_the_state_machine(
        fuzzers, tmp_path, kind, version, model):
    spec = write_spec(kind, version, model, tmp_path)
    builds = [("plain", fuzzers["plain"], BARE_ENV)]
    if kind == "portable" and fuzzers["asan"]:
        builds.append(("asan", fuzzers["asan"], {
            **BARE_ENV, "ASAN_OPTIONS": "detect_leaks=0:abort_on_error=1",
            "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"}))
    sequences = SEQUENCES if kind == "portable" else max(4, math.ceil(SEQUENCES / PYTHON_SHARE))
    seed = SEED * 1000 + VERSIONS.index(version) * 100 + MODELS.index(model)
    for build, exe, env in builds:
        p, counts = run_fuzzer(exe, spec, sequences, seed, env=env)
        total = TOTALS.setdefault((kind, build), dict.fromkeys(COUNT_KEYS, 0))
        for key in COUNT_KEYS:
            total[key] += counts[key]
        print(f"\n{kind}-fmi{version}-{model} [{build}]: " +
              " ".join(f"{k}={counts[k]}" for k in COUNT_KEYS))
        assert counts["sequences"] == sequences, p.stdout[-2000:]
        assert counts["crashes"] == 0 and counts["hangs"] == 0, _report(p)
        assert counts["violations"] == 0, _report(p)
        assert p.returncode == 0, _report(p)
        assert counts["refusals"] > 0 and counts["steps"] > 0, counts


def test_zz_print_the_totals():
    """The counts of the whole run (shown with -s; the CI log keeps them)."""
    if not TOTALS:
        pytest.skip("no fuzz run in this session")
    grand = dict.fromkeys(COUNT_KEYS, 0)
    for (kind, build), total in sorted(TOTALS.items()):
        print(f"\nfuzz total {kind} [{build}]: " + " ".join(f"{k}={total[k]}" for k in COUNT_KEYS))
        for key in COUNT_KEYS:
            grand[key] += total[key]
    print("\nfuzz total: " + " ".join(f"{k}={grand[k]}" for k in COUNT_KEYS))
    assert grand["crashes"] == grand["hangs"] == grand["violations"] == 0
