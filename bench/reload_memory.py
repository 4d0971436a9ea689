"""Memory kept per FMU load / instantiate / free / unload cycle (issue 26, item 7).

    python bench/reload_memory.py [--cycles N] [--warmup N] [--only TEXT] [--gc] [--trim]
                                  [--types] [--tracemalloc] [--valgrind]

For each host x FMU x mode, in a fresh process each: WARMUP cycles, then CYCLES cycles; the
growth per cycle is the least-squares slope of the samples after the warm-up (default 50 +
500, about 3 minutes in all).

Hosts: ``C`` (bench/reload_host.c, compiled here: dlopen / dlsym, no Python of its own: the
FMU's layer starts the interpreter) and ``py`` (fmpy's FMU2Slave / FMU3Slave in this Python:
instantiate, setupExperiment (FMI 2.0), enter / exit initialisation, 10 doSteps of 1 ms,
terminate, freeInstance, which in fmpy 0.3 calls freeLibrary: dlclose). FMUs: the Python
FMUs FwmavPlant and FwmavController and the portable FwmavPlant (compiled C), FMI 2.0 and 3.0.
Modes:

  keep    one instance of the FMU stays alive the whole time (the binary stays loaded);
          each cycle creates, runs and frees another instance.
  reload  each cycle loads the binary, runs its only instance, frees it and unloads the
          binary: the FMU's layer releases what it put into Python (its bridge, the slave
          modules, its sys.path entry) at each cycle.

Columns: RSS growth (kB/cycle); in the C host the bytes malloc holds in use (mallinfo2,
all arenas: allocations not freed; RSS growth without it is Python's object arenas or
pages glibc keeps); in the Python host, sampled every SAMPLE cycles, the objects the gc
tracks (len(gc.get_objects()), per cycle) and the growth of sys.modules and sys.path over
the run. By default nothing calls the gc: what a host sees. --gc: also with gc.collect()
before each sample (both hosts; the C host then counts the gc's objects too): growth left
then is not garbage waiting for a collection. --trim: also with MALLOC_ARENA_MAX=1 and
malloc_trim(0) before each sample (growth that goes then was free memory glibc kept).
--types: the object types that grew most; --tracemalloc: the allocation sites that grew
most (Python host, from the end of the warm-up). --valgrind: the C host under valgrind
--leak-check=full, 5 and 25 cycles: definite + indirect bytes lost per cycle (slow: minutes
a row).
"""
import argparse
import ctypes
import gc
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = 10          # the Python host samples every SAMPLE cycles
STEP, STEPS = 1e-3, 10

FMUS = [  # label, path under fmus/, FMI version
    ("python FwmavPlant", "FwmavPlant.fmu", 2),
    ("python FwmavController", "FwmavController.fmu", 2),
    ("portable FwmavPlant", "portable/FwmavPlant.fmu", 2),
    ("python FwmavPlant", "fmi3/FwmavPlant.fmu", 3),
    ("python FwmavController", "fmi3/FwmavController.fmu", 3),
    ("portable FwmavPlant", "portable/fmi3/FwmavPlant.fmu", 3),
]


def rss_kb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


def slope(xs, ys):
    n = len(xs)
    if n < 2:
        return float("nan")
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx if sxx else float("nan")


# ---- the Python host (run in a child process) --------------------------------------------------

def child(args):
    """One run of the Python host: JSON lines on stdout."""
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    folder, ident, token, version = args.dir, args.id, args.token, args.version
    libc = ctypes.CDLL(None)
    trim = os.environ.get("RELOAD_TRIM") == "1"
    collect = os.environ.get("RELOAD_GC") == "1"

    def load(name):
        if version == 2:
            return FMU2Slave(guid=token, unzipDirectory=folder, modelIdentifier=ident,
                             instanceName=name)
        return FMU3Slave(guid=token, unzipDirectory=folder, modelIdentifier=ident,
                         instanceName=name)

    def start(s):
        s.instantiate()
        if version == 2:
            s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()

    def steps(s, t=0.0):
        for _ in range(STEPS):
            s.doStep(t, STEP)
            t += STEP
        return t

    def finish(s):
        s.terminate()
        s.freeInstance()       # fmpy 0.3: freeInstance calls freeLibrary (dlclose) itself

    keeper = None
    if args.mode == "keep":
        keeper = load("keeper")
        start(keeper)
        keeper_t = steps(keeper)

    def types():
        counts = {}
        for o in gc.get_objects():
            k = type(o).__qualname__
            counts[k] = counts.get(k, 0) + 1
        return counts

    def sample(k):
        if collect:
            gc.collect()
        if trim:
            libc.malloc_trim(0)
        print(json.dumps({"cycle": k, "rss": rss_kb(), "objects": len(gc.get_objects()),
                          "modules": len(sys.modules), "path": len(sys.path)}), flush=True)

    total = args.warmup + args.cycles
    first_types = snap = None
    for k in range(1, total + 1):
        s = load("cycle")      # keep: the same binary, loaded again (dlopen's count)
        start(s)
        steps(s)
        finish(s)
        del s
        if k == args.warmup:
            if args.tracemalloc:
                import tracemalloc
                tracemalloc.start(8)
            if args.types:      # after tracemalloc's import: its own objects are not counted
                gc.collect()
                first_types = types()
            if args.tracemalloc:
                gc.collect()
                snap = tracemalloc.take_snapshot()
        if k >= args.warmup and (k - args.warmup) % SAMPLE == 0:
            sample(k - args.warmup)
    if first_types is not None:
        gc.collect()
        last = types()
        grown = sorted(((last.get(t, 0) - first_types.get(t, 0), t) for t in set(last) | set(first_types)),
                       reverse=True)
        print(json.dumps({"types": [(t, d / args.cycles) for d, t in grown[:8] if d > 0]}))
    if snap is not None:
        import tracemalloc
        gc.collect()
        mine = [tracemalloc.Filter(False, __file__), tracemalloc.Filter(False, tracemalloc.__file__)]
        stats = tracemalloc.take_snapshot().filter_traces(mine).compare_to(
            snap.filter_traces(mine), "traceback")
        top = []
        for st in stats[:8]:
            frames = [f"{Path(f.filename).name}:{f.lineno}" for f in reversed(st.traceback)][:5]
            top.append((st.size_diff / args.cycles, st.count_diff / args.cycles, " <- ".join(frames)))
        print(json.dumps({"tracemalloc": top}))
    if keeper is not None:
        steps(keeper, keeper_t)
        finish(keeper)


# ---- the parent ------------------------------------------------------------------------------

def compile_host(tmp):
    import fmpy
    exe = Path(tmp) / "reload_host"
    subprocess.run([os.environ.get("CC", "cc"), "-O2", "-std=c11", "-Wall",
                    f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(exe),
                    str(ROOT / "bench" / "reload_host.c"), "-ldl"], check=True)
    return exe


def specs(fmu_dir, tmp):
    from fmpy import extract, read_model_description
    out = []
    for label, rel, version in FMUS:
        path = Path(fmu_dir) / rel
        if not path.is_file():
            sys.exit(f"reload_memory: {path} missing: run `python build.py` first")
        md = read_model_description(str(path))
        folder = Path(tmp) / rel.replace("/", "_").removesuffix(".fmu")
        extract(str(path), str(folder))
        token = md.guid if version == 2 else md.instantiationToken
        out.append((label, version, str(folder), md.coSimulation.modelIdentifier, token))
    return out


def run_c(exe, spec, mode, warmup, cycles, env):
    _, version, folder, ident, token = spec
    out = subprocess.run([str(exe), str(version), mode, str(warmup), str(cycles), folder, ident,
                          token], capture_output=True, text=True, env=env)
    if out.returncode:
        raise RuntimeError(f"C host failed ({out.returncode}): {out.stdout[-800:]}{out.stderr[-800:]}")
    rows = [line.split() for line in out.stdout.splitlines() if line.startswith("rss ")]
    xs = [int(r[1]) for r in rows]
    got = {"rss": slope(xs, [int(r[2]) for r in rows]),
           "malloc": slope(xs, [int(r[3]) for r in rows])}
    objects = [line.split() for line in out.stdout.splitlines() if line.startswith("objects ")]
    if objects:     # RELOAD_GC=1 and a Python FMU
        got["objects"] = slope([int(r[1]) for r in objects], [int(r[2]) for r in objects])
    return got


def run_py(spec, mode, warmup, cycles, env, types=False, trace=False):
    _, version, folder, ident, token = spec
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--mode", mode,
           "--warmup", str(warmup), "--cycles", str(cycles), "--dir", folder, "--id", ident,
           "--token", token, "--version", str(version)]
    cmd += ["--types"] if types else []
    cmd += ["--tracemalloc"] if trace else []
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode:
        raise RuntimeError(f"Python host failed ({out.returncode}): {out.stderr[-1500:]}")
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    samples = [r for r in rows if "cycle" in r]
    xs = [r["cycle"] for r in samples]
    got = {"rss": slope(xs, [r["rss"] for r in samples]),
           "objects": slope(xs, [r["objects"] for r in samples]),
           "modules": samples[-1]["modules"] - samples[0]["modules"],
           "path": samples[-1]["path"] - samples[0]["path"]}
    for r in rows:
        got.update({k: v for k, v in r.items() if k in ("types", "tracemalloc")})
    return got


def run_valgrind(exe, spec, mode, env, cycles_pair=(5, 25)):
    """definite + indirect bytes lost per cycle: the difference of two runs (few cycles)."""
    _, version, folder, ident, token = spec
    lost = []
    for n in cycles_pair:
        with tempfile.NamedTemporaryFile(suffix=".log") as log:
            subprocess.run(["valgrind", "--leak-check=full", "--show-leak-kinds=definite,indirect",
                            f"--log-file={log.name}", str(exe), str(version), mode, "0", str(n),
                            folder, ident, token], capture_output=True, text=True, env=env)
            text = Path(log.name).read_text()
        def grab(kind):
            m = re.search(rf"{kind} lost: ([\d,]+) bytes", text)
            return int(m.group(1).replace(",", "")) if m else 0
        lost.append((grab("definitely"), grab("indirectly")))
    span = cycles_pair[1] - cycles_pair[0]
    return ((lost[1][0] - lost[0][0]) / span, (lost[1][1] - lost[0][1]) / span, lost[1])


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=int, default=500)
    p.add_argument("--warmup", type=int, default=50)
    p.add_argument("--fmu-dir", default=str(ROOT / "fmus"))
    p.add_argument("--only", action="append", default=[],
                   help="run only the rows whose label contains TEXT (repeatable, all must match)")
    p.add_argument("--gc", action="store_true", help="also with gc.collect() before each sample")
    p.add_argument("--trim", action="store_true", help="also with MALLOC_ARENA_MAX=1 and malloc_trim(0)")
    p.add_argument("--types", action="store_true", help="Python host: the object types that grew")
    p.add_argument("--tracemalloc", action="store_true", help="Python host: the allocation sites that grew")
    p.add_argument("--valgrind", action="store_true", help="C host under valgrind (few cycles)")
    # the child's (internal)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    for name in ("mode", "dir", "id", "token"):
        p.add_argument(f"--{name}", help=argparse.SUPPRESS)
    p.add_argument("--version", type=int, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        return child(args)

    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "MALLOC_"))}
    env["PYTHONPATH"] = os.environ.get("PYTHONPATH", "")   # fmpy's host may need it
    variants = [("", {})]
    if args.gc:
        variants.append((" gc", {"RELOAD_GC": "1"}))
    if args.trim:
        variants.append((" trim", {"MALLOC_ARENA_MAX": "1", "RELOAD_TRIM": "1"}))
    print(f"reload_memory: {args.warmup} warm-up cycles, then {args.cycles} (Python host: a "
          f"sample every {SAMPLE} cycles); growth per cycle, least squares",
          flush=True)
    print(f"{'host':5} {'FMI':3} {'FMU':24} {'mode':6}{'':5} {'RSS kB/cyc':>10} "
          f"{'malloc kB/cyc':>13} {'objects/cyc':>11} {'modules':>7} {'path':>4}  time", flush=True)
    with tempfile.TemporaryDirectory(prefix="reload_memory-") as tmp:
        exe = compile_host(tmp)
        all_specs = specs(args.fmu_dir, tmp)
        for host in ("C", "py"):
            for spec in all_specs:
                label, version = spec[0], spec[1]
                for mode in ("keep", "reload"):
                    for suffix, extra in variants:
                        row = f"{host}-host FMI{version} {label} {mode}{suffix}"
                        if not all(o in row for o in args.only):
                            continue
                        t0 = time.perf_counter()
                        e = {**env, **extra}
                        try:
                            if host == "C":
                                g = run_c(exe, spec, mode, args.warmup, args.cycles, e)
                            else:
                                g = run_py(spec, mode, args.warmup, args.cycles, e, args.types,
                                           args.tracemalloc)
                        except RuntimeError as exc:
                            print(f"{row}: {exc}", flush=True)
                            continue
                        fmt = lambda key, f: f(g[key]) if key in g else "-"  # noqa: E731
                        print(f"{host:5} {version:<3} {label:24} {mode:6}{suffix:5} "
                              f"{g['rss']:10.2f} {fmt('malloc', lambda v: f'{v:13.2f}'):>13} "
                              f"{fmt('objects', lambda v: f'{v:11.1f}'):>11} "
                              f"{fmt('modules', str):>7} {fmt('path', str):>4}  "
                              f"{time.perf_counter() - t0:.0f} s", flush=True)
                        if "types" in g and not g["types"]:
                            print("      types: none grew (gc.collect() before both counts)", flush=True)
                        for t, d in g.get("types", []):
                            print(f"      type {t}: +{d:.2f}/cycle", flush=True)
                        for size, count, where in g.get("tracemalloc", []):
                            print(f"      {size / 1024:+.2f} kB {count:+.1f} blocks/cycle  {where}",
                                  flush=True)
                        if host == "C" and args.valgrind and not suffix:
                            d, i, last = run_valgrind(exe, spec, mode, env)
                            print(f"      valgrind: definitely lost {d:.0f} B/cycle, indirectly "
                                  f"{i:.0f} B/cycle (25 cycles: {last[0]} + {last[1]} B)", flush=True)


if __name__ == "__main__":
    main()
