"""Builds the toy FMUs of the orchestrator tests and writes toy scenarios.

Imported by the ``tests/test_orchestrator*.py`` modules by file path (no conftest needed).
The FMUs are built once per pytest session into the session's base temp directory.
"""

import shutil
import subprocess
import sys
from pathlib import Path

from fwmav_fmu.slaves.packaging import add_contract_units, install_export_layer

HERE = Path(__file__).resolve().parent
SCRIPTS = {
    "plant": "toy_fwmav_plant.py",
    "controller": "toy_fwmav_controller.py",
    "reference": "toy_speed_reference.py",
    "bad_controller": "toy_bad_controller.py",
}
ROLES = {"plant": "plant", "controller": "controller", "reference": "reference",
         "bad_controller": "controller"}
FMU_NAMES = {
    "plant": "ToyFwmavPlant.fmu",
    "controller": "ToyFwmavController.fmu",
    "reference": "ToySpeedReference.fmu",
    "bad_controller": "ToyBadController.fmu",
}


def build_toy_fmus(out_dir):
    """Build every toy FMU into ``out_dir`` (skipped for those already there).

    Plain ``pythonfmu build`` (no compiler, no native library loaded), then the contract's
    units added by the helper users get (``add_contract_units``, pure Python on the zip).

    Returns
    -------
    dict of str to pathlib.Path
        By key of :data:`SCRIPTS`.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for key, script in SCRIPTS.items():
        fmu = out_dir / FMU_NAMES[key]
        if not fmu.exists():
            subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f",
                            str(HERE / script), "-d", str(out_dir)],
                           check=True, capture_output=True, cwd=out_dir)
            add_contract_units(fmu, ROLES[key])
            install_export_layer(fmu)      # our native layer, as every FMU we build
        paths[key] = fmu
    return paths


def write_scenario(directory, fmus, name="toy", stop_time=2.0, step=1e-3, body="",
                   profile="0:0, 0.5:0, 1.5:1, 3:1", roles=("plant", "controller", "reference"),
                   header=""):
    """Write a toy closed-loop scenario TOML and return its path.

    Parameters
    ----------
    directory : pathlib.Path
    fmus : dict of str to pathlib.Path
        From :func:`build_toy_fmus`.
    body : str
        Extra TOML appended at the end (tables).
    header : str
        Extra top-level TOML keys, written before the tables.
    roles : tuple of str
        Which of plant/controller/reference to include.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    lines = [f'name = "{name}"', f"stop_time = {stop_time!r}", f"step = {step!r}", header]
    for role in roles:
        lines.append(f"[fmus.{role}]\npath = '{fmus[role].as_posix()}'")
        if role == "reference":
            lines.append(f'[fmus.reference.start]\nprofile = "{profile}"')
    lines.append(body)
    path = directory / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def copy_as(fmus, directory, mapping):
    """Copy toy FMUs under other file names (e.g. as the real FMUs' names)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for key, name in mapping.items():
        shutil.copy(fmus[key], directory / name)
    return directory


try:
    import pytest
except ImportError:  # pragma: no cover - only the tests use the fixture
    pytest = None

if pytest is not None:
    @pytest.fixture(scope="session")
    def toy_fmus(tmp_path_factory):
        """Session fixture: the toy FMUs, built once (see :func:`build_toy_fmus`)."""
        return build_toy_fmus(tmp_path_factory.getbasetemp() / "orchestrator_toy_fmus")
