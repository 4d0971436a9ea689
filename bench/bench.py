#!/usr/bin/env python
"""fwmav-cosim benchmark: one run, one table. Medians of repeated measurements.

    python bench/bench.py                 # everything
    python bench/bench.py --only design,wingbeat --repeat 5

Sections
  design    the 11-speed design sweep (trim + linearisation + LQR, with and without the
            Floquet analysis), cold (fresh process, empty numba cache) and warm
  wingbeat  one simulated wingbeat (RK4, 100 steps, 16 nodes) and one right-hand side
  nodes     wingbeat cost vs quadrature nodes
  inprocess speed_profile closed loop in-process (no FMI), event and fixed stepping;
            accuracy against a converged reference (1600 RK4 steps a wingbeat)
  fmu       speed_profile through the Python FMUs (orchestrator, event stepping): cold process
            with empty caches, fresh process with warm caches, warm in-process; accuracy;
            FMI cost ratio; peak memory; growth with simulated time; fixed 1 ms stepping
  rk45      the paper's integration: scipy RK45 with max_step 1e-4 s (ode45), same loop
  profile   where a warm FMU run spends its time
  montecarlo Monte Carlo scale figures (bench/montecarlo_scale.py): runs/s on 1 and 2
            LocalCluster workers and a separate-process cluster, client memory, time to the
            first finished run
  sensitivity sensitivity campaign figures (bench/sensitivity_scale.py): runs/s against
            Monte Carlo's on the same 2-worker LocalCluster, cost of the SALib estimators for
            about 10 000 runs
  export    our FMU export layer against pythonfmu 0.7's native library (same FMUs, same
            slaves, only binaries/linux64/*.so swapped): warm speed_profile run and the cost
            of one fmi2GetReal / fmi2SetReal, each in its own process, alternated
  portable  the portable FMUs (C, no Python; docs/portable.md) against the Python FMUs: sizes,
            the build time they add, warm runs alternated (event and fixed 1 ms stepping),
            whole `fwmav-cosim run` commands; bench/hosts.py and bench/montecarlo_scale.py
            (--kinds-only) set them side by side in other hosts and in Monte Carlo
  fmicost   the FMI cost of the Python FMUs (bench/fmicost.py, each tree in its own process):
            warm speed_profile in-process and through the Python FMUs (fresh instances, and
            kept and reset), their ratio; one montecarlo_hover run as a worker flies it
            against the physics alone; both also with the default kind's (portable) FMUs; (with
            --fmicost-cluster N) runs/s of an N-run campaign on a 2-worker LocalCluster.
            With --before DIR (a checkout with its own built fmus/, e.g. `git worktree add
            /tmp/before HEAD && (cd /tmp/before && python build.py)`), the same for DIR, the
            two trees' processes alternated, side by side
  fmilayers where a step through the Python FMUs goes (bench/fmi_layers.py): per FMU of
            montecarlo_hover, the master's call, the bridge, the slave's do_step and the
            adapter, and the master's transfers, row and bounds check
  native    the native layer from C hosts (tests/native_host/): fmi2GetReal of the plant's
            outputs and fmi2SetReal of its inputs from the thread that started Python and
            from another thread (median ns a call), memory per unload/reload cycle (VmRSS,
            cycles 100 to 200); then
            speed_profile at a fixed 1 ms step in libcosim, ecos, our master and the FMI 2.0
            C host, and in the FMI 3.0 C host with early return at 50 ms (bench/hosts.py).
            With --baseline DIR, the same for the FMUs in DIR (another build), side by side
            in the same run
Timings are wall-clock on a shared machine: read medians and ratios, not single numbers.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

ROWS = []


def row(section, what, value, unit, note=""):
    ROWS.append((section, what, value, unit, note))
    print(f"  {section:<9} {what:<52} {value:>12.4g} {unit:<8} {note}", flush=True)


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


DESIGN_SNIPPET = """
import time, warnings
t0 = time.perf_counter()
from fwmav_fmu.params import load_model
from fwmav_fmu.design import design_schedule
design_schedule(load_model(), envelope_speeds=None, progress=False, floquet={floquet})
print(time.perf_counter() - t0)
"""


def bench_design(repeat):
    """The 11-speed sweep with the Floquet analysis (orbit + sampled-data loop: multipliers,
    gain and delay margins; the default) and without it (--no-floquet)."""
    for floquet, label in ((True, "with Floquet"), (False, "--no-floquet")):
        code = DESIGN_SNIPPET.format(floquet=floquet)
        cold = []
        for _ in range(max(1, repeat // 2)):
            with tempfile.TemporaryDirectory() as cache:
                env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-c", code], env=env, text=True,
                               capture_output=True, check=True)
                cold.append(time.perf_counter() - t0)
        row("design", f"11-speed sweep {label}, cold process + empty numba cache", statistics.median(cold),
            "s", "incl. interpreter start + compile" + ("; target <= 30 s" if floquet else ""))
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        warm = []
        for _ in range(repeat):
            out = subprocess.run([sys.executable, "-c", code], env=env, text=True,
                                 capture_output=True, check=True)
            warm.append(float(out.stdout.split()[-1]))
        row("design", f"11-speed sweep {label}, fresh process, warm numba cache", statistics.median(warm), "s",
            "imports + sweep")
    from fwmav_fmu.design import design_schedule
    from fwmav_fmu.params import load_model
    model = load_model()
    design_schedule(model, envelope_speeds=None, progress=False)
    for floquet, label in ((True, "with Floquet"), (False, "--no-floquet")):
        median, _ = timed(lambda: design_schedule(model, envelope_speeds=None, progress=False,
                                                  floquet=floquet), repeat)
        row("design", f"11-speed sweep {label}, in a warm process", median, "s")


def bench_wingbeat(repeat):
    import numpy as np
    from fwmav_fmu.dynamics import N_STATE, rhs
    from fwmav_fmu.params import load_model
    from fwmav_fmu.trim import simulate_wingbeat, trim_at
    model = load_model()
    trim = trim_at(model, 0.0)
    arrays = model.arrays()
    simulate_wingbeat(arrays, trim.state0, trim.controls)
    n = 200
    median, _ = timed(lambda: [simulate_wingbeat(arrays, trim.state0, trim.controls) for _ in range(n)], repeat)
    per_beat = median / n
    row("wingbeat", "one wingbeat, RK4 100 steps, 16 nodes", per_beat * 1e3, "ms",
        f"= {1 / trim.f / per_beat:.0f}x real time")
    y = np.zeros(N_STATE)
    y[:4] = trim.state0
    dy = np.empty(N_STATE)
    f, phi0, alpha0 = trim.controls
    rhs(y, f, phi0, alpha0, 0.0, 0.0, *arrays, dy)
    m = 20000

    def many():
        for _ in range(m):
            rhs(y, f, phi0, alpha0, 0.0, 0.0, *arrays, dy)
    median, _ = timed(many, repeat)
    row("wingbeat", "one right-hand side called from Python", median / m * 1e6, "us",
        "incl. Python call overhead")
    row("wingbeat", "RHS inside the compiled loop (per beat / 400)", per_beat / 400 * 1e6, "us")


def bench_nodes(repeat):
    from fwmav_fmu.params import load_model
    from fwmav_fmu.trim import simulate_wingbeat, trim_at
    base = load_model()
    trim = trim_at(base, 0.0)
    for nodes in (4, 8, 16, 32):
        arrays = base.with_(n_nodes=nodes).arrays()
        simulate_wingbeat(arrays, trim.state0, trim.controls)
        median, _ = timed(lambda: [simulate_wingbeat(arrays, trim.state0, trim.controls) for _ in range(100)], repeat)
        row("nodes", f"one wingbeat with {nodes} quadrature nodes", median / 100 * 1e3, "ms")


SPEED_PROFILE = "0:0, 2:0, 6:1, 10:1, 14:0, 18:0"
STOP = 18.0


def _design_inputs():
    """Model, schedule and hover start state from fmus/design (run `python build.py`)."""
    import json
    from fwmav_fmu.control_law import GainSchedule
    from fwmav_fmu.params import load_model
    from fwmav_fmu.reference import parse_profile
    path = ROOT / "fmus" / "design" / "gain_schedule.json"
    if not path.exists():
        sys.exit(f"bench: {path} missing: run `python build.py` first")
    trim = json.loads(path.read_text())["points"][0]["trim"]
    start = [trim["u"], trim["w"], trim["q"], trim["chi"], 0.0, 0.0, 0.0]
    return load_model(), GainSchedule.from_json(path), parse_profile(SPEED_PROFILE), start


def crossing_samples(time, psi, *signals):
    """Values at the first record after each crossing of a multiple of pi, by crossing
    index: comparable between runs whatever their communication points."""
    import numpy as np
    half = np.floor(np.asarray(psi) / np.pi + 1e-12).astype(int)
    first = np.flatnonzero(np.diff(half) > 0) + 1
    index = half[first]
    return index, [np.asarray(s)[first] for s in signals]


def compare_by_crossing(a, b):
    """Max |difference| of the wingbeat-mean vx (m/s) and chi (deg) at matched crossings."""
    import numpy as np
    ia, (vxa, chia) = crossing_samples(a["time"], a["psi"], a["vx_mean"], a["chi_mean"])
    ib, (vxb, chib) = crossing_samples(b["time"], b["psi"], b["vx_mean"], b["chi_mean"])
    common, ka, kb = np.intersect1d(ia, ib, return_indices=True)
    return (float(np.max(np.abs(vxa[ka] - vxb[kb]))),
            float(np.degrees(np.max(np.abs(chia[ka] - chib[kb])))), len(common))


_REFERENCE = {}


def converged_reference():
    """The speed_profile closed loop in-process with 1600 RK4 steps a wingbeat (events)."""
    if "ref" not in _REFERENCE:
        from fwmav_fmu.closed_loop import run_closed_loop
        model, schedule, profile, start = _design_inputs()
        fine = run_closed_loop(model, schedule, profile, STOP, start, 0.05, "events", steps_per_beat=1600)
        finer = run_closed_loop(model, schedule, profile, STOP, start, 0.05, "events", steps_per_beat=3200)
        _REFERENCE["ref"] = fine
        _REFERENCE["self_check"] = compare_by_crossing(fine, finer)
    return _REFERENCE["ref"]


def bench_inprocess(repeat):
    from fwmav_fmu.closed_loop import run_closed_loop
    model, schedule, profile, start = _design_inputs()
    ref = converged_reference()
    dvx, dchi, _ = _REFERENCE["self_check"]
    row("reference", "1600 vs 3200 RK4 steps/beat: max d vx_mean | d chi_mean", dvx, "m/s", f"{dchi:.2g} deg")
    for stepping, step in (("events", 0.05), ("fixed", 1e-3)):
        result = {}

        def once():
            result["r"] = run_closed_loop(model, schedule, profile, STOP, start, step, stepping)
        median, _ = timed(once, repeat if stepping == "events" else max(1, repeat // 2))
        dvx, dchi, n = compare_by_crossing(result["r"], ref)
        row("inprocess", f"speed_profile in-process, {stepping} stepping, step {step:g} s", median, "s",
            f"RTF {STOP / median:.0f}; vs reference: {dvx:.2g} m/s, {dchi:.2g} deg")
        _REFERENCE[f"inprocess_{stepping}"] = median


def closed_loop_rk45(model, schedule, profile, stop, start, max_step=1e-4):
    """The paper's integration: scipy RK45 (ode45) with max_step 1e-4 s, same controller,
    integrated segment by segment between the half-wingbeat updates."""
    import math
    import numpy as np
    from scipy.integrate import solve_ivp
    from fwmav_fmu.control_law import ScheduledController
    from fwmav_fmu.dynamics import N_STATE, global_velocity, rhs
    from fwmav_cosim.stepping import event_step
    arrays = model.arrays()
    y = np.zeros(N_STATE)
    y[:7] = start
    ctl = ScheduledController(schedule)
    ctl.reset(0.0, y[6], profile.at(0.0))
    u, w, q, chi = y[:4]
    means = np.array([u, w, q, chi, *global_velocity(u, w, chi)])
    crossings = []
    rows = []
    t = 0.0
    while t < stop - 1e-12:
        ctl.step(t, y[6], means, profile.at(t))
        f, phi0, alpha0 = ctl.controls
        dy = np.empty(N_STATE)

        def fun(_t, state):
            rhs(state, f, phi0, alpha0, 0.0, 0.0, *arrays, dy)
            return dy.copy()
        psi = y[6]
        k = math.floor(psi / math.pi) + 1
        t_cross = t + event_step(psi, f, math.inf, 0.0)      # the orchestrator's formula
        t_end = min(t_cross, stop)
        sol = solve_ivp(fun, (t, t_end), y, method="RK45", max_step=max_step)
        y = sol.y[:, -1].copy()
        t = t_end
        if t_end == t_cross:
            y[6] = k * math.pi
            crossings.append((t, y[7:13].copy()))
            if len(crossings) >= 3:
                (t0, i0), (t1, i1) = crossings[-3], crossings[-1]
                means = (i1 - i0) / (t1 - t0)
            y[6] += 1e-12
        vx, vz = global_velocity(y[0], y[1], y[3])
        rows.append((t, vx, means[4], means[3], y[6]))
    data = np.array(rows)
    return {"time": data[:, 0], "vx": data[:, 1], "vx_mean": data[:, 2], "chi_mean": data[:, 3],
            "psi": data[:, 4]}


def bench_rk45(repeat):
    model, schedule, profile, start = _design_inputs()
    result = {}

    def once():
        result["r"] = closed_loop_rk45(model, schedule, profile, STOP, start)
    median, _ = timed(once, max(1, repeat // 3))
    dvx, dchi, _ = compare_by_crossing(result["r"], converged_reference())
    row("rk45", "speed_profile, scipy RK45 max_step 1e-4 (paper's ode45)", median, "s",
        f"RTF {STOP / median:.1f}; vs reference: {dvx:.2g} m/s, {dchi:.2g} deg")
    _REFERENCE["rk45"] = median


FMU_SNIPPET = """
import sys, time, json
t0 = time.perf_counter()
sys.path.insert(0, {root!r})
from fwmav_cosim.scenario import load_scenario, with_overrides
from fwmav_cosim.master import run_scenario
sc = with_overrides(load_scenario("speed_profile", fmu_dir={fmus!r}, fmu_kind="python"),
                    stepping="events", step=0.05)
r = run_scenario(sc)
import resource
print(json.dumps({{"wall": time.perf_counter() - t0, "run": r.wall_time, "status": r.status,
                  "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""


def _fmu_scenario(stop_time=None, stepping="events", step=0.05, kind="python"):
    """speed_profile on the FMUs of ``kind``: the Python FMUs unless asked (the rows of the
    "fmu" section are those of the Python FMUs; section "portable" sets both side by side)."""
    from fwmav_cosim.scenario import load_scenario, with_overrides
    sc = load_scenario("speed_profile", fmu_dir=ROOT / "fmus", fmu_kind=kind)
    return with_overrides(sc, stepping=stepping, step=step, stop_time=stop_time)


def _as_closed_loop_dict(run):
    return {"time": run.time, "psi": run.column("plant.psi"), "vx_mean": run.column("plant.vx_mean"),
            "chi_mean": run.column("plant.chi_mean")}


def bench_fmu(repeat):
    """speed_profile through the FMUs with the orchestrator (event stepping)."""
    import json
    from fwmav_cosim.master import run_scenario
    if not (ROOT / "fmus" / "FwmavPlant.fmu").exists():
        sys.exit("bench: fmus/ missing: run `python build.py` first")
    code = FMU_SNIPPET.format(root=str(ROOT), fmus=str(ROOT / "fmus"))
    colds = []
    for _ in range(max(1, repeat // 3)):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, XDG_CACHE_HOME=cache, NUMBA_CACHE_DIR=os.path.join(cache, "numba"))
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", code], env=env, text=True, capture_output=True, check=True)
            colds.append((time.perf_counter() - t0, json.loads(out.stdout.strip().splitlines()[-1])))
    wall = statistics.median(c[0] for c in colds)
    row("fmu", "speed_profile via FMUs, COLD process (empty caches)", wall, "s",
        f"RTF {STOP / wall:.1f}; incl. interpreter, imports, numba compile")
    fresh = []
    # one untimed process first: right after a rebuild the FMUs' numba cache is still empty,
    # and "warm caches" is what this row claims; then the median of at least 3
    subprocess.run([sys.executable, "-c", code], text=True, capture_output=True, check=True)
    for _ in range(max(3, repeat // 2)):
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code], text=True, capture_output=True, check=True)
        fresh.append((time.perf_counter() - t0, json.loads(out.stdout.strip().splitlines()[-1])))
    wall = statistics.median(f[0] for f in fresh)
    row("fmu", "speed_profile via FMUs, fresh process, warm caches", wall, "s",
        f"RTF {STOP / wall:.1f}; run_scenario alone {statistics.median(f[1]['run'] for f in fresh):.2f} s")
    row("fmu", "peak memory (max RSS) of that process", statistics.median(f[1]["maxrss_mb"] for f in fresh), "MB")
    sc = _fmu_scenario()
    run_scenario(sc)
    result = {}

    def once():
        result["r"] = run_scenario(sc)
    median, _ = timed(once, repeat)
    _REFERENCE["fmu_warm"] = median
    row("fmu", "speed_profile via FMUs, warm (in a running process)", median, "s",
        f"RTF {STOP / median:.1f}; FMU extract/instantiate/init included")
    dvx, dchi, n = compare_by_crossing(_as_closed_loop_dict(result["r"]), converged_reference())
    row("fmu", "accuracy vs converged reference: max d vx_mean | d chi_mean", dvx, "m/s",
        f"{dchi:.2g} deg over {n} half wingbeats")
    if "inprocess_events" in _REFERENCE:
        row("fmu", "FMI cost: warm FMU run / in-process run (same stepping)",
            median / _REFERENCE["inprocess_events"], "x")
    # growth with simulated time
    for stop in (4.5, 9.0):
        sc_t = _fmu_scenario(stop_time=stop)
        m, _ = timed(lambda: run_scenario(sc_t), repeat)
        row("fmu", f"  warm run of the first {stop:g} s", m, "s", f"{m / stop * 1e3:.1f} ms per simulated s")
    row("fmu", "  warm run of 18 s", median, "s", f"{median / STOP * 1e3:.1f} ms per simulated s")
    sc_fixed = _fmu_scenario(stepping="fixed", step=1e-3)
    m, _ = timed(lambda: run_scenario(sc_fixed), max(1, repeat // 3))
    row("fmu", "speed_profile via FMUs, FIXED 1 ms communication step", m, "s", f"RTF {STOP / m:.1f}")
    if (ROOT / "fmus" / "fmi3" / "FwmavPlant.fmu").exists():
        from fwmav_cosim.scenario import with_overrides
        sc3 = with_overrides(_fmu_scenario(), fmi_version=3)
        run_scenario(sc3)
        m3, _ = timed(lambda: result.__setitem__("r3", run_scenario(sc3)), repeat)
        row("fmu", "speed_profile via FMI 3.0 FMUs (early return + Event Mode), warm", m3, "s",
            f"{m3 / median:.2f}x the FMI 2.0 event run; {result['r3'].n_steps} vs "
            f"{result['r'].n_steps} communication steps")


def bench_profile(repeat):
    """Where the time goes in a warm FMU run (cProfile, top functions by own time)."""
    import cProfile
    import pstats
    from fwmav_cosim.master import run_scenario
    sc = _fmu_scenario()
    run_scenario(sc)
    profiler = cProfile.Profile()
    profiler.enable()
    run_scenario(sc)
    profiler.disable()
    stats = pstats.Stats(profiler)
    total = stats.total_tt
    print(f"  profile   warm FMU run under cProfile: {total:.3f} s (profiling inflates Python overhead)")
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:10]
    for (file, line, fn), (cc, nc, tt, ct, _) in rows:
        print(f"  profile   {tt / total * 100:5.1f}% own  {Path(file).name}:{fn} ({nc} calls)")


def bench_sensitivity(repeat):
    """Sensitivity figures: bench/sensitivity_scale.py, which prints its own table."""
    import sensitivity_scale
    sensitivity_scale.main(["--repeat", str(min(repeat, 3))])


def bench_montecarlo(repeat):
    """Monte Carlo scale figures: bench/montecarlo_scale.py, which prints its own table."""
    import montecarlo_scale
    montecarlo_scale.main(["--repeat", str(min(repeat, 3))])


EXPORT_SNIPPET = """
import ctypes, json, statistics, sys, time
sys.path.insert(0, {root!r})
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fwmav_cosim.master import run_scenario
from fwmav_cosim.scenario import load_scenario
sc = load_scenario("speed_profile", fmu_dir={fmus!r}, fmu_kind="python")
run_scenario(sc)
runs = []
for _ in range({repeat}):
    t0 = time.perf_counter(); run_scenario(sc); runs.append(time.perf_counter() - t0)
path = {fmus!r} + "/FwmavPlant.fmu"
md = read_model_description(path)
slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), instanceName="bench",
                  modelIdentifier=md.coSimulation.modelIdentifier)
slave.instantiate(); slave.setupExperiment(startTime=0.0)
slave.enterInitializationMode(); slave.exitInitializationMode()
outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
inputs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
vro, vri = (ctypes.c_uint * len(outputs))(*outputs), (ctypes.c_uint * len(inputs))(*inputs)
bo, bi = (ctypes.c_double * len(outputs))(), (ctypes.c_double * len(inputs))()
slave.fmi2GetReal(slave.component, vri, len(inputs), bi)
n = 20000
t0 = time.perf_counter()
for _ in range(n):
    slave.fmi2GetReal(slave.component, vro, len(outputs), bo)
get = (time.perf_counter() - t0) / n
t0 = time.perf_counter()
for _ in range(n):
    slave.fmi2SetReal(slave.component, vri, len(inputs), bi)
put = (time.perf_counter() - t0) / n
slave.terminate(); slave.freeInstance()
print(json.dumps({{"run": statistics.median(runs), "get": get, "set": put,
                  "n_out": len(outputs), "n_in": len(inputs)}}), flush=True)
"""


def _pythonfmu_variant(fmu_dir, out_dir):
    """Copies of our FMUs with pythonfmu 0.7's own native library put back."""
    import zipfile
    import pythonfmu
    original = Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64" / "libpythonfmu-export.so"
    for fmu in Path(fmu_dir).glob("*.fmu"):
        with zipfile.ZipFile(fmu) as zin:
            entries = {i.filename: zin.read(i.filename) for i in zin.infolist()}
        binary = next(n for n in entries if n.startswith("binaries/linux64/"))
        entries[binary] = original.read_bytes()
        with zipfile.ZipFile(Path(out_dir) / fmu.name, "w", zipfile.ZIP_DEFLATED) as zout:
            for name, data in entries.items():
                zout.writestr(name, data)


def bench_export(repeat):
    """Our export layer vs pythonfmu's native library, each measured in its own process."""
    import json
    with tempfile.TemporaryDirectory() as tmp:
        _pythonfmu_variant(ROOT / "fmus", tmp)
        variants = {"ours": str(ROOT / "fmus"), "pythonfmu": tmp}
        results = {k: [] for k in variants}
        exits = {k: [] for k in variants}
        for _ in range(3):                      # alternated, three processes each
            for key, folder in variants.items():
                code = EXPORT_SNIPPET.format(root=str(ROOT), fmus=folder, repeat=max(1, repeat))
                out = subprocess.run([sys.executable, "-c", code], text=True, capture_output=True)
                exits[key].append(out.returncode)
                lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
                if lines:
                    results[key].append(json.loads(lines[-1]))
        for key in variants:
            if not results[key]:
                row("export", f"{key}: no result (exit codes {exits[key]})", float("nan"), "")
                return
        med = {k: {m: statistics.median(r[m] for r in results[k]) for m in ("run", "get", "set")}
               for k in variants}
        for key, label in (("ours", "our export layer"), ("pythonfmu", "pythonfmu 0.7's library")):
            row("export", f"warm speed_profile run, {label}", med[key]["run"], "s",
                f"process exit codes {exits[key]}")
        row("export", "warm run: ours / pythonfmu's", med["ours"]["run"] / med["pythonfmu"]["run"], "x")
        n_out, n_in = results["ours"][0]["n_out"], results["ours"][0]["n_in"]
        for m, what in (("get", f"fmi2GetReal of {n_out} outputs"), ("set", f"fmi2SetReal of {n_in} inputs")):
            row("export", f"{what}, ours | pythonfmu's", med["ours"][m] * 1e6, "us",
                f"{med['pythonfmu'][m] * 1e6:.2f} us with pythonfmu's")


BASELINE = None       # --baseline: a folder of FMUs of another build, for the native section
BEFORE = None         # --before: another source tree (its fmus/ built), for the fmicost section
FMICOST_CLUSTER = 0   # --fmicost-cluster: runs of a LocalCluster campaign in the fmicost section


def _compile_host(source, out_dir):
    import fmpy
    exe = Path(out_dir) / Path(source).stem
    subprocess.run([os.environ.get("CC", "cc"), "-O2", "-std=c11",
                    f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(exe), str(source),
                    "-ldl", "-lpthread"], check=True, capture_output=True)
    return exe


def _native_figures(fmu_dir, hosts, repeat):
    """(call costs {(function, thread): ns}, reload kB/cycle {mode: kB}) for the plant in fmu_dir."""
    from fmpy import extract, read_model_description
    path = Path(fmu_dir) / "FwmavPlant.fmu"
    md = read_model_description(str(path))
    folder = extract(str(path))
    real = [v for v in md.modelVariables if v.type == "Real"]
    outputs = [str(v.valueReference) for v in real if v.causality == "output"]
    inputs = [str(v.valueReference) for v in real if v.causality == "input"]
    bare = {"PATH": "/usr/bin:/bin"}
    run = subprocess.run([str(hosts["call_cost"]), folder, "FwmavPlant", md.guid, "--get",
                          ",".join(outputs), "--set", ",".join(inputs), "--calls", "100000",
                          "--repeats", str(max(3, repeat))], capture_output=True, text=True, env=bare)
    costs = {}
    for line in run.stdout.splitlines():
        if line.startswith("cost "):
            f = dict(kv.split("=", 1) for kv in line.split()[1:])
            costs[(f"{f['function']} of {f['nvr']}", f["thread"])] = float(f["median_ns"])
    psi = next(v.valueReference for v in real if v.name == "psi")
    growth = {}
    for mode, extra in (("unload and reload", []), ("binary kept loaded", ["--keep-loaded"])):
        out = subprocess.run([str(hosts["layer_host"]), "reload", "200", *extra, folder, "FwmavPlant",
                              md.guid, str(psi)], capture_output=True, text=True, env=bare).stdout
        rss = {int(ln.split("cycle=")[1].split()[0]): int(ln.split("kB=")[1])
               for ln in out.splitlines() if ln.startswith("rss ")}
        if 100 in rss and 200 in rss:       # after warm-up (tests/test_native_layer.py)
            growth[mode] = (rss[200] - rss[100]) / 100
    return costs, growth


def bench_fmicost(repeat):
    """The FMI cost of the Python FMUs for this tree and, with --before DIR, for DIR too
    (bench/fmicost.py in one process per tree and round, the trees alternated)."""
    import json
    trees = [("now", ROOT)] + ([("before", Path(BEFORE).resolve())] if BEFORE else [])
    for label, tree in trees:
        if not (tree / "fmus" / "FwmavPlant.fmu").exists():
            sys.exit(f"bench: {tree}/fmus missing: run `python build.py` there first")
    rounds = 3
    per = max(2, repeat // 2)
    got = {label: [] for label, _ in trees}
    for r in range(rounds):
        for label, tree in trees:
            cmd = [sys.executable, str(ROOT / "bench" / "fmicost.py"), "--root", str(tree),
                   "--repeat", str(per), "--mc-runs", "12"]
            if FMICOST_CLUSTER and r == rounds - 1:
                cmd += ["--cluster-runs", str(FMICOST_CLUSTER)]
            env = dict(os.environ)
            env.pop("PYTHONPATH", None)
            out = subprocess.run(cmd, text=True, capture_output=True, env=env, cwd=tree)
            if out.returncode:
                sys.exit(f"bench: fmicost in {tree} failed:\n{out.stderr[-3000:]}")
            got[label].append(json.loads(out.stdout.strip().splitlines()[-1]))
    med = {}
    for label, runs in got.items():
        pick = lambda key: statistics.median(x for run in runs for x in run[key])  # noqa: E731
        m = {"inproc": pick("inproc_all"), "fmu": pick("fmu_all"),
             "mc_run": statistics.median(run["mc_run"] for run in runs),
             "mc_physics": statistics.median(run["mc_physics"] for run in runs),
             "steps": runs[0]["steps"],
             # the median of each pair's ratio (an older fmicost.py has none: nan)
             "fmu_paired": statistics.median([x for run in runs for x in run.get("fmu_paired", [])]
                                             or [float("nan")]),
             "mc_paired": statistics.median([x for run in runs for x in run.get("mc_paired", [])]
                                            or [float("nan")])}
        for key in ("fmu_kept", "fmu_default"):
            m[key] = pick(f"{key}_all")
            m[f"{key}_paired"] = statistics.median(x for run in runs for x in run[f"{key}_paired"])
        m["mc_default_run"] = statistics.median(run["mc_default_run"] for run in runs)
        m["mc_default_paired"] = statistics.median(x for run in runs
                                                   for x in run["mc_default_paired"])
        cluster = [run for run in runs if "cluster_rate" in run]
        if cluster:
            m["cluster_rate"] = cluster[-1]["cluster_rate"]
            m["cluster_median_run"] = cluster[-1]["cluster_median_run"]
        med[label] = m
        n = rounds * per
        row("fmicost", f"[{label}] speed_profile warm in-process (events)", m["inproc"], "s",
            f"median of {n}")
        row("fmicost", f"[{label}] speed_profile warm, Python FMUs (events)", m["fmu"], "s",
            f"median of {n}; {m['steps']} communication steps")
        row("fmicost", f"[{label}] FMI cost: FMU run / in-process run", m["fmu"] / m["inproc"], "x",
            f"overhead {(m['fmu'] - m['inproc']) / m['steps'] * 1e6:.0f} us a step (all "
            f"per-run costs included); median of the pairs' ratios {m['fmu_paired']:.3f}")
        row("fmicost", f"[{label}] speed_profile warm, Python FMUs kept and reset",
            m["fmu_kept"], "s", f"median of {n}; FMU run / in-process run, pairs' median "
            f"{m['fmu_kept_paired']:.3f}")
        row("fmicost", f"[{label}] speed_profile warm, default kind (portable FMUs)",
            m["fmu_default"], "s", f"median of {n}; FMU run / in-process run, pairs' median "
            f"{m['fmu_default_paired']:.3f} (C physics: not the FMI cost alone)")
        row("fmicost", f"[{label}] montecarlo_hover run, kept FMUs + fmi2Reset", m["mc_run"] * 1e3,
            "ms", f"median of {rounds * per * 12}")
        row("fmicost", f"[{label}] the same 4 s hover in-process (physics alone)",
            m["mc_physics"] * 1e3, "ms", "plant + controller, no FMI, no gust")
        row("fmicost", f"[{label}] Monte Carlo run / physics alone", m["mc_run"] / m["mc_physics"],
            "x", f"median of the pairs' ratios {m['mc_paired']:.3f}")
        row("fmicost", f"[{label}] montecarlo_hover run, default kind (portable FMUs)",
            m["mc_default_run"] * 1e3, "ms", f"run / physics alone, pairs' median "
            f"{m['mc_default_paired']:.3f} (C physics: not the FMI cost alone)")
        if "cluster_rate" in m:
            row("fmicost", f"[{label}] {FMICOST_CLUSTER}-run campaign, 2-worker LocalCluster",
                m["cluster_rate"], "runs/s",
                f"median run {m['cluster_median_run'] * 1e3:.0f} ms (workers' wall time)")
    if "before" in med:
        now, before = med["now"], med["before"]
        row("fmicost", "now / before: warm FMU run", now["fmu"] / before["fmu"], "x")
        row("fmicost", "now / before: in-process run", now["inproc"] / before["inproc"], "x")
        row("fmicost", "now / before: Monte Carlo run", now["mc_run"] / before["mc_run"], "x")


def bench_fmilayers(repeat):
    """bench/fmi_layers.py in its own process (its FMUs' bridges are this interpreter's)."""
    done = subprocess.run([sys.executable, str(ROOT / "bench" / "fmi_layers.py"), "--repeat",
                           str(max(3, repeat))], capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"bench: fmi_layers failed:\n{done.stderr[-3000:]}")
    for line in done.stdout.splitlines():
        print("  fmilayers " + line, flush=True)


def bench_native(repeat):
    """The native layer from C hosts, for fmus/ and (--baseline) another build."""
    variants = {"ours": ROOT / "fmus"}
    if BASELINE:
        variants["baseline"] = Path(BASELINE)
    with tempfile.TemporaryDirectory() as tmp:
        hosts = {name: _compile_host(ROOT / "tests" / "native_host" / f"{name}.c", tmp)
                 for name in ("call_cost", "layer_host")}
        figures = {key: _native_figures(folder, hosts, repeat) for key, folder in variants.items()}
    costs, growth = figures["ours"]
    for (what, thread), ns in costs.items():
        note = ""
        if "baseline" in figures:
            note = f"baseline: {figures['baseline'][0].get((what, thread), float('nan')):.0f} ns"
        row("native", f"{what}, {thread} thread", ns, "ns", note)
    for mode, kb in growth.items():
        note = f"baseline: {figures['baseline'][1].get(mode, float('nan')):.1f} kB" if "baseline" in figures else ""
        row("native", f"memory per instantiate/free cycle, {mode}", kb, "kB", note)
    for key, folder in variants.items():
        print(f"  native    speed_profile in other hosts (fixed 1 ms; fmi3 C host: early return at "
              f"50 ms), {key} ({folder}):", flush=True)
        table = subprocess.run([sys.executable, str(ROOT / "bench" / "hosts.py"), "--fmu-dir",
                                str(folder), "--repeat", str(max(3, min(repeat, 5)))],
                               capture_output=True, text=True)
        for line in table.stdout.splitlines():     # the table's rows, the C hosts' notes
            if line.startswith(("| ", "ratio ", "fmi3 C host:")) and not line.startswith("| host"):
                print("            " + line, flush=True)


def bench_portable(repeat):
    """The portable FMUs (docs/portable.md) against the Python FMUs: sizes, the build time
    they add, warm runs side by side (alternated), whole commands."""
    from fwmav_cosim.master import run_scenario
    from fwmav_fmu.slaves.native.portable import build_portable_fmus
    portable = ROOT / "fmus" / "portable"
    if not (portable / "FwmavPlant.fmu").exists():
        sys.exit("bench: fmus/portable missing: run `python build.py` first")
    sizes = {f.relative_to(portable).as_posix(): f.stat().st_size for f in portable.rglob("*.fmu")}
    biggest = max(sizes, key=sizes.get)
    row("portable", "largest portable FMU", sizes[biggest] / 1e6, "MB", f"{biggest}; limit 2 MB")
    row("portable", "all portable FMUs (both versions)", sum(sizes.values()) / 1e6, "MB",
        f"{len(sizes)} FMUs")
    builds = []
    for _ in range(max(1, repeat // 3)):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            for folder, dest in ((ROOT / "fmus", Path(tmp)), (ROOT / "fmus" / "fmi3", Path(tmp) / "fmi3")):
                build_portable_fmus(sorted(folder.glob("*.fmu")), dest)
            builds.append(time.perf_counter() - t0)
    row("portable", "build time added (14 portable FMUs, linux64 + win64)", statistics.median(builds), "s")
    for label, stepping, step in (("events", "events", 0.05), ("fixed 1 ms", "fixed", 1e-3)):
        scenarios = {kind: _fmu_scenario(stepping=stepping, step=step, kind=kind)
                     for kind in ("python", "portable")}
        times = {kind: [] for kind in scenarios}
        for sc in scenarios.values():
            run_scenario(sc)
        for _ in range(repeat if stepping == "events" else max(1, repeat // 3)):
            for kind, sc in scenarios.items():
                t0 = time.perf_counter()
                run_scenario(sc)
                times[kind].append(time.perf_counter() - t0)
        med = {k: statistics.median(v) for k, v in times.items()}
        for kind in scenarios:
            row("portable", f"speed_profile warm, {label}, {kind} FMUs", med[kind], "s",
                f"RTF {STOP / med[kind]:.0f}")
        row("portable", f"  portable / python, {label}", med["portable"] / med["python"], "x")
        if stepping == "events" and "inprocess_events" in _REFERENCE:
            row("portable", "  FMI cost: portable FMU run / in-process run",
                med["portable"] / _REFERENCE["inprocess_events"], "x")
    commands = {kind: [sys.executable, "-m", "fwmav_cosim", "run", "speed_profile", "--no-plots",
                       "--quiet", "--fmu-kind", kind] for kind in ("python", "portable")}
    whole = {kind: [] for kind in commands}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(max(3, repeat // 2)):
            for kind, cmd in commands.items():
                t0 = time.perf_counter()
                subprocess.run(cmd + ["--out", tmp], cwd=ROOT, check=True, capture_output=True)
                whole[kind].append(time.perf_counter() - t0)
    for kind, ts in whole.items():
        row("portable", f"`fwmav-cosim run speed_profile --no-plots`, {kind} FMUs",
            statistics.median(ts), "s", "whole command, fresh process")


SECTIONS = {"design": bench_design, "wingbeat": bench_wingbeat, "nodes": bench_nodes,
            "inprocess": bench_inprocess, "fmu": bench_fmu, "rk45": bench_rk45,
            "profile": bench_profile, "montecarlo": bench_montecarlo,
            "sensitivity": bench_sensitivity, "export": bench_export,
            "native": bench_native, "portable": bench_portable, "fmicost": bench_fmicost,
            "fmilayers": bench_fmilayers}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", default=",".join(SECTIONS), help=f"comma list of {', '.join(SECTIONS)}")
    parser.add_argument("--repeat", type=int, default=5, help="repetitions per measurement (median taken)")
    parser.add_argument("--baseline", metavar="DIR", help="native section: also measure the FMUs "
                        "in DIR (another build), side by side")
    parser.add_argument("--before", metavar="DIR", help="fmicost section: also measure the "
                        "source tree DIR (another checkout, its fmus/ built), side by side")
    parser.add_argument("--fmicost-cluster", metavar="N", type=int, default=0,
                        help="fmicost section: also an N-run Monte Carlo campaign on a "
                        "2-worker LocalCluster per tree")
    args = parser.parse_args(argv)
    global BASELINE, BEFORE, FMICOST_CLUSTER
    BASELINE = args.baseline
    BEFORE, FMICOST_CLUSTER = args.before, args.fmicost_cluster
    chosen = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in chosen if s not in SECTIONS]
    if unknown:
        parser.error(f"unknown section(s) {unknown}; choose from {', '.join(SECTIONS)}")
    print(f"fwmav-cosim benchmark, {os.cpu_count()} cores, Python {sys.version.split()[0]}, "
          f"median of {args.repeat}")
    print(f"  {'section':<9} {'measurement':<52} {'value':>12} unit")
    for name in chosen:
        SECTIONS[name](args.repeat)


if __name__ == "__main__":
    main()
