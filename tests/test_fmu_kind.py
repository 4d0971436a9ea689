"""--fmu-kind (docs/portable.md): which form of each shipped FMU a scenario flies, decided by
the FMUs' modelDescriptions (a portable FMU says which Python FMU it was made from), not by
folder names; a leftover portable build of another build is never flown."""
import re
import shutil
import zipfile
from pathlib import Path

import pytest

from fwmav_cosim.errors import ScenarioError
from fwmav_cosim.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
FMUS = ROOT / "fmus"
NAMES = ("FwmavPlant", "FwmavController", "SpeedReference")
pytestmark = pytest.mark.skipif(
    not all((FMUS / d / f"{n}.fmu").is_file() for d in ("", "fmi3", "portable", "portable/fmi3")
            for n in NAMES), reason="the Python and portable FMUs are not built (build.py)")


def _copy(tmp_path, folders):
    """A folder of FMUs laid out as build writes them, with only ``folders`` of it."""
    for folder in folders:
        (tmp_path / folder).mkdir(parents=True, exist_ok=True)
        for name in NAMES:
            shutil.copy2(FMUS / folder / f"{name}.fmu", tmp_path / folder / f"{name}.fmu")
    return tmp_path


def _is_portable(path):
    with zipfile.ZipFile(path) as z:
        return b"<PortableOf" in z.read("modelDescription.xml")


def test_auto_flies_the_portable_build_of_the_fmu_found(tmp_path):
    folder = _copy(tmp_path, ["", "portable"])
    scenario = load_scenario("speed_profile", fmu_dir=[folder], fmu_kind="auto")
    assert all(_is_portable(s.path) and s.path.parent == folder / "portable"
               for s in scenario.fmus.values())


def test_python_swaps_a_portable_build_found_back_for_its_python_fmu(tmp_path):
    folder = _copy(tmp_path, ["", "portable"])
    scenario = load_scenario("speed_profile", fmu_dir=[folder / "portable"], fmu_kind="python")
    assert all(not _is_portable(s.path) and s.path.parent == folder
               for s in scenario.fmus.values())


def test_python_with_a_portable_fmu_whose_python_fmu_is_not_beside_it_fails(tmp_path):
    folder = _copy(tmp_path, ["portable"])
    with pytest.raises(ScenarioError, match=r"fmu_kind = 'python', but .* is a portable FMU and "
                                            r"its Python FMU is not beside it"):
        load_scenario("speed_profile", fmu_dir=[folder / "portable"], fmu_kind="python")


def test_portable_is_not_fooled_by_a_folder_named_portable(tmp_path):
    """Python FMUs in .../portable/sub/ are Python FMUs: 'portable' fails, naming where it
    looked; 'auto' flies them as they are."""
    folder = tmp_path / "weird" / "portable" / "sub"
    folder.mkdir(parents=True)
    for name in NAMES:
        shutil.copy2(FMUS / f"{name}.fmu", folder / f"{name}.fmu")
    with pytest.raises(ScenarioError, match="there is no portable build of it"):
        load_scenario("speed_profile", fmu_dir=[folder], fmu_kind="portable")
    auto = load_scenario("speed_profile", fmu_dir=[folder], fmu_kind="auto")
    assert all(s.path.parent == folder for s in auto.fmus.values())


def _make_stale(path):
    """Rewrite a portable FMU as if it were made from another Python FMU."""
    with zipfile.ZipFile(path) as z:
        entries = {i.filename: z.read(i.filename) for i in z.infolist()}
    md = entries["modelDescription.xml"].decode()
    entries["modelDescription.xml"] = re.sub(r'(<PortableOf of=")[^"]+', r"\g<1>another-build",
                                             md).encode()
    with zipfile.ZipFile(path, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)


def test_a_portable_build_of_another_build_is_never_flown(tmp_path):
    """auto flies the Python FMU found and says why; portable fails saying to rebuild."""
    folder = _copy(tmp_path, ["", "portable"])
    _make_stale(folder / "portable" / "FwmavPlant.fmu")
    auto = load_scenario("speed_profile", fmu_dir=[folder], fmu_kind="auto")
    assert auto.fmus["plant"].path == folder / "FwmavPlant.fmu"
    assert auto.fmus["controller"].path == folder / "portable" / "FwmavController.fmu"
    [note] = [n for n in auto.command_line["notes"] if "plant" in n]
    assert "is the portable build of another build of it (rebuild)" in note
    with pytest.raises(ScenarioError, match=r"fmus.plant: fmu_kind = 'portable', but .* another "
                                            r"build of it \(rebuild\)"):
        load_scenario("speed_profile", fmu_dir=[folder], fmu_kind="portable")


def test_auto_falls_back_per_fmi_version(tmp_path):
    """With no portable FMI 3.0 build, an FMI 3.0 run of auto flies fmi3/ (the version is
    resolved first, then the kind)."""
    folder = _copy(tmp_path, ["", "fmi3", "portable"])
    scenario = load_scenario("speed_profile", fmu_dir=[folder], fmu_kind="auto")
    assert all(s.path.parent == folder / "portable" for s in scenario.fmus.values())
    toml = tmp_path / "fmi3.toml"
    toml.write_text((ROOT / "fwmav_cosim" / "scenarios" / "speed_profile.toml").read_text()
                    .replace('stepping = "events"', 'stepping = "events"\nfmi_version = 3'))
    three = load_scenario(toml, fmu_dir=[folder], fmu_kind="auto")
    assert all(s.path.parent == folder / "fmi3" and not _is_portable(s.path)
               for s in three.fmus.values())
    with pytest.raises(ScenarioError, match="there is no portable build of it"):
        load_scenario(toml, fmu_dir=[folder], fmu_kind="portable")
