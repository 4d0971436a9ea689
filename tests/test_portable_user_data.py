"""The user's data goes into the portable FMUs (issue 25, item 2): the Python FMUs of another
vehicle and another K(J) table, and their portable forms, fly the same; and differently from
the shipped stand-in (so the data really is the user's, not the default compiled in)."""
import re
import shutil
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest

from fwmav_fmu.params import DEFAULT_COEFFICIENTS, DEFAULT_VEHICLE
from fwmav_fmu.slaves.native.portable import PLATFORMS, build_portable_fmus
from fwmav_fmu.slaves.packaging import build_all_fmus

ROOT = Path(__file__).resolve().parent.parent
SCHEDULE = ROOT / "fmus" / "design" / "gain_schedule.json"
OUTPUTS = ["u", "w", "q", "chi", "vx", "vz", "psi", "vx_mean", "chi_mean", "X", "Z", "M", "J"]

pytestmark = pytest.mark.skipif(not SCHEDULE.is_file(), reason=f"{SCHEDULE} missing: run build.py")


def _user_files(tmp_path):
    """A heavier vehicle with another hinge, and a table with every coefficient 10 % up."""
    vehicle = DEFAULT_VEHICLE.read_text()
    vehicle = re.sub(r"(\[mass\]\nvalue = )[^\n]+", r"\g<1>1.9e-3", vehicle)
    vehicle = re.sub(r"(\[x_hinge\]\nvalue = )[^\n]+", r"\g<1>4.0e-3", vehicle)
    (tmp_path / "vehicle.toml").write_text(vehicle)
    lines = []
    for line in DEFAULT_COEFFICIENTS.read_text().splitlines():
        cells = line.split(",")
        if line.startswith("#") or not re.match(r"^[0-9.eE+-]+$", cells[0].strip()):
            lines.append(line)
        else:
            lines.append(",".join([cells[0]] + [repr(1.1 * float(c)) for c in cells[1:]]))
    (tmp_path / "coefficients.csv").write_text("\n".join(lines) + "\n")
    return tmp_path / "vehicle.toml", tmp_path / "coefficients.csv"


def _fly(fmu, stop=0.3):
    result = fmpy.simulate_fmu(str(fmu), stop_time=stop, output_interval=1e-3, output=OUTPUTS)
    return np.column_stack([result[name] for name in OUTPUTS])


def _start(fmu, name):
    md = fmpy.read_model_description(str(fmu))
    return next(float(v.start) for v in md.modelVariables if v.name == name)


@pytest.fixture(scope="module")
def user_fmus(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("user_data")
    vehicle, coefficients = _user_files(tmp)
    python = build_all_fmus(SCHEDULE, tmp / "python", vehicle=vehicle, coefficients=coefficients,
                            quiet=True)
    plant = [p for p in python if p.stem == "FwmavPlant"]
    platforms = tuple(p for p in PLATFORMS if shutil.which(PLATFORMS[p][3]))
    portable = build_portable_fmus(plant, tmp / "portable", platforms)
    return plant[0], portable[0]


def test_the_users_vehicle_is_the_portable_plants_start_values(user_fmus):
    python, portable = user_fmus
    for name, value in (("mass", 1.9e-3), ("x_hinge", 4.0e-3)):
        assert _start(python, name) == value
        assert _start(portable, name) == value


def test_the_users_table_is_compiled_in(user_fmus, tmp_path):
    """Every K(J) value of the user's table, and none of the stand-in's, as the exact literal."""
    from fwmav_fmu.params import load_model
    _, portable = user_fmus
    with zipfile.ZipFile(portable) as z:
        literals = set(re.findall(r"-?0x[0-9a-f.]+p[+-]\d+", z.read("sources/fwmav_data.c").decode()))
    user = load_model(*_user_files(tmp_path)).table.K.ravel()
    stand_in = load_model().table.K.ravel()
    assert {float.hex(float(k)) for k in user} <= literals
    assert not ({float.hex(float(k)) for k in stand_in if k != 0} & literals)


def test_portable_plant_of_the_users_data_flies_as_its_python_fmu(user_fmus):
    python, portable = user_fmus
    a, b = _fly(python), _fly(portable)
    scale = np.maximum(np.abs(a).max(axis=0), 1e-300)
    assert np.max(np.abs(a - b) / scale) < 1e-12
    shipped = _fly(ROOT / "fmus" / "portable" / "FwmavPlant.fmu")
    # another vehicle and table: another flight (so the user's data was used, not the default)
    assert np.max(np.abs(shipped - b) / scale) > 1e-3
