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


COMMA_LOCALE = """LC_CTYPE
copy "POSIX"
END LC_CTYPE
LC_NUMERIC
decimal_point ","
thousands_sep "."
grouping 3;3
END LC_NUMERIC
"""


@pytest.fixture
def decimal_comma_locale(tmp_path):
    """The process's C LC_NUMERIC set to a locale whose decimal point is ',' for the test (one
    made with localedef in tmp_path, else an installed de_DE / fr_FR; skipped if neither),
    restored after it. Checked: C's printf("%g", 1.5) does write "1,5" under it."""
    import ctypes
    import locale
    import os
    import shutil
    import subprocess
    old_locale, old_path = locale.setlocale(locale.LC_NUMERIC), os.environ.get("LOCPATH")
    names = ["de_DE.UTF-8", "de_DE.utf8", "fr_FR.UTF-8", "fr_FR.utf8"]
    localedef = shutil.which("localedef")
    if localedef:
        (tmp_path / "comma.src").write_text(COMMA_LOCALE)
        subprocess.run([localedef, "-i", str(tmp_path / "comma.src"), "-f", "ANSI_X3.4-1968",
                        str(tmp_path / "comma_locale")], capture_output=True)
        if (tmp_path / "comma_locale").exists():
            os.environ["LOCPATH"] = str(tmp_path)
            names.insert(0, "comma_locale")
    try:
        for name in names:
            try:
                locale.setlocale(locale.LC_NUMERIC, name)
                break
            except locale.Error:
                pass
        else:
            pytest.skip("no locale with a decimal comma (no localedef, no de_DE / fr_FR)")
        buf = ctypes.create_string_buffer(32)
        ctypes.CDLL(None).snprintf(buf, 32, b"%g", ctypes.c_double(1.5))
        assert buf.value == b"1,5"      # the C library does write a comma now
        yield name
    finally:
        locale.setlocale(locale.LC_NUMERIC, old_locale)
        if old_path is None:
            os.environ.pop("LOCPATH", None)
        else:
            os.environ["LOCPATH"] = old_path
