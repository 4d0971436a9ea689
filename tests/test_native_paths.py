"""Resource folders that are not ASCII, in hosts under the C locale (issue 26, item 5).

An FMU extracted into a folder named with ``ü`` (UTF-8: C3 BC), or with a byte that is not
UTF-8 (FF), run with ``env -i PATH=/usr/bin:/bin LANG=C LC_ALL=C``: instantiate, initialise,
step and free succeed, FMI 2.0 (tests/native_host/layer_host.c, the resource location a
percent-encoded file:// URI or the plain path) and FMI 3.0 (tests/native_host/fmi3_host.c,
the resource path as it is), for the Python FMUs and the portable ones. The Python FMUs'
layer starts its interpreter in UTF-8 mode, and hands an interpreter it joins the location
decoded as UTF-8 (not through the locale): a host that started Python itself under the C
locale (file-system encoding ASCII: layer_host's private-python mode), and a Python host
whose interpreter is not in UTF-8 mode (``python -X utf8=0``, fmpy).

Before (the layer of HEAD when the issue was filed), the Python FMUs' instantiation returned
NULL with ``'ascii' codec can't encode character '\\xfc'`` (``ü``) or ``'utf-8' codec can't
decode byte 0xff`` (FF). The FMUs are taken from ``$FWMAV_TEST_FMU_DIR`` (default fmus/),
so ``FWMAV_TEST_FMU_DIR=/tmp/fmus_before`` runs these tests against another build.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = Path(os.environ.get("FWMAV_TEST_FMU_DIR", ROOT / "fmus"))
SOURCES = Path(__file__).resolve().parent / "native_host"
C_LOCALE = {"PATH": "/usr/bin:/bin", "LANG": "C", "LC_ALL": "C"}
TIMEOUT = 120
PLANT = "FwmavPlant"
KINDS = {"python": FMU_DIR, "portable": FMU_DIR / "portable"}
# folder names: UTF-8 'ü' (with a space, as in the report), a byte that is not UTF-8 (as
# os.fsdecode gives it: a lone surrogate, passed to the host as the byte FF)
FOLDERS = {"u-umlaut": "unicode ü", "not-utf8": os.fsdecode(b"bad\xff x")}
# fmi3_host's wiring file separates its fields with blanks: the same names without a space
FOLDERS3 = {key: name.replace(" ", "_") for key, name in FOLDERS.items()}


def _fmu(kind, version):
    folder = KINDS[kind] / ("fmi3" if version == 3 else "")
    path = folder / f"{PLANT}.fmu"
    if not path.is_file():
        pytest.skip(f"no {kind} FMI {version}.0 {PLANT} in {folder}: run build.py")
    return path


def _run(args, env=C_LOCALE, timeout=TIMEOUT):
    try:
        p = subprocess.run([os.fsencode(str(a)) for a in args], env=env, capture_output=True,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"timeout ({timeout} s): {args}")
    out = p.stdout.decode("utf-8", "replace")
    err = p.stderr.decode("utf-8", "replace")
    return p.returncode, out, err, f"[exit {p.returncode}]\n--- stdout\n{out[-3000:]}\n" \
        f"--- stderr\n{err[-3000:]}"


def _compile(out, name, *flags):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not cc:
        pytest.skip("no C compiler (cc or gcc): the native-host tests need one")
    import fmpy
    exe = out / name
    p = subprocess.run([cc, "-std=c11", "-O2", "-Wall", "-Wextra",
                        f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(exe),
                        str(SOURCES / f"{name}.c"), "-ldl", *flags],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return exe


@pytest.fixture(scope="module")
def layer_host(tmp_path_factory):
    return _compile(tmp_path_factory.mktemp("layer_host"), "layer_host", "-lpthread")


@pytest.fixture(scope="module")
def fmi3_host(tmp_path_factory):
    return _compile(tmp_path_factory.mktemp("fmi3_host"), "fmi3_host")


def _extract(fmu, folder):
    from fmpy import extract, read_model_description
    md = read_model_description(str(fmu))
    extract(str(fmu), unzipdir=str(folder))
    assert (folder / "resources").is_dir()
    return md


def _spec(md, folder):
    vr = next(v.valueReference for v in md.modelVariables if v.name == "vx")
    return [folder, md.coSimulation.modelIdentifier, md.guid, vr]


@pytest.mark.parametrize("plain", [False, True], ids=["uri", "plain-path"])
@pytest.mark.parametrize("folder", list(FOLDERS))
@pytest.mark.parametrize("kind", list(KINDS))
def test_fmi2_c_host_under_the_c_locale(layer_host, tmp_path, kind, folder, plain):
    """No Python in the host: the layer starts one (in UTF-8 mode)."""
    where = tmp_path / FOLDERS[folder] / PLANT
    md = _extract(_fmu(kind, 2), where)
    code, out, _, tail = _run([layer_host, "run", *(["--plain-path"] if plain else []),
                               *_spec(md, where)])
    assert code == 0 and "instance: ok" in out and "host: done" in out, tail
    assert "loglines: 0" in out, tail


@pytest.mark.parametrize("folder", list(FOLDERS))
def test_fmi2_c_host_with_fwmav_python_under_the_c_locale(layer_host, tmp_path, folder):
    """FWMAV_PYTHON set: the layer asks that Python about itself (the script in the
    resources folder is its argument), then starts it."""
    where = tmp_path / FOLDERS[folder] / PLANT
    md = _extract(_fmu("python", 2), where)
    code, out, _, tail = _run([layer_host, "run", *_spec(md, where)],
                              env={**C_LOCALE, "FWMAV_PYTHON": sys.executable})
    assert code == 0 and "host: done" in out, tail


@pytest.mark.parametrize("folder", list(FOLDERS))
def test_fmi2_c_host_with_its_own_python_under_the_c_locale(layer_host, tmp_path, folder):
    """The host started Python itself (RTLD_LOCAL, Py_InitializeEx, its file-system encoding
    ASCII under LANG=C): the layer joins that interpreter."""
    fmu = _fmu("python", 2)
    where = tmp_path / FOLDERS[folder] / PLANT
    md = _extract(fmu, where)
    cfg = (where / "resources" / "fwmav_python.cfg").read_text()
    if "libpython=\n" in cfg or "libpython=" not in cfg:
        pytest.skip("the FMU's Python has no shared libpython")
    code, out, _, tail = _run([layer_host, "private-python", *_spec(md, where)])
    assert code == 0 and "host: done" in out, tail


@pytest.mark.parametrize("folder", list(FOLDERS3))
@pytest.mark.parametrize("kind", list(KINDS))
def test_fmi3_c_host_under_the_c_locale(fmi3_host, tmp_path, kind, folder):
    where = tmp_path / FOLDERS3[folder]
    md = _extract(_fmu(kind, 3), where)
    vx = next(v.valueReference for v in md.modelVariables if v.name == "vx")
    wiring = tmp_path / "wiring.txt"
    wiring.write_bytes(os.fsencode(
        f"fmu {where} {md.coSimulation.modelIdentifier} {md.instantiationToken} plant\n"
        f"record 0 {vx} plant.vx\nmode fixed\nplant 0\nrun 0.0 0.01 0.005\n"))
    code, out, err, tail = _run([fmi3_host, wiring])
    assert code == 0, tail
    rows = out.splitlines()
    assert rows[0] == "time,plant.vx" and len(rows) == 4, tail     # t = 0, 5 ms, 10 ms
    assert "communication_points=3" in err, tail


JOINED = """if True:
    import sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    print("encoding", sys.getfilesystemencoding(), sys.flags.utf8_mode)
    fmu, folder = sys.argv[1:]
    md = read_model_description(fmu)
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu, unzipdir=folder),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    slave.doStep(0.0, 1e-3)
    print("vx", slave.getReal([next(v.valueReference for v in md.modelVariables
                                    if v.name == "vx")])[0])
    slave.terminate()
    slave.freeInstance()
    print("joined: done")
"""


@pytest.mark.parametrize("kind", list(KINDS))
def test_fmi2_in_a_python_host_not_in_utf8_mode(tmp_path, kind):
    """fmpy in ``python -X utf8=0`` under LANG=C: file names are ASCII there (a non-ASCII
    byte as a lone surrogate); the layer joins that interpreter. (fmpy's FMI 3.0 API cannot
    pass such a path: it encodes the resource path to UTF-8 strictly.)"""
    fmu = _fmu(kind, 2)
    code, out, _, tail = _run([sys.executable, "-X", "utf8=0", "-c", JOINED, fmu,
                               tmp_path / FOLDERS["u-umlaut"] / PLANT])
    assert "encoding ascii 0" in out, tail          # the case this test is about
    assert code == 0 and "joined: done" in out, tail


DELETED = """if True:
    import shutil, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    fmu, version, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    md = read_model_description(fmu)
    folder = extract(fmu)
    def slave():
        common = dict(unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="x")
        if version == 3:
            return FMU3Slave(guid=md.instantiationToken, **common)
        return FMU2Slave(guid=md.guid, **common)
    first = slave()
    second = slave() if mode == "alive" else first  # the binary loaded (the same handle twice)
    if mode != "none":                       # an instance alive while its folder goes
        first.instantiate(loggingOn=True)
    shutil.rmtree(folder)
    try:
        if mode == "reset":                  # the instance's own reset
            first.reset()
        else:
            second.instantiate(loggingOn=True)   # fmpy's logger prints the FMU's lines
        print("INSTANTIATED", flush=True)
    except Exception as exc:
        print("REFUSED", exc, flush=True)
    if mode == "reset":                      # the reset the refusals then ask for
        try:
            first.reset()
        except Exception as exc:
            print("REFUSED AGAIN", exc, flush=True)
"""


@pytest.mark.parametrize("alive", ["none", "alive", "reset"])
@pytest.mark.parametrize("version", [2, 3])
def test_a_deleted_extraction_folder_is_named_as_such(version, alive, tmp_path):
    """The folder an FMU was extracted to is deleted, then an instance is made (with none
    alive: the layer's first read of its table; with one alive: the slave's) or the alive
    one is reset (the slave's restart), twice: no instance, or a refused reset, and the
    message names the folder and says it is gone (before: "not packaged by fwmav-cosim's
    export layer: repackage it", or with an instance alive an instance made with no start
    values; the second reset said nothing)."""
    fmu = _fmu("python", version)
    run = subprocess.run([sys.executable, "-c", DELETED, str(fmu), str(version), alive],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "REFUSED" in run.stdout and "INSTANTIATED" not in run.stdout, run.stdout[-3000:]
    assert "resources folder" in run.stdout and "does not exist" in run.stdout, run.stdout[-3000:]
    assert "extract the FMU again" in run.stdout and "repackage" not in run.stdout, run.stdout[-3000:]
    if alive == "reset":    # a second reset is refused saying why too (it said nothing)
        assert "REFUSED AGAIN" in run.stdout, run.stdout[-3000:]
        assert run.stdout.count("does not exist") == 2, run.stdout[-3000:]
