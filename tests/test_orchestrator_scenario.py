"""Scenario loading and validation: every bad input names the file, the field and the fix."""

import sys
from pathlib import Path

import pytest
from conftest import load_fixture_builder

from orchestrator.errors import ScenarioError
from orchestrator.master import prepare
from orchestrator.scenario import (SCENARIO_DIR, list_scenarios, load_scenario,
                                   resolve_scenario_path, with_overrides)


builder = load_fixture_builder()
toy_fmus = builder.toy_fmus


def _error(path):
    with pytest.raises(ScenarioError) as info:
        prepare(load_scenario(path))
    return str(info.value)


def test_valid_toy_scenario(toy_fmus, tmp_path):
    sc = load_scenario(builder.write_scenario(tmp_path, toy_fmus))
    assert sc.name == "toy" and sc.algorithm == "gauss-seidel" and sc.stepping == "fixed"
    assert len(sc.connections) == 11  # INTERFACE.md closed loop: 1 + 7 + 3
    _, recorded, _ = prepare(sc)
    assert "plant.vx_mean" in recorded and "controller.f" in recorded


@pytest.mark.parametrize("header, expected", [
    ("", None),
    ("start_time = 2.0", "toy.toml: stop_time 1.0 is before start_time 2.0"),
    ("algorithm = 'newton'", "toy.toml: algorithm = 'newton': must be one of 'gauss-seidel', "
                             "'jacobi'"),
    ("stepping = 'adaptive'", "stepping = 'adaptive': must be one of 'fixed', 'events'"),
    ("stpe = 3", "toy.toml: unknown key 'stpe' (did you mean 'step'"),
    ("event_margin = 0.5", "event_margin = 0.5: must be > 0 and < step"),
])
def test_top_level_errors(toy_fmus, tmp_path, header, expected):
    path = builder.write_scenario(tmp_path, toy_fmus, stop_time=1.0, header=header)
    if expected is None:
        load_scenario(path)
        return
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert expected in str(info.value)


def test_negative_step(toy_fmus, tmp_path):
    path = builder.write_scenario(tmp_path, toy_fmus, name="speed_profile", step=-0.001)
    with pytest.raises(ScenarioError, match=r"^speed_profile\.toml: step = -0\.001: must be > 0$"):
        load_scenario(path)


def test_missing_fmu_file(toy_fmus, tmp_path):
    fmus = dict(toy_fmus, controller=tmp_path / "NoSuchController.fmu")
    msg = str(pytest.raises(ScenarioError, load_scenario,
                            builder.write_scenario(tmp_path, fmus)).value)
    assert "toy.toml: fmus.controller.path = " in msg
    assert "NoSuchController.fmu" in msg and "FMU file not found" in msg


def test_unknown_output_variable_lists_close_matches(toy_fmus, tmp_path):
    body = "[outputs]\nvariables = ['plant.vx', 'plant.vxx']"
    msg = _error(builder.write_scenario(tmp_path, toy_fmus, body=body))
    assert "toy.toml: outputs.variables[1] = 'plant.vxx': unknown variable 'plant.vxx'" in msg
    assert "did you mean 'vx'" in msg


def test_unknown_role_in_outputs(toy_fmus, tmp_path):
    body = "[outputs]\nvariables = ['plamt.vx']"
    msg = str(pytest.raises(ScenarioError, load_scenario,
                            builder.write_scenario(tmp_path, toy_fmus, body=body)).value)
    assert "unknown role 'plamt' (did you mean 'plant'?)" in msg


def test_start_value_type_checked_against_model_description(toy_fmus, tmp_path):
    body = "[fmus.plant.start]\nu_start = 'fast'"
    msg = _error(builder.write_scenario(tmp_path, toy_fmus, body=body))
    assert ("toy.toml: fmus.plant.start.u_start = 'fast': 'plant.u_start' is declared Real "
            "in the modelDescription, so the value must be a float") in msg


def test_string_parameter_needs_a_string(toy_fmus, tmp_path):
    path = builder.write_scenario(tmp_path, toy_fmus, profile="x")
    path.write_text(path.read_text().replace('profile = "x"', "profile = 3"))
    msg = _error(path)
    assert "fmus.reference.start.profile = 3: 'reference.profile' is declared String" in msg


def test_unknown_start_variable(toy_fmus, tmp_path):
    body = "[fmus.plant.start]\nu_strat = 0.1"
    msg = _error(builder.write_scenario(tmp_path, toy_fmus, body=body))
    assert "unknown variable 'plant.u_strat'" in msg and "did you mean 'u_start'" in msg


def test_start_value_on_output_rejected(toy_fmus, tmp_path):
    body = "[fmus.plant.start]\nvx = 0.1"
    msg = _error(builder.write_scenario(tmp_path, toy_fmus, body=body))
    assert "fmus.plant.start.vx = 0.1" in msg and "cannot be given a start value" in msg


def test_perturb_and_start_exclusive(toy_fmus, tmp_path):
    body = "[fmus.plant.start]\nu_start = 0.1\n[fmus.plant.perturb]\nu_start = 0.05"
    msg = str(pytest.raises(ScenarioError, load_scenario,
                            builder.write_scenario(tmp_path, toy_fmus, body=body)).value)
    assert "fmus.plant.perturb.u_start" in msg and "either a start value or an offset" in msg


def test_connection_must_end_at_input(toy_fmus, tmp_path):
    body = "[[connections]]\nfrom = 'reference.vx_ref'\nto = 'plant.vx'"
    msg = _error(builder.write_scenario(tmp_path, toy_fmus, body=body))
    assert "connection reference.vx_ref -> plant.vx" in msg
    assert "has causality 'output', a connection must end at an input" in msg


def test_connection_to_unknown_role(toy_fmus, tmp_path):
    body = "[[connections]]\nfrom = 'wind.wind_x'\nto = 'plant.wind_x'"
    msg = str(pytest.raises(ScenarioError, load_scenario,
                            builder.write_scenario(tmp_path, toy_fmus, body=body)).value)
    assert "connections[0].from = 'wind.wind_x': unknown role 'wind'" in msg


def test_extra_connection_replaces_default_to_same_input(toy_fmus, tmp_path):
    body = "[[connections]]\nfrom = 'plant.vx'\nto = 'controller.vx_mean'"
    sc = load_scenario(builder.write_scenario(tmp_path, toy_fmus, body=body))
    into = [str(c) for c in sc.connections if c.dst_var == "vx_mean"]
    assert into == ["plant.vx -> controller.vx_mean"]


def test_bad_toml(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("step = = 1\n")
    with pytest.raises(ScenarioError, match="broken.toml: invalid TOML"):
        load_scenario(path)


def test_overrides_rechecked(toy_fmus, tmp_path):
    sc = load_scenario(builder.write_scenario(tmp_path, toy_fmus))
    assert with_overrides(sc, step=2e-3, algorithm="jacobi").step == 2e-3
    with pytest.raises(ScenarioError, match="stop_time -1.0 is before start_time 0.0"):
        with_overrides(sc, stop_time=-1.0)


def test_unknown_scenario_name_lists_shipped():
    with pytest.raises(ScenarioError) as info:
        resolve_scenario_path("no_such_scenario")
    assert "speed_profile" in str(info.value)
    assert resolve_scenario_path("speed_profile") == SCENARIO_DIR / "speed_profile.toml"


def test_shipped_scenarios_valid(toy_fmus, tmp_path):
    """Every shipped scenario validates against contract-honouring FMUs (toys standing in)."""
    fmu_dir = builder.copy_as(toy_fmus, tmp_path / "fmus", {
        "plant": "FwmavPlant.fmu", "controller": "FwmavController.fmu",
        "reference": "SpeedReference.fmu"})
    builder.copy_as(toy_fmus, fmu_dir, {"controller": "TrimController.fmu"})
    builder.copy_as(toy_fmus, fmu_dir, {"controller": "FixedGainController.fmu"})
    import subprocess  # the gust scenarios need GustWind (a source, no contract role)
    import sys
    subprocess.run([sys.executable, "-c", "import sys; from fwmav_fmu.slaves.packaging import "
                    "build_wind_fmu; build_wind_fmu(sys.argv[1])", str(fmu_dir)], check=True,
                   cwd=Path(__file__).resolve().parent.parent, capture_output=True)
    assert {"speed_profile", "hover_disturbed", "open_loop", "fixed_gain"} <= \
        set(list_scenarios())
    for name in list_scenarios():
        sc = load_scenario(name, fmu_dir=fmu_dir)
        assert sc.fmus["plant"].path == fmu_dir / "FwmavPlant.fmu"
        prepare(sc)
