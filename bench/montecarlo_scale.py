#!/usr/bin/env python
"""Monte Carlo scale figures (montecarlo_hover, 3 s flights), printed as a table.

    python bench/montecarlo_scale.py                  # everything, medians of 3
    python bench/montecarlo_scale.py --repeat 5 --memory-runs 2000

- one run's cost in one process, as a task ran it before (model descriptions read, FMUs
  instantiated per run) and now (prepared once, instances kept and reset), interleaved;
- runs/s on a LocalCluster of 1 and 2 workers (steady state: after a warm-up campaign on
  the same cluster; the campaign's own set-up on each worker is counted), and the speed-up;
  with the CPU time per run of the workers, the scheduler and the client, and the rate the
  workers would reach with a free core each (workers / worker CPU per run): on a shared
  machine the wall-clock rate follows the other load, the CPU per run much less;
- the same on a separate-process cluster (``dask scheduler`` + 2 ``dask worker`` processes
  started in a temporary folder, not the project's);
- the client's peak memory (peak resident set, ``VmHWM``, of the ``python -m fwmav_cosim
  montecarlo --scheduler ...`` process) for a 200- and a 2000-run campaign
  on that cluster: it must not grow with the number of runs beyond the results table;
- runs/s with the portable FMUs against the Python FMUs (``--kinds-only``: just that);
- time from the command to the first finished run on disk (first Parquet part), for the
  default command (its LocalCluster starts first) and through ``--scheduler``.
The 1-minute load average is printed with every figure: the machine is shared, so read the
ratios and the medians, not single numbers.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

STOP_TIME = 3.0
ROWS = []


def row(what, value, unit, note=""):
    load = os.getloadavg()[0]
    ROWS.append((what, value, unit, load, note))
    print(f"  {what:<58} {value:>10.4g} {unit:<6} load {load:4.1f}  {note}", flush=True)


def scenario(kind="auto"):
    from fwmav_cosim.scenario import load_scenario, with_overrides
    return with_overrides(load_scenario("montecarlo_hover", fmu_dir=ROOT / "fmus", fmu_kind=kind),
                          stop_time=STOP_TIME)


class ProcessCluster:
    """``dask scheduler`` and ``dask worker`` x n as processes in a temporary folder."""

    def __init__(self, n_workers=2, timeout=120):
        self.base = Path(tempfile.mkdtemp(prefix="fwmav-bench-dask-"))
        env = dict(os.environ)
        env.pop("PYTHONPATH", None)
        self.env = env
        sched_file = self.base / "scheduler.json"
        logs = open(self.base / "log.txt", "w")
        self.logs = logs
        self.procs = [subprocess.Popen(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(sched_file), "--idle-timeout", "3600"],
            cwd=self.base, env=env, stdout=logs, stderr=subprocess.STDOUT)]
        deadline = time.monotonic() + timeout
        while not sched_file.is_file():
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("dask scheduler did not start")
            time.sleep(0.1)
        time.sleep(0.2)
        self.address = json.loads(sched_file.read_text())["address"]
        for k in range(n_workers):
            wdir = self.base / f"worker{k}"
            wdir.mkdir()
            self.procs.append(subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", self.address, "--nthreads", "1",
                 "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1",
                 "--death-timeout", "60"], cwd=wdir, env=env, stdout=logs,
                stderr=subprocess.STDOUT))
        from distributed import Client
        with Client(self.address, timeout=30) as c:
            c.wait_for_workers(n_workers, timeout=timeout)

    def stop(self):
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.logs.close()
        shutil.rmtree(self.base, ignore_errors=True)


def cli_campaign(runs, extra, env=None, stop_time=STOP_TIME):
    """Run ``python -m fwmav_cosim montecarlo`` in a fresh process; returns (seconds to the
    first Parquet part on disk, peak resident memory of that process in MiB (``VmHWM``,
    sampled every 5 ms), summary.json)."""
    out = Path(tempfile.mkdtemp(prefix="fwmav-bench-mc-"))
    parts = out / "montecarlo_hover_montecarlo" / "parts"
    cmd = [sys.executable, "-m", "fwmav_cosim", "montecarlo", "montecarlo_hover",
           "--fmu-dir", str(ROOT / "fmus"), "--stop-time", str(stop_time), "--runs", str(runs),
           "--out", str(out), "--no-plots", "--quiet", *extra]
    err = open(out / "stderr.txt", "w+")
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=out, env=env, stdout=subprocess.DEVNULL, stderr=err)
    first = None
    peak_kib = 0
    while True:
        # VmHWM: the peak resident set of the command's own address space (ru_maxrss of a
        # child would include this big parent's pages, copied at fork, before the exec)
        try:
            with open(f"/proc/{proc.pid}/status") as fh:
                for line in fh:
                    if line.startswith("VmHWM:"):
                        peak_kib = max(peak_kib, int(line.split()[1]))
        except (OSError, ValueError):
            pass
        pid, status, _ = os.wait4(proc.pid, os.WNOHANG)
        if first is None and parts.is_dir() and any(parts.glob("part-*.parquet")):
            first = time.perf_counter() - t0
        if pid:
            break
        time.sleep(0.005)
    err.seek(0)
    stderr = err.read()
    err.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {stderr[-2000:]}")
    summary = json.loads((out / "montecarlo_hover_montecarlo" / "summary.json").read_text())
    shutil.rmtree(out, ignore_errors=True)
    return first, peak_kib / 1024.0, summary


def bench_per_run(repeat, n=20):
    """In one process, interleaved: a run as the tasks ran it before (model descriptions
    read and FMUs instantiated per run) and as now (prepared once, instances kept and reset
    with fmi2Reset)."""
    from fwmav_cosim.master import prepare
    from fwmav_cosim.campaign import parse_montecarlo, run_one, sample
    sc = scenario()
    prepared = prepare(sc)
    plan = parse_montecarlo(sc, prepared[0])
    samples = sample(plan, n, 1)
    kept = {}
    run_one(0, sc, plan.names, samples[0])                  # imports, numba cache
    run_one(0, sc, plan.names, samples[0], prepared=prepared, instances=kept)
    before, now = [], []
    for _ in range(repeat):
        for i in range(n):
            t = time.perf_counter()
            run_one(i, sc, plan.names, samples[i])
            before.append(time.perf_counter() - t)
            t = time.perf_counter()
            run_one(i, sc, plan.names, samples[i], prepared=prepared, instances=kept)
            now.append(time.perf_counter() - t)
    b, k = statistics.median(before) * 1e3, statistics.median(now) * 1e3
    row("one run in-process, fresh FMUs + prepare per run (before)", b, "ms",
        f"median of {len(before)}")
    row("one run in-process, kept FMUs + fmi2Reset (now)", k, "ms", f"median of {len(now)}")
    row("per-run cost now / before", k / b, "x")


def _cpu_seconds():
    return time.process_time()


def timed_campaign(client, runs, kind="auto"):
    """One campaign of ``runs`` runs on ``client``'s cluster after a warm-up campaign.

    Returns
    -------
    dict
        ``rate`` (runs/s, first submission to last result), ``worker_ms`` (CPU time of the
        worker processes per run: the runs plus the workers' dask overhead),
        ``scheduler_ms`` (CPU of the scheduler per run; None when it shares the client's
        process), ``client_ms`` (CPU of this process per run) and ``free_core_rate``
        (workers / worker CPU per run: the rate if each worker had a core of its own).
    """
    from fwmav_cosim.campaign import run_montecarlo
    from fwmav_cosim.campaign.cluster import cluster_threads
    sc = scenario(kind)
    threads = cluster_threads(client)[1]
    run_montecarlo(sc, runs=2 * threads, client=client, progress=False, batch_size=1)
    separate = client.cluster is None
    w0 = client.run(_cpu_seconds)
    s0 = client.run_on_scheduler(_cpu_seconds) if separate else None
    c0 = time.process_time()
    mc = run_montecarlo(sc, runs=runs, client=client, progress=False)
    c1 = time.process_time()
    s1 = client.run_on_scheduler(_cpu_seconds) if separate else None
    w1 = client.run(_cpu_seconds)
    worker = sum(w1[a] - w0[a] for a in w1 if a in w0) / runs
    return dict(rate=runs / mc.wall_time, worker_ms=worker * 1e3,
                scheduler_ms=(s1 - s0) / runs * 1e3 if separate else None,
                client_ms=(c1 - c0) / runs * 1e3, free_core_rate=len(w1) / worker)


def _report(label, results, repeat):
    med = {k: statistics.median(r[k] for r in results) if results[0][k] is not None else None
           for k in results[0]}
    row(f"{label}: runs/s", med["rate"], "runs/s", f"median of {repeat}")
    row(f"{label}: worker CPU per run", med["worker_ms"], "ms", "runs + worker-side dask")
    if med["scheduler_ms"] is not None:
        row(f"{label}: scheduler CPU per run", med["scheduler_ms"], "ms")
    row(f"{label}: client CPU per run", med["client_ms"], "ms",
        "client" + (" + in-process scheduler and nannies" if med["scheduler_ms"] is None
                    else ""))
    row(f"{label}: runs/s with a free core per worker", med["free_core_rate"], "runs/s",
        "workers / worker CPU per run")
    return med


def bench_local(repeat, runs):
    from fwmav_cosim.campaign.cluster import open_client
    rates = {}
    for workers in (1, 2):
        client, cluster = open_client(workers)
        try:
            client.wait_for_workers(workers)
            results = [timed_campaign(client, runs) for _ in range(repeat)]
        finally:
            client.close()
            cluster.close()
        rates[workers] = _report(f"LocalCluster {workers} worker(s)", results, repeat)["rate"]
    row("LocalCluster speed-up 2 workers / 1 worker (runs/s)", rates[2] / rates[1], "x")
    return rates


def bench_separate(repeat, runs, memory_runs):
    from distributed import Client
    cluster = ProcessCluster(2)
    try:
        with Client(cluster.address, timeout=30) as client:
            results = [timed_campaign(client, runs) for _ in range(repeat)]
        _report("separate processes (dask scheduler + 2 dask worker)", results, repeat)
        firsts = []
        for n in (200, memory_runs):
            first, rss, summary = cli_campaign(n, ["--scheduler", cluster.address],
                                               env=cluster.env)
            firsts.append(first)
            row(f"client peak RSS, {n}-run campaign via --scheduler", rss, "MiB",
                f"campaign {summary['runs_per_second']:.3g} runs/s incl. set-up")
        row("command to first finished run on disk, --scheduler", statistics.median(firsts),
            "s", "median of 2: imports, connection, FMU bytes to the workers, first batch")
    finally:
        cluster.stop()


def bench_kinds(repeat, runs):
    """Portable against Python FMUs (docs/portable.md): the same campaign on one 2-worker
    LocalCluster, the two kinds interleaved."""
    from fwmav_cosim.campaign.cluster import open_client
    client, cluster = open_client(2)
    results = {"python": [], "portable": []}
    try:
        client.wait_for_workers(2)
        for _ in range(repeat):
            for kind in results:
                results[kind].append(timed_campaign(client, runs, kind))
    finally:
        client.close()
        cluster.close()
    med = {kind: _report(f"LocalCluster 2 workers, {kind} FMUs", r, repeat)
           for kind, r in results.items()}
    row("portable / Python FMUs (runs/s, 2 workers)", med["portable"]["rate"] / med["python"]["rate"],
        "x", "target >= 1.5")
    row("portable / Python FMUs (worker CPU per run)",
        med["portable"]["worker_ms"] / med["python"]["worker_ms"], "x")


def bench_first_run(repeat):
    firsts = [cli_campaign(16, ["--workers", "2"])[0] for _ in range(repeat)]
    row("command to first finished run on disk, default LocalCluster", statistics.median(firsts),
        "s", f"median of {repeat}: includes starting the 2-worker cluster")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3, help="repetitions (median taken)")
    parser.add_argument("--runs", type=int, default=400, help="runs per throughput campaign")
    parser.add_argument("--memory-runs", type=int, default=2000,
                        help="runs of the large campaign whose client memory is measured")
    parser.add_argument("--kinds-only", action="store_true",
                        help="only the portable-against-Python FMUs comparison")
    args = parser.parse_args(argv)
    if args.kinds_only:
        bench_kinds(args.repeat, args.runs)
        return
    print(f"Monte Carlo scale, montecarlo_hover {STOP_TIME:g} s flights, {os.cpu_count()} "
          f"cores, Python {sys.version.split()[0]}")
    bench_per_run(args.repeat)
    bench_local(args.repeat, args.runs)
    bench_separate(args.repeat, args.runs, args.memory_runs)
    bench_first_run(args.repeat)
    bench_kinds(args.repeat, args.runs)


if __name__ == "__main__":
    main()
