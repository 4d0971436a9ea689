"""Scenario files, good and bad, and a canonical dump of what loading them gives.

Used by ``tests/test_scenario_golden.py`` to check that the scenario parser gives the same
:class:`~fwmav_cosim.scenario.Scenario` (or the same error message) as the parser before the
issue-11 refactor, whose answers are stored in ``scenario_golden.json`` (written by
``python tests/orchestrator_fixtures/scenario_cases.py REV`` from git's version of
``fwmav_cosim/scenario.py`` at REV). Nothing here opens an FMU: ``load_scenario`` only
checks that the files exist, so empty files stand in for them.
"""

import copy
import dataclasses
import json
import math
from pathlib import Path

GOLDEN = Path(__file__).resolve().parent / "scenario_golden.json"
SHIPPED_FMU_NAMES = ("FwmavPlant.fmu", "FwmavController.fmu", "SpeedReference.fmu",
                     "GustWind.fmu", "TrimController.fmu", "FixedGainController.fmu",
                     "FwmavSampledLQR.fmu")
BASE_FMU_NAMES = ("plant.fmu", "controller.fmu", "reference.fmu", "wind.fmu")

BASE = {
    "name": "base",
    "description": "every section once",
    "start_time": 0.0,
    "stop_time": 4.0,
    "step": 0.05,
    "algorithm": "gauss-seidel",
    "stepping": "events",
    "event_margin": 1e-9,
    "event_slack": 1e-3,
    "fmus": {
        "plant": {"path": "plant.fmu", "perturb": {"u_start": 0.05}},
        "controller": {"path": "controller.fmu", "start": {"k_v": 2, "enabled": True}},
        "reference": {"path": "reference.fmu", "start": {"profile": "0:0, 4:0"}},
        "wind": {"role": "extra", "path": "wind.fmu", "start": {"amplitude_x": 0.3}},
    },
    "connections": [{"from": "wind.wind_x", "to": "plant.wind_x"},
                    {"from": "wind.wind_z", "to": "plant.wind_z"}],
    "outputs": {"variables": ["plant.vx", "plant.vz", "controller.f", "plant.vx"]},
    "bounds": {"max_speed": 5.0, "max_chi_error_deg": 90.0},
    "disturbance": {"wind_role": "wind", "start_time": 1.0, "end_time": 2.0,
                    "vx_tolerance": 0.02},
    "montecarlo": {"seed": 3, "parameters": {"plant.mass": {"dist": "normal", "std_rel": 0.1}}},
}

class _Delete:
    def __repr__(self):
        return "<deleted>"


_DELETE = _Delete()
_BAD_NUMBERS = (math.nan, math.inf, -math.inf, -1.0, 0.0, 0, 1e-12, 0.5, 100.0, "x", True, [1])
_BAD_STRINGS = (3, True, "", "gauss-seidel", "fixed", "bad name", "a-b")


def _set(doc, path, value):
    *parents, last = path
    for key in parents:
        doc = doc[key]
    if value is _DELETE:
        doc.pop(last, None)
    else:
        doc[last] = value


def _mutations():
    """(case id, list of (key path, value)) pairs: one or two changes to :data:`BASE`."""
    cases = [("base", [])]
    for key in ("start_time", "stop_time", "step", "event_margin", "event_slack"):
        for value in _BAD_NUMBERS + (_DELETE,):
            cases.append((f"{key}={value!r}", [((key,), value)]))
    for key in ("name", "description", "algorithm", "stepping"):
        for value in _BAD_STRINGS + ("jacobi", "events", _DELETE):
            cases.append((f"{key}={value!r}", [((key,), value)]))
    for value in (False, 1, "yes", _DELETE):
        cases.append((f"default_connections={value!r}", [(("default_connections",), value)]))
    cases += [
        ("unknown top key", [(("stpe",), 1.0)]),
        ("unknown top key far", [(("zzzzzz",), 1.0)]),
        ("events with fixed and span step", [(("stepping",), "fixed"), (("step",), 4.0)]),
        ("step > span", [(("step",), 4.5)]),
        ("margin >= step", [(("event_margin",), 0.05)]),
        ("start after stop", [(("start_time",), 5.0)]),
        ("fmus missing", [(("fmus",), _DELETE)]),
        ("fmus empty", [(("fmus",), {})]),
        ("fmus not a table", [(("fmus",), "plant.fmu")]),
        ("fmu not a table", [(("fmus", "plant"), "plant.fmu")]),
        ("fmu unknown key", [(("fmus", "plant", "pth"), "x")]),
        ("fmu path missing", [(("fmus", "plant", "path"), _DELETE)]),
        ("fmu path int", [(("fmus", "plant", "path"), 3)]),
        ("fmu path not found", [(("fmus", "plant", "path"), "nope/plant.fmu")]),
        ("role not identifier", [(("fmus", "bad-role"), {"path": "wind.fmu",
                                                         "role": "extra"})]),
        ("role misspelt", [(("fmus", "controler"), {"path": "controller.fmu"})]),
        ("role extra misspelt", [(("fmus", "wind", "role"), "xtra")]),
        ("role on contract", [(("fmus", "plant", "role"), "extra")]),
        ("role on contract other", [(("fmus", "plant", "role"), "plant")]),
        ("role extra missing", [(("fmus", "wind", "role"), _DELETE)]),
        ("start not a table", [(("fmus", "controller", "start"), 3)]),
        ("start value list", [(("fmus", "controller", "start", "k_v"), [1, 2])]),
        ("start value table", [(("fmus", "controller", "start", "k_v"), {"a": 1})]),
        ("perturb not a table", [(("fmus", "plant", "perturb"), "x")]),
        ("perturb value string", [(("fmus", "plant", "perturb", "u_start"), "x")]),
        ("perturb value bool", [(("fmus", "plant", "perturb", "u_start"), True)]),
        ("perturb value int", [(("fmus", "plant", "perturb", "u_start"), 1)]),
        ("perturb and start", [(("fmus", "plant", "start"), {"u_start": 0.1})]),
        ("no plant with events", [(("fmus", "plant"), _DELETE), (("bounds",), _DELETE),
                                  (("connections",), _DELETE)]),
        ("no plant fixed", [(("fmus", "plant"), _DELETE), (("bounds",), _DELETE),
                            (("connections",), _DELETE), (("stepping",), "fixed"),
                            (("outputs",), _DELETE)]),
        ("no controller", [(("fmus", "controller"), _DELETE), (("outputs",), _DELETE)]),
        ("no controller open loop", [(("fmus", "controller"), _DELETE), (("outputs",), _DELETE),
                                     (("default_connections",), False)]),
        ("no reference", [(("fmus", "reference"), _DELETE)]),
        ("no defaults", [(("default_connections",), False)]),
        ("connections not a list", [(("connections",), {"from": "a.b", "to": "c.d"})]),
        ("connection not a table", [(("connections",), ["wind.wind_x -> plant.wind_x"])]),
        ("connection unknown key", [(("connections",), [{"from": "wind.wind_x",
                                                         "to": "plant.wind_x", "via": 1}])]),
        ("connection missing to", [(("connections",), [{"from": "wind.wind_x"}])]),
        ("connection missing from", [(("connections",), [{"to": "plant.wind_x"}])]),
        ("connection no dot", [(("connections",), [{"from": "wind", "to": "plant.wind_x"}])]),
        ("connection two dots", [(("connections",), [{"from": "wind.a.b",
                                                      "to": "plant.wind_x"}])]),
        ("connection empty part", [(("connections",), [{"from": "wind.",
                                                        "to": "plant.wind_x"}])]),
        ("connection int", [(("connections",), [{"from": 3, "to": "plant.wind_x"}])]),
        ("connection unknown src", [(("connections",), [{"from": "wnd.wind_x",
                                                         "to": "plant.wind_x"}])]),
        ("connection unknown dst", [(("connections",), [{"from": "wind.wind_x",
                                                         "to": "plnt.wind_x"}])]),
        ("connection replaces default", [(("connections",), [{"from": "plant.vx",
                                                              "to": "controller.vx_mean"}])]),
        ("connection twice", [(("connections",), [{"from": "wind.wind_x", "to": "plant.wind_x"},
                                                  {"from": "wind.wind_z", "to": "plant.wind_x"}
                                                  ])]),
        ("connections empty", [(("connections",), [])]),
        ("outputs not a table", [(("outputs",), ["plant.vx"])]),
        ("outputs unknown key", [(("outputs", "vars"), ["plant.vx"])]),
        ("outputs variables missing", [(("outputs", "variables"), _DELETE)]),
        ("outputs variables empty", [(("outputs", "variables"), [])]),
        ("outputs variables string", [(("outputs", "variables"), "plant.vx")]),
        ("outputs bad ref", [(("outputs", "variables"), ["plant.vx", "plantvx"])]),
        ("outputs unknown role", [(("outputs", "variables"), ["plamt.vx"])]),
        ("outputs int", [(("outputs", "variables"), [3])]),
        ("bounds not a table", [(("bounds",), 5.0)]),
        ("bounds unknown key", [(("bounds", "max_sped"), 5.0)]),
        ("bounds empty", [(("bounds",), {})]),
        ("bounds plant missing", [(("fmus", "plant"), _DELETE), (("stepping",), "fixed"),
                                  (("connections",), _DELETE), (("outputs",), _DELETE)]),
        ("bounds chi plant missing", [(("fmus", "plant"), _DELETE), (("stepping",), "fixed"),
                                      (("connections",), _DELETE), (("outputs",), _DELETE),
                                      (("bounds", "max_speed"), _DELETE)]),
        ("disturbance not a table", [(("disturbance",), "wind")]),
        ("disturbance unknown key", [(("disturbance", "wind"), "wind")]),
        ("disturbance empty", [(("disturbance",), {})]),
        ("disturbance wind_role unknown", [(("disturbance", "wind_role"), "wnd")]),
        ("disturbance wind_role int", [(("disturbance", "wind_role"), 3)]),
        ("disturbance end before start", [(("disturbance", "end_time"), 0.5)]),
        ("disturbance start only", [(("disturbance", "end_time"), _DELETE)]),
        ("montecarlo not a table", [(("montecarlo",), 3)]),
        ("montecarlo missing", [(("montecarlo",), _DELETE)]),
    ]
    for key in ("max_speed", "max_chi_error_deg"):
        for value in _BAD_NUMBERS + (_DELETE,):
            cases.append((f"bounds.{key}={value!r}", [(("bounds", key), value)]))
    for key in ("start_time", "end_time", "vx_tolerance"):
        for value in _BAD_NUMBERS + (_DELETE,):
            cases.append((f"disturbance.{key}={value!r}", [(("disturbance", key), value)]))
    return cases


OVERRIDES = [
    {}, {"algorithm": "jacobi"}, {"algorithm": "newton"}, {"stepping": "fixed"},
    {"stepping": "adaptive"}, {"step": 2e-3}, {"step": 1e-9}, {"step": 4.0}, {"step": 5.0},
    {"step": -1.0}, {"step": 0.0}, {"stop_time": 1.0}, {"stop_time": -1.0},
    {"stop_time": 0.0}, {"stop_time": 0.01}, {"step": 2e-3, "stop_time": 0.001},
    {"stepping": "fixed", "step": 1e-3, "algorithm": "jacobi", "stop_time": 2.0},
]
"""Command-line style overrides of :data:`BASE` (finite values: the old code took nan and inf
without a word, the new code refuses them, so they are tested separately)."""


def _toml_value(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, (int, str)):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"


def to_toml(doc):
    """The document as TOML, every table inline."""
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in doc.items())


def canonical(scenario, root):
    """A JSON-able dump of a Scenario, paths relative to ``root``."""
    def plain(value):
        if isinstance(value, Path):
            return Path(value).resolve().relative_to(root).as_posix() \
                if Path(value).resolve().is_relative_to(root) else value.name
        if isinstance(value, dict):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, float):
            return {"float": repr(value)}    # 1 and 1.0 stay different
        return value
    fields = {f.name: getattr(scenario, f.name) for f in dataclasses.fields(scenario)}
    fields["fmus"] = {role: dataclasses.asdict(spec) for role, spec in scenario.fmus.items()}
    fields["fmus_order"] = list(scenario.fmus)
    fields["connections"] = [str(c) for c in scenario.connections]
    fields["bounds"] = dataclasses.asdict(scenario.bounds)
    fields["types"] = {k: type(v).__name__ for k, v in fields.items()}
    return plain(fields)


def _answer(call, root):
    from fwmav_cosim.errors import ScenarioError
    try:
        return {"scenario": call()}
    except ScenarioError as exc:
        return {"error": str(exc).replace(str(root), "<root>")}
    except Exception as exc:                        # the old code's crashes, recorded as such
        return {"crash": type(exc).__name__}


def answers(module, workdir):
    """What ``module`` (a version of fwmav_cosim.scenario) answers to every case.

    Returns
    -------
    dict
        ``shipped``, ``cases`` and ``overrides``, each by case id: ``{"scenario": dump}``,
        ``{"error": message}`` or ``{"crash": exception type}``.
    """
    root = Path(workdir).resolve()
    fmu_dir = root / "fmus"
    fmu_dir.mkdir(parents=True, exist_ok=True)
    for name in SHIPPED_FMU_NAMES + BASE_FMU_NAMES:
        (fmu_dir / name).write_bytes(b"")
    out = {"shipped": {}, "cases": {}, "overrides": {}}
    for name in module.list_scenarios():
        out["shipped"][name] = _answer(
            lambda: canonical(module.load_scenario(name, fmu_dir=fmu_dir), root), root)
    for case_id, changes in _mutations():
        doc = copy.deepcopy(BASE)
        for path, value in changes:
            _set(doc, path, value)
        path = fmu_dir / "base.toml"     # FMU paths are relative to the scenario file
        path.write_text(to_toml(doc))
        out["cases"][case_id] = _answer(lambda: canonical(module.load_scenario(path), root), root)
    path = fmu_dir / "base.toml"
    path.write_text(to_toml(BASE))
    base = module.load_scenario(path)
    for overrides in OVERRIDES:
        out["overrides"][json.dumps(overrides)] = _answer(
            lambda: canonical(module.with_overrides(base, **overrides), root), root)
    return out


def _module_at(rev):
    """fwmav_cosim/scenario.py as it was at git revision ``rev``, as a module."""
    import subprocess
    import sys
    import types
    repo = Path(__file__).resolve().parents[2]
    source = subprocess.check_output(["git", "show", f"{rev}:fwmav_cosim/scenario.py"],
                                     cwd=repo)
    module = types.ModuleType("fwmav_cosim._scenario_at_rev")
    module.__package__ = "fwmav_cosim"
    module.__file__ = str(repo / "fwmav_cosim" / "scenario.py")   # for SCENARIO_DIR
    sys.modules[module.__name__] = module
    exec(compile(source, f"scenario.py@{rev}", "exec"), module.__dict__)
    return module


if __name__ == "__main__":
    import sys
    import tempfile
    rev = sys.argv[1] if len(sys.argv) > 1 else "HEAD"
    with tempfile.TemporaryDirectory() as tmp:
        result = answers(_module_at(rev), tmp)
    lines = [f"{json.dumps(section)}: {{\n" + ",\n".join(
        f"  {json.dumps(case)}: {json.dumps(answer, sort_keys=True)}"
        for case, answer in sorted(result[section].items())) + "\n}"
        for section in ("shipped", "cases", "overrides")]
    GOLDEN.write_text(f'{{"generated_from": {json.dumps(f"fwmav_cosim/scenario.py at {rev}")},\n'
                      + ",\n".join(lines) + "}\n")
    n = {k: len(v) for k, v in result.items()}
    print(f"wrote {GOLDEN} ({n})")
