"""Issue 17: global sensitivity analysis through the campaign path, checked against closed
forms. The model is a test FMU (``campaign_fixtures/ClosedFormModel.py``, packaged with our
native layer) whose outputs are the Ishigami function and a linear function of its
parameters, flown one step a run by ``fwmav-cosim sensitivity`` on a LocalCluster, as the
vehicle is; ``x4`` enters neither output."""
import json
import math

import numpy as np
import pytest

from fwmav_cosim.cli import main
from fwmav_cosim.errors import ScenarioError
from fwmav_cosim.master import prepare
from fwmav_cosim.campaign.sensitivity import parse_sensitivity
from fwmav_cosim.scenario import load_scenario
from sensitivity_fixtures import (ISHIGAMI_S1, ISHIGAMI_ST, LINEAR_COEFFICIENTS,
                                  LINEAR_RANGES, closed_form_toml,
                                  ishigami_parameters, linear_parameters)

SOBOL = """[sensitivity]
method = "sobol"
samples = 512
seed = 3
outputs = ["model.ishigami", "model.linear"]
[sensitivity.parameters]
"""


def _run(tmp_path, fmu, table, *options):
    path = tmp_path / "gsa.toml"
    path.write_text(closed_form_toml(fmu, table))
    out = tmp_path / "out"
    code = main(["sensitivity", str(path), "--out", str(out), "--workers", "2", "--quiet",
                 *options])
    target = out / "closed_form_sensitivity"
    return code, target, json.loads((target / "sensitivity.json").read_text())


@pytest.fixture(scope="module")
def sobol_run(tmp_path_factory, closed_form_fmu): 
    return _run(tmp_path_factory.mktemp("sobol"), closed_form_fmu,
                SOBOL + ishigami_parameters())


def test_ishigami_indices_within_their_intervals_of_the_closed_form(sobol_run):
    code, target, analysis = sobol_run
    assert code == 0
    assert analysis["method"] == "sobol" and analysis["samples"] == 512
    assert analysis["runs"] == 512 * (4 + 2) and analysis["seed"] == 3
    ix = analysis["metrics"]["model.ishigami"]["indices"]
    for name in ("model.x1", "model.x2", "model.x3"):
        for key, exact in (("S1", ISHIGAMI_S1[name]), ("ST", ISHIGAMI_ST[name])):
            half = ix[name][f"{key}_conf"]
            assert 0.0 < half < 0.15, (name, key, half)          # an interval that says something
            assert abs(ix[name][key] - exact) <= half, (name, key, ix[name][key], exact, half)
    # the ranking the closed form gives: x1 and x2 matter alone, x3 only with x1
    assert ix["model.x3"]["ST"] > 0.15 and abs(ix["model.x3"]["S1"]) < 0.1


def test_a_parameter_the_metric_ignores_gets_zero_indices(sobol_run):
    _, _, analysis = sobol_run
    for metric in ("model.ishigami", "model.linear"):
        null = analysis["metrics"][metric]["indices"]["model.x4"]
        assert abs(null["S1"]) < 1e-12 and abs(null["ST"]) < 1e-12, null
        assert null["S1_conf"] < 1e-12 and null["ST_conf"] < 1e-12


def test_linear_model_sobol_indices_are_the_variance_shares(sobol_run):
    """y = sum a_i x_i, x_i uniform on [-pi, pi]: S1_i = ST_i = a_i^2 / sum a_j^2."""
    _, _, analysis = sobol_run
    ix = analysis["metrics"]["model.linear"]["indices"]
    total = sum(a * a for a in LINEAR_COEFFICIENTS.values())
    for name, a in LINEAR_COEFFICIENTS.items():
        exact = a * a / total
        for key in ("S1", "ST"):
            assert abs(ix[name][key] - exact) <= max(ix[name][f"{key}_conf"], 1e-12), \
                (name, key, ix[name][key], exact)


def test_sensitivity_outputs_tables_json_and_figures(sobol_run):
    _, target, analysis = sobol_run
    import pyarrow.parquet as pq
    table = pq.read_table(target / "runs.parquet")
    assert table.num_rows == 512 * 6
    assert table.column("index").to_pylist() == list(range(512 * 6))
    assert {"model.x1", "model.ishigami", "model.linear"} <= set(table.schema.names)
    assert (target / "sobol_model.ishigami.png").is_file()
    assert (target / "sobol_model.linear.png").is_file()
    assert not list(target.glob("sobol_rms_vx_error.png"))       # no values, no figure
    assert "shares of the metric's variance" in analysis["index_units"]
    assert analysis["distributions"]["model.x1"]["dist"] == "uniform"
    assert analysis["metrics"]["rms_vx_error"]["indices"] is None
    assert "no run has a value" in analysis["metrics"]["rms_vx_error"]["note"]
    campaign = json.loads((target / "campaign.json").read_text())
    assert campaign["method"] == "sobol" and campaign["samples"] == 512 and campaign["complete"]


def test_morris_mu_star_of_a_linear_model_is_exact(tmp_path, closed_form_fmu):
    """y = sum a_i x_i, x_i uniform on [low_i, high_i]: every elementary effect (on the unit
    range) is a_i (high_i - low_i), so mu* = |a_i| (high_i - low_i), sigma = 0."""
    table = SOBOL.replace('"sobol"', '"morris"').replace("512", "12") + linear_parameters()
    code, target, analysis = _run(tmp_path, closed_form_fmu, table)
    assert code == 0 and analysis["method"] == "morris" and analysis["levels"] == 4
    assert analysis["runs"] == 12 * (4 + 1)
    ix = analysis["metrics"]["model.linear"]["indices"]
    for name, a in LINEAR_COEFFICIENTS.items():
        low, high = LINEAR_RANGES[name]
        exact = abs(a) * (high - low)
        assert math.isclose(ix[name]["mu_star"], exact, rel_tol=1e-9, abs_tol=1e-12), \
            (name, ix[name], exact)
        assert math.isclose(ix[name]["mu"], a * (high - low), rel_tol=1e-9, abs_tol=1e-12)
        assert ix[name]["sigma"] < 1e-9 * max(1.0, exact)
    assert ix["model.x4"]["mu_star"] == 0.0
    # the Ishigami output is not linear: its effects spread (sigma > 0) for x1 and x3
    ish = analysis["metrics"]["model.ishigami"]["indices"]
    assert ish["model.x1"]["sigma"] > 0 and ish["model.x4"]["mu_star"] == 0.0
    assert (target / "morris_model.linear.png").is_file()


BAD = [
    ('method = "fast"', "sensitivity.method = 'fast': must be one of 'sobol', 'morris'"),
    ("samples = 100", "sensitivity.samples = 100: Sobol' base samples must be a power of 2"),
    ("samplez = 64", "unknown key 'sensitivity.samplez' (did you mean 'samples'?)"),
    ("confidence = 1.5", "sensitivity.confidence = 1.5: must be in (0, 1)"),
    ('method = "morris"\nlevels = 3', "sensitivity.levels = 3: Morris levels must be even"),
    ('outputs = ["model.x1"]', "sensitivity.outputs: 'model.x1' is a Real parameter; only "
                               "Real outputs"),
    ('outputs = ["model.ishigamy"]', "unknown variable 'model.ishigamy'"),
]


@pytest.mark.parametrize("line,message", BAD)
def test_bad_sensitivity_tables_name_the_field(tmp_path, closed_form_fmu, line,
                                               message):
    path = tmp_path / "bad.toml"
    path.write_text(closed_form_toml(closed_form_fmu, f"[sensitivity]\n{line}\n"
                                     "[sensitivity.parameters]\n" + ishigami_parameters()))
    scenario = load_scenario(path)
    with pytest.raises(ScenarioError) as err:
        parse_sensitivity(scenario, prepare(scenario)[0])
    assert message in str(err.value) and "bad.toml" in str(err.value)


def test_a_bad_samples_option_is_named_as_the_option(tmp_path, closed_form_fmu):
    path = tmp_path / "good.toml"
    path.write_text(closed_form_toml(closed_form_fmu, "[sensitivity]\n"
                                     "[sensitivity.parameters]\n" + ishigami_parameters()))
    scenario = load_scenario(path)
    with pytest.raises(ScenarioError, match="--samples = 100: Sobol' base samples must be a "
                                            "power of 2"):
        parse_sensitivity(scenario, prepare(scenario)[0], samples=100)
    # one Morris trajectory has no sigma (the campaign ran, then the report broke on it)
    with pytest.raises(ScenarioError, match="--samples = 1: Morris needs at least 2 "
                                            "trajectories"):
        parse_sensitivity(scenario, prepare(scenario)[0], method="morris", samples=1)


def test_morris_refuses_unbounded_and_a_single_parameter(tmp_path, closed_form_fmu):
    path = tmp_path / "bad.toml"
    path.write_text(closed_form_toml(closed_form_fmu, """[sensitivity]
method = "morris"
[sensitivity.parameters]
"model.x1" = { dist = "normal", mean = 0.0, std = 1.0 }
"model.x2" = { dist = "uniform", low = 0.0, high = 1.0 }
"""))
    scenario = load_scenario(path)
    with pytest.raises(ScenarioError, match="model.x1: Morris screens bounded ranges"):
        parse_sensitivity(scenario, prepare(scenario)[0])
    path.write_text(closed_form_toml(closed_form_fmu, """[sensitivity]
[sensitivity.parameters]
"model.x1" = { dist = "uniform", low = 0.0, high = 1.0 }
"""))
    scenario = load_scenario(path)
    with pytest.raises(ScenarioError, match="1 parameter.*ranks at least 2"):
        parse_sensitivity(scenario, prepare(scenario)[0])


def test_cli_errors_exit_2_without_traceback(tmp_path, closed_form_fmu, capsys):
    path = tmp_path / "gsa.toml"
    path.write_text(closed_form_toml(closed_form_fmu, SOBOL + ishigami_parameters()))
    assert main(["sensitivity", str(path), "--samples", "48", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "samples = 48" in err and "power of 2" in err and "Traceback" not in err
    path.write_text(closed_form_toml(closed_form_fmu, ""))
    assert main(["sensitivity", str(path), "--out", str(tmp_path)]) == 2
    assert "no [sensitivity] table" in capsys.readouterr().err


def test_normal_parameters_map_through_the_inverse_distribution(tmp_path,
                                                                closed_form_fmu):
    from fwmav_cosim.campaign.sensitivity import sensitivity_design, unit_design
    path = tmp_path / "n.toml"
    path.write_text(closed_form_toml(closed_form_fmu, """[sensitivity]
samples = 256
[sensitivity.parameters]
"model.x1" = { dist = "normal", mean = 2.0, std = 0.5 }
"model.x2" = { dist = "uniform", low = -1.0, high = 1.0 }
"""))
    scenario = load_scenario(path)
    plan = parse_sensitivity(scenario, prepare(scenario)[0])
    design = sensitivity_design(plan)
    assert design.samples.shape == (256 * 4, 2) and np.isfinite(design.samples).all()
    assert abs(design.samples[:, 0].mean() - 2.0) < 0.05
    assert abs(design.samples[:, 0].std() - 0.5) < 0.05
    unit = unit_design(plan)
    np.testing.assert_allclose(design.samples[:, 1], -1.0 + 2.0 * unit[:, 1])


def test_interrupted_and_resumed_campaign_gives_the_same_indices(sobol_run, tmp_path,
                                                                  closed_form_fmu):
    import os

    from sensitivity_fixtures import interrupt_after_first_part
    _, _, reference = sobol_run
    path = tmp_path / "gsa.toml"
    path.write_text(closed_form_toml(closed_form_fmu, SOBOL + ishigami_parameters()))
    out = tmp_path / "out"
    command = ["sensitivity", str(path), "--out", str(out), "--workers", "2", "--quiet",
               "--batch-size", "1"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    target = out / "closed_form_sensitivity"
    code, stderr, done = interrupt_after_first_part(command, target / "parts", tmp_path, env)
    assert code == 130, stderr[-3000:]
    assert "resume with:" in stderr and "sensitivity" in stderr and "--resume" in stderr
    assert "Traceback" not in stderr
    assert 0 < len(done) < 512 * 6 and len(set(done)) == len(done)
    assert not (target / "sensitivity.json").exists()
    assert main(command + ["--resume"]) == 0
    resumed = json.loads((target / "sensitivity.json").read_text())
    assert resumed["metrics"] == reference["metrics"]               # bit for bit
    campaign = json.loads((target / "campaign.json").read_text())
    assert len(campaign["sessions"]) == 2 and campaign["sessions"][0]["interrupted"]
    assert campaign["sessions"][1]["runs"] == 512 * 6 - len(done)


def test_method_option_takes_its_own_default_samples(tmp_path, closed_form_fmu):
    path = tmp_path / "gsa.toml"
    path.write_text(closed_form_toml(closed_form_fmu, SOBOL + ishigami_parameters()))
    scenario = load_scenario(path)
    mds = prepare(scenario)[0]
    assert parse_sensitivity(scenario, mds).samples == 512
    plan = parse_sensitivity(scenario, mds, method="morris")
    assert (plan.method, plan.samples, plan.runs()) == ("morris", 20, 20 * 5)
    assert parse_sensitivity(scenario, mds, method="morris", samples=7).samples == 7
    assert parse_sensitivity(scenario, mds, seed=9).seed == 9
