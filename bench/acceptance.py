#!/usr/bin/env python
"""The shipped scenarios' figures, printed as a table (issue acceptance figures).

    python bench/acceptance.py

- speed_profile (event stepping, and fixed 1 ms): tracking of the wingbeat means after 1 s
- halving the communication step (fixed 1 ms -> 0.5 ms): change of the wingbeat-mean vx,
  compared half wingbeat by half wingbeat
- open_loop: when chi departs from trim by more than 30 deg
- fixed_gain vs scheduled: tracking errors side by side
Needs `python build.py` first. Runs through the FMUs with the orchestrator.
"""
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fwmav_cosim.master import run_scenario  # noqa: E402
from fwmav_cosim.metrics import tracking_metrics  # noqa: E402
from fwmav_cosim.scenario import load_scenario, with_overrides  # noqa: E402

FMUS = ROOT / "fmus"


def scenario(name, **overrides):
    return with_overrides(load_scenario(name, fmu_dir=FMUS), **overrides)


def by_crossing(run, column="plant.vx_mean"):
    """{half-wingbeat index: value at the first record after that crossing}."""
    half = np.floor(run.column("plant.psi") / math.pi + 1e-12).astype(int)
    first = np.flatnonzero(np.diff(half) > 0) + 1
    return dict(zip(half[first].tolist(), run.column(column)[first].tolist()))


def show(label, m):
    print(f"  {label:<34} max|vx_avg - vx_ref| {m['max_abs_vx_error']:.4f} m/s (rms {m['rms_vx_error']:.4f}), "
          f"max|vz_avg| {m['max_abs_vz']:.4f} m/s (rms {m['rms_vz']:.4f}), "
          f"max|chi_avg - chi_ref| {m['max_abs_chi_error_deg']:.3f} deg (rms {m['rms_chi_error_deg']:.3f})")


def main():
    print("speed_profile tracking (wingbeat means, t >= 1 s)")
    runs = {}
    for label, kw in (("events (default)", {}), ("fixed 1 ms", dict(stepping="fixed", step=1e-3)),
                      ("fixed 0.5 ms", dict(stepping="fixed", step=5e-4))):
        runs[label] = run_scenario(scenario("speed_profile", **kw))
        show(label, tracking_metrics(runs[label]))
    a, b = by_crossing(runs["fixed 1 ms"]), by_crossing(runs["fixed 0.5 ms"])
    common = sorted(set(a) & set(b))
    diff = max(abs(a[k] - b[k]) for k in common)
    print(f"halving the communication step 1 ms -> 0.5 ms: max change of the wingbeat-mean vx "
          f"{diff:.2e} m/s over {len(common)} half wingbeats")
    e = by_crossing(runs["events (default)"])
    common = sorted(set(a) & set(e))
    print(f"fixed 1 ms vs event stepping: max difference of the wingbeat-mean vx "
          f"{max(abs(a[k] - e[k]) for k in common):.2e} m/s")

    run = run_scenario(scenario("open_loop", stop_time=8.0))
    chi = np.degrees(run.column("plant.chi"))
    off = np.abs(chi - 70.0) > 30.0
    when = run.time[np.argmax(off)] if off.any() else None
    print(f"open_loop (TrimController, u perturbed by 0.05 m/s): status {run.status}; "
          + (f"chi more than 30 deg off trim at t = {when:.2f} s" if when is not None
             else "chi stayed within 30 deg of trim"))
    print("fixed_gain vs scheduled (same speed profile)")
    show("scheduled (FwmavController)", tracking_metrics(runs["events (default)"]))
    show("fixed hover gains", tracking_metrics(run_scenario(scenario("fixed_gain"))))
    run = run_scenario(scenario("hover_disturbed"))
    m = tracking_metrics(run)
    show("hover_disturbed (u + 0.05 m/s)", m)


if __name__ == "__main__":
    main()
