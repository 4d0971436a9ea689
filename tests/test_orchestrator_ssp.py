"""SSP export: the archive runs in libcosim (libcosimpy) and matches the Jacobi master."""

import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from conftest import load_fixture_builder

from fwmav_cosim.cli import main
from fwmav_cosim.master import run_scenario
from fwmav_cosim.scenario import load_scenario, with_overrides
from fwmav_cosim.ssp import SSD_NS, SSV_NS, export_ssp

libcosimpy = pytest.importorskip("libcosimpy")

builder = load_fixture_builder()
toy_fmus = builder.toy_fmus

PROFILE = "0:0, 0.2:0, 0.8:0.6, 1:0.6"
STEP = 1e-3
STOP = 1.0


@pytest.fixture()
def scenario(toy_fmus, tmp_path):
    body = "[fmus.plant.perturb]\nu_start = 0.05\n"
    return load_scenario(builder.write_scenario(tmp_path, toy_fmus, name="ssp_toy",
                                                stop_time=STOP, step=STEP, profile=PROFILE,
                                                body=body))


def test_ssd_structure(scenario, tmp_path):
    path = export_ssp(scenario, tmp_path / "toy.ssp")
    with zipfile.ZipFile(path) as zf:
        assert sorted(zf.namelist()) == ["SystemStructure.ssd", "resources/controller.fmu",
                                         "resources/plant.fmu", "resources/reference.fmu"]
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
    d, v = f"{{{SSD_NS}}}", f"{{{SSV_NS}}}"
    assert root.tag == d + "SystemStructureDescription" and root.get("version") == "1.0"
    comps = {c.get("name"): c for c in root.iter(d + "Component")}
    assert {n: c.get("source") for n, c in comps.items()} == {
        r: f"resources/{r}.fmu" for r in ("plant", "controller", "reference")}
    assert len(list(root.iter(d + "Connection"))) == len(scenario.connections) == 11
    profile = comps["reference"].find(f".//{v}Parameter[@name='profile']/{v}String")
    assert profile.get("value") == PROFILE
    u_start = comps["plant"].find(f".//{v}Parameter[@name='u_start']/{v}Real")
    assert float(u_start.get("value")) == 0.05  # toy default 0 + perturbation
    exp = root.find(d + "DefaultExperiment")
    assert float(exp.get("stopTime")) == STOP


def _run_libcosim(ssp_path, steps, step_ns):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(ssp_path), step_size=step_ns)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    index = {r: execution.slave_index_from_instance_name(r) for r in ("plant", "reference")}
    refs = {r: {x.name.decode(): x.reference for x in execution.slave_variables(i)}
            for r, i in index.items()}
    rows = []
    for _ in range(steps):
        assert execution.step()
        rows.append(observer.last_real_values(index["plant"], [refs["plant"]["vx"],
                                                               refs["plant"]["u_start"]])
                    + observer.last_real_values(index["reference"],
                                                [refs["reference"]["vx_ref"]]))
    status = execution.status()
    return np.array(rows), status.current_time


def test_libcosim_matches_jacobi(scenario, tmp_path):
    ssp_path = export_ssp(scenario, tmp_path / "toy.ssp")
    steps = round(STOP / STEP)
    cosim, end_ns = _run_libcosim(ssp_path, steps, round(STEP * 1e9))
    assert end_ns == round(STOP * 1e9)
    ours = run_scenario(with_overrides(scenario, algorithm="jacobi"))
    assert ours.n_steps == steps
    # libcosim's observer samples after each step: our communication points 1..n
    vx = ours.column("plant.vx")[1:]
    assert np.max(np.abs(vx - cosim[:, 0])) < 1e-9
    assert np.all(cosim[:, 1] == 0.05)  # the perturbed start value was applied
    # the String parameter (the reference's profile) was carried: vx_ref follows it
    np.testing.assert_allclose(cosim[:, 2], ours.column("reference.vx_ref")[1:], atol=1e-12)
    assert cosim[-1, 2] == pytest.approx(0.6)
    # and Gauss-Seidel is genuinely different (a one-step delay less), so the test has teeth
    gs = run_scenario(scenario).column("plant.vx")[1:]
    assert np.max(np.abs(gs - cosim[:, 0])) > 1e-6


def test_cli_export(scenario, tmp_path, capsys):
    out = tmp_path / "sub" / "x.ssp"
    assert main(["export-ssp", str(scenario.source), str(out)]) == 0
    assert out.is_file() and "SSP written to" in capsys.readouterr().out
