import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fwmav_fmu.params import load_model  # noqa: E402
from sensitivity_fixtures import closed_form_fmu  # noqa: E402,F401  (a session fixture)


def load_fixture_builder():
    """tests/orchestrator_fixtures/fixture_builder.py (toy FMUs for the orchestrator tests),
    loaded once as the module ``orchestrator_fixture_builder``."""
    import importlib.util
    name = "orchestrator_fixture_builder"
    if name not in sys.modules:
        path = Path(__file__).parent / "orchestrator_fixtures" / "fixture_builder.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


@pytest.fixture(scope="session")
def model():
    return load_model()


@pytest.fixture(scope="session")
def hover_trim(model):
    from fwmav_fmu.trim import trim_at
    return trim_at(model, 0.0)


@pytest.fixture(scope="session")
def small_design(model):
    """A three-speed design (0, 0.5, 1 m/s) with the default weights."""
    from fwmav_fmu.design import design_schedule
    return design_schedule(model, speeds=[0.0, 0.5, 1.0], envelope_speeds=None, progress=False)


def rad(deg):
    return math.radians(deg)


def vec(*xs):
    return np.array(xs, float)
