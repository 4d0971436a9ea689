"""fwmav-cosim evaluate (issue 24): the actuation path is exact (gain at the plant input,
the delay cut into the plant's steps), the margins measured by flight through the real FMUs
equal the design stage's Floquet margins, and any controller gets an evaluation, also one
that diverges, fails in a step or has no units (exit codes documented in docs/evaluate.md)."""
import dataclasses
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fwmav_cosim.cli import main
from fwmav_cosim.evaluate import Controller, _margin_scenarios, _trim_at
from fwmav_cosim.exchange import Actuation
from fwmav_cosim.margins import margins_at, margin_actuation
from fwmav_cosim.master import prepare, run_scenario
from fwmav_cosim.scenario import load_scenario, with_overrides

ROOT = Path(__file__).resolve().parent.parent
FMUS = ROOT / "fmus"
DESIGN = FMUS / "design"
EXAMPLE = ROOT / "examples" / "my_controller"
pytestmark = pytest.mark.skipif(not (DESIGN / "sampled_lqr_schedule.json").is_file()
                                or not (FMUS / "FwmavSampledLQR.fmu").is_file(),
                                reason="fmus/ not built (run build.py first)")


def _with_plant_inputs(scenario):
    outputs = ["plant.f", "plant.phi0", "plant.alpha0", "plant.psi", "controller.f",
               "controller.phi0", "controller.alpha0"]
    return dataclasses.replace(scenario, outputs=outputs)


def test_unit_actuation_is_the_plain_run():
    sc = load_scenario("speed_profile")
    np.testing.assert_array_equal(run_scenario(sc).data,
                                  run_scenario(sc, actuation=Actuation(1.0, 0.0)).data)


def test_gain_acts_at_the_plant_input_about_u0():
    sc = _with_plant_inputs(with_overrides(load_scenario("speed_profile"), stop_time=2.0))
    u0 = dict(f=24.0, phi0=0.01, alpha0=1.5)
    r = run_scenario(sc, actuation=Actuation(1.3, 0.0, u0))
    for var in ("f", "phi0", "alpha0"):
        np.testing.assert_allclose(r.column(f"plant.{var}"),
                                   u0[var] + 1.3 * (r.column(f"controller.{var}") - u0[var]),
                                   rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="needs the steady command u0 of plant.f"):
        run_scenario(sc, actuation=Actuation(1.3, 0.0, {}))


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_a_delayed_command_reaches_the_plant_exactly_d_later(fmi_version):
    """Recorded every 1 ms within the event steps: the plant's f at each row is the command
    the controller issued last at least d before (issued at the start of the event step
    whose end first shows it), u0 before the first arrives."""
    d = 0.0073
    sc = with_overrides(load_scenario("speed_profile"), stop_time=1.0, record_step=1e-3,
                        fmi_version=fmi_version)
    sc = _with_plant_inputs(sc)
    u0 = dict(f=24.0, phi0=0.0, alpha0=1.57)
    r = run_scenario(sc, actuation=Actuation(1.0, d, u0))
    assert r.status == "completed"
    t, issued = r.time, r.column("controller.f")
    events = np.flatnonzero(r.events)
    # the command of each event step is issued at its start (FMI 2.0: the controller steps
    # first; FMI 3.0: it acts in Event Mode there) and first shown at its end
    commands = []
    for k in range(1, len(events)):
        value = issued[events[k]]
        if not commands or commands[-1][1] != value:
            commands.append((t[events[k - 1]], value))
    assert len(commands) > 20
    for row in range(len(t)):
        arrived = [c for s, c in commands if s + d <= t[row] + 1e-9]
        want = arrived[-1] if arrived else u0["f"]
        assert r.column("plant.f")[row] == pytest.approx(want, abs=1e-12), (row, t[row])


def _margins(controller, speed, which=("gain", "gain_lower", "delay")):
    points = json.loads((DESIGN / "gain_schedule.json").read_text())["points"]
    sc, period = _margin_scenarios(Controller("c", controller), [speed], None, "auto", 2,
                                   {speed: _trim_at(points, speed)})[speed]
    prepared = prepare(sc)

    def fly(gain, delay, u0):
        return run_scenario(sc, prepared=prepared, actuation=None if u0 is None
                            else margin_actuation(gain, delay, u0))
    return margins_at(speed, fly, period, which=which)


def _design(name, speed):
    points = json.loads((DESIGN / name).read_text())["points"]
    return next(p for p in points if p["speed"] == speed)["sampled_data"]


def test_paper_controller_margins_by_flight_equal_the_floquet_margins():
    """The simulation checks the linearisation and the reverse: 3 % on the gain margins, 5 %
    on the delay margin asked; they agree to 0.05 % (docs/evaluate.md)."""
    got = _margins(load_scenario("speed_profile").fmus["controller"].path, 0.0)
    want = _design("gain_schedule.json", 0.0)
    assert got.radius == pytest.approx(want["spectral_radius"], abs=1e-5)
    assert got.gain_margin == pytest.approx(want["gain_margin"], rel=0.03)
    assert got.gain_margin_lower == pytest.approx(want["gain_margin_lower"], rel=0.03)
    assert got.delay_margin_s == pytest.approx(want["delay_margin_s"], rel=0.05)
    for key in ("gain_margin", "gain_margin_lower", "delay_margin_s"):
        assert getattr(got, key) == pytest.approx(want[key], rel=5e-4), key
        assert 0 < got.resolution[key] <= 0.002 * getattr(got, key)


def test_sampled_lqr_delay_margin_of_a_millisecond_is_resolved():
    got = _margins(load_scenario("sampled_lqr").fmus["controller"].path, 0.0, which=("delay",))
    want = _design("sampled_lqr_schedule.json", 0.0)["delay_margin_s"]
    assert 1.0e-3 < want < 1.2e-3
    assert got.delay_margin_s == pytest.approx(want, rel=0.05)
    assert got.resolution["delay_margin_s"] < 0.01 * want


# ---------------------------------------------------------------- evaluations, CLI
def _package(script, dest):
    done = subprocess.run([sys.executable, "-m", "fwmav_cosim", "package-controller",
                           str(script), "--project-file", str(DESIGN / "gain_schedule.json"),
                           "--dest", str(dest)], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    return dest / f"{Path(script).stem}.fmu"


def _variant(tmp, name, replace):
    text = (EXAMPLE / "MyController.py").read_text().replace("class MyController(",
                                                              f"class {name}(")
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    script = tmp / f"{name}.py"
    script.write_text(text)
    return _package(script, tmp)


@pytest.fixture(scope="module")
def controllers(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evaluate_controllers")
    text = (EXAMPLE / "MyController.py").read_text()
    pitch = next(ln for ln in text.splitlines() if ln.startswith("K_CHI, K_Q, KI_CHI ="))
    step = next(ln for ln in text.splitlines() if ln.strip().startswith("def do_step("))
    indent = step[:len(step) - len(step.lstrip())] + "    "
    out = dict(
        good=_package(EXAMPLE / "MyController.py", tmp),
        diverging=_variant(tmp, "NoPitchController", [(pitch, "K_CHI, K_Q, KI_CHI = 0, 0, 0")]),
        failing=_variant(tmp, "FailingController", [(step, step + "\n" + indent +
                         "if current_time > 0.5:\n" + indent +
                         "    raise RuntimeError('the law broke at 0.5 s')")]))
    # and one without units: the good FMU with its modelDescription's units taken out
    bare = tmp / "NoUnits" / "MyController.fmu"
    bare.parent.mkdir()
    with zipfile.ZipFile(out["good"]) as src, zipfile.ZipFile(bare, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                import re
                data = re.sub(rb' unit="[^"]*"', b"", data)
                data = re.sub(rb"<UnitDefinitions>.*?</UnitDefinitions>", b"", data, flags=re.S)
            dst.writestr(item, data)
    out["no_units"] = bare
    return out


def _evaluate(capsys, fmu, out, *extra):
    code = main(["evaluate", str(fmu), "--quick", "--alone", "--quiet", "--workers", "2",
                 "--out", str(out), *extra])
    captured = capsys.readouterr()
    folder = out / f"{Path(fmu).stem}_evaluation"
    return code, json.loads((folder / "evaluation.json").read_text()), captured, folder


def test_a_working_controller_gets_its_evaluation(controllers, tmp_path, capsys):
    code, ev, captured, folder = _evaluate(capsys, controllers["good"], tmp_path)
    assert code == 0, captured.err
    entry = ev["controllers"]["MyController"]
    assert entry["tests"]["speed_profile"]["status"] == "completed"
    assert entry["tests"]["speed_profile"]["metrics"]["max_abs_vx_error"] < 0.15
    assert entry["montecarlo"]["counts"]["completed"] == 16
    (m,) = entry["margins"]
    assert m["speed"] == 0.0 and 1 < m["gain_margin"] < 64 and 0 < m["gain_margin_lower"] < 1
    assert 0 < m["delay_margin_s"] < 0.05 and m["resolution"]["gain_margin"] > 0
    for name in ("report.md", "tracking.png", "gusts.png", "montecarlo.png", "margins.png"):
        assert (folder / name).is_file(), name
    report = (folder / "report.md").read_text()
    assert "STAND-IN" in report and "gain margin (upper)" in report and "Nothing" in report


def test_a_diverging_controller_is_an_answer(controllers, tmp_path, capsys):
    code, ev, captured, _ = _evaluate(capsys, controllers["diverging"], tmp_path)
    assert code == 1 and "Traceback" not in captured.err
    entry = ev["controllers"]["NoPitchController"]
    test = entry["tests"]["speed_profile"]
    assert test["status"] == "diverged" and "exceeds bounds" in test["message"]
    (m,) = entry["margins"]
    assert m["gain_margin"] is None and "unstable as flown" in " ".join(m["notes"])
    assert "speed_profile: diverged" in captured.err


def test_a_controller_failing_in_its_step_is_named(controllers, tmp_path, capsys):
    code, ev, captured, folder = _evaluate(capsys, controllers["failing"], tmp_path)
    assert code == 1 and "Traceback" not in captured.err
    test = ev["controllers"]["FailingController"]["tests"]["speed_profile"]
    assert test["status"] == "failed" and test["failed_fmu"]["role"] == "controller"
    assert 0.5 < test["failed_fmu"]["time"] < 0.6
    assert "the law broke at 0.5 s" in test["failed_fmu"]["detail"]
    assert "failed" in (folder / "report.md").read_text()


def test_a_controller_without_units_is_refused_by_the_contract(controllers, tmp_path, capsys):
    code, ev, captured, _ = _evaluate(capsys, controllers["no_units"], tmp_path)
    assert code == 1
    entry = ev["controllers"]["MyController"]
    assert "unit" in entry["contract"] and entry["tests"] == {}
    assert "contract:" in captured.err


@pytest.mark.parametrize("argv, message", [
    (["nope.fmu"], "no such FMU file"),
    (["README.md"], "not an FMU that can be read"),
    (["fmus/FwmavController.fmu", "--against", "nope.fmu"], "nope.fmu: no such FMU file"),
    (["fmus/FwmavController.fmu", "--resolution", "0.7"], "--resolution 0.7"),
    (["fmus/FwmavController.fmu", "--alone", "--against", "fmus/FwmavController.fmu"],
     "exclude each other"),
])
def test_bad_options_are_exit_2(argv, message, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(ROOT)
    assert main(["evaluate", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
