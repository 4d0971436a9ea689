#!/usr/bin/env python
"""Sensitivity campaign figures, printed as a table.

    python bench/sensitivity_scale.py                 # medians of 3
    python bench/sensitivity_scale.py --repeat 5 --runs 576

- runs/s of a sensitivity campaign (``sensitivity_hover_gust``, Sobol', 3 s flights) and of
  a Monte Carlo campaign (``montecarlo_hover``, 3 s flights) with the same number of runs, on
  one LocalCluster of 2 workers, alternated (sensitivity, Monte Carlo, sensitivity, ...), after
  a warm-up campaign of each; runs / seconds from the first submission to the last result,
  as ``fwmav_cosim.campaign.montecarlo.runs_per_second`` measures; and their ratio;
- the cost of the estimators (SALib, through ``fwmav_cosim.campaign.sensitivity.estimate``)
  for about 10 000 runs of 7 parameters: Sobol' N = 1024 (9216 runs; d = 8 would give 10 240)
  with 1000 bootstrap resamples, and Morris r = 1250 (10 000 runs), on a synthetic metric.
The 1-minute load average is printed with every figure: the machine is shared.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

STOP_TIME = 3.0


def row(what, value, unit, note=""):
    load = os.getloadavg()[0]
    print(f"  {what:<62} {value:>10.4g} {unit:<6} load {load:4.1f}  {note}", flush=True)


def _scenario(name):
    from fwmav_cosim.scenario import load_scenario, with_overrides
    return with_overrides(load_scenario(name, fmu_dir=ROOT / "fmus"), stop_time=STOP_TIME)


def _sensitivity_rate(client, scenario, samples):
    from fwmav_cosim.campaign.sensitivity_campaign import run_sensitivity
    _, result = run_sensitivity(scenario, samples=samples, client=client, progress=False)
    return len(result.rows) / result.wall_time


def _montecarlo_rate(client, scenario, runs):
    from fwmav_cosim.campaign import run_montecarlo
    result = run_montecarlo(scenario, runs=runs, client=client, progress=False)
    return runs / result.wall_time


def throughput(repeat, samples):
    """Alternated sensitivity / Monte Carlo campaigns of the same size on 2 workers."""
    from fwmav_cosim.campaign.cluster import open_client
    gsa, mc = _scenario("sensitivity_hover_gust"), _scenario("montecarlo_hover")
    runs = samples * (7 + 2)
    client, cluster = open_client(2)
    try:
        client.wait_for_workers(2)
        _sensitivity_rate(client, gsa, 2)                   # warm-up: imports, numba cache
        _montecarlo_rate(client, mc, 8)
        rates = {"sensitivity": [], "montecarlo": []}
        for _ in range(repeat):
            rates["sensitivity"].append(_sensitivity_rate(client, gsa, samples))
            rates["montecarlo"].append(_montecarlo_rate(client, mc, runs))
    finally:
        client.close()
        cluster.close()
    s, m = (statistics.median(rates[k]) for k in ("sensitivity", "montecarlo"))
    row(f"sensitivity_hover_gust, Sobol' N = {samples} ({runs} runs), 2 workers", s, "runs/s",
        f"median of {repeat}: {', '.join(f'{r:.1f}' for r in rates['sensitivity'])}")
    row(f"montecarlo_hover, {runs} runs, 2 workers, same cluster", m, "runs/s",
        f"median of {repeat}: {', '.join(f'{r:.1f}' for r in rates['montecarlo'])}")
    row("ratio sensitivity / Monte Carlo", s / m, "")


def estimator_cost(repeat):
    """SALib's estimators on about 10 000 runs of 7 parameters (a synthetic metric)."""
    from fwmav_cosim.campaign.parameters import Parameter
    from fwmav_cosim.campaign.sensitivity import SensitivityPlan, estimate, unit_design
    params = tuple(Parameter(f"p.x{i}", "uniform", "absolute", {"low": 0.0, "high": 1.0}, 0.5)
                   for i in range(7))
    for method, samples in (("sobol", 1024), ("morris", 1250)):
        plan = SensitivityPlan(method, samples, 0, 4, 1000, 0.95, params)
        t0 = time.perf_counter()
        unit = unit_design(plan)
        design_s = time.perf_counter() - t0
        y = np.sin(2 * np.pi * unit[:, 0]) + 7 * np.sin(np.pi * unit[:, 1]) ** 2 \
            + unit[:, 2] ** 4 * np.sin(2 * np.pi * unit[:, 0]) + unit[:, 3:].sum(axis=1)
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            estimate(plan, unit, y)
            times.append(time.perf_counter() - t0)
        what = f"{method}: design of {len(unit)} runs x 7 parameters"
        row(what, design_s * 1e3, "ms", "one run")
        row(f"{method}: estimators, {len(unit)} runs, 1000 bootstrap resamples (one metric)",
            statistics.median(times) * 1e3, "ms", f"median of {repeat}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3, help="repetitions (median taken)")
    parser.add_argument("--samples", type=int, default=64,
                        help="Sobol' base samples of the timed sensitivity campaign (9 N runs)")
    parser.add_argument("--only", default="throughput,estimators",
                        help="comma list of throughput, estimators")
    args = parser.parse_args(argv)
    print(f"Sensitivity scale, {STOP_TIME:g} s flights, {os.cpu_count()} cores", flush=True)
    chosen = {s.strip() for s in args.only.split(",")}
    if "throughput" in chosen:
        throughput(args.repeat, args.samples)
    if "estimators" in chosen:
        estimator_cost(args.repeat)


if __name__ == "__main__":
    main()
