"""Monte Carlo on a separate-process dask cluster (``dask scheduler`` and two ``dask worker``
processes on 127.0.0.1, started in folders of their own and stopped by the tests): the FMUs'
bytes travel with the work, results equal fresh in-process runs bit for bit, a worker killed
mid-campaign loses and duplicates no run, TLS addresses with dask's security settings."""
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fwmav_cosim.master import prepare
from fwmav_cosim.campaign import parse_montecarlo, run_montecarlo, run_one, sample
from fwmav_cosim.campaign.cluster import CampaignBundle
from fwmav_cosim.campaign.store import read_parquet_rows
from fwmav_cosim.scenario import load_scenario
from montecarlo_fixtures import FMU_DIR, REAL, gust_loop_toml, requires_real_fmus

pytestmark = requires_real_fmus

MONTECARLO = """
[montecarlo]
seed = 11
[montecarlo.parameters]
"plant.mass" = { dist = "normal", mean_rel = 1.0, std_rel = 0.05 }
"plant.Iyy" = { dist = "uniform", low_rel = 0.8, high_rel = 1.2 }
"plant.u_start" = { dist = "normal", perturb_std = 0.02 }
"wind.amplitude_x" = { dist = "uniform", low = 0.0, high = 0.5 }
"""

START_TIMEOUT = 90.0


def _clean_env():
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)         # the workers import the installed package
    env["DASK_DISTRIBUTED__WORKER__DAEMON"] = "False"
    return env


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 20
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


class Cluster:
    """``dask scheduler`` + ``dask worker`` x n, each a process started in its own folder."""

    def __init__(self, base, n_workers=2, tls=None, scheduler_env=None):
        self.base = Path(base)
        self.procs = []
        self.file = self.base / "scheduler.json"
        tls_args = []
        if tls:
            tls_args = ["--tls-ca-file", str(tls["ca"]), "--tls-cert", str(tls["cert"]),
                        "--tls-key", str(tls["key"])]
        sched_dir = self.base / "scheduler"
        sched_dir.mkdir(parents=True)
        self.logs = []
        log = open(sched_dir / "log.txt", "w")
        self.logs.append(log)
        self.procs.append(subprocess.Popen(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(self.file), "--idle-timeout", "600",
             *(["--protocol", "tls"] if tls else []), *tls_args],
            cwd=sched_dir, env={**_clean_env(), **(scheduler_env or {})}, stdout=log,
            stderr=subprocess.STDOUT))
        deadline = time.monotonic() + START_TIMEOUT
        while not self.file.is_file():
            if time.monotonic() > deadline or self.procs[0].poll() is not None:
                self.stop()
                pytest.fail("dask scheduler did not start: "
                            + (sched_dir / "log.txt").read_text()[-2000:])
            time.sleep(0.1)
        time.sleep(0.2)
        self.address = json.loads(self.file.read_text())["address"]
        for k in range(n_workers):
            wdir = self.base / f"worker{k}"
            wdir.mkdir()
            log = open(wdir / "log.txt", "w")
            self.logs.append(log)
            self.procs.append(subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", self.address, "--nthreads", "1",
                 "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1",
                 "--death-timeout", "60", "--local-directory", str(wdir / "scratch"),
                 *tls_args],
                cwd=wdir, env=_clean_env(), stdout=log, stderr=subprocess.STDOUT))
        self.security = None
        if tls:
            from distributed import Security
            self.security = Security(tls_ca_file=str(tls["ca"]), tls_client_cert=str(tls["cert"]),
                                     tls_client_key=str(tls["key"]), require_encryption=True)
        with self.client() as c:
            c.wait_for_workers(n_workers, timeout=START_TIMEOUT)

    def client(self):
        from distributed import Client
        return Client(self.address, security=self.security, timeout=30)

    def stop(self):
        _stop(self.procs)
        for log in self.logs:
            log.close()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    yield c
    c.stop()
    assert all(p.poll() is not None for p in c.procs)


def _write_scenario(folder, fmus, stop=1.5):
    path = Path(folder) / "mc.toml"
    path.write_text(gust_loop_toml("mc_cluster", stop, fmus) + MONTECARLO)
    return path


def _fresh_rows(path, runs):
    """The campaign's rows computed here, each run on fresh FMU instances (no dask)."""
    sc = load_scenario(path)
    prepared = prepare(sc)
    plan = parse_montecarlo(sc, prepared[0])
    samples = sample(plan, runs)
    return [run_one(i, sc, plan.names, samples[i], prepared=prepared) for i in range(runs)]


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


def test_campaign_on_separate_workers_needs_no_client_paths(cluster, tmp_path, monkeypatch):
    client_fmus = tmp_path / "client_fmus"
    client_fmus.mkdir()
    for name in REAL:
        shutil.copy(FMU_DIR / f"{name}.fmu", client_fmus)
    sc = load_scenario(_write_scenario(tmp_path, client_fmus))
    prepared = prepare(sc)
    hidden = tmp_path / "hidden"
    original = CampaignBundle.from_scenario.__func__
    bundles = []

    def read_then_hide(cls, *args, **kwargs):  # the workers must not need the files now
        bundle = original(cls, *args, **kwargs)
        shutil.move(client_fmus, hidden)
        bundles.append(bundle)
        return bundle

    monkeypatch.setattr(CampaignBundle, "from_scenario", classmethod(read_then_hide))
    mc = run_montecarlo(sc, runs=8, scheduler=cluster.address, progress=False,
                        prepared=prepared, out_dir=tmp_path / "out")
    assert not client_fmus.exists()
    assert str(client_fmus) not in str(pickle.loads(pickle.dumps(bundles[0].scenario)))
    assert b"client_fmus" not in pickle.dumps(bundles[0].scenario)
    assert mc.workers == 2 and [r["index"] for r in mc.rows] == list(range(8))
    assert [r["status"] for r in mc.rows] == ["completed"] * 8
    shutil.move(hidden, client_fmus)
    # kept instances with fmi2Reset on the workers == fresh instances here, bit for bit
    assert _strip(mc.rows) == _strip(_fresh_rows(tmp_path / "mc.toml", 8))
    # each worker wrote each FMU once into its own local directory
    with cluster.client() as c:
        cached = c.run(lambda dask_worker: sorted(
            str(p.relative_to(dask_worker.local_directory))
            for p in Path(dask_worker.local_directory).rglob("*.fmu")))
        nthreads = c.nthreads()
    assert len(cached) == 2 and set(nthreads.values()) == {1}
    for files in cached.values():
        assert sorted(Path(f).name for f in files) == sorted(f"{n}.fmu" for n in REAL)
        assert all(f.startswith("fwmav-fmus/") for f in files)


def test_cli_campaign_of_8_runs_through_scheduler(cluster, tmp_path):
    path = _write_scenario(tmp_path, FMU_DIR)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "fwmav_cosim", "montecarlo", str(path), "--runs", "8",
         "--scheduler", cluster.address, "--out", str(out), "--no-plots"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, env=_clean_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "8 runs (8 of them run now on 2 worker(s)" in proc.stdout
    rows, units = read_parquet_rows(out / "mc_cluster_montecarlo" / "runs.parquet")
    assert [r["index"] for r in rows] == list(range(8))
    assert {r["status"] for r in rows} == {"completed"}
    assert units["plant.mass"] == "kg" and units["rms_vx_error"] == "m/s"
    summary = json.loads((out / "mc_cluster_montecarlo" / "summary.json").read_text())
    assert summary["workers"] == 2 and summary["runs"] == 8


def test_worker_killed_mid_campaign_loses_and_duplicates_nothing(cluster, tmp_path):
    runs = 48
    path = _write_scenario(tmp_path, FMU_DIR, stop=2.0)
    out = tmp_path / "out"
    parts = out / "mc_cluster_montecarlo" / "parts"
    with cluster.client() as c:
        before = c.run(os.getpid)
        proc = subprocess.Popen(
            [sys.executable, "-m", "fwmav_cosim", "montecarlo", str(path), "--runs", str(runs),
             "--scheduler", cluster.address, "--out", str(out), "--no-plots", "--quiet",
             "--batch-size", "2"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env=_clean_env())
        try:
            victim, _ = _kill_a_busy_worker_during(c, proc, parts)
            stdout, stderr = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, stderr[-3000:]
        c.wait_for_workers(2, timeout=START_TIMEOUT)     # the nanny restarted it
        after = c.run(os.getpid)
    assert before[victim] not in after.values()
    import pyarrow.parquet as pq
    stored = [i for p in sorted(parts.glob("part-*.parquet"))
              for i in pq.read_table(p).column("index").to_pylist()]
    assert sorted(stored) == list(range(runs))           # every run written exactly once
    rows, _ = read_parquet_rows(out / "mc_cluster_montecarlo" / "runs.parquet")
    assert [r["index"] for r in rows] == list(range(runs))
    assert _strip(rows) == _strip(_fresh_rows(path, runs))


def _kill_a_busy_worker_during(client, proc, parts):
    """Wait until the campaign has a run on disk and a worker holds one of its tasks, then
    SIGKILL that worker process; returns (its address, its pid)."""
    pids = client.run(os.getpid)
    deadline = time.monotonic() + 120
    while True:
        assert proc.poll() is None, "campaign ended before a worker could be killed"
        assert time.monotonic() < deadline, "campaign did not start"
        if parts.is_dir() and any(parts.glob("part-*.parquet")):
            busy = [a for a, keys in client.processing().items()
                    if any(str(k).startswith("fwmav-mc-") for k in keys)]
            if busy:
                os.kill(pids[busy[0]], signal.SIGKILL)
                return busy[0], pids[busy[0]]
        time.sleep(0.02)


def test_batches_of_a_worker_that_keeps_dying_are_split_not_lost(tmp_path):
    # allowed-failures = 0: the first death of a worker fails its tasks (KilledWorker) at
    # once, so the client's own recovery runs: each run of those batches alone again
    c = Cluster(tmp_path / "dask", n_workers=1,
                scheduler_env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"})
    try:
        runs = 24
        path = _write_scenario(tmp_path, FMU_DIR, stop=1.5)
        out = tmp_path / "out"
        parts = out / "mc_cluster_montecarlo" / "parts"
        with c.client() as client:
            proc = subprocess.Popen(
                [sys.executable, "-m", "fwmav_cosim", "montecarlo", str(path), "--runs",
                 str(runs), "--scheduler", c.address, "--out", str(out), "--no-plots",
                 "--quiet", "--batch-size", "4"],
                cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                env=_clean_env())
            try:
                _kill_a_busy_worker_during(client, proc, parts)
                _, stderr = proc.communicate(timeout=300)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        assert proc.returncode == 0, stderr[-3000:]
        rows, _ = read_parquet_rows(out / "mc_cluster_montecarlo" / "runs.parquet")
        assert [r["index"] for r in rows] == list(range(runs))
        assert {r["status"] for r in rows} == {"completed"}
        assert _strip(rows) == _strip(_fresh_rows(path, runs))
        summary = json.loads((out / "mc_cluster_montecarlo" / "summary.json").read_text())
        assert summary["task_failures"] >= 1 and summary["duplicates_dropped"] == 0
    finally:
        c.stop()


def _openssl_certs(folder):
    key, cert = folder / "key.pem", folder / "cert.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout",
                    str(key), "-out", str(cert), "-days", "2", "-subj", "/CN=127.0.0.1",
                    "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True, timeout=60)
    return {"ca": cert, "cert": cert, "key": key}


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed")
def test_tls_scheduler_with_dask_security(tmp_path):
    tls = _openssl_certs(tmp_path)
    c = Cluster(tmp_path / "dask", n_workers=1, tls=tls)
    try:
        assert c.address.startswith("tls://")
        path = _write_scenario(tmp_path, FMU_DIR, stop=1.0)
        base = [sys.executable, "-m", "fwmav_cosim", "montecarlo", str(path), "--runs", "3",
                "--out", str(tmp_path / "out"), "--no-plots", "--quiet"]
        run = lambda *extra: subprocess.run(base + list(extra), cwd=tmp_path, text=True,  # noqa: E731
                                            capture_output=True, timeout=300, env=_clean_env())
        ok = run("--scheduler", c.address, "--tls-ca-file", str(tls["ca"]), "--tls-cert",
                 str(tls["cert"]), "--tls-key", str(tls["key"]))
        assert ok.returncode == 0, ok.stderr[-3000:]
        rows, _ = read_parquet_rows(tmp_path / "out" / "mc_cluster_montecarlo" / "runs.parquet")
        assert [r["status"] for r in rows] == ["completed"] * 3
        # dask's own configuration instead of the options
        env = _clean_env()
        env.update(DASK_DISTRIBUTED__COMM__TLS__CA_FILE=str(tls["ca"]),
                   DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT=str(tls["cert"]),
                   DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY=str(tls["key"]))
        by_config = subprocess.run(base + ["--scheduler", c.address, "--out",
                                           str(tmp_path / "out2")], cwd=tmp_path, text=True,
                                   capture_output=True, timeout=300, env=env)
        assert by_config.returncode == 0, by_config.stderr[-3000:]
        plain = c.address.replace("tls://", "tcp://")
        bad = run("--scheduler", plain, "--tls-ca-file", str(tls["ca"]), "--tls-cert",
                  str(tls["cert"]), "--tls-key", str(tls["key"]))
        assert bad.returncode == 2 and "need a tls:// scheduler address" in bad.stderr
        missing = run("--scheduler", c.address, "--tls-ca-file", str(tls["ca"]))
        assert missing.returncode == 2 and "missing --tls-cert, --tls-key" in missing.stderr
        local = run("--tls-cert", str(tls["cert"]))
        assert local.returncode == 2 and "--tls-cert needs --scheduler tls://" in local.stderr
        assert "Traceback" not in bad.stderr + missing.stderr + local.stderr
    finally:
        c.stop()


def test_bad_scheduler_addresses_are_usage_errors(tmp_path):
    path = _write_scenario(tmp_path, FMU_DIR, stop=0.5)
    for address, message in (("http://x:1", "must be tcp://HOST:PORT or tls://HOST:PORT"),
                             ("tcp://127.0.0.1:1", "cannot connect to the dask scheduler")):
        proc = subprocess.run(
            [sys.executable, "-m", "fwmav_cosim", "montecarlo", str(path), "--runs", "2",
             "--scheduler", address, "--out", str(tmp_path), "--quiet"],
            cwd=tmp_path, capture_output=True, text=True, timeout=120,
            env={**_clean_env(), "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s"})
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert message in proc.stderr and "Traceback" not in proc.stderr


def test_shipped_sensitivity_example_interrupted_and_resumed_on_the_cluster(cluster, tmp_path):
    """``sensitivity sensitivity_hover_gust`` (a small design, short flights) through the
    separate-process cluster, interrupted with SIGINT after the first part and resumed,
    gives the indices of the same design on a LocalCluster, bit for bit."""
    from fwmav_cosim.cli import main
    from sensitivity_fixtures import interrupt_after_first_part
    options = ["--samples", "8", "--stop-time", "2", "--fmu-dir", str(FMU_DIR), "--quiet",
               "--no-plots", "--batch-size", "1"]
    local = tmp_path / "local"
    assert main(["sensitivity", "sensitivity_hover_gust", "--out", str(local), "--workers", "2",
                 *options]) == 0
    name = "sensitivity_hover_gust_sensitivity"
    reference = json.loads((local / name / "sensitivity.json").read_text())
    assert reference["runs"] == 8 * (7 + 2)
    assert reference["metrics"]["rms_vx_error"]["indices"] is not None
    out = tmp_path / "remote"
    command = ["sensitivity", "sensitivity_hover_gust", "--out", str(out), "--scheduler",
               cluster.address, *options]
    code, stderr, done = interrupt_after_first_part(command, out / name / "parts", tmp_path,
                                                    _clean_env())
    assert code == 130, stderr[-3000:]
    assert "--resume" in stderr and "Traceback" not in stderr
    assert 0 < len(done) < 72
    proc = subprocess.run([sys.executable, "-m", "fwmav_cosim", *command, "--resume"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=_clean_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    resumed = json.loads((out / name / "sensitivity.json").read_text())
    assert resumed["metrics"] == reference["metrics"]
    state = json.loads((out / name / "campaign.json").read_text())
    assert [s["interrupted"] for s in state["sessions"]] == [True, False]
