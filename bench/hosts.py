#!/usr/bin/env python
"""speed_profile at a fixed 1 ms step (18 000 steps) in outside hosts and in our orchestrator,
and with FMI 3.0 early return in our C host, side by side in one run, each as a whole
process, medians of --repeat runs.

    python bench/hosts.py                          # the FMUs in fmus/
    python bench/hosts.py --fmu-dir /tmp/fmus_old --repeat 5
    python bench/hosts.py --taskset 0              # every host on one core
    python bench/hosts.py --kinds portable         # the portable FMUs only (default: both)

Hosts (every one runs the same exported SSP or the same scenario; every run must exit 0):
  libcosim        libcosimpy 0.0.6 runs the exported SSP (`python -c`, this interpreter):
                  CosimExecution.from_ssp_file(step 1 ms) + simulate_until(18 s)
  ecos parallel   the ecos engine (pip ecospy, needs Debian's libtbb12) from a bare
                  environment: env -i PATH=/usr/bin:/bin ecos simulate --path X.ssp
                  --stepSize 0.001 --stopTime 18 --noCsv -l warn
  ecos serial     the same with --noParallel
  libcosim, do-nothing FMUs   libcosim on the same SSP whose FMUs carry bench/null_fmu.c
                  instead of our binaries: what libcosim costs by itself for 18 000 steps
  ours            python -m fwmav_cosim run speed_profile --stepping fixed --step 1e-3
                  --algorithm jacobi (figures included, as docs/orchestrator.md's command; --out a
                  temporary folder); "ours, --no-plots" is printed for information
  fmi2 C host     tests/native_host/cosim_host.c (FMI 2.0, Jacobi, fixed 1 ms) from a bare
                  environment, recording plant.vx_mean and plant.psi at every point
  fmi3 C host     tests/native_host/fmi3_host.c (FMI 3.0 FMUs of FMU_DIR/fmi3, early return
                  at the plant's half-wingbeat crossings and Event Mode, step 50 ms: one
                  communication point a half wingbeat), the same environment and columns;
                  the ratio fmi3 C host / fmi2 C host is printed after the table
Every host runs each FMU kind asked (--kinds): "python" (the Python FMUs of FMU_DIR) and
"portable" (their C forms in FMU_DIR/portable, docs/portable.md); the rows are labelled so.
The rounds are interleaved (one run of every host per round) so that a change of machine
load hits every host alike; each run also prints its own CPU time and how many cores other
processes kept busy meanwhile (ecos's parallel mode hands every step to TBB worker threads
and slows down sharply when another process holds the other core). Ratios are host / ours (medians). Wall-clock on a shared
machine: read medians and ratios, not single numbers.
"""
from __future__ import annotations

import argparse
import glob
import os
import re
import resource
import shutil
import stat
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BARE_ENV = {"PATH": "/usr/bin:/bin"}
STOP, STEP = 18.0, 1e-3

LIBCOSIM_SNIPPET = """
import sys
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
log_output_level(CosimLogLevel.ERROR)
execution = CosimExecution.from_ssp_file(sys.argv[1], step_size={step_ns})
assert execution.simulate_until({stop_ns}), "simulate_until failed"
assert execution.status().current_time == {stop_ns}, execution.status().current_time
"""


def find_ecos(explicit: str | None, scratch: Path) -> Path | None:
    """The ecos executable, made runnable. ecospy 0.7.2's wheel puts it in <venv>/Scripts
    (a Windows layout) and in its package's binaries/, both without the execute bit, so an
    executable copy is made in ``scratch`` when needed."""
    candidates = [explicit] if explicit else []
    candidates.append(shutil.which("ecos"))
    candidates.append(str(Path(sysconfig.get_path("scripts")).parent / "Scripts" / "ecos"))
    try:
        import importlib.util
        spec = importlib.util.find_spec("ecospy")     # not imported: that loads libecosc.so
        if spec and spec.origin:
            candidates.append(str(Path(spec.origin).parent / "binaries" / "ecos"))
    except ImportError:
        pass
    for c in candidates:
        if c and Path(c).is_file():
            path = Path(c)
            if not os.access(path, os.X_OK):
                copy = scratch / "ecos"
                shutil.copy(path, copy)
                copy.chmod(copy.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
                path = copy
            return path
    return None


def leaked_ecos_dirs() -> set[str]:
    """ecos 0.7.2 leaves the unzipped SSP in /tmp/ecos_ssp_<uuid> (its simulation_structure
    has no virtual destructor, so the SSP's temp_dir is never destroyed; a bare
    environment has no TMPDIR)."""
    return set(glob.glob("/tmp/ecos_ssp_*"))


def remove_our_leftovers(before: set[str], ssp: Path):
    """Remove the folders ecos leaked during our run: new since ``before`` and holding our
    SystemStructure.ssd (another user's concurrent ecos run keeps its own)."""
    with zipfile.ZipFile(ssp) as zf:
        ssd = zf.read("SystemStructure.ssd")
    for leftover in leaked_ecos_dirs() - before:
        try:
            if (Path(leftover) / "SystemStructure.ssd").read_bytes() == ssd:
                shutil.rmtree(leftover, ignore_errors=True)
        except OSError:
            pass


def _busy_jiffies() -> int | None:
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
        user, nice, system, idle, iowait, irq, softirq, steal = map(int, fields[:8])
        return user + nice + system + irq + softirq + steal
    except (OSError, ValueError):
        return None


def run_timed(cmd, env=None, cwd=None, timeout=900):
    """Wall time of one run, its CPU time, the CPU the rest of the machine used meanwhile
    (in cores: all busy CPU time from /proc/stat minus this run's own, over the wall time)
    and the finished process (its stdout and stderr)."""
    j0, c0 = _busy_jiffies(), resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    run = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    elapsed = time.perf_counter() - t0
    j1, c1 = _busy_jiffies(), resource.getrusage(resource.RUSAGE_CHILDREN)
    if run.returncode != 0:
        raise SystemExit(f"FAILED (exit {run.returncode}): {' '.join(map(str, cmd))}\n"
                         f"{run.stdout[-2000:]}\n{run.stderr[-3000:]}")
    own = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    others = None
    if j0 is not None and j1 is not None:
        others = max(0.0, ((j1 - j0) / os.sysconf("SC_CLK_TCK") - own) / elapsed)
    return elapsed, own, others, run


C_HOST_COLUMNS = ("plant.vx_mean", "plant.psi")


def c_host_commands(fmu_dir: Path, work: Path, kind: str = "python") -> dict:
    """The C hosts' commands {host: (cmd, env)}: cosim_host.c on the FMI 2.0 FMUs (fixed
    1 ms, speed_profile's FMUs, start values and connections) and, if FMU_DIR/fmi3 holds
    the FMI 3.0 builds, fmi3_host.c with early return at speed_profile's 50 ms step."""
    import fmpy
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "tests" / "native_host"))
    from fwmav_cosim.scenario import load_scenario, with_overrides
    from wiring import write_wiring
    cc = os.environ.get("CC", "cc")
    hosts = {}
    include = f"-I{Path(fmpy.__file__).parent / 'c-code'}"
    base = load_scenario("speed_profile", fmu_dir=fmu_dir, fmu_kind=kind)
    runs = {"fmi2 C host": ("cosim_host", with_overrides(base, algorithm="jacobi", step=STEP,
                                                         stepping="fixed"), None)}
    folder3 = fmu_dir / ("portable/fmi3" if kind == "portable" else "fmi3")
    if all((folder3 / f"{n}.fmu").is_file()
           for n in ("FwmavPlant", "FwmavController", "SpeedReference")):
        runs["fmi3 C host"] = ("fmi3_host", with_overrides(base, fmi_version=3), "events")
    else:
        print(f"{folder3} lacks the FMI 3.0 FMUs: the fmi3 C host row skipped")
    for host, (source, scenario, mode) in runs.items():
        exe = work / source
        if not exe.exists():
                subprocess.run([cc, "-O2", "-std=c11", include, "-o", str(exe),
                            str(ROOT / "tests" / "native_host" / f"{source}.c"), "-ldl"],
                           check=True, capture_output=True)
        folder = work / f"{source.replace('_host', '_wiring')}_{kind}"
        folder.mkdir()
        wiring = write_wiring(scenario, folder, C_HOST_COLUMNS, mode=mode)
        hosts[host] = ([str(exe), str(wiring)], BARE_ENV)
    return hosts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fmu-dir", default=str(ROOT / "fmus"), help="folder of the built FMUs")
    ap.add_argument("--repeat", type=int, default=3, help="runs per host (median)")
    ap.add_argument("--ecos", help="path of the ecos executable (default: found from ecospy)")
    ap.add_argument("--taskset", metavar="CPUS",
                    help="run every host under `taskset -c CPUS` (e.g. 0: one core, which "
                    "takes cross-core thread hand-offs out of the comparison)")
    ap.add_argument("--kinds", default="python,portable",
                    help="FMU kinds to run, comma-separated: python, portable (default both)")
    ap.add_argument("--only", help="comma-separated subset of: libcosim,ecos-parallel,"
                    "ecos-serial,ours,ours-no-plots,libcosim-do-nothing-FMUs,fmi2-C-host,"
                    "fmi3-C-host")
    args = ap.parse_args(argv)
    fmu_dir = Path(args.fmu_dir).resolve()
    for name in ("FwmavPlant", "FwmavController", "SpeedReference"):
        if not (fmu_dir / f"{name}.fmu").is_file():
            raise SystemExit(f"{fmu_dir / (name + '.fmu')} is missing: build the FMUs first")

    work = Path(tempfile.mkdtemp(prefix="bench-hosts-"))
    try:
        run_all(args, fmu_dir, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def null_fmu_ssp(fmu_dir: Path, work: Path) -> Path:
    """The speed_profile SSP of copies of the FMUs whose binaries are bench/null_fmu.c."""
    import fmpy
    library = work / "null_fmu.so"
    subprocess.run([os.environ.get("CC", "cc"), "-shared", "-fPIC", "-O2",
                    f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(library),
                    str(ROOT / "bench" / "null_fmu.c")], check=True, capture_output=True)
    folder = work / "null_fmus"
    folder.mkdir()
    for fmu in fmu_dir.glob("*.fmu"):
        with zipfile.ZipFile(fmu) as zin:
            entries = {i.filename: zin.read(i.filename) for i in zin.infolist()}
        for name in [n for n in entries if n.startswith("binaries/linux64/")]:
            entries[name] = library.read_bytes()
        with zipfile.ZipFile(folder / fmu.name, "w") as zout:
            for name, data in entries.items():
                zout.writestr(name, data)
    ssp = work / "null_speed_profile.ssp"
    subprocess.run([sys.executable, "-m", "fwmav_cosim", "export-ssp", "speed_profile", str(ssp),
                    "--fmu-dir", str(folder), "--step", str(STEP)], cwd=ROOT, check=True,
                   capture_output=True, text=True)
    return ssp


def _export_ssp(fmu_dir: Path, kind: str, ssp: Path):
    subprocess.run([sys.executable, "-m", "fwmav_cosim", "export-ssp", "speed_profile", str(ssp),
                    "--fmu-dir", str(fmu_dir), "--step", str(STEP), "--fmu-kind", kind],
                   cwd=ROOT, check=True, capture_output=True, text=True)


def host_commands(args, fmu_dir: Path, work: Path, kind: str) -> dict:
    """Every host's command {name: (cmd, env)} on the FMUs of ``kind``."""
    ssp = work / f"speed_profile_{kind}.ssp"
    _export_ssp(fmu_dir, kind, ssp)
    hosts = {}
    hosts["libcosim"] = ([sys.executable, "-c", LIBCOSIM_SNIPPET.format(
        step_ns=round(STEP * 1e9), stop_ns=round(STOP * 1e9)), str(ssp)], None)
    if kind == "python":
        null_ssp = null_fmu_ssp(fmu_dir, work)
        hosts["libcosim, do-nothing FMUs"] = ([sys.executable, "-c", LIBCOSIM_SNIPPET.format(
            step_ns=round(STEP * 1e9), stop_ns=round(STOP * 1e9)), str(null_ssp)], None)
    ecos = find_ecos(args.ecos, work)
    if ecos is None:
        print("ecos not found (pip install ecospy; apt-get install libtbb12): its rows skipped")
    else:
        base = [str(ecos), "simulate", "--path", str(ssp), "--stepSize", str(STEP),
                "--stopTime", str(STOP), "--noCsv", "-l", "warn"]
        hosts["ecos parallel"] = (base, BARE_ENV)
        hosts["ecos serial"] = (base + ["--noParallel"], BARE_ENV)
    ours = [sys.executable, "-m", "fwmav_cosim", "run", "speed_profile", "--stepping", "fixed",
            "--step", str(STEP), "--algorithm", "jacobi", "--fmu-dir", str(fmu_dir),
            "--fmu-kind", kind, "--out", str(work / f"results_{kind}"), "--quiet"]
    hosts["ours"] = (ours, None)
    hosts["ours, --no-plots"] = (ours + ["--no-plots"], None)
    hosts.update(c_host_commands(fmu_dir, work, kind))
    return {(h if h.endswith("do-nothing FMUs") else f"{h} [{kind}]"): v
            for h, v in hosts.items()}


def run_all(args, fmu_dir: Path, work: Path):
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    bad = [k for k in kinds if k not in ("python", "portable")]
    if bad:
        raise SystemExit(f"--kinds {args.kinds!r}: unknown kind(s) {bad}; use python, portable")
    hosts = {}
    for kind in kinds:
        hosts.update(host_commands(args, fmu_dir, work, kind))
    ssp = work / f"speed_profile_{kinds[0]}.ssp"
    ecos = find_ecos(args.ecos, work)
    if args.only:
        keep = {k.strip() for k in args.only.split(",")}
        hosts = {h: v for h, v in hosts.items()
                 if re.sub(r"[,\s-]+", "-", re.sub(r" \[\w+\]$", "", h)) in keep}

    if args.taskset:
        taskset = shutil.which("taskset")
        if not taskset:
            raise SystemExit("--taskset: taskset (util-linux) is not installed")
        hosts = {h: ([taskset, "-c", args.taskset] + cmd, env) for h, (cmd, env) in hosts.items()}

    versions = {}
    try:
        from importlib.metadata import version
        versions["libcosimpy"] = version("libcosimpy")
        versions["ecospy"] = version("ecospy")
    except Exception:
        pass
    print(f"fmus: {fmu_dir}\nssp: {ssp}\necos: {ecos}\nversions: {versions}\n"
          f"speed_profile, fixed {STEP * 1e3:g} ms step, {round(STOP / STEP)} steps, "
          f"{args.repeat} interleaved rounds"
          + (f", every host on CPUs {args.taskset}" if args.taskset else "")
          + f"; {os.cpu_count()} CPUs; load average before: {os.getloadavg()}", flush=True)

    times = {h: [] for h in hosts}
    points = {}         # communication points of the C hosts (their CSV rows)
    loops = {}          # the stepping loop's own wall time, where the host reports it
    for r in range(args.repeat):
        for host, (cmd, env) in hosts.items():
            before = leaked_ecos_dirs()
            elapsed, own, others, run = run_timed(cmd, env=env, cwd=work)
            if "C host" in host:
                points[host] = run.stdout.count("\n") - 1
            loop = re.search(r"loop_wall_s=([0-9.]+)", run.stderr)
            if loop:        # fmi3_host.c times its stepping loop
                loops.setdefault(host, []).append(float(loop.group(1)))
            remove_our_leftovers(before, ssp)
            times[host].append(elapsed)
            load = f"{others:.2f}" if others is not None else "?"
            print(f"  round {r + 1}: {host:<30} {elapsed:7.2f} s  (its CPU {own:6.2f} s; "
                  f"other processes meanwhile: {load} cores)", flush=True)

    reference = next((h for h in times if h.startswith("ours [")), None)
    ref = statistics.median(times[reference]) if reference else None
    print(f"\nload average after: {os.getloadavg()}")
    print(f"\nratios against {reference}")
    print(f"\n| host | median (s) | runs (s) | host / ours | communication points |\n"
          f"|---|---|---|---|---|")
    for host, ts in times.items():
        med = statistics.median(ts)
        ratio = f"{med / ref:.2f}" if ref else "-"
        print(f"| {host} | {med:.2f} | {', '.join(f'{t:.2f}' for t in ts)} | {ratio} | "
              f"{points.get(host, '-')} |")
    for kind in kinds:
        a, b = f"fmi2 C host [{kind}]", f"fmi3 C host [{kind}]"
        if times.get(a) and times.get(b):
            fmi2, fmi3 = statistics.median(times[a]), statistics.median(times[b])
            print(f"ratio {b} (early return, 50 ms, {points[b]} points) / {a} (fixed 1 ms, "
                  f"{points[a]} points): {fmi3 / fmi2:.3f}")
    for host in [h for h in times if h.endswith("[portable]")]:
        twin = host.replace("[portable]", "[python]")
        if times.get(twin):
            print(f"{host} / {twin}: "
                  f"{statistics.median(times[host]) / statistics.median(times[twin]):.3f}")
    for host, ts in loops.items():
        print(f"{host}: stepping loop {statistics.median(ts):.2f} s (median; runs "
              f"{', '.join(f'{t:.2f}' for t in ts)}), the rest is start-up and teardown")


if __name__ == "__main__":
    main()
