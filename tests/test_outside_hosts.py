"""The FMUs in outside co-simulation engines we do not write: the ecos C++ engine (pip
``ecospy``, needs Debian's ``libtbb12``) flies the exported ``speed_profile`` SSP in parallel
mode from a bare environment, and tracks as libcosim and our Jacobi master do.

The FMUs are taken from ``$FWMAV_TEST_FMU_DIR`` (default: fmus/); the test is skipped, with
the reason, if they are not built or ecos cannot run here.

How ecos is run (ecos 0.7.2, ``ecos simulate --help``)::

    env -i PATH=/usr/bin:/bin ecos simulate --path speed_profile.ssp --stepSize 0.001 \\
        --stopTime 18 --parameterSet start_values --csvConfig csv.xml -l warn
                                                         # add --noParallel for serial

ecos applies an SSP parameter set only when it is named (``--parameterSet``; without it every
FMU keeps its own defaults); every component's set is named ``start_values``
(``fwmav_cosim.ssp.PARAMETER_SET``), so the one option applies them all.

It writes ``<ssp stem>.csv`` into its working directory: ``iterations, time`` then
``component::variable[REAL]`` columns, separated by ", ", one row after initialisation and
one after every step, real values printed with 6 decimals. ``--csvConfig`` restricts the
columns (without it the reference's String ``profile``, which contains commas, is written
unquoted and the file cannot be parsed as CSV).
"""
import csv
import glob
import json
import os
import shutil
import stat
import subprocess
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = Path(os.environ.get("FWMAV_TEST_FMU_DIR", ROOT / "fmus"))
NAMES = ("FwmavPlant", "FwmavController", "SpeedReference")    # speed_profile's FMUs
BARE_ENV = {"PATH": "/usr/bin:/bin"}        # no venv on PATH, no LD_PRELOAD, no PYTHONHOME
STEP, STOP = 1e-3, 18.0

missing = [n for n in NAMES if not (FMU_DIR / f"{n}.fmu").is_file()]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"FMUs not built in {FMU_DIR} "
                                f"(missing: {', '.join(missing)}); run build.py first")

CSV_CONFIG = """<?xml version="1.0" encoding="UTF-8"?>
<ecos:CsvConfig xmlns:ecos="http://github.com/Ecos-platform/libecos/resources/schema/CsvConfig">
  <ecos:components>
    <ecos:component name="plant">
{plant}
    </ecos:component>
    <ecos:component name="reference"><ecos:variable name="vx_ref"/></ecos:component>
    <ecos:component name="controller"><ecos:variable name="chi_ref"/></ecos:component>
  </ecos:components>
</ecos:CsvConfig>
"""
PLANT_RECORDED = ("vx_mean", "vz_mean", "chi_mean", "vx", "psi")
PARAMETER_SET = "start_values"      # fwmav_cosim.ssp.PARAMETER_SET, the name of every set


def _ecos_candidates():
    yield shutil.which("ecos")
    # ecospy 0.7.2's wheel installs its executables into <venv>/Scripts (a Windows layout)
    # and keeps a copy in the package's binaries/, neither with the execute bit
    yield str(Path(sysconfig.get_path("scripts")).parent / "Scripts" / "ecos")
    import importlib.util
    spec = importlib.util.find_spec("ecospy")   # not imported: that loads libecosc.so
    if spec is not None and spec.origin:
        yield str(Path(spec.origin).parent / "binaries" / "ecos")


@pytest.fixture(scope="module")
def ecos(tmp_path_factory):
    """An executable ecos, or a skip saying what is missing."""
    found = next((Path(c) for c in _ecos_candidates() if c and Path(c).is_file()), None)
    if found is None:
        pytest.skip("ecos is not installed (pip: ecospy; it also needs Debian's libtbb12)")
    if not os.access(found, os.X_OK):
        copy = tmp_path_factory.mktemp("ecos") / "ecos"
        shutil.copy(found, copy)
        copy.chmod(copy.stat().st_mode | stat.S_IXUSR)
        found = copy
    run = subprocess.run([str(found), "--version"], env=BARE_ENV, capture_output=True,
                         text=True, timeout=60)
    if run.returncode != 0:
        hint = " (apt-get install libtbb12)" if "libtbb" in run.stderr else ""
        pytest.skip(f"ecos ({found}) cannot start{hint}: {run.stderr.strip()[:300]}")
    return found


def _leaked_ssp_dirs():
    # ecos 0.7.2 leaves the unzipped SSP in /tmp/ecos_ssp_<uuid> (its simulation_structure
    # has no virtual destructor, so the SSP's temp_dir is never destroyed); a bare
    # environment has no TMPDIR, hence /tmp
    return set(glob.glob("/tmp/ecos_ssp_*"))


def _remove_our_leftovers(before, ssp):
    """The folders ecos leaked during our run: new, and holding our SystemStructure.ssd
    (a concurrent ecos run of someone else's keeps its own)."""
    with zipfile.ZipFile(ssp) as zf:
        ssd = zf.read("SystemStructure.ssd")
    for leftover in _leaked_ssp_dirs() - before:
        try:
            if (Path(leftover) / "SystemStructure.ssd").read_bytes() == ssd:
                shutil.rmtree(leftover, ignore_errors=True)
        except OSError:
            pass


def _read_ecos_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    data = np.array(rows[1:], dtype=float)
    return {name.split("[")[0]: data[:, i] for i, name in enumerate(rows[0])}


@pytest.mark.parametrize("kind", ["python", "portable"])
@pytest.mark.parametrize("fmi_version", [2, 3])
def test_ecos_parallel_flies_speed_profile_from_a_bare_environment_as_libcosim_does(
        ecos, tmp_path, fmi_version, kind):
    """Both builds: ecos loads FMI 3.0 FMUs too (fmus/fmi3/, at the fixed step: it neither
    allows early return nor uses Event Mode, so the plant steps as the FMI 2.0 one); both
    kinds: the Python FMUs and the portable ones (docs/portable.md), each SSP against our
    master's run of the same FMUs."""
    from fwmav_cosim.cli import main
    from fwmav_cosim.master import run_scenario
    from fwmav_cosim.scenario import load_scenario, resolve_scenario_path, with_overrides
    if fmi_version == 3 and not all((FMU_DIR / "fmi3" / f"{n}.fmu").is_file() for n in NAMES):
        pytest.skip(f"FMI 3.0 FMUs not built in {FMU_DIR / 'fmi3'}")
    ssp = tmp_path / "speed_profile.ssp"
    assert main(["export-ssp", "speed_profile", str(ssp), "--fmu-dir", str(FMU_DIR),
                 "--step", str(STEP), "--fmi-version", str(fmi_version),
                 "--fmu-kind", kind]) == 0
    config = tmp_path / "csv.xml"
    config.write_text(CSV_CONFIG.format(plant="\n".join(
        f'      <ecos:variable name="{v}"/>' for v in PLANT_RECORDED)))

    before = _leaked_ssp_dirs()
    try:
        run = subprocess.run([str(ecos), "simulate", "--path", str(ssp), "--stepSize", str(STEP),
                              "--stopTime", str(STOP), "--parameterSet", PARAMETER_SET,
                              "--csvConfig", str(config), "-l", "warn"],
                             cwd=tmp_path, env=BARE_ENV, capture_output=True, text=True,
                             timeout=900)
    finally:
        _remove_our_leftovers(before, ssp)
    output = run.stdout + run.stderr
    assert run.returncode == 0, output[-3000:]
    assert "[error]" not in output and "[critical]" not in output, output[-3000:]

    out = _read_ecos_csv(tmp_path / "speed_profile.csv")
    steps = round(STOP / STEP)
    np.testing.assert_array_equal(out["iterations"], np.arange(steps + 1))
    assert out["time"][-1] == pytest.approx(STOP)

    # ecos's fixed-step algorithm is Jacobi (every FMU steps from the values of the last
    # communication point, then the connections are copied), as libcosim's is: its flight
    # is the orchestrator's Jacobi run at the same 1 ms step, which libcosim's equals to
    # 1e-12 (tests/test_orchestrator_ssp.py, docs/ssp.md). ecos prints reals with 6
    # decimals, so equal trajectories differ by up to 5e-7 (measured: 5.0e-7 on every
    # column, i.e. equal to print precision); 1e-6 allows one print quantum and is still
    # 300 times tighter than the Gauss-Seidel/Jacobi difference of the same run
    # (3.2e-4 m/s in vx_mean, 1.2e-3 rad in chi_mean).
    scenario = with_overrides(load_scenario(resolve_scenario_path("speed_profile"),
                                            fmu_dir=FMU_DIR, fmu_kind=kind),
                              algorithm="jacobi", step=STEP, stepping="fixed",
                              fmi_version=fmi_version)
    reference = run_scenario(scenario)
    assert reference.status == "completed" and len(reference.time) == steps + 1
    np.testing.assert_allclose(out["time"], reference.time, rtol=0, atol=1e-9)
    for name in PLANT_RECORDED:
        np.testing.assert_allclose(out[f"plant::{name}"], reference.column(f"plant.{name}"),
                                   rtol=0, atol=1e-6, err_msg=name)
    np.testing.assert_allclose(out["reference::vx_ref"], reference.column("reference.vx_ref"),
                               rtol=0, atol=1e-6)

    # and it tracks: docs/scenarios.md's speed_profile figures at a fixed 1 ms step are 0.040 m/s
    # in vx, 0.025 m/s in vz, 1.10 deg in chi (wingbeat means, t >= 1 s)
    assert out["reference::vx_ref"].max() == pytest.approx(1.0)
    settled = out["time"] >= 1.0
    vx_error = np.abs(out["plant::vx_mean"] - out["reference::vx_ref"])[settled].max()
    vz_error = np.abs(out["plant::vz_mean"])[settled].max()
    chi_error = np.degrees(np.abs(out["plant::chi_mean"] - out["controller::chi_ref"]))[settled].max()
    print(f"\ntracking, ecos, linux64, {kind} FMUs, FMI {fmi_version}.0: max |vx - vx_ref| = "
          f"{vx_error:.6g} m/s, max |vz| = {vz_error:.6g} m/s, max |chi - chi_ref| = "
          f"{chi_error:.6g} deg (6 printed decimals)")
    col, late = reference.column, reference.time >= 1.0
    ours = (np.abs(col("plant.vx_mean") - col("reference.vx_ref"))[late].max(),
            np.abs(col("plant.vz_mean"))[late].max(),
            np.degrees(np.abs(col("plant.chi_mean") - col("controller.chi_ref")))[late].max())
    print(f"tracking, our master (Jacobi), linux64, {kind} FMUs, FMI {fmi_version}.0: max |vx - "
          f"vx_ref| = {ours[0]:.6g} m/s, max |vz| = {ours[1]:.6g} m/s, max |chi - chi_ref| = "
          f"{ours[2]:.6g} deg")
    assert vx_error < 0.06 and vz_error < 0.04 and chi_error < 2.0, (vx_error, vz_error, chi_error)
    # `fwmav-cosim metrics` scores ecos's file as our run is scored (6 printed decimals: 5e-7
    # in each value, so 1e-6 m/s, and 1e-6 rad = 6e-5 deg in a difference of two)
    from fwmav_cosim.metrics import tracking_metrics
    assert main(["metrics", str(tmp_path / "speed_profile.csv"), "--scenario", "speed_profile",
                 "--fmu-dir", str(FMU_DIR), "--fmu-kind", kind, "--out",
                 str(tmp_path / "m.json")]) == 0
    got = json.loads((tmp_path / "m.json").read_text())["metrics"]
    want = tracking_metrics(reference)
    assert got["n_samples"] == want["n_samples"]
    for key in ("max_abs_vx_error", "rms_vx_error", "max_abs_vz", "rms_vz"):
        assert got[key] == pytest.approx(want[key], abs=1e-6), key
    for key in ("max_abs_chi_error_deg", "rms_chi_error_deg"):
        assert got[key] == pytest.approx(want[key], abs=6e-5), key
    assert abs(out["plant::vx_mean"][-1]) < 0.01
    # the wings flapped the whole flight: about 18 s x 24 Hz x 2 pi of phase
    assert 2600 < out["plant::psi"][-1] < 2800


@pytest.mark.parametrize("kind", ["python", "portable"])
@pytest.mark.parametrize("fmi_version", [2, 3])
def test_ecos_applies_the_bindings_a_string_with_no_connector_too(ecos, tmp_path, fmi_version,
                                                                   kind):
    """``--parameterSet start_values`` applies every component's set: a changed mass, and a
    profile other than the FMU's default, bound as an ssv:String with no ssd:Connector
    (OMSimulator's importer refuses ssc:String connectors; a binding names FMU variables,
    SSP 1.0). Without the option ecos applies none (the check bites). 50 ms of flight."""
    from fwmav_cosim.cli import main
    from fwmav_cosim.ssp import PARAMETER_SET as exported_name
    assert exported_name == PARAMETER_SET
    if fmi_version == 3 and not all((FMU_DIR / "fmi3" / f"{n}.fmu").is_file() for n in NAMES):
        pytest.skip(f"FMI 3.0 FMUs not built in {FMU_DIR / 'fmi3'}")
    ssp = tmp_path / "speed_profile.ssp"
    assert main(["export-ssp", "speed_profile", str(ssp), "--fmu-dir", str(FMU_DIR),
                 "--step", str(STEP), "--fmi-version", str(fmi_version), "--fmu-kind", kind,
                 "--set", "reference.profile=0:0, 0.02:0, 0.04:0.5",
                 "--set", "plant.mass=1.7e-3"]) == 0
    with zipfile.ZipFile(ssp) as zf:
        ssd = zf.read("SystemStructure.ssd").decode()
    assert '<ssv:String value="0:0, 0.02:0, 0.04:0.5" />' in ssd
    assert 'name="profile" kind=' not in ssd and "<ssc:String" not in ssd
    config = tmp_path / "csv.xml"
    config.write_text(CSV_CONFIG.format(plant='      <ecos:variable name="mass"/>'))
    runs = {}
    for option in ([], ["--parameterSet", PARAMETER_SET]):
        before = _leaked_ssp_dirs()
        try:
            run = subprocess.run([str(ecos), "simulate", "--path", str(ssp), "--stepSize",
                                  str(STEP), "--stopTime", "0.05", *option, "--csvConfig",
                                  str(config), "-l", "warn"], cwd=tmp_path, env=BARE_ENV,
                                 capture_output=True, text=True, timeout=300)
        finally:
            _remove_our_leftovers(before, ssp)
        assert run.returncode == 0, (run.stdout + run.stderr)[-3000:]
        out = _read_ecos_csv(tmp_path / "speed_profile.csv")
        runs[bool(option)] = dict(zip(np.round(out["time"], 6), out["reference::vx_ref"])), \
            out["plant::mass"]
    vx_ref, mass = runs[True]
    # the bound profile, not the FMU's default (which is 0 until t = 2 s), and mass
    assert vx_ref[0.03] == pytest.approx(0.25, abs=1e-6)
    assert vx_ref[0.045] == pytest.approx(0.5, abs=1e-6)
    assert np.all(mass == 1.7e-3)
    vx_ref, mass = runs[False]
    assert vx_ref[0.045] == 0.0 and np.all(mass != 1.7e-3)
