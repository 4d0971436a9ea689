"""The scenario parser gives what it gave before the issue-11 refactor.

``orchestrator_fixtures/scenario_golden.json`` holds the answers of ``orchestrator/scenario.py``
as it was before the refactor (commit ca39f7a) to every shipped scenario and to some 250
variations of one scenario that uses every section (each changes one or two fields: wrong
types, nan, inf, negative, zero, unknown keys and roles, missing tables): the Scenario it
built, dumped field by field with types, or the error message. Regenerate it only from the
old code: ``python tests/orchestrator_fixtures/scenario_cases.py ca39f7a``.
"""

import json

import pytest

import orchestrator.scenario as scenario_module
from orchestrator_fixtures.scenario_cases import GOLDEN, answers

# Where the new parser answers differently on purpose: case -> the new answer.
CHANGED = {
    ("overrides", '{"algorithm": "newton"}'): {
        "error": "base.toml (with overrides): algorithm = 'newton': must be one of "
                 "'gauss-seidel', 'jacobi'"},
    ("overrides", '{"stepping": "adaptive"}'): {
        "error": "base.toml (with overrides): stepping = 'adaptive': must be one of "
                 "'fixed', 'events'"},
}


# Fields added after the refactor, with the value that means "as before": left out of the
# comparison when they have it.
NEW_FIELDS = {"record_step": None}


def _without_new_fields(answer):
    if isinstance(answer, dict) and "error" in answer:     # the allowed keys list them too
        return {"error": answer["error"].replace(
            "outputs, record_step, start_time", "outputs, start_time")}
    fields = answer.get("scenario") if isinstance(answer, dict) else None
    if not isinstance(fields, dict):
        return answer
    fields = dict(fields)
    for name, default in NEW_FIELDS.items():
        if fields.get(name, default) == default:
            fields.pop(name, None)
            fields.get("types", {}).pop(name, None)
    return {**answer, "scenario": fields}


@pytest.fixture(scope="module")
def golden():
    return json.loads(GOLDEN.read_text())


@pytest.fixture(scope="module")
def ours(tmp_path_factory):
    return answers(scenario_module, tmp_path_factory.mktemp("golden"))


@pytest.mark.parametrize("section", ["shipped", "cases", "overrides"])
def test_same_answers_as_before_the_refactor(golden, ours, section):
    assert set(ours[section]) == set(golden[section])
    if section == "shipped":
        assert len(ours[section]) >= 9 and all("scenario" in a for a in ours[section].values())
    differ = []
    for case, expected in golden[section].items():
        expected = CHANGED.get((section, case), expected)
        if _without_new_fields(ours[section][case]) != expected:
            differ.append(f"{case}:\n  before: {expected}\n  now:    {ours[section][case]}")
    assert not differ, "\n".join(differ)
