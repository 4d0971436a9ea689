"""examples/my_controller: build it with the package helper, check it, fly speed_profile
with it, as examples/my_controller/README.md tells a user to (skipped without fmus/)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fwmav_cosim.cli import main
from fwmav_cosim.contract import check_fmu

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "my_controller"
FMU_DIR = ROOT / "fmus"
SCHEDULE = FMU_DIR / "design" / "gain_schedule.json"
pytestmark = pytest.mark.skipif(
    not (FMU_DIR / "FwmavPlant.fmu").is_file() or not SCHEDULE.is_file(),
    reason="fmus/ not built (run build.py first)")


def package(script, dest):
    """`python -m fwmav_cosim package-controller` in a subprocess (the build runs the script)."""
    done = subprocess.run([sys.executable, "-m", "fwmav_cosim", "package-controller",
                           str(script), "--project-file", str(SCHEDULE), "--dest", str(dest)],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    dest = tmp_path_factory.mktemp("my_controller_build")
    out = package(EXAMPLE / "MyController.py", dest)
    assert "honours the 'controller' contract" in out
    return dest / "MyController.fmu"


def test_example_honours_the_contract_with_units(built, capsys):
    assert check_fmu(built, "controller") == []          # no warning either: units, chi_ref
    assert main(["check-fmu", str(built), "--role", "controller"]) == 0
    assert "honours the 'controller' contract" in capsys.readouterr().out


def _fly(scenario, fmu_dirs, out):
    argv = ["run", str(scenario), "--out", str(out), "--no-plots", "--quiet"]
    for d in fmu_dirs:
        argv += ["--fmu-dir", str(d)]
    assert main(argv) == 0
    name = scenario.stem
    return json.loads((out / name / "summary.json").read_text())


def test_example_flies_speed_profile_and_tracks(built, tmp_path):
    """The reference ramps 0 -> 1 m/s -> 0: tracking means errors far below the ramp's
    1 m/s and the contract's chi_ref followed within a few degrees."""
    summary = _fly(EXAMPLE / "my_speed_profile.toml", [built.parent, FMU_DIR], tmp_path)
    assert summary["status"] == "completed", summary["message"]
    m = summary["metrics"]
    assert m["source"].startswith("plant")                 # the plant's own wingbeat means
    assert m["max_abs_vx_error"] < 0.15                    # m/s, against a 1 m/s ramp
    assert m["max_abs_vz"] < 0.1                           # m/s
    assert m["max_abs_chi_error_deg"] < 3.0                # deg
    assert summary["fmus"]["controller"]["path"] == str(built)


def test_without_pitch_feedback_it_diverges(built, tmp_path):
    """docs/interface.md: a law on vx and vz alone (no chi, no q) diverges: the open loop's
    unstable pitch pair. The same template with K_CHI = K_Q = KI_CHI = 0."""
    text = (EXAMPLE / "MyController.py").read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("K_CHI, K_Q, KI_CHI ="))
    script = tmp_path / "NoPitchController.py"
    script.write_text(text.replace(line, "K_CHI, K_Q, KI_CHI = 0.0, 0.0, 0.0")
                      .replace("class MyController(", "class NoPitchController("))
    package(script, tmp_path)
    scenario = tmp_path / "no_pitch.toml"
    scenario.write_text((EXAMPLE / "my_speed_profile.toml").read_text()
                        .replace("build/MyController.fmu", "NoPitchController.fmu")
                        .replace('name = "my_speed_profile"', 'name = "no_pitch"'))
    summary = _fly(scenario, [tmp_path, FMU_DIR], tmp_path / "out")
    assert summary["status"] == "diverged"
