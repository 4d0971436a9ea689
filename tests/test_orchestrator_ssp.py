"""SSP export: the archive runs in libcosim (libcosimpy) and matches the Jacobi master; it
carries OMSimulator's annotation and no String the OMSimulator importer refuses; it is valid
against the SSP 1.0 schema."""

import os
import re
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
from fwmav_cosim.ssp import (OMS_ANNOTATION_TYPE, OMS_NS, OSP_NS, SSC_NS, SSD_NS, SSV_NS,
                             export_ssp, system_structure)

libcosimpy = pytest.importorskip("libcosimpy")

builder = load_fixture_builder()
toy_fmus = builder.toy_fmus

PROFILE = "0:0, 0.2:0, 0.8:0.6, 1:0.6"
TOY_DEFAULT_PROFILE = "0:0"       # the toy reference's own start value of profile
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


def _ssd(scenario):
    return system_structure(scenario)


def test_omsimulator_annotation(scenario):
    """OMSimulator's system annotation: type org.openmodelica, oms:SimulationInformation /
    oms:FixedStepMaster (solver oms-ma) at the scenario's step, with the literal prefixes its
    (namespace-unaware) reader matches; the OSP annotation for libcosim kept beside it."""
    raw = _ssd(scenario)
    root = ET.fromstring(raw)
    d, c, o = f"{{{SSD_NS}}}", f"{{{SSC_NS}}}", f"{{{OMS_NS}}}"
    system = root.find(d + "System")
    # schema order: the system's Annotations come last, after the Connections
    assert [e.tag for e in system][-2:] == [d + "Connections", d + "Annotations"]
    annotations = system.find(d + "Annotations").findall(c + "Annotation")
    # OMSimulator reads only the first ssc:Annotation of the system: it must be its own
    assert [a.get("type") for a in annotations] == [OMS_ANNOTATION_TYPE] == ["org.openmodelica"]
    master = annotations[0].find(f"{o}Annotations/{o}SimulationInformation/{o}FixedStepMaster")
    assert master is not None
    assert master.get("description") == "oms-ma"
    assert float(master.get("stepSize")) == scenario.step == STEP
    # oms.xsd types stepSize and relativeTolerance as xs:decimal (no exponent)
    assert re.fullmatch(r"\d+\.\d+", master.get("stepSize")), master.get("stepSize")
    assert re.fullmatch(r"\d+\.\d+", master.get("relativeTolerance"))
    assert OMS_NS == ("https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/"
                      "schema/oms.xsd")
    for literal in (b'<ssc:Annotation type="org.openmodelica">', b"<oms:Annotations>",
                    b"<oms:SimulationInformation>", b"<oms:FixedStepMaster "):
        assert literal in raw, literal
    # the default experiment: start and stop, and libcosim's OSP annotation at the same step
    exp = root.find(d + "DefaultExperiment")
    assert float(exp.get("startTime")) == scenario.start_time == 0.0
    assert float(exp.get("stopTime")) == scenario.stop_time == STOP
    osp = exp.find(f"{d}Annotations/{c}Annotation[@type='com.opensimulationplatform']")
    algorithm = osp.find(f"{{{OSP_NS}}}Algorithm/{{{OSP_NS}}}FixedStepAlgorithm")
    assert float(algorithm.get("baseStepSize")) == STEP


def test_omsimulator_step_is_a_decimal_literal(scenario):
    """A step Python writes with an exponent (2.5e-05) is written as the decimal 0.000025."""
    small = with_overrides(scenario, step=2.5e-5)
    o = f"{{{OMS_NS}}}"
    master = ET.fromstring(_ssd(small)).find(f".//{o}FixedStepMaster")
    assert master.get("stepSize") == "0.000025"
    assert float(master.get("stepSize")) == small.step


def test_string_parameter_encoding(scenario, toy_fmus, tmp_path):
    """The String profile: no ssc:String connector (OMSimulator's importer refuses one), its
    ssv:String value bound when it differs from the FMU's own start value, and not bound when
    it equals it (OMSimulator cannot import an ssv:String; the FMU starts from it anyway)."""
    d, c, v = f"{{{SSD_NS}}}", f"{{{SSC_NS}}}", f"{{{SSV_NS}}}"
    root = ET.fromstring(_ssd(scenario))
    assert not list(root.iter(c + "String"))
    comps = {x.get("name"): x for x in root.iter(d + "Component")}
    names = [x.get("name") for x in comps["reference"].iter(d + "Connector")]
    assert names == ["vx_ref"]
    bound = comps["reference"].findall(f".//{v}Parameter")
    assert [(p.get("name"), p.find(v + "String").get("value")) for p in bound] == [
        ("profile", PROFILE)]
    # the non-String parameters keep their connectors
    plant = [x.get("name") for x in comps["plant"].iter(d + "Connector")]
    assert "u_start" in plant

    default = load_scenario(builder.write_scenario(tmp_path / "d", toy_fmus, name="ssp_default",
                                                   stop_time=STOP, step=STEP,
                                                   profile=TOY_DEFAULT_PROFILE))
    root = ET.fromstring(_ssd(default))
    assert not list(root.iter(v + "String"))
    reference = next(x for x in root.iter(d + "Component") if x.get("name") == "reference")
    assert reference.find(d + "ParameterBindings") is None   # profile was its only parameter
    assert reference.find(d + "Connectors") is not None


def _ssp_schema():
    etree = pytest.importorskip("lxml.etree")
    import fmpy
    xsd = Path(fmpy.__file__).parent / "ssp" / "schema" / "SystemStructureDescription.xsd"
    if not xsd.is_file():
        pytest.skip(f"fmpy {fmpy.__version__} ships no SSP schema ({xsd})")
    return etree, etree.XMLSchema(etree.parse(str(xsd)))


def test_ssd_is_valid_against_the_ssp_schema(scenario, toy_fmus, tmp_path):
    """SystemStructure.ssd (both String cases) against the SSP 1.0 schema fmpy ships; a copy
    with the system's Annotations moved before its Elements is refused (the check bites)."""
    etree, schema = _ssp_schema()
    default = load_scenario(builder.write_scenario(tmp_path / "d", toy_fmus, name="ssp_default",
                                                   stop_time=STOP, step=STEP,
                                                   profile=TOY_DEFAULT_PROFILE))
    for sc in (scenario, default):
        doc = etree.fromstring(_ssd(sc))
        assert schema.validate(doc), schema.error_log
    doc = etree.fromstring(_ssd(scenario))
    system = doc.find(f"{{{SSD_NS}}}System")
    annotations = system.find(f"{{{SSD_NS}}}Annotations")
    system.remove(annotations)
    system.insert(0, annotations)
    assert not schema.validate(doc)


def test_real_ssd_is_valid_against_the_ssp_schema():
    """The shipped speed_profile, FMI 2.0 and 3.0 builds (skipped without fmus/)."""
    etree, schema = _ssp_schema()
    root = Path(__file__).resolve().parent.parent
    fmu_dir = Path(os.environ.get("FWMAV_TEST_FMU_DIR", root / "fmus"))
    if not (fmu_dir / "FwmavPlant.fmu").is_file():
        pytest.skip(f"fmus not built in {fmu_dir}")
    for version in (2, 3):
        if version == 3 and not (fmu_dir / "fmi3" / "FwmavPlant.fmu").is_file():
            continue
        sc = with_overrides(load_scenario("speed_profile", fmu_dir=fmu_dir),
                            stepping="fixed", step=1e-3, fmi_version=version)
        raw = _ssd(sc)
        assert schema.validate(etree.fromstring(raw)), (version, schema.error_log)
        assert b"ssv:String" not in raw     # the profile is the FMU's own default
        assert b'stepSize="0.001"' in raw
