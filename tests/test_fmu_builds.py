"""FMUs of several builds in one process (issue 26, item 6; fwmav_boot): each Python FMU runs
the fwmav_fmu of its own build, imported under a name of that build (``_fwmav_fmu_<stamp>``);
FMUs of one build share that import, and one of the host's own content uses the host's
``fwmav_fmu``. Also: the package imports itself only relatively (else a copy under another
name would run pieces of the host's), and a serialized state crosses between a process that
runs the build as the host's ``fwmav_fmu`` and one that runs it under its build name."""
import ast
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "fwmav_fmu"
FMU_DIR = Path(os.environ.get("FWMAV_TEST_FMU_DIR", ROOT / "fmus"))
OTHER_STAMP = "0ther0build0"
OFFSET = 100.0
"""The other build's SpeedReference answers its profile plus OFFSET m/s."""


def test_the_package_imports_itself_only_relatively():
    absolute = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            absolute += [f"{path.relative_to(ROOT)}:{node.lineno}: {n}" for n in names
                         if n == "fwmav_fmu" or n.startswith("fwmav_fmu.")]
    assert not absolute, absolute


def _fmu(name, version=2):
    fmu = (FMU_DIR if version == 2 else FMU_DIR / "fmi3") / f"{name}.fmu"
    if not fmu.is_file():
        pytest.skip(f"{fmu} not built (python build.py fmus)")
    return fmu


def _other_build(fmu, dest):
    """``fmu`` as another build would make it: another stamp, and physics code that differs
    (its reference speed is OFFSET m/s higher)."""
    patch = (f"\n\n_at = Profile.at\nProfile.at = lambda self, t: _at(self, t) + {OFFSET!r}"
             "  # another build's code\n").encode()
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "resources/fwmav_fmu/_stamp.txt":
                data = f"{OTHER_STAMP}\n".encode()
            elif item.filename == "resources/fwmav_fmu/reference.py":
                data += patch
            zout.writestr(item, data)
    return dest


FLY = """if True:
    import json, sys
    from fmpy import simulate_fmu
    if sys.argv[1] == "host":
        import fwmav_fmu  # noqa: F401 - the host runs the package itself
    out = {}
    for label, path in zip(sys.argv[2::2], sys.argv[3::2]):
        reference = "SpeedReference" in path
        result = simulate_fmu(path, stop_time=3.0 if reference else 0.05, output_interval=0.5,
                              start_values={"profile": "0:0, 2:0, 4:2"} if reference else {})
        out.setdefault(label, []).append(float(result["vx_ref"][-1]) if reference else None)
    out["modules"] = sorted({m.split(".")[0] for m in sys.modules if "fwmav_fmu" in m})
    print(json.dumps(out))
"""


def _fly(tmp_path, host, *labelled):
    args = [x for label, path in labelled for x in (label, str(path))]
    run = subprocess.run([sys.executable, "-c", FLY, host, *args], capture_output=True,
                         text=True, timeout=600, cwd=tmp_path,
                         env={**os.environ, "FWMAV_CACHE_DIR": str(tmp_path / "cache")})
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("host", ["bare", "host"])
def test_fmus_of_two_builds_in_one_process_each_run_their_own_code(tmp_path, version, host):
    """This build, the other, this again, the other again: each answers its own code's value
    (vx_ref at 3 s of the profile "0:0, 2:0, 4:2" is 1 m/s), in a bare Python host and in one
    that imported fwmav_fmu itself."""
    ours = _fmu("SpeedReference", version)
    theirs = _other_build(ours, tmp_path / "SpeedReference.fmu")
    got = _fly(tmp_path, host, ("ours", ours), ("theirs", theirs), ("ours", ours),
               ("theirs", theirs))
    assert got["ours"] == [1.0, 1.0], got
    assert got["theirs"] == [1.0 + OFFSET, 1.0 + OFFSET], got
    assert f"_fwmav_fmu_{OTHER_STAMP}" in got["modules"], got


def test_fmus_of_one_build_share_one_import_and_a_host_of_the_same_content_lends_its_own(tmp_path):
    """Four FMUs of one build in a bare host: one import of the package, under the build's
    name. In a host that runs fwmav_fmu of the same content (the FMUs built from this tree),
    none: the FMUs use the host's."""
    from fwmav_fmu.slaves.packaging import package_stamp
    fmus = [("f", _fmu(n)) for n in ("FwmavPlant", "FwmavController", "SpeedReference")]
    stamp = (zipfile.Path(fmus[0][1]) / "resources" / "fwmav_fmu" / "_stamp.txt").read_text().strip()
    bare = _fly(tmp_path, "bare", *fmus)
    assert bare["modules"] == [f"_fwmav_fmu_{stamp}"], bare
    if stamp != package_stamp():
        pytest.skip(f"{FMU_DIR} was built from another tree than this one")
    hosted = _fly(tmp_path, "host", *fmus)
    assert hosted["modules"] == ["fwmav_fmu"], hosted


STATE = """if True:
    import sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    mode, fmu, blob_file = sys.argv[1:4]
    if mode == "write":
        import fwmav_fmu  # noqa: F401 - this process runs the build as the host's package
    md = read_model_description(fmu)
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu), instanceName="x",
                  modelIdentifier=md.coSimulation.modelIdentifier)
    s.instantiate(); s.setupExperiment(startTime=0.0)
    s.enterInitializationMode(); s.exitInitializationMode()
    t = 0.0
    if mode == "write":
        for _ in range(10):
            s.doStep(t, 1e-3); t += 1e-3
        open(blob_file, "wb").write(bytes(s.serializeFMUstate(s.getFMUstate())))
    else:
        s.setFMUstate(s.deSerializeFMUstate(open(blob_file, "rb").read()))
        for _ in range(10):
            t += 1e-3                   # the writer's time, to the bit
    for _ in range(10):
        s.doStep(t, 1e-3); t += 1e-3
    print(repr(s.getReal(outputs)))
    print(sorted({m.split(".")[0] for m in sys.modules if "fwmav_fmu" in m}))
    s.terminate(); s.freeInstance()
"""


def test_a_state_serialized_under_the_hosts_import_deserializes_under_the_builds_name(tmp_path):
    from fwmav_fmu.slaves.packaging import package_stamp
    fmu = _fmu("FwmavPlant")
    stamp = (zipfile.Path(fmu) / "resources" / "fwmav_fmu" / "_stamp.txt").read_text().strip()
    if stamp != package_stamp():
        pytest.skip(f"{FMU_DIR} was built from another tree than this one")
    blob = tmp_path / "state.bin"
    runs = [subprocess.run([sys.executable, "-c", STATE, mode, str(fmu), str(blob)],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path,
                           env={**os.environ, "FWMAV_CACHE_DIR": str(tmp_path / "cache")})
            for mode in ("write", "read")]
    for run in runs:
        assert run.returncode == 0, run.stderr[-3000:]
    (written, names_w), (read, names_r) = (run.stdout.strip().splitlines()[-2:] for run in runs)
    assert names_w == "['fwmav_fmu']" and names_r == f"['_fwmav_fmu_{stamp}']", (names_w, names_r)
    assert written == read
