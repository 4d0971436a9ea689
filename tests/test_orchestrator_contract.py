"""The interface-contract check (fwmav_cosim.contract) against toy FMUs."""

import sys
from pathlib import Path

import pytest
from conftest import load_fixture_builder
from fmpy import read_model_description

from fwmav_cosim.cli import main
from fwmav_cosim.contract import CONTRACT, check_fmu, contract_problems
from fwmav_cosim.errors import ContractError


builder = load_fixture_builder()
toy_fmus = builder.toy_fmus


@pytest.mark.parametrize("role", ["plant", "controller", "reference"])
def test_toy_fmus_honour_contract(toy_fmus, role):
    # they have every variable of docs/interface.md, optional chi_ref included: no finding
    assert check_fmu(toy_fmus[role], role) == []


def test_missing_optional_output_is_the_one_warning(toy_fmus):
    """chi_ref is the controller's one optional variable (docs/interface.md: "a warning if
    missing"): without it, check_fmu returns exactly that warning and does not raise."""
    md = read_model_description(str(toy_fmus["controller"]))
    md.modelVariables = [v for v in md.modelVariables if v.name != "chi_ref"]
    problems = check_fmu(toy_fmus["controller"], "controller", md)
    assert [(p.severity, p.variable, p.message) for p in problems] == [
        ("warning", "chi_ref", "missing output 'chi_ref' (Real, rad)")]


def test_missing_variable_named_exactly(toy_fmus):
    with pytest.raises(ContractError) as info:
        check_fmu(toy_fmus["bad_controller"], "controller")
    errors = [p for p in info.value.problems if p.startswith("error")]
    assert errors == ["error: missing input 'q_mean' (Real, rad/s)"]
    assert "q_mean" in str(info.value)
    # the optional-but-expected chi_ref output is a warning, listed too
    assert any("chi_ref" in p and p.startswith("warning") for p in info.value.problems)


def test_wrong_causality_reported(toy_fmus):
    md = read_model_description(str(toy_fmus["plant"]))
    problems = contract_problems(md, "controller")
    messages = [p.message for p in problems if p.severity == "error"]
    assert "'f' has causality 'input', the contract requires 'output'" in messages
    assert "'psi' has causality 'output', the contract requires 'input'" in messages
    assert any("missing input 'vx_ref'" in m for m in messages)


def test_wrong_type_and_unit(toy_fmus):
    md = read_model_description(str(toy_fmus["controller"]))
    variables = {v.name: v for v in md.modelVariables}
    variables["psi"].type = "Integer"
    variables["phi0"].unit = "deg"
    problems = contract_problems(md, "controller")
    assert [str(p) for p in problems if p.variable == "psi"] == [
        "error: 'psi' has type Integer, the contract requires Real"]
    assert [str(p) for p in problems if p.variable == "phi0"] == [
        "error: 'phi0' declares unit 'deg', the contract says 'rad' (SI units throughout, "
        "angles in rad: docs/interface.md)"]


def _without_units(md):
    for v in md.modelVariables:
        v.unit = None
        v.declaredType = None
    return md


def test_missing_unit_is_an_error_naming_the_package_helper(toy_fmus, monkeypatch):
    md = _without_units(read_model_description(str(toy_fmus["controller"])))
    problems = contract_problems(md, "controller")
    no_unit = {p.variable: p for p in problems if p.kind == "no_unit"}
    # every Real contract variable with a unit: errors for the required, a warning for chi_ref
    assert set(no_unit) == {p.name for p in CONTRACT["controller"]}
    assert no_unit["chi_ref"].severity == "warning"
    assert all(p.severity == "error" for n, p in no_unit.items() if n != "chi_ref")
    assert no_unit["f"].message == "'f' declares no unit, the contract says 'Hz'"
    with pytest.raises(ContractError) as info:
        check_fmu(toy_fmus["controller"], "controller", md)
    assert "fwmav-cosim package-controller SCRIPT.py" in str(info.value)
    assert "--role" not in str(info.value)       # the controller is the default role
    md = _without_units(read_model_description(str(toy_fmus["plant"])))
    with pytest.raises(ContractError, match="package-controller SCRIPT.py --role plant"):
        check_fmu(toy_fmus["plant"], "plant", md)


def test_misspelled_variable_gets_close_matches(toy_fmus):
    md = read_model_description(str(toy_fmus["controller"]))
    next(v for v in md.modelVariables if v.name == "chi_mean").name = "chi_maen"
    next(v for v in md.modelVariables if v.name == "vx_ref").name = "vxref"
    messages = [p.message for p in contract_problems(md, "controller") if p.severity == "error"]
    assert "missing input 'chi_mean' (Real, rad) (did you mean 'chi_maen'?)" in messages
    assert "missing input 'vx_ref' (Real, m/s) (did you mean 'vxref'?)" in messages


def test_contract_table_matches_interface():
    controller = {p.name: p for p in CONTRACT["controller"]}
    required_inputs = {n for n, p in controller.items() if p.causality == "input" and p.required}
    assert required_inputs == {"vx_ref", "u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean",
                               "vz_mean", "psi"}
    assert {n for n, p in controller.items() if p.causality == "output" and p.required} == \
        {"f", "phi0", "alpha0"}
    assert not controller["chi_ref"].required


def test_cli_check_fmu(toy_fmus, capsys):
    assert main(["check-fmu", str(toy_fmus["controller"]), "--role", "controller"]) == 0
    assert "honours the 'controller' contract" in capsys.readouterr().out
    assert main(["check-fmu", str(toy_fmus["bad_controller"]), "--role", "controller"]) == 1
    out = capsys.readouterr().out
    assert "missing input 'q_mean'" in out and "does NOT honour" in out


def test_cli_check_fmu_raw_pythonfmu_build(tmp_path, capsys):
    """A controller straight out of `pythonfmu build` has no units: check-fmu says so and
    names the fix; packaged by the helper, the same script honours the contract."""
    import subprocess
    script = builder.HERE / builder.SCRIPTS["controller"]
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d",
                    str(tmp_path)], check=True, capture_output=True, cwd=tmp_path)
    raw = tmp_path / builder.FMU_NAMES["controller"]
    assert main(["check-fmu", str(raw), "--role", "controller"]) == 1
    out = capsys.readouterr().out
    assert "error: 'phi0' declares no unit, the contract says 'rad'" in out
    assert "fix for the missing units:" in out and "package-controller" in out
    packaged = tmp_path / "packaged"
    # in a subprocess: pythonfmu's build imports the script
    done = subprocess.run([sys.executable, "-m", "fwmav_cosim", "package-controller",
                           str(script), "--dest", str(packaged)], capture_output=True,
                          text=True, cwd=Path(__file__).resolve().parent.parent)
    assert done.returncode == 0, done.stderr
    assert "honours the 'controller' contract" in done.stdout
    assert check_fmu(packaged / raw.name, "controller") == []


def test_contract_and_packaging_tables_agree():
    """The checker (fwmav_cosim/contract.py) and the units the packaging writes
    (fwmav_fmu/slaves/interface.py) are two copies of docs/interface.md: they must agree,
    or the package helper would write FMUs that check-fmu refuses."""
    from fwmav_fmu.slaves import interface
    tables = {"plant": interface.PLANT, "controller": interface.CONTROLLER,
              "reference": interface.REFERENCE + [interface.REFERENCE_PROFILE]}
    for role, table in tables.items():
        packaged = {name: (causality, unit) for name, causality, unit, _ in table}
        for port in CONTRACT[role]:
            assert port.name in packaged, (role, port.name)
            causality, unit = packaged[port.name]
            assert (causality, unit or "") == (port.causality, port.unit), (role, port.name)
            if unit:
                assert unit in interface.UNITS      # a <UnitDefinitions> entry is written
