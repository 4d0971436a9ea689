"""The contract exists three times: docs/interface.md (for people), fwmav_fmu/slaves/interface.py
(the FMU side: ports and units the slaves register and the packaging writes) and
fwmav_cosim/contract.py (the master's checker, which imports nothing from fwmav_fmu).
They must say the same thing."""
from pathlib import Path

import pytest

from fwmav_fmu.slaves import interface
from fwmav_cosim.contract import CONTRACT

DOC = Path(__file__).resolve().parent.parent / "docs" / "interface.md"
SECTIONS = {"plant": "## Plant", "controller": "## Controller", "reference": "## Reference"}
TABLES = {"plant": interface.PLANT, "controller": interface.CONTROLLER,
          "reference": interface.REFERENCE + [interface.REFERENCE_PROFILE]}


def documented(role):
    """{name: (causality, unit or None for 'as above', required)} from the role's table."""
    text = DOC.read_text()
    start = text.index(SECTIONS[role])
    end = text.find("\n## ", start + 1)
    rows = {}
    for line in text[start:end if end > 0 else None].splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 5 or cells[0] in ("name", "---") or set(cells[0]) <= {"-"}:
            continue
        names = [n.strip() for n in cells[0].split(",")]
        causality = cells[1].split()[0]
        units = [u.strip() for u in cells[2].split(",")]
        if cells[2] in ("as above",):
            units = [None] * len(names)
        elif cells[2] == "-":
            units = [""] * len(names)
        elif len(units) == 1:
            units = units * len(names)
        assert len(units) == len(names), line
        required = cells[3].startswith("yes")
        for name, unit in zip(names, units):
            rows[name] = (causality, unit, required)
    return rows


@pytest.mark.parametrize("role", sorted(SECTIONS))
def test_the_checker_the_fmu_tables_and_the_document_agree(role):
    doc = documented(role)
    fmu_side = {n: (c, u or "") for n, c, u, _ in TABLES[role]}
    for port in CONTRACT[role]:
        assert port.name in doc, f"{role}.{port.name} is checked but not documented"
        assert port.name in fmu_side, f"{role}.{port.name} is checked but no FMU registers it"
        causality, unit, required = doc[port.name]
        assert causality == port.causality == fmu_side[port.name][0], (role, port.name)
        assert fmu_side[port.name][1] == port.unit, (role, port.name)
        if unit is not None:
            assert unit == (port.unit or ""), (role, port.name, unit, port.unit)
        assert required == port.required, (role, port.name)
    # and nothing documented is left out of the checker
    assert set(doc) <= {p.name for p in CONTRACT[role]}, set(doc) - {p.name for p in CONTRACT[role]}


def test_the_derived_name_lists_follow_the_tables():
    assert interface.PLANT_INPUTS == ("f", "phi0", "alpha0", "wind_x", "wind_z")
    assert interface.PLANT_START == tuple(f"{n}_start" for n in ("u", "w", "q", "chi", "x", "z", "psi"))
    assert interface.CONTROLLER_MEANS == tuple(f"{n}_mean" for n in ("u", "w", "q", "chi", "vx", "vz"))
    assert "aero_scale" not in interface.PLANT_VEHICLE and "mass" in interface.PLANT_VEHICLE
