"""Scenario loading and validation: every bad input names the file, the field and the fix."""

import sys
from pathlib import Path

import pytest
from conftest import load_fixture_builder

from fwmav_cosim.errors import ScenarioError
from fwmav_cosim.master import prepare
from fwmav_cosim.scenario import (SCENARIO_DIR, list_scenarios, load_scenario,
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
    assert len(sc.connections) == 11  # docs/interface.md closed loop: 1 + 7 + 3
    _, recorded, _ = prepare(sc)
    assert "plant.vx_mean" in recorded and "controller.f" in recorded


@pytest.mark.parametrize("header, expected", [
    ("", None),
    ("start_time = 2.0", "toy.toml: stop_time 1.0 is before start_time 2.0"),
    ("algorithm = 'newton'", "toy.toml: algorithm = 'newton': must be one of 'gauss-seidel', "
                             "'jacobi'"),
    ("stepping = 'adaptive'", "stepping = 'adaptive': must be one of 'fixed', 'events'"),
    ("stpe = 3", "toy.toml: unknown key 'stpe' (did you mean 'step'"),
    ("stepping = 'events'\nevent_margin = 0.5", "event_margin = 0.5: must be > 0 and < step"),
    ("event_margin = 0.0", "event_margin = 0.0: must be > 0"),
    ("event_margin = 0.5", None),      # fixed stepping does not use the margin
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


def test_two_extra_connections_to_one_input_are_refused(toy_fmus, tmp_path):
    """The second replaced the first silently (only a default one may be replaced)."""
    body = ("[[connections]]\nfrom = 'plant.vx'\nto = 'controller.vx_mean'\n"
            "[[connections]]\nfrom = 'plant.vz'\nto = 'controller.vx_mean'")
    msg = _error(builder.write_scenario(tmp_path, toy_fmus, body=body))
    assert "input controller.vx_mean is connected twice (plant.vx -> controller.vx_mean " \
           "and plant.vz -> controller.vx_mean)" in msg


def test_a_name_with_a_final_newline_is_refused(toy_fmus, tmp_path):
    """It made the folder 'abc\n' ('$' matched before the newline)."""
    path = builder.write_scenario(tmp_path, toy_fmus)
    path.write_text(path.read_text().replace('name = "toy"', 'name = "abc\\n"', 1))
    assert "name = 'abc\\n': must be letters, digits" in _error(path)


def test_a_file_name_that_is_no_name_says_where_the_name_came_from(toy_fmus, tmp_path):
    path = builder.write_scenario(tmp_path, toy_fmus)
    odd = path.with_name("my scenario.toml")
    odd.write_text("\n".join(line for line in path.read_text().splitlines()
                             if not line.startswith("name")) + "\n")
    msg = _error(odd)
    assert "no name = ..., and its file name 'my scenario' is no name" in msg
    assert 'add e.g. name = "my_scenario"' in msg


def test_bad_toml(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("step = = 1\n")
    with pytest.raises(ScenarioError, match="broken.toml: invalid TOML"):
        load_scenario(path)


def test_a_scenario_that_is_not_utf8_names_the_file_and_the_offset(tmp_path):
    """It was a UnicodeDecodeError traceback (issue 26, item 8)."""
    path = tmp_path / "utf16.toml"
    path.write_bytes(b"\xff\xfe")
    with pytest.raises(ScenarioError, match=rf"^{path}: not UTF-8 text \(a TOML file is "
                       r"UTF-8\): byte b'\\xff' at offset 0: invalid start byte$"):
        load_scenario(path)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_start_values_rejected(toy_fmus, tmp_path, value):
    """u_start has no min or max: nan passed the range check (issue 26, item 4)."""
    path = builder.write_scenario(tmp_path, toy_fmus,
                                  body=f"[fmus.plant.start]\nu_start = {value}\n")
    assert f"fmus.plant.start.u_start = {float(value)!r}: plant.u_start must be a finite " \
        "number" in _error(path)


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
    builder.copy_as(toy_fmus, fmu_dir, {"controller": "FwmavSampledLQR.fmu"})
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


def _toml(tmp_path, name, text):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def _loop(toy_fmus, controller_table="controller", extra=""):
    return (f"stop_time = 1.0\nstep = 1e-3\n"
            f"[fmus.plant]\npath = '{toy_fmus['plant'].as_posix()}'\n"
            f"[fmus.{controller_table}]\npath = '{toy_fmus['controller'].as_posix()}'\n{extra}"
            f"[fmus.reference]\npath = '{toy_fmus['reference'].as_posix()}'\n")


def test_misspelled_role_is_an_error_not_an_extra_fmu(toy_fmus, tmp_path):
    """[fmus.controler] used to fly open loop, silently, as an unchecked extra FMU."""
    path = _toml(tmp_path, "typo", _loop(toy_fmus, "controler"))
    msg = str(pytest.raises(ScenarioError, load_scenario, path).value)
    assert msg.startswith("typo.toml: [fmus.controler]: unknown role 'controler' (did you "
                          "mean 'controller'?)")
    assert "role = 'extra'" in msg


def test_extra_role_declared(toy_fmus, tmp_path):
    extra = "role = 'extra'\n"
    sc = load_scenario(_toml(tmp_path, "extra", _loop(toy_fmus) + (
        f"[fmus.second_controller]\nrole = 'extra'\n"
        f"path = '{toy_fmus['bad_controller'].as_posix()}'\n")))
    assert set(sc.fmus) == {"plant", "controller", "reference", "second_controller"}
    prepare(sc)      # the extra FMU is not contract-checked (it lacks q_mean)
    bad = _toml(tmp_path, "bad_value", _loop(toy_fmus, "spare", extra.replace("extra", "xtra")))
    assert "spare.role = 'xtra': the only allowed value is 'extra'" in \
        str(pytest.raises(ScenarioError, load_scenario, bad).value)
    on_contract = _toml(tmp_path, "on_contract", _loop(toy_fmus, extra=extra))
    assert "fmus.controller.role = 'extra': 'controller' is a contract role" in \
        str(pytest.raises(ScenarioError, load_scenario, on_contract).value)


def test_closed_loop_without_controller_is_an_error(toy_fmus, tmp_path):
    path = builder.write_scenario(tmp_path, toy_fmus, roles=("plant", "reference"))
    msg = str(pytest.raises(ScenarioError, load_scenario, path).value)
    assert "toy.toml: the scenario has [fmus.plant] and [fmus.reference] but no " \
           "[fmus.controller]" in msg
    # deliberate: without the closed loop's connections, or without a reference
    load_scenario(builder.write_scenario(tmp_path, toy_fmus, roles=("plant", "reference"),
                                         header="default_connections = false"))
    load_scenario(builder.write_scenario(tmp_path, toy_fmus, roles=("plant",)))


def test_fmu_dir_takes_several_folders(toy_fmus, tmp_path):
    mine = builder.copy_as(toy_fmus, tmp_path / "mine", {"controller": "MyController.fmu"})
    shipped = builder.copy_as(toy_fmus, tmp_path / "shipped", {
        "plant": "FwmavPlant.fmu", "controller": "FwmavController.fmu",
        "reference": "SpeedReference.fmu"})
    text = ("stop_time = 1.0\nstep = 1e-3\n[fmus.plant]\npath = 'x/FwmavPlant.fmu'\n"
            "[fmus.controller]\npath = 'build/MyController.fmu'\n"
            "[fmus.reference]\npath = 'SpeedReference.fmu'\n")
    path = _toml(tmp_path, "two_dirs", text)
    sc = load_scenario(path, fmu_dir=[mine, shipped])
    assert sc.fmus["controller"].path == mine / "MyController.fmu"
    assert sc.fmus["plant"].path == shipped / "FwmavPlant.fmu"
    msg = str(pytest.raises(ScenarioError, load_scenario, path, fmu_dir=[shipped]).value)
    assert "fmus.controller.path = 'build/MyController.fmu': FMU file not found" in msg
    assert str(shipped / "MyController.fmu") in msg
