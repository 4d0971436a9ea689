#!/usr/bin/env python
"""fwmav-cosim benchmark: one run, one table. Medians of repeated measurements.

    python bench/bench.py                 # everything
    python bench/bench.py --only design,wingbeat --repeat 5

Sections
  design    the 11-speed design sweep (trim + linearisation + LQR), cold (fresh process,
            empty numba cache) and warm
  wingbeat  one simulated wingbeat (RK4, 100 steps, 16 nodes) and one right-hand side
  nodes     wingbeat cost vs quadrature nodes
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
design_schedule(load_model(), envelope_speeds=None, progress=False)
print(time.perf_counter() - t0)
"""


def bench_design(repeat):
    cold = []
    for _ in range(max(1, repeat // 2)):
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", DESIGN_SNIPPET], env=env, text=True,
                                 capture_output=True, check=True)
            cold.append((time.perf_counter() - t0, float(out.stdout.split()[-1])))
    row("design", "11-speed sweep, cold process + empty numba cache", statistics.median(c[0] for c in cold), "s",
        "incl. interpreter start + compile")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    warm = []
    for _ in range(repeat):
        out = subprocess.run([sys.executable, "-c", DESIGN_SNIPPET], env=env, text=True,
                             capture_output=True, check=True)
        warm.append(float(out.stdout.split()[-1]))
    row("design", "11-speed sweep, fresh process, warm numba cache", statistics.median(warm), "s",
        "imports + sweep")
    from fwmav_fmu.design import design_schedule
    from fwmav_fmu.params import load_model
    model = load_model()
    design_schedule(model, envelope_speeds=None, progress=False)
    median, _ = timed(lambda: design_schedule(model, envelope_speeds=None, progress=False), repeat)
    row("design", "11-speed sweep, in a warm process", median, "s")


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


SECTIONS = {"design": bench_design, "wingbeat": bench_wingbeat, "nodes": bench_nodes}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", default=",".join(SECTIONS), help=f"comma list of {', '.join(SECTIONS)}")
    parser.add_argument("--repeat", type=int, default=5, help="repetitions per measurement (median taken)")
    args = parser.parse_args(argv)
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
