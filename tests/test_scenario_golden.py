"""The scenario parser gives what it gave before the issue-11 refactor.

``orchestrator_fixtures/scenario_golden.json`` holds the answers of ``fwmav_cosim/scenario.py``
as it was before the refactor (commit ca39f7a) to every shipped scenario and to some 250
variations of one scenario that uses every section (each changes one or two fields: wrong
types, nan, inf, negative, zero, unknown keys and roles, missing tables): the Scenario it
built, dumped field by field with types, or the error message. Regenerate it only from the
old code: ``python tests/orchestrator_fixtures/scenario_cases.py ca39f7a``.
"""

import json

import pytest

import fwmav_cosim.scenario as scenario_module
from orchestrator_fixtures.scenario_cases import GOLDEN, answers

# Where the new parser answers differently on purpose: case -> the new answer.
CHANGED = {
    # issue 18: the FMU search path, and how to build the FMUs
    ("cases", "fmu path not found"): {
        "error": "base.toml: fmus.plant.path = 'nope/plant.fmu': FMU file not found (looked "
                 "in order at the scenario's path (relative to <root>/fmus): "
                 "<root>/fmus/nope/plant.fmu; ./fmus: <root>/elsewhere/fmus/plant.fmu); build them "
                 "with 'fwmav-cosim build' (writes ./fmus; --dest DIR for another folder), or "
                 "point to them with --fmu-dir DIR, --fmu ROLE=PATH or $FWMAV_FMU_DIR"},
    ("overrides", '{"algorithm": "newton"}'): {
        "error": "base.toml (with overrides): algorithm = 'newton': must be one of "
                 "'gauss-seidel', 'jacobi'"},
    ("overrides", '{"stepping": "adaptive"}'): {
        "error": "base.toml (with overrides): stepping = 'adaptive': must be one of "
                 "'fixed', 'events'"},
    # a review: two [[connections]] to one input, the last one won silently
    ("cases", "connection twice"): {
        "error": "base.toml: input plant.wind_x is connected twice (wind.wind_x -> "
                 "plant.wind_x and wind.wind_z -> plant.wind_x)"},
}


# Scenarios shipped after the refactor (nothing to compare them with)
SHIPPED_SINCE = {"sensitivity_hover_gust"}

# Fields added after the refactor, with the value that means "as before": left out of the
# comparison when they have it.
NEW_FIELDS = {"record_step": None, "command_line": {}, "fmi_version": 2, "sensitivity": None}


def _without_new_fields(answer):
    if isinstance(answer, dict) and "error" in answer:     # the allowed keys list them too
        return {"error": answer["error"].replace(
            "outputs, record_step, sensitivity, start_time", "outputs, start_time").replace(
            "outputs, record_step, start_time", "outputs, start_time").replace(
            "event_slack, fmi_version, fmus", "event_slack, fmus")}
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
    # the FMU search path (issue 18) names ./fmus and the environment: make them the
    # work folder's, so that the messages are the same on every machine
    workdir = tmp_path_factory.mktemp("golden")
    with pytest.MonkeyPatch.context() as mp:
        (workdir / "elsewhere").mkdir()
        mp.chdir(workdir / "elsewhere")
        mp.setenv("XDG_CACHE_HOME", str(workdir / "no_cache"))
        mp.delenv("FWMAV_FMU_DIR", raising=False)
        return answers(scenario_module, workdir)


@pytest.mark.parametrize("section", ["shipped", "cases", "overrides"])
def test_same_answers_as_before_the_refactor(golden, ours, section):
    added = SHIPPED_SINCE if section == "shipped" else set()
    assert set(ours[section]) - added == set(golden[section])
    assert added <= set(ours[section])
    if section == "shipped":
        assert len(ours[section]) >= 9 and all("scenario" in a for a in ours[section].values())
    differ = []
    for case, expected in golden[section].items():
        expected = CHANGED.get((section, case), expected)
        if _without_new_fields(ours[section][case]) != expected:
            differ.append(f"{case}:\n  before: {expected}\n  now:    {ours[section][case]}")
    assert not differ, "\n".join(differ)
