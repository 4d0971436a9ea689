"""The interface-contract check (orchestrator.contract) against toy FMUs."""

import sys
from pathlib import Path

import pytest
from conftest import load_fixture_builder
from fmpy import read_model_description

from orchestrator.cli import main
from orchestrator.contract import CONTRACT, check_fmu, contract_problems
from orchestrator.errors import ContractError


builder = load_fixture_builder()
toy_fmus = builder.toy_fmus


@pytest.mark.parametrize("role", ["plant", "controller", "reference"])
def test_toy_fmus_honour_contract(toy_fmus, role):
    warnings = check_fmu(toy_fmus[role], role)
    assert all(w.severity == "warning" for w in warnings)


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
    var = next(v for v in md.modelVariables if v.name == "psi")
    var.type = "Integer"
    var.unit = "deg"
    problems = contract_problems(md, "controller")
    assert [str(p) for p in problems if p.variable == "psi"] == [
        "error: 'psi' has type Integer, the contract requires Real",
        "warning: 'psi' declares unit 'deg', the contract says 'rad'",
    ]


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
