#!/usr/bin/env python
"""The FMI cost of the Python FMUs, measured in one process for one source tree (bench.py
section ``fmicost`` runs it for this tree and, with ``--before DIR``, for another checkout
with its own fmus/, side by side). Prints one JSON line.

    python bench/fmicost.py --root . --repeat 7
    python bench/fmicost.py --root /tmp/before --cluster-runs 200

- speed_profile (event stepping, 18 s): the warm in-process closed loop (fwmav_fmu's
  run_closed_loop, no FMI) and the warm run through the Python FMUs (run_scenario, fresh
  instances each run, as ``bench.py --only fmu`` measures it), alternated; medians; also
  the Python FMUs with their instances kept and reset (what a fresh instance adds), and the
  default kind's FMUs (``fmu_kind = "auto"``: the portable ones, whose physics is the C
  port), fresh instances;
- montecarlo_hover (4 s): one run as a Monte Carlo worker flies it (campaign.run_one with
  the scenario prepared once and the instances kept and reset), against the physics alone
  (the same 4 s hover in-process: plant and controller, no FMI, no gust) right after each
  run; medians, and the median of each pair's ratio (as for speed_profile's pairs); the same
  with the default kind's FMUs (a campaign's default);
- with ``--cluster-runs N``: a campaign of N runs on a 2-worker LocalCluster (after a
  warm-up campaign): runs/s and the median run wall time the workers recorded.
Only APIs that the code before this section had too (it measures older checkouts).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

SPEED_PROFILE = "0:0, 2:0, 6:1, 10:1, 14:0, 18:0"      # speed_profile.toml's


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True, help="the source tree (with its fmus/)")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--mc-runs", type=int, default=20, help="Monte Carlo runs per repeat")
    parser.add_argument("--cluster-runs", type=int, default=0)
    args = parser.parse_args(argv)
    root = Path(args.root).resolve()
    sys.path.insert(0, str(root))
    import json as _json

    from fwmav_cosim.master import run_scenario
    from fwmav_cosim.scenario import load_scenario, with_overrides
    fmus = root / "fmus"
    out = {"root": str(root)}

    # speed_profile: FMUs first (their fwmav_fmu copy is the process's), then in-process
    sc = with_overrides(load_scenario("speed_profile", fmu_dir=fmus, fmu_kind="python"),
                        stepping="events", step=0.05)
    first = run_scenario(sc)
    from fwmav_fmu.closed_loop import run_closed_loop
    from fwmav_fmu.control_law import GainSchedule
    from fwmav_fmu.params import load_model
    from fwmav_fmu.reference import parse_profile
    design = fmus / "design" / "gain_schedule.json"
    trim = _json.loads(design.read_text())["points"][0]["trim"]
    start = [trim["u"], trim["w"], trim["q"], trim["chi"], 0.0, 0.0, 0.0]
    model, schedule = load_model(), GainSchedule.from_json(design)
    profile = parse_profile(SPEED_PROFILE)
    run_closed_loop(model, schedule, profile, 18.0, start, 0.05, "events")
    # the default kind (the portable FMUs) and the Python FMUs' instances kept
    default = with_overrides(load_scenario("speed_profile", fmu_dir=fmus), stepping="events",
                             step=0.05)
    run_scenario(default)
    kept_sp = {}
    run_scenario(sc, instances=kept_sp)
    inproc, fmu, fmu_kept, fmu_default = [], [], [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        run_closed_loop(model, schedule, profile, 18.0, start, 0.05, "events")
        inproc.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        run_scenario(sc)
        fmu.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        run_scenario(sc, instances=kept_sp)
        fmu_kept.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        run_scenario(default)
        fmu_default.append(time.perf_counter() - t0)
    for inst in kept_sp.values():
        inst.close()
    out.update(inproc=statistics.median(inproc), fmu=statistics.median(fmu),
               steps=int(first.n_steps), inproc_all=inproc, fmu_all=fmu,
               fmu_kept_all=fmu_kept, fmu_default_all=fmu_default,
               fmu_kept_paired=[b / a for a, b in zip(inproc, fmu_kept)],
               fmu_default_paired=[b / a for a, b in zip(inproc, fmu_default)])

    # montecarlo_hover: one worker's run against the physics alone
    from fwmav_cosim.campaign import parse_montecarlo, run_one, sample
    from fwmav_cosim.master import prepare
    hover = parse_profile("0:0, 4:0")

    def montecarlo(kind):
        """(run times, physics times, their pairs' ratios, the scenario) of montecarlo_hover's
        runs with the FMUs of ``kind``, each run followed by the physics alone."""
        mc = load_scenario("montecarlo_hover", fmu_dir=fmus, fmu_kind=kind)
        prepared = prepare(mc)
        plan = parse_montecarlo(mc, prepared[0])
        samples = sample(plan, args.mc_runs, 1)
        kept = {}
        run_one(0, mc, plan.names, samples[0], prepared=prepared, instances=kept)
        run_closed_loop(model, schedule, hover, mc.stop_time, start, mc.step, "events")
        runs, physics, paired = [], [], []
        for _ in range(args.repeat):
            for i in range(args.mc_runs):
                t0 = time.perf_counter()
                row = run_one(i, mc, plan.names, samples[i], prepared=prepared, instances=kept)
                runs.append(time.perf_counter() - t0)
                if row["status"] != "completed":
                    out.setdefault("mc_not_completed", []).append(row["status"])
                # the physics alone right after each run: the ratio of the pair does not see
                # the machine's speed drifting between minutes
                t0 = time.perf_counter()
                run_closed_loop(model, schedule, hover, mc.stop_time, start, mc.step, "events")
                physics.append(time.perf_counter() - t0)
                paired.append(runs[-1] / physics[-1])
        for inst in kept.values():
            inst.close()
        return runs, physics, paired, mc

    runs, physics, paired, mc = montecarlo("python")
    out.update(mc_run=statistics.median(runs), mc_physics=statistics.median(physics),
               mc_stop=mc.stop_time, mc_paired=paired,
               fmu_paired=[b / a for a, b in zip(inproc, fmu)])
    runs, physics, paired, _ = montecarlo("auto")
    out.update(mc_default_run=statistics.median(runs),
               mc_default_physics=statistics.median(physics), mc_default_paired=paired)

    if args.cluster_runs:
        from fwmav_cosim.campaign import run_montecarlo
        from fwmav_cosim.campaign.cluster import open_client
        client, cluster = open_client(2)
        try:
            client.wait_for_workers(2)
            run_montecarlo(mc, runs=8, client=client, progress=False, batch_size=1)
            result = run_montecarlo(mc, runs=args.cluster_runs, client=client, progress=False)
            out.update(cluster_rate=args.cluster_runs / result.wall_time,
                       cluster_median_run=statistics.median(r["wall_time_s"] for r in result.rows))
        finally:
            client.close()
            cluster.close()
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
