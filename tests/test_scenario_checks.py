"""Command-line overrides, the scenario checker's API and the precondition functions.

Every override goes through the checker that reads the scenario file, so nan, inf, negative
and zero values are refused with the option's name, the value and what is allowed (exit
code 2, no traceback). Nothing here opens an FMU: empty files stand in for them, since the
checks run before any FMU is loaded.
"""

import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from fwmav_cosim.cli import main
from fwmav_cosim.errors import ScenarioError
from fwmav_cosim.scenario import (PRECONDITIONS, Bounds, Checker, Connection,
                                   load_scenario, require_bounds_plant,
                                   require_controller_in_loop, require_disturbance_window,
                                   require_event_plant, require_inputs_connected_once,
                                   require_margin_below_step, require_step_in_window,
                                   require_stop_after_start, validate_against_fmus,
                                   with_overrides)

ROOT = Path(__file__).resolve().parent.parent


def _scenario_file(tmp_path, roles=("plant", "controller", "reference"), extra=""):
    for role in roles:
        (tmp_path / f"{role}.fmu").write_bytes(b"")
    tables = "".join(f"[fmus.{r}]\npath = '{r}.fmu'\n" for r in roles)
    path = tmp_path / "demo.toml"
    path.write_text(f"stop_time = 2.0\nstep = 0.01\n{extra}{tables}")
    return path


@pytest.fixture
def demo(tmp_path):
    return _scenario_file(tmp_path)


# (option, value, what the message must say after "<option> ...")
BAD_OVERRIDES = [
    ("--stop-time", "nan", "--stop-time = nan: must be finite"),
    ("--stop-time", "inf", "--stop-time = inf: must be finite"),
    ("--stop-time", "-inf", "--stop-time = -inf: must be finite"),
    ("--stop-time", "-1", "--stop-time -1.0 is before start_time 0.0: --stop-time must be > "
                          "start_time"),
    ("--stop-time", "0", "--stop-time 0.0 is before start_time 0.0"),
    ("--stop-time", "0.001", "step = 0.01: must not exceed --stop-time - start_time = 0.001"),
    ("--step", "nan", "--step = nan: must be finite"),
    ("--step", "inf", "--step = inf: must be finite"),
    ("--step", "0", "--step = 0.0: must be > 0"),
    ("--step", "-0.001", "--step = -0.001: must be > 0"),
    ("--step", "5", "--step = 5.0: must not exceed stop_time - start_time = 2.0"),
    ("--step", "1e-12", "event_margin = 1e-09: must be > 0 and < --step"),
    ("--event-margin", "0", "--event-margin = 0.0: must be > 0 and < step"),
    ("--event-margin", "-1e-9", "--event-margin = -1e-09: must be > 0 and < step"),
    ("--event-margin", "0.01", "--event-margin = 0.01: must be > 0 and < step"),
    ("--event-margin", "nan", "--event-margin = nan: must be finite"),
    ("--event-slack", "0.1", "--event-slack = 0.1: must be in [0, 0.1)"),
    ("--event-slack", "-0.01", "--event-slack = -0.01: must be in [0, 0.1)"),
    ("--event-slack", "inf", "--event-slack = inf: must be finite"),
]


@pytest.mark.parametrize("option, value, expected", BAD_OVERRIDES)
def test_run_refuses_a_bad_override(tmp_path, capsys, option, value, expected):
    # event stepping: the margin's bound by the step is a rule of event stepping only
    demo = _scenario_file(tmp_path, extra="stepping = 'events'\n")
    code = main(["run", str(demo), "--out", str(tmp_path / "out"), f"{option}={value}"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"error: demo.toml (with overrides): {expected}")
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_stop_time_nan_in_a_fresh_process_is_exit_2_without_traceback(demo, tmp_path):
    for value in ("nan", "inf"):
        run = subprocess.run([sys.executable, "-m", "fwmav_cosim", "run", str(demo),
                              "--stop-time", value, "--out", str(tmp_path)],
                             capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert run.returncode == 2, run.stderr
        assert "Traceback" not in run.stderr
        assert f"--stop-time = {value}: must be finite" in run.stderr


def test_montecarlo_and_export_overrides_use_the_same_checks(demo, tmp_path, capsys):
    assert main(["montecarlo", str(demo), "--stop-time", "nan", "--out", str(tmp_path)]) == 2
    assert "--stop-time = nan: must be finite" in capsys.readouterr().err
    for value, expected in (("inf", "--step = inf: must be finite"),
                            ("0", "--step = 0.0: must be > 0")):
        assert main(["export-ssp", str(demo), str(tmp_path / "x.ssp"), "--step", value]) == 2
        assert expected in capsys.readouterr().err


def test_a_word_is_not_a_number(demo, capsys):
    with pytest.raises(SystemExit) as info:
        main(["run", str(demo), "--stop-time", "soon"])
    assert info.value.code == 2
    assert "argument --stop-time: 'soon' is not a number" in capsys.readouterr().err


def test_with_overrides_applies_and_converts(demo):
    sc = load_scenario(demo)
    assert with_overrides(sc) == sc
    new = with_overrides(sc, step=np.float64(0.02), stop_time=1, stepping="events",
                         algorithm="jacobi", event_margin=1e-6, event_slack=0)
    assert (new.step, new.stop_time, new.stepping, new.algorithm, new.event_margin,
            new.event_slack) == (0.02, 1.0, "events", "jacobi", 1e-6, 0.0)
    assert all(type(getattr(new, k)) is float
               for k in ("step", "stop_time", "event_margin", "event_slack"))
    assert (new.fmus, new.connections, new.source) == (sc.fmus, sc.connections, sc.source)


def test_with_overrides_names_only_what_was_overridden(demo):
    sc = load_scenario(demo)
    names = {"stop_time": "--stop-time", "step": "--step"}
    with pytest.raises(ScenarioError) as info:
        with_overrides(sc, stop_time=0.005, names=names)
    # the step came from the file, so it keeps its key; the stop time is the option
    assert str(info.value) == ("demo.toml (with overrides): step = 0.01: must not exceed "
                               "--stop-time - start_time = 0.005")
    with pytest.raises(ScenarioError, match=r"^demo\.toml \(with overrides\): stop_time = "
                                            r"nan: must be finite$"):
        with_overrides(sc, stop_time=math.nan)
    with pytest.raises(ScenarioError, match="step = 'fast': must be a number"):
        with_overrides(sc, step="fast")
    with pytest.raises(ScenarioError, match="algorithm = 'newton': must be one of "
                                            "'gauss-seidel', 'jacobi'"):
        with_overrides(sc, algorithm="newton")


def test_events_override_needs_a_plant(tmp_path):
    sc = load_scenario(_scenario_file(tmp_path, roles=("reference",)))
    with pytest.raises(ScenarioError) as info:
        with_overrides(sc, stepping="events", names={"stepping": "--stepping"})
    assert str(info.value) == ("demo.toml (with overrides): --stepping = 'events' needs a "
                               "[fmus.plant] (its psi and f time the steps)")


# --- the precondition functions ---

def test_every_precondition_is_exported_and_documented():
    import fwmav_cosim.scenario as module
    for rule in PRECONDITIONS:
        assert rule.__name__ in module.__all__ and rule.__name__ in module.__doc__
        assert rule.__doc__


def test_fixed_stepping_does_not_bound_the_event_margin_by_the_step():
    """A fixed step below the (unused) margin was refused (found by a review)."""
    assert require_margin_below_step("here.toml", 1e-9, 1e-10, "fixed") is None
    with pytest.raises(ScenarioError, match="event_margin = 1e-09: must be > 0 and < step"):
        require_margin_below_step("here.toml", 1e-9, 1e-10, "events")
    with pytest.raises(ScenarioError, match="event_margin = 0.0: must be > 0"):
        require_margin_below_step("here.toml", 0.0, 1e-3, "fixed")


@pytest.mark.parametrize("call, message", [
    (lambda c: require_stop_after_start(c, 1.0, 1.0),
     "stop_time 1.0 is before start_time 1.0: stop_time must be > start_time"),
    (lambda c: require_step_in_window(c, 0.3, 1.0, 1.25),
     "step = 0.3: must not exceed stop_time - start_time = 0.25"),
    (lambda c: require_margin_below_step(c, 0.1, 0.1), "event_margin = 0.1: must be > 0 and "
                                                       "< step"),
    (lambda c: require_margin_below_step(c, 0.0, 0.1), "event_margin = 0.0: must be > 0"),
    (lambda c: require_event_plant(c, "events", ["controller"]),
     "stepping = 'events' needs a [fmus.plant] (its psi and f time the steps)"),
    (lambda c: require_event_plant(c, "events", ["plant"], plant_variables={"f", "chi"}),
     "stepping = 'events' needs 'plant.psi'"),
    (lambda c: require_event_plant(c, "events", ["plant"], plant_variables={"psi"}),
     "stepping = 'events' needs 'plant.f'"),
    (lambda c: require_controller_in_loop(c, ["plant", "reference"], True),
     "the scenario has [fmus.plant] and [fmus.reference] but no [fmus.controller]"),
    (lambda c: require_bounds_plant(c, Bounds(max_speed=5.0), ["controller"]),
     "bounds.max_speed needs a [fmus.plant] (its vx, vz)"),
    (lambda c: require_bounds_plant(c, Bounds(max_chi_error_deg=9.0), ["controller"]),
     "bounds.max_chi_error_deg needs a [fmus.plant] (its chi)"),
    (lambda c: require_inputs_connected_once(c, [Connection("a", "x", "b", "u"),
                                                 Connection("c", "y", "b", "u")]),
     "input b.u is connected twice (a.x -> b.u and c.y -> b.u)"),
    (lambda c: require_disturbance_window(c, 2.0, 1.5),
     "disturbance.end_time = 1.5: must be >= disturbance.start_time = 2.0"),
])
def test_a_broken_precondition_says_what(call, message):
    for check in ("here.toml", Checker("here.toml")):     # a label or a Checker
        with pytest.raises(ScenarioError) as info:
            call(check)
        assert str(info.value).startswith(f"here.toml: {message}")


def test_preconditions_that_hold_pass():
    c = "ok.toml"
    require_stop_after_start(c, 0.0, 1e-9)
    require_step_in_window(c, 1.0, 0.0, 1.0)
    require_margin_below_step(c, 1e-9, 1e-3)
    require_event_plant(c, "fixed", [])                     # fixed stepping needs no plant
    require_event_plant(c, "events", ["plant"])
    require_event_plant(c, "events", ["plant"], plant_variables={"psi", "f"})
    require_controller_in_loop(c, ["plant", "reference"], False)   # a deliberate open loop
    require_controller_in_loop(c, ["plant"], True)
    require_bounds_plant(c, Bounds(), [])
    require_inputs_connected_once(c, [Connection("a", "x", "b", "u"),
                                      Connection("a", "x", "b", "v")])
    require_disturbance_window(c, None, 1.0)
    require_disturbance_window(c, 1.0, 1.0)


# --- the checker's API, as another schema ([montecarlo]) would use it ---

def _fails(call, *args, **kwargs):
    with pytest.raises(ScenarioError) as info:
        call(*args, **kwargs)
    return str(info.value)


def test_checker_number():
    check = Checker("mc.toml")
    where = 'montecarlo.parameters."plant.mass"'
    assert check.number({"std": 2}, "std", where, minimum=0) == 2.0
    assert check.number({}, "std", where, default=0.5) == 0.5
    assert check.number({"std": np.float32(0.25)}, "std", where) == 0.25
    assert _fails(check.number, {"std": -1}, "std", where, minimum=0) == \
        'mc.toml: montecarlo.parameters."plant.mass".std = -1.0: must be >= 0'
    assert _fails(check.number, {"x": 0.0}, "x", positive=True) == "mc.toml: x = 0.0: must be > 0"
    assert _fails(check.number, {"x": 2.0}, "x", below=1.5) == "mc.toml: x = 2.0: must be < 1.5"
    assert _fails(check.number, {"x": 0.0}, "x", positive=True, below=1) == \
        "mc.toml: x = 0.0: must be in (0, 1)"
    assert _fails(check.number, {"x": 1}, "x", minimum=0.5, below=1) == \
        "mc.toml: x = 1.0: must be in [0.5, 1)"
    for bad, says in ((math.nan, "must be finite"), (-math.inf, "must be finite"),
                      (True, "must be a number"), ("1", "must be a number")):
        assert _fails(check.number, {"x": bad}, "x").endswith(f"x = {bad!r}: {says}")
    assert _fails(check.number, {}, "x", "t", required=True, unit="m/s") == \
        "mc.toml: missing required key 't.x' (a number, m/s)"


def test_checker_integer_choice_string_boolean_table():
    check = Checker("mc.toml")
    assert check.integer({"runs": 8}, "runs", "montecarlo", minimum=1) == 8
    assert check.integer({}, "seed", "montecarlo", default=0, minimum=0) == 0
    for bad in (0, 2.0, True, "8"):
        assert _fails(check.integer, {"runs": bad}, "runs", "montecarlo", minimum=1) == \
            f"mc.toml: montecarlo.runs = {bad!r}: must be an integer >= 1"
    assert check.choice({"dist": "normal"}, "dist", ("normal", "uniform")) == "normal"
    assert _fails(check.choice, {}, "dist", ("normal", "uniform"), where="p") == \
        "mc.toml: p.dist = None: must be one of 'normal', 'uniform'"
    assert _fails(check.string, {"s": 1}, "s") == "mc.toml: s = 1: must be a string"
    assert _fails(check.boolean, {"b": 1}, "b") == "mc.toml: b = 1: must be true or false"
    assert check.table({}, "parameters", "montecarlo", usage="...", default={}) == {}
    assert _fails(check.table, {"parameters": 3}, "parameters", "montecarlo",
                  usage='"role.variable" = { dist = ... }') == \
        'mc.toml: montecarlo.parameters must be a table: "role.variable" = { dist = ... }'
    assert _fails(check.table, {"p": 3}, "p", what="an inline table") == \
        "mc.toml: p = 3: must be an inline table"


def test_checker_keys_references_roles_names():
    check = Checker("mc.toml")
    assert _fails(check.unknown_keys, {"sed": 1}, {"seed", "runs", "parameters"},
                  "montecarlo") == (
        "mc.toml: unknown key 'montecarlo.sed' (did you mean 'seed'?); allowed keys in "
        "[montecarlo]: parameters, runs, seed")
    assert check.reference("plant.mass", "k") == ("plant", "mass")
    assert _fails(check.reference, "plant", "k") == \
        "mc.toml: k = 'plant': must be a string 'role.variable'"
    assert _fails(check.role, "plamt", ["plant", "wind"], "k", "plamt.mass") == \
        "mc.toml: k = 'plamt.mass': unknown role 'plamt' (did you mean 'plant'?); roles: " \
        "plant, wind"
    assert Checker.hint("controler", ["controller", "plant"]) == \
        " (did you mean 'controller'?)"
    named = Checker("cli", names={"stop_time": "--stop-time"})
    assert named.name("stop_time") == "--stop-time" and named.name("step") == "step"
    assert Checker.of(named) is named and Checker.of("x.toml").label == "x.toml"


def test_perturbing_a_variable_without_start_names_the_role(tmp_path):
    """The message used to print a literal '{role}' (a missing f-prefix)."""
    path = _scenario_file(tmp_path, roles=("plant",), extra="")
    path.write_text(path.read_text() + "[fmus.plant.perturb]\nk = 0.1\n")
    sc = load_scenario(path)
    k = SimpleNamespace(name="k", type="Real", causality="parameter", variability="fixed",
                        start=None)
    msg = _fails(validate_against_fmus, sc, {"plant": SimpleNamespace(modelVariables=[k])})
    assert msg == ("demo.toml: fmus.plant.perturb.k: 'plant.k' declares no start value to "
                   "perturb; use fmus.plant.start instead")
