"""The plant parameters' ranges (docs/interface.md, "Parameter ranges"): one table,
``interface.PLANT_RANGES``; the modelDescription, the docs and both refusals derive from it."""

import re
from pathlib import Path

import pytest
from fmpy import read_model_description

from fwmav_fmu.params import load_vehicle
from fwmav_fmu.slaves import interface

ROOT = Path(__file__).resolve().parents[1]
PLANT_FMU = ROOT / "fmus" / "FwmavPlant.fmu"
built = pytest.mark.skipif(not PLANT_FMU.is_file(), reason="fmus/ not built (run build.py)")


def test_every_plant_parameter_has_a_range_and_a_reason():
    parameters = [n for n, c, *_ in interface.PLANT if c == "parameter"]
    parameters.append(interface.PLANT_STEPS_PER_BEAT[0])
    table = {name: rest for name, *rest in interface.PLANT_RANGES}
    assert sorted(table) == sorted(parameters)
    for name, (low, high, scale, reason) in table.items():
        assert low < high and scale in (None, "vehicle") and len(reason) >= 10, name


def test_the_vehicle_defaults_lie_inside_their_ranges():
    vehicle = load_vehicle()
    for name in interface.PLANT_VEHICLE:
        value = getattr(vehicle, name)
        low, high = interface.parameter_range(name, value)
        assert low <= value <= high, name


def _doc_rows():
    text = (ROOT / "docs" / "interface.md").read_text()
    section = text.split("### Parameter ranges", 1)[1].split("\n\n|", 1)[1]
    rows = {}
    for line in ("|" + section).splitlines()[2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def test_the_docs_table_is_the_code_table():
    rows = _doc_rows()
    units = {n: u for n, _, u, _ in interface.PLANT} | {"steps_per_beat": "1"}
    assert list(rows) == [entry[0] for entry in interface.PLANT_RANGES]
    for name, low, high, scale, reason in interface.PLANT_RANGES:
        shown = f"{low:g} .. {high:g} x the vehicle file's value" if scale else \
            f"{low!r} .. {high!r}"
        assert rows[name] == [shown, units[name], reason], name


@built
def test_the_model_description_carries_the_ranges():
    vehicle = load_vehicle()
    variables = {v.name: v for v in read_model_description(str(PLANT_FMU)).modelVariables}
    for name, *_ in interface.PLANT_RANGES:
        nominal = getattr(vehicle, name, None)
        low, high = interface.parameter_range(name, nominal)
        assert (float(variables[name].min), float(variables[name].max)) == (low, high), name


@built
def test_the_fmu_itself_refuses_a_value_outside():
    from fmu_harness import FmuCallError, errors, open_fmu
    plant = open_fmu(PLANT_FMU, "plant")
    try:
        with pytest.raises(FmuCallError, match="fmi2SetReal"):
            plant.set("mass", 1e3)
        log = "\n".join(errors(plant))
    finally:
        plant.close()
    assert re.search(r"mass = 1000 is outside its range \[0\.00041\d*, 0\.00659\d*\]", log), log
    assert "vehicle.toml" not in log
