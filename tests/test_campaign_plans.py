"""Issue 17: sampling plans of a Monte Carlo campaign (random, Latin hypercube, scrambled
Sobol'), the seed and plan recorded and resumable; and the campaign package's shape (one job
a module, no import cycle, short functions)."""
import ast
import json
from pathlib import Path

import numpy as np
import pytest

from fwmav_cosim.cli import main
from fwmav_cosim.errors import ScenarioError
from fwmav_cosim.master import prepare
from fwmav_cosim.campaign import parse_montecarlo, sample
from fwmav_cosim.scenario import load_scenario
from sensitivity_fixtures import closed_form_toml

PACKAGE = Path(__file__).resolve().parents[1] / "fwmav_cosim" / "campaign"

TABLE = """[montecarlo]
seed = 5
runs = 64
{plan}
outputs = ["model.linear"]
[montecarlo.parameters]
"model.x1" = {{ dist = "uniform", low = 0.0, high = 1.0 }}
"model.x2" = {{ dist = "uniform", low = -1.0, high = 3.0 }}
"model.x3" = {{ dist = "normal", mean = 2.0, std = 0.5 }}
"""


def _plan(tmp_path, fmu, plan_line=""):
    path = tmp_path / "mc.toml"
    path.write_text(closed_form_toml(fmu, TABLE.format(plan=plan_line)))
    scenario = load_scenario(path)
    return path, parse_montecarlo(scenario, prepare(scenario)[0])


def test_latin_hypercube_puts_one_run_in_every_bin(tmp_path, closed_form_fmu):
    _, plan = _plan(tmp_path, closed_form_fmu, 'plan = "lhs"')
    assert plan.plan == "lhs"
    x = sample(plan, 64)
    bins1 = np.floor(x[:, 0] * 64).astype(int)
    bins2 = np.floor((x[:, 1] + 1.0) / 4.0 * 64).astype(int)
    assert sorted(bins1) == list(range(64)) and sorted(bins2) == list(range(64))
    from statistics import NormalDist
    u3 = np.array([NormalDist(2.0, 0.5).cdf(v) for v in x[:, 2]])
    assert sorted(np.floor(u3 * 64).astype(int)) == list(range(64))
    np.testing.assert_array_equal(sample(plan, 64), x)                 # seeded
    assert not np.array_equal(sample(plan, 64, seed=6), x)


def test_sobol_plan_is_a_seeded_balanced_sequence(tmp_path, closed_form_fmu):
    _, plan = _plan(tmp_path, closed_form_fmu, 'plan = "sobol"')
    x = sample(plan, 64)
    np.testing.assert_array_equal(sample(plan, 128)[:64], x)          # a prefix of one sequence
    # a scrambled Sobol' net of 2^6 points: each half, quarter, ... of x1 holds its share
    for k in (2, 4, 8, 16, 32, 64):
        counts = np.bincount(np.floor(x[:, 0] * k).astype(int), minlength=k)
        assert (counts == 64 // k).all(), k
    assert abs(x[:, 0].mean() - 0.5) < 1e-2                             # far better than random
    assert not np.array_equal(sample(plan, 64, seed=6), x)


def test_random_plan_is_unchanged_and_the_default(tmp_path, closed_form_fmu):
    _, plan = _plan(tmp_path, closed_form_fmu)
    assert plan.plan == "random"
    rng = np.random.Generator(np.random.PCG64(5))
    z, u = rng.standard_normal(3), rng.random(3)
    np.testing.assert_array_equal(sample(plan, 1)[0], [u[0], -1.0 + 4.0 * u[1], 2.0 + 0.5 * z[2]])


def test_bad_plan_names_the_field(tmp_path, closed_form_fmu):
    path = tmp_path / "mc.toml"
    path.write_text(closed_form_toml(closed_form_fmu, TABLE.format(plan='plan = "halton"')))
    scenario = load_scenario(path)
    with pytest.raises(ScenarioError, match="montecarlo.plan = 'halton': must be one of "
                                            "'random', 'lhs', 'sobol'"):
        parse_montecarlo(scenario, prepare(scenario)[0])


@pytest.mark.parametrize("table", ["[montecarlo]\nruns = 4\n[montecarlo.parameters]\n",
                                   "[montecarlo]\nruns = 4\n"])
def test_a_montecarlo_table_without_parameters_is_refused(tmp_path, closed_form_fmu, table):
    """Every run would fly the same flight: refused as a scenario without the table is (an
    empty [montecarlo.parameters] flew identical runs to exit 0)."""
    path = tmp_path / "mc.toml"
    path.write_text(closed_form_toml(closed_form_fmu, table))
    scenario = load_scenario(path)
    with pytest.raises(ScenarioError, match="montecarlo.parameters: none, so every run would "
                                            "fly the same flight"):
        parse_montecarlo(scenario, prepare(scenario)[0])


def test_plan_option_is_recorded_and_resume_keeps_it(tmp_path, closed_form_fmu,
                                                     capsys):
    path, plan = _plan(tmp_path, closed_form_fmu)
    out = tmp_path / "out"
    command = ["montecarlo", str(path), "--out", str(out), "--workers", "1", "--no-plots",
               "--quiet"]
    assert main(command + ["--plan", "lhs"]) == 0
    target = out / "closed_form_montecarlo"
    summary = json.loads((target / "summary.json").read_text())
    assert summary["plan"] == "lhs" and summary["seed"] == 5
    assert json.loads((target / "campaign.json").read_text())["plan"] == "lhs"
    import pyarrow.parquet as pq
    table = pq.read_table(target / "runs.parquet")
    assert json.loads(table.schema.metadata[b"fwmav.plan"]) == "lhs"
    np.testing.assert_array_equal(np.array(table.column("model.x1").to_pylist()),
                                  sample(plan, 64, kind="lhs")[:, 0])
    linear = 2.0 * sample(plan, 64, kind="lhs")[:, 0] - 3.0 * sample(plan, 64, kind="lhs")[:, 1] \
        + 0.5 * sample(plan, 64, kind="lhs")[:, 2]
    np.testing.assert_allclose(table.column("model.linear").to_pylist(), linear, rtol=1e-12)
    # a finished campaign resumed without --plan keeps its plan; another plan is refused
    assert main(command + ["--resume"]) == 0
    assert json.loads((target / "summary.json").read_text())["plan"] == "lhs"
    capsys.readouterr()
    assert main(command + ["--resume", "--plan", "sobol"]) == 2
    assert "holds another campaign" in capsys.readouterr().err


# -- the package's shape --------------------------------------------------------------------

def _imports(path):
    """The sibling modules a module of the package imports (``from .x import``)."""
    tree = ast.parse(path.read_text())
    return {node.module.split(".")[0] for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module}


def test_campaign_package_has_no_import_cycle():
    modules = {p.stem: _imports(p) for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    assert {"parameters", "plans", "runs", "store", "cluster", "execute", "summary",
            "figures", "sensitivity", "montecarlo", "sensitivity_campaign"} <= set(modules)
    order, seen = [], set()

    def visit(name, stack):
        assert name not in stack, f"import cycle: {' -> '.join(stack + (name,))}"
        if name in seen:
            return
        for dep in modules.get(name, ()):
            visit(dep, stack + (name,))
        seen.add(name)
        order.append(name)
    for name in modules:
        visit(name, ())
    assert not (PACKAGE.parent / "montecarlo.py").exists()


def test_campaign_functions_are_short():
    long = []
    for path in PACKAGE.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                body = node.body[1:] if ast.get_docstring(node) else node.body
                lines = body[-1].end_lineno - body[0].lineno + 1
                if lines > 60:
                    long.append(f"{path.name}:{node.name} {lines} lines")
    assert not long, long
