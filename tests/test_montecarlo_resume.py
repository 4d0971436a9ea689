"""Monte Carlo results that survive an interruption: FMU instances kept with fmi2Reset give
the runs of fresh instances bit for bit; Ctrl-C leaves the finished runs on disk and
``--resume`` completes the campaign to the table of an uninterrupted one; runs.parquet
(with units) reads back with the values of runs.csv."""
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fwmav_cosim.cli import main
from fwmav_cosim.master import prepare, run_scenario
from fwmav_cosim.campaign import parse_montecarlo, sample, scenario_for_run
from fwmav_cosim.campaign.store import read_parquet_rows
from fwmav_cosim.scenario import load_scenario
from montecarlo_fixtures import gust_loop_toml, requires_real_fmus

pytestmark = requires_real_fmus

# a third of the masses are <= 0: those runs fail at initialisation (the plant refuses them),
# so campaigns mix completed, failed (and possibly diverged) runs
MONTECARLO = """
[montecarlo]
seed = 5
[montecarlo.parameters]
"plant.mass" = { dist = "uniform", low = -1e-3, high = 2e-3 }
"plant.Iyy" = { dist = "uniform", low_rel = 0.8, high_rel = 1.2 }
"wind.amplitude_x" = { dist = "uniform", low = 0.0, high = 0.5 }
"""

RUNS = 60


@pytest.fixture
def scenario_file(tmp_path):
    path = tmp_path / "mc.toml"
    path.write_text(gust_loop_toml("mc_resume", 1.5) + MONTECARLO)
    return path


def test_kept_instances_with_reset_equal_fresh_instances_bit_for_bit(scenario_file):
    sc = load_scenario(scenario_file)
    prepared = prepare(sc)
    plan = parse_montecarlo(sc, prepared[0])
    samples = sample(plan, 12)
    masses = samples[:, plan.names.index("plant.mass")]
    assert (masses <= 0).any() and (masses > 0).sum() >= 4      # failures in between
    kept = {}
    controllers = []
    low = float(next(v.min for v in prepared[0]["plant"].modelVariables if v.name == "mass"))
    for values in samples:
        run_sc = scenario_for_run(sc, plan.names, values)
        reused = run_scenario(run_sc, prepared=prepared, instances=kept)
        fresh = run_scenario(run_sc, prepared=prepared)
        assert reused.status == fresh.status and reused.message == fresh.message
        assert reused.n_steps == fresh.n_steps
        np.testing.assert_array_equal(reused.time, fresh.time)
        np.testing.assert_array_equal(reused.data, fresh.data)     # bit for bit (NaN too)
        # failed: below the mass's modelDescription min, refused at fmi2SetReal (issue 18)
        assert (reused.status == "failed") == (values[0] < low)
        if reused.status == "failed":
            assert reused.error.role == "plant" and "plant" not in kept   # dropped
        else:
            assert set(kept) == set(sc.fmus)
        controllers.append(kept["controller"])
    assert all(c is controllers[0] for c in controllers)   # one controller instance, reset


def _campaign_command(path, out, *extra):
    return ["montecarlo", str(path), "--runs", str(RUNS), "--workers", "1", "--out", str(out),
            "--no-plots", "--quiet", "--batch-size", "2", *extra]


def _env():
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    return env


def _parquet(out):
    rows, units = read_parquet_rows(out / "mc_resume_montecarlo" / "runs.parquet")
    return rows, units


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


def test_interrupted_campaign_resumes_to_the_uninterrupted_table(scenario_file, tmp_path):
    ref_out, out = tmp_path / "reference", tmp_path / "interrupted"
    ref_code = main(_campaign_command(scenario_file, ref_out))
    reference, _ = _parquet(ref_out)
    assert len(reference) == RUNS and {r["status"] for r in reference} >= {"completed", "failed"}

    parts = out / "mc_resume_montecarlo" / "parts"
    proc = subprocess.Popen([sys.executable, "-m", "fwmav_cosim",
                             *_campaign_command(scenario_file, out)],
                            cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (parts.is_dir() and any(parts.glob("part-*.parquet"))):
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "no run finished within 120 s"
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGINT)          # Ctrl-C: the whole foreground group
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr[-3000:]
    assert "interrupted:" in stderr and "runs are on disk in" in stderr
    assert "resume with:" in stderr and "--resume" in stderr
    assert "Traceback" not in stderr
    state = json.loads((out / "mc_resume_montecarlo" / "campaign.json").read_text())
    assert state["complete"] is False and state["sessions"][0]["interrupted"] is True
    import pyarrow.parquet as pq
    done = [i for p in sorted(parts.glob("part-*.parquet"))
            for i in pq.read_table(p).column("index").to_pylist()]
    assert 0 < len(done) < RUNS and len(set(done)) == len(done)

    # the unfinished folder is not overwritten by accident
    assert main(_campaign_command(scenario_file, out)) == 2
    assert main(_campaign_command(scenario_file, out, "--seed", "6", "--resume")) == 2

    code = main(_campaign_command(scenario_file, out, "--resume"))
    assert code == ref_code
    resumed, _ = _parquet(out)
    assert _strip(resumed) == _strip(reference)              # row for row, bit for bit
    state = json.loads((out / "mc_resume_montecarlo" / "campaign.json").read_text())
    assert state["complete"] is True and len(state["sessions"]) == 2
    assert state["sessions"][1]["runs"] == RUNS - len(done)   # only the missing runs ran
    summary = json.loads((out / "mc_resume_montecarlo" / "summary.json").read_text())
    assert summary["runs"] == RUNS and summary["sessions"] == 2
    # resuming a finished campaign runs nothing and gives the same table
    assert main(_campaign_command(scenario_file, out, "--resume")) == ref_code
    assert _strip(_parquet(out)[0]) == _strip(reference)


def test_parquet_reads_back_as_the_csv_with_units(scenario_file, tmp_path):
    assert main(_campaign_command(scenario_file, tmp_path, "--runs", "6")) in (0, 1)
    target = tmp_path / "mc_resume_montecarlo"
    rows, units = read_parquet_rows(target / "runs.parquet")
    with open(target / "runs.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert len(rows) == len(table) == 6
    assert list(rows[0]) == list(table[0])                  # same columns, same order
    for row, text in zip(rows, table):
        for column, value in row.items():
            cell = text[column]
            if value is None:
                assert cell == "", (column, cell)
            elif isinstance(value, str):
                assert cell == value
            elif column == "index":
                assert int(cell) == value
            else:
                assert float(cell) == value and math.isfinite(value), column
    assert {r["status"] for r in rows} >= {"completed", "failed"}
    failed = [r for r in rows if r["status"] == "failed"]
    assert all(r["rms_vx_error"] is None and "mass" in r["message"] for r in failed)
    assert units["plant.mass"] == "kg" and units["plant.Iyy"] == "kg.m2"
    assert units["rms_vx_error"] == "m/s" and units["max_abs_chi_error_deg"] == "deg"
    assert units["end_time"] == "s" and units["status"] == ""
    import pyarrow.parquet as pq
    schema = pq.read_schema(target / "runs.parquet")
    assert schema.field("plant.mass").metadata[b"unit"] == b"kg"
    assert str(schema.field("index").type) == "int64"
    assert str(schema.field("rms_vx_error").type) == "double"
    meta = json.loads(schema.metadata[b"fwmav.parameters"])
    assert [p["name"] for p in meta] == ["plant.mass", "plant.Iyy", "wind.amplitude_x"]


def test_resume_needs_a_campaign(scenario_file, tmp_path, capsys):
    assert main(_campaign_command(scenario_file, tmp_path / "none", "--resume")) == 2
    err = capsys.readouterr().err
    assert "holds no campaign to resume" in err
