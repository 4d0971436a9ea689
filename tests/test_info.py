"""fwmav-cosim info FMU (issue 23, item 2): what an FMU holds, from its own files."""
import json
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

from fwmav_cosim.cli import main

ROOT = Path(__file__).resolve().parent.parent
FMUS = ROOT / "fmus"
built = pytest.mark.skipif(not (FMUS / "portable" / "fmi3" / "FwmavPlant.fmu").is_file(),
                           reason="the FMUs are not built (build.py)")


def _info(capsys, *argv):
    assert main(["info", *map(str, argv)]) == 0
    return capsys.readouterr().out


@built
@pytest.mark.parametrize("folder, version, platforms", [
    ("portable", "2.0", ["linux64", "win64"]),
    ("portable/fmi3", "3.0", ["x86_64-linux", "x86_64-windows"])])
def test_a_portable_plant_needs_nothing_and_shows_every_range(capsys, folder, version, platforms):
    info = json.loads(_info(capsys, FMUS / folder / "FwmavPlant.fmu", "--json"))
    assert info["fmi_version"] == version and info["platforms"] == platforms
    assert info["needs_execution_tool"] is False and info["requirements"] == []
    assert "fwmav_data.c" in info["sources"]
    variables = {v["name"]: v for v in info["variables"]}
    assert variables["mass"]["unit"] == "kg"
    assert float(variables["mass"]["min"]) < float(variables["mass"]["start"]) \
        < float(variables["mass"]["max"])
    assert variables["f"]["causality"] == "input" and variables["X"]["causality"] == "output"
    # every variable of the modelDescription (the FMI 3.0 one has `time` too)
    with zipfile.ZipFile(FMUS / folder / "FwmavPlant.fmu") as z:
        declared = ET.fromstring(z.read("modelDescription.xml")).find("ModelVariables")
    assert list(variables) == [v.get("name") for v in declared]
    text = _info(capsys, FMUS / folder / "FwmavPlant.fmu")
    assert "needs          nothing but the C runtime" in text and "mass" in text


@built
def test_a_python_fmu_lists_the_packages_it_needs(capsys):
    info = json.loads(_info(capsys, FMUS / "FwmavController.fmu", "--json"))
    assert info["needs_execution_tool"] is True and info["platforms"] == ["linux64"]
    assert any(r.startswith("numpy") for r in info["requirements"])
    text = _info(capsys, FMUS / "FwmavController.fmu")
    assert "resources/requirements.txt" in text and "numpy" in text


@pytest.mark.parametrize("make, expected", [
    (lambda d: d / "missing.fmu", "no such file"),
    (lambda d: d, "a folder, not an .fmu file"),
    (lambda d: _text(d / "plain.fmu", "hello"), "not a zip archive"),
    (lambda d: _zip(d / "empty.fmu", {"a.txt": "x"}), "no modelDescription.xml"),
    (lambda d: _zip(d / "bad.fmu", {"modelDescription.xml": "<fmi"}), "not well-formed XML")])
def test_what_is_not_an_fmu_is_exit_2_naming_it(tmp_path, capsys, make, expected):
    path = make(tmp_path)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}") and expected in err and "Traceback" not in err


def _text(path, text):
    path.write_text(text)
    return path


def _zip(path, entries):
    with zipfile.ZipFile(path, "w") as z:
        for name, text in entries.items():
            z.writestr(name, text)
    return path
