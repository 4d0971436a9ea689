"""Monte Carlo: the [montecarlo] schema and its messages, reproducible sampling, identical
results on 1 and 2 dask workers, failed runs recorded, the files written."""
import csv
import json
from pathlib import Path

import numpy as np
import pytest

from fwmav_cosim.errors import ScenarioError
from fwmav_cosim.master import prepare
from fwmav_cosim.campaign import (parse_montecarlo, run_montecarlo, sample,
                                   scenario_for_run, write_montecarlo)
from fwmav_cosim.scenario import load_scenario
from montecarlo_fixtures import gust_loop_toml, requires_real_fmus

pytestmark = requires_real_fmus

ROOT = Path(__file__).resolve().parent.parent

PARAMS = """
[montecarlo]
seed = 3
[montecarlo.parameters]
"plant.mass" = { dist = "normal", mean_rel = 1.0, std_rel = 0.05 }
"plant.Iyy" = { dist = "uniform", low_rel = 0.8, high_rel = 1.2 }
"plant.x_hinge" = { dist = "normal", mean = 5e-3, std = 5e-4 }
"plant.aero_scale" = { dist = "uniform", low = 0.95, high = 1.05 }
"plant.u_start" = { dist = "normal", perturb_std = 0.02 }
"wind.amplitude_x" = { dist = "uniform", low = 0.0, high = 0.5 }
"""


def _scenario(tmp_path, montecarlo=PARAMS, stop=1.5, name="mc.toml"):
    path = tmp_path / name
    path.write_text(gust_loop_toml("mc_test", stop, u_start_perturbation=0.01) + montecarlo)
    return load_scenario(path)


def test_plan_nominal_values_and_forms(tmp_path):
    sc = _scenario(tmp_path)
    mds = prepare(sc)[0]
    plan = parse_montecarlo(sc, mds)
    by = {p.name: p for p in plan.parameters}
    assert plan.seed == 3 and plan.names[0] == "plant.mass"
    declared_mass = float(next(v.start for v in mds["plant"].modelVariables if v.name == "mass"))
    assert by["plant.mass"].nominal == declared_mass and by["plant.mass"].form == "relative"
    declared_u = float(next(v.start for v in mds["plant"].modelVariables if v.name == "u_start"))
    assert by["plant.u_start"].nominal == pytest.approx(declared_u + 0.01)   # scenario perturb
    assert by["plant.x_hinge"].form == "absolute" and by["plant.u_start"].form == "perturb"


def test_sampling_is_reproducible_and_prefix_stable(tmp_path):
    sc = _scenario(tmp_path)
    plan = parse_montecarlo(sc, prepare(sc)[0])
    a, b = sample(plan, 50), sample(plan, 200)
    np.testing.assert_array_equal(a, b[:50])             # row i does not depend on N
    assert not np.array_equal(sample(plan, 50, seed=4), a)
    by = {n: b[:, j] for j, n in enumerate(plan.names)}
    assert np.all((by["wind.amplitude_x"] >= 0) & (by["wind.amplitude_x"] < 0.5))
    nominal = {p.name: p.nominal for p in plan.parameters}
    assert np.std(by["plant.mass"] / nominal["plant.mass"]) == pytest.approx(0.05, rel=0.2)
    assert np.all(np.abs(by["plant.Iyy"] / nominal["plant.Iyy"] - 1) <= 0.2)
    # the sampled values replace the scenario's start / perturb entries
    run_sc = scenario_for_run(sc, plan.names, b[0])
    assert run_sc.fmus["plant"].start["u_start"] == b[0, plan.names.index("plant.u_start")]
    assert "u_start" not in run_sc.fmus["plant"].perturb


@pytest.mark.parametrize("table,message", [
    ('[montecarlo]\nsed = 1', "unknown key 'montecarlo.sed' (did you mean 'seed'?)"),
    ('[montecarlo]\nseed = -1', "montecarlo.seed = -1: must be an integer >= 0"),
    ('[montecarlo.parameters]\n"plant.mas" = { dist = "normal", mean = 1, std = 1 }',
     "unknown variable 'plant.mas' in FwmavPlant.fmu (did you mean 'mass'"),
    ('[montecarlo.parameters]\n"plane.mass" = { dist = "normal", mean = 1, std = 1 }',
     "unknown role 'plane'"),
    ('[montecarlo.parameters]\n"plant.mass" = { dist = "gauss", mean = 1, std = 1 }',
     "\"plant.mass\".dist = 'gauss': must be one of 'normal', 'uniform'"),
    ('[montecarlo.parameters]\n"plant.mass" = { dist = "normal", mean = 1, std_rel = 1 }',
     "give the keys of exactly one form of a normal distribution"),
    ('[montecarlo.parameters]\n"plant.mass" = { dist = "normal", mean = 1 }',
     "missing key(s) std (normal, absolute form: mean, std)"),
    ('[montecarlo.parameters]\n"plant.mass" = { dist = "normal", mean = 1, std = -1 }',
     "\"plant.mass\".std = -1.0: must be >= 0"),
    ('[montecarlo.parameters]\n"plant.Iyy" = { dist = "uniform", low = 2, high = 1 }',
     "\"plant.Iyy\".high = 1.0: must be >= low = 2.0"),
    ('[montecarlo.parameters]\n"plant.vx" = { dist = "uniform", low = 0, high = 1 }',
     "'plant.vx' is a Real output; only Real parameters and inputs can be sampled"),
    ('[montecarlo.parameters]\n"plant.steps_per_beat" = { dist = "uniform", low = 2, high = 4 }',
     "'plant.steps_per_beat' is a Integer parameter"),
    ('[montecarlo.parameters]\n"plant.x_start" = { dist = "uniform", low_rel = 0.5, high_rel = 2 }',
     "'plant.x_start' has the nominal value 0, so a relative distribution gives only 0"),
    ('[montecarlo.parameters]\n"plant.mass" = { dist = "uniform", low = 0, high = nan }',
     "\"plant.mass\".high = nan: must be finite"),
])
def test_bad_tables_name_the_field(tmp_path, table, message):
    sc = _scenario(tmp_path, montecarlo=table)
    with pytest.raises(ScenarioError) as info:
        parse_montecarlo(sc, prepare(sc)[0])
    assert message in str(info.value)
    assert "mc.toml" in str(info.value)


def test_one_and_two_workers_give_identical_results(tmp_path):
    sc = _scenario(tmp_path)
    one = run_montecarlo(sc, runs=4, workers=1, progress=False)
    two = run_montecarlo(sc, runs=4, workers=2, progress=False)
    assert one.workers == 1 and two.workers == 2
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]  # noqa: E731
    assert strip(one.rows) == strip(two.rows)            # bit for bit (floats compared ==)
    assert [r["status"] for r in one.rows] == ["completed"] * 4
    assert len({r["max_abs_vx_error"] for r in one.rows}) == 4     # the samples matter
    np.testing.assert_array_equal(one.samples, two.samples)
    target = write_montecarlo(two, tmp_path / "out")
    rows = list(csv.DictReader(open(target / "runs.csv")))
    assert [int(r["index"]) for r in rows] == [0, 1, 2, 3]
    assert float(rows[2]["plant.mass"]) == two.samples[2, 0]           # repr round trip
    summary = json.loads((target / "summary.json").read_text())
    assert summary["success_rate"] == 1.0 and summary["runs"] == 4
    st = summary["statistics"]["rms_vx_error"]
    assert st["n"] == 4 and st["min"] <= st["p50"] <= st["max"]
    assert st["mean"] == pytest.approx(np.mean([r["rms_vx_error"] for r in two.rows]))
    assert (target / "histograms.png").is_file() and (target / "scatter.png").is_file()


def test_failed_runs_are_recorded_not_lost(tmp_path):
    table = ('[montecarlo.parameters]\n'
             '"plant.mass" = { dist = "uniform", low = -1e-3, high = 2e-3 }\n')
    sc = _scenario(tmp_path, montecarlo=table, stop=0.5)
    mc = run_montecarlo(sc, runs=6, seed=0, workers=1, progress=False)
    assert len(mc.rows) == 6
    masses = mc.samples[:, 0]
    for r, m in zip(mc.rows, masses):
        if m <= 0:
            assert r["status"] == "failed" and r["failed_fmu"] == "plant"
            # refused before it is flown (issue 18): the modelDescription's min and max
            assert "plant.mass" in r["message"] and "outside its range" in r["message"]
            assert r["max_abs_vx_error"] is None
        else:
            assert r["status"] == "completed"
    assert {r["status"] for r in mc.rows} == {"failed", "completed"}   # seed 0 gives both


def test_cli_montecarlo(tmp_path):
    from fwmav_cosim.cli import main
    path = tmp_path / "mc.toml"
    path.write_text(gust_loop_toml("mc_test", 0.5, u_start_perturbation=0.01) + PARAMS)
    code = main(["montecarlo", str(path), "--runs", "2", "--workers", "1", "--out",
                 str(tmp_path), "--quiet", "--no-plots"])
    assert code == 0
    assert (tmp_path / "mc_test_montecarlo" / "runs.csv").is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text(gust_loop_toml("mc_test", 0.5, u_start_perturbation=0.01) + '[montecarlo]\nruns = 0\n')
    assert main(["montecarlo", str(bad), "--out", str(tmp_path), "--quiet"]) == 2


def test_cli_montecarlo_flies_the_fmi3_builds(tmp_path):
    """--fmi-version 3: every FMU from fmus/fmi3/, and the metrics those of the FMI 2.0
    event-stepping campaign up to its event slack (FMI 3.0 acts at each crossing, FMI 2.0
    1e-3 of a half wingbeat after it)."""
    from fwmav_cosim.cli import main
    path = tmp_path / "mc.toml"
    path.write_text(gust_loop_toml("mc_test", 1.5, u_start_perturbation=0.01) + PARAMS)
    tables = {}
    for version in ("2", "3"):
        out = tmp_path / f"fmi{version}"
        assert main(["montecarlo", str(path), "--runs", "3", "--workers", "1", "--out",
                     str(out), "--quiet", "--no-plots", "--fmi-version", version]) == 0
        summary = json.loads((out / "mc_test_montecarlo" / "summary.json").read_text())
        # the portable builds where they are (--fmu-kind auto), of the version asked
        parents = {Path(p).parent.relative_to(ROOT).as_posix() for p in summary["fmus"].values()}
        assert parents == ({"fmus/portable/fmi3"} if version == "3" else {"fmus/portable"})
        with open(out / "mc_test_montecarlo" / "runs.csv") as fh:
            tables[version] = list(csv.DictReader(fh))
    assert [r["status"] for r in tables["3"]] == ["completed"] * 3
    keys = ("rms_vx_error", "max_abs_vx_error", "max_abs_vz", "max_abs_chi_error_deg")
    for two, three in zip(tables["2"], tables["3"]):
        assert two["plant.mass"] == three["plant.mass"]          # the same samples
        for key in keys:
            assert float(three[key]) == pytest.approx(float(two[key]), rel=1e-3, abs=1e-6)
    assert any(two[k] != three[k] for two, three in zip(tables["2"], tables["3"])
               for k in keys)                                   # truly the other build


def test_resume_command_repeats_the_options_that_matter():
    from fwmav_cosim.cli import _resume_command, build_parser
    args = build_parser().parse_args(
        ["sensitivity", "my file.toml", "--fmi-version", "3", "--batch-size", "4",
         "--quiet", "--no-plots", "--workers", "1", "--set", "plant.mass=1e-3"])
    command = _resume_command(args)
    assert command.startswith("python -m fwmav_cosim sensitivity 'my file.toml' ")
    for words in ("--fmi-version 3", "--batch-size 4", "--quiet", "--no-plots",
                  "--workers 1", "--set plant.mass=1e-3"):
        assert words in command
    assert command.endswith("--resume")
