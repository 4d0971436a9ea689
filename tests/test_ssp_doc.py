"""docs/ssp.md: its libcosimpy example, extracted from the doc and run as written on the
exported speed_profile SSP, reads back what the orchestrator computes with the same
(Jacobi, fixed 1 ms) algorithm. Skipped without fmus/."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fwmav_cosim.cli import main
from fwmav_cosim.master import run_scenario
from fwmav_cosim.scenario import load_scenario, with_overrides

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "ssp.md"
FMU_DIR = ROOT / "fmus"
pytestmark = pytest.mark.skipif(not (FMU_DIR / "FwmavPlant.fmu").is_file(),
                                reason="fmus/ not built (run build.py first)")


def doc_example():
    text = DOC.read_text()
    match = re.search(r"<!-- ssp-example[^>]*-->\s*```python\n(.*?)```", text, re.S)
    assert match, "docs/ssp.md lost its marked libcosimpy example"
    return match.group(1)


def test_example_is_short():
    assert len(doc_example().strip().splitlines()) <= 16


def test_ssp_doc_example_runs_and_matches_jacobi(tmp_path):
    pytest.importorskip("libcosimpy")
    ssp = tmp_path / "speed_profile.ssp"
    assert main(["export-ssp", "speed_profile", str(ssp), "--fmu-dir", str(FMU_DIR)]) == 0
    script = tmp_path / "run_ssp.py"
    script.write_text(doc_example())
    done = subprocess.run([sys.executable, str(script), str(ssp)], capture_output=True,
                          text=True, cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = re.findall(r"t = +(\d+) s  vx_mean = ([-+]\d+\.\d+) m/s", done.stdout)
    assert [int(t) for t, _ in rows] == list(range(1, 19)), done.stdout
    printed = np.array([float(v) for _, v in rows])
    ours = run_scenario(with_overrides(load_scenario("speed_profile", fmu_dir=FMU_DIR),
                                       algorithm="jacobi", stepping="fixed", step=1e-3))
    t, vx = ours.time, ours.column("plant.vx_mean")
    at_seconds = np.array([vx[np.argmin(np.abs(t - s))] for s in range(1, 19)])
    # printed with 4 decimals: agreement to the printed precision
    assert np.max(np.abs(printed - at_seconds)) <= 5e-5 + 1e-9
    # and what the doc says it shows: 0 for 2 s, about 1 m/s from 6 to 10 s, 0 again at 18 s
    assert abs(printed[1]) < 0.01 and np.all(np.abs(printed[5:10] - 1.0) < 0.05)
    assert abs(printed[-1]) < 0.02


FMPY_PROBE = """
import sys
import fmpy.ssp.simulation as ssp
step = ssp.do_step
def do_step(component, time, step_size):
    inputs = {c.name: c.value for c in component.connectors if c.kind == "input"}
    print("doStep", component.name, inputs, flush=True)
    return step(component, time, step_size)
ssp.do_step = do_step
try:
    ssp.simulate_ssp(sys.argv[1], stop_time=0.01, step_size=1e-3)
    print("simulate_ssp completed", flush=True)
except Exception as exc:
    print("simulate_ssp failed:", exc, flush=True)
"""


def test_fmpy_simulate_ssp_fails_as_the_doc_says(tmp_path):
    """docs/ssp.md: fmpy's simulate_ssp starts every connector at 0, so the plant's first
    doStep gets f = 0 and is refused. If fmpy changes, this says the doc must too."""
    pytest.importorskip("fmpy.ssp.simulation")
    ssp = tmp_path / "speed_profile.ssp"
    assert main(["export-ssp", "speed_profile", str(ssp), "--fmu-dir", str(FMU_DIR)]) == 0
    probe = tmp_path / "probe.py"
    probe.write_text(FMPY_PROBE)
    done = subprocess.run([sys.executable, str(probe), str(ssp)], capture_output=True,
                          text=True, cwd=tmp_path, timeout=300)
    first = next(ln for ln in done.stdout.splitlines() if ln.startswith("doStep"))
    assert first == "doStep plant {'f': 0.0, 'phi0': 0.0, 'alpha0': 0.0}", done.stdout
    assert "simulate_ssp failed: fmi2DoStep failed with status 3 (error)" in done.stdout
    assert "f = 0.0 Hz: the stroke frequency must be finite and > 0" in done.stdout
