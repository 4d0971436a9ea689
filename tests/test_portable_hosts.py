"""The portable FMUs (fmus/portable/, fmus/portable/fmi3/: the models compiled from C, no Python
on the target) in the native C hosts of tests/native_host/:

1. on Linux in a private mount namespace where no Python exists at all (every installation,
   venv and libpython hidden, checked from inside): they fly speed_profile to the rows of
   the Python FMUs flown by the same host outside it; the Python FMUs, in there, give a NULL
   instance and one clear message;
2. on Windows (the hosts cross-compiled with mingw-w64, run under wine) from their win64 /
   x86_64-windows binaries: the rows of their Linux binaries;
3. compiled from their own sources/ with gcc and with clang (the plain `cc -shared -fPIC
   sources/*.c -lm` of an importer): the rows of the shipped binaries; the
   modelDescription's <SourceFiles> and FMI 3.0's buildDescription.xml list exactly those
   sources;
4. their binaries depend on system libraries only, and each FMU is small.

Rows are compared column by column relative to the column's largest magnitude (an absolute
tolerance for a column that is all zeros). Skipped, with the reason, if the FMUs are not
built, if unshare is not permitted, if wine, mingw-w64 or clang is missing.
"""
import fcntl
import glob
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = ROOT / "fmus"
PORTABLE_DIR = {2: FMU_DIR / "portable", 3: FMU_DIR / "portable" / "fmi3"}
PYTHON_DIR = {2: FMU_DIR, 3: FMU_DIR / "fmi3"}
BINARIES = {2: ("linux64", "win64"), 3: ("x86_64-linux", "x86_64-windows")}
NAMES = ("FwmavPlant", "FwmavController", "TrimController", "FixedGainController",
         "FwmavSampledLQR", "SpeedReference", "GustWind")
NATIVE_HOST = Path(__file__).resolve().parent / "native_host"
HOST_SOURCE = {2: NATIVE_HOST / "cosim_host.c", 3: NATIVE_HOST / "fmi3_host.c"}
BARE_ENV = {"PATH": "/usr/bin:/bin"}
RTOL = 1e-9                 # portable vs Python, win64 vs linux64
RTOL_SOURCES = 1e-12        # compiled from sources/ vs the shipped binary
MAX_FMU_BYTES = 2 * 1024 * 1024
FLIGHT = {2: 18.0, 3: 6.0}  # s of speed_profile, fixed 1 ms (the FMI 3.0 Python FMUs: 6 s)

sys.path.insert(0, str(NATIVE_HOST))
from wiring import write_wiring  # noqa: E402

missing = [str(PORTABLE_DIR[v] / f"{n}.fmu") for v in (2, 3) for n in NAMES
           if not (PORTABLE_DIR[v] / f"{n}.fmu").is_file()]
pytestmark = pytest.mark.skipif(bool(missing), reason=f"portable FMUs not built (missing: "
                                f"{', '.join(missing)}); run `python build.py fmus` first")


def _need_python_fmus(version):
    absent = [n for n in ("FwmavPlant", "FwmavController", "SpeedReference")
              if not (PYTHON_DIR[version] / f"{n}.fmu").is_file()]
    if absent:
        pytest.skip(f"the Python FMUs {', '.join(absent)} are not built in {PYTHON_DIR[version]}")


# ---- helpers ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fmi_headers():
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


@pytest.fixture(scope="module")
def hosts(tmp_path_factory, fmi_headers):
    """{2: cosim_host, 3: fmi3_host}, built with gcc (warnings are errors)."""
    gcc = shutil.which("gcc")
    if not gcc:
        pytest.skip("gcc is not installed: the C hosts are compiled with it")
    folder = tmp_path_factory.mktemp("hosts")
    out = {}
    for version, source in HOST_SOURCE.items():
        exe = folder / source.stem
        build = subprocess.run([gcc, "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror",
                                f"-I{fmi_headers}", "-o", str(exe), str(source), "-ldl"],
                               capture_output=True, text=True)
        assert build.returncode == 0, build.stderr
        out[version] = exe
    return out


def _scenario(name, kind, version=2, stop_time=None):
    """Shipped scenario ``name`` at a fixed 1 ms step, the FMUs of ``kind`` (portable or
    python) of FMI ``version``."""
    from fwmav_cosim.scenario import load_scenario, resolve_scenario_path, with_overrides
    scenario = with_overrides(load_scenario(resolve_scenario_path(name), fmu_dir=FMU_DIR,
                                            fmu_kind=kind),
                              algorithm="jacobi", step=1e-3, stepping="fixed",
                              stop_time=stop_time, fmi_version=version)
    for role, spec in scenario.fmus.items():     # the FMUs asked for, not a fallback
        expected = (PORTABLE_DIR if kind == "portable" else PYTHON_DIR)[version]
        assert spec.path.parent == expected.resolve(), (role, spec.path)
    return scenario


def _columns(scenario):
    """Every Real/Float64 output of every FMU of the scenario, as role.name."""
    from fmpy import read_model_description
    columns = []
    for role, spec in scenario.fmus.items():
        md = read_model_description(str(spec.path))
        columns += [f"{role}.{v.name}" for v in md.modelVariables
                    if v.causality == "output" and v.type in ("Real", "Float64")]
    return columns


def _wire(scenario, folder, version):
    """Unzip the scenario's FMUs into ``folder`` and write the host's wiring file there."""
    folder.mkdir(parents=True, exist_ok=True)
    return write_wiring(scenario, folder, _columns(scenario),
                        mode="fixed" if version == 3 else None)


def _rows(stdout, columns=None):
    header, *lines = stdout.splitlines()
    if columns is not None:
        assert header.split(",") == ["time"] + list(columns)
    return np.loadtxt(lines, delimiter=",", ndmin=2)


def _fly(argv, env=BARE_ENV, timeout=600, columns=None):
    run = subprocess.run([str(a) for a in argv], env=env, capture_output=True, text=True,
                         timeout=timeout)
    assert run.returncode == 0, f"{argv}: exit {run.returncode}\n{run.stderr[-3000:]}"
    return _rows(run.stdout, columns)


def _relative_differences(rows, reference):
    """Per column: max |rows - reference| / max |reference| (1 for an all-zero column, so
    that its tolerance is absolute). The time column is compared exactly elsewhere."""
    assert rows.shape == reference.shape, (rows.shape, reference.shape)
    scale = np.abs(reference).max(axis=0)
    scale[scale == 0] = 1.0
    return np.abs(rows - reference).max(axis=0) / scale


def _report(title, header, rows, reference, rtol):
    """Print the differences of ``rows`` from ``reference``, assert they are within rtol."""
    np.testing.assert_array_equal(rows[:, 0], reference[:, 0], err_msg=f"{title}: time")
    rel = _relative_differences(rows, reference)
    absolute = np.abs(rows - reference).max(axis=0)
    worst = int(np.argmax(rel[1:])) + 1
    equal = int(np.sum(absolute[1:] == 0))
    print(f"\n{title}: {len(rows)} rows x {len(header) - 1} columns; max relative difference "
          f"{rel[1:].max():.3g} ({header[worst]}: {absolute[worst]:.3g} absolute); "
          f"{equal}/{len(header) - 1} columns bit-equal")
    bad = [f"{header[k]}: {rel[k]:.3g}" for k in range(1, len(header)) if not rel[k] <= rtol]
    assert not bad, f"{title}: columns beyond {rtol:g} relative: {', '.join(bad)}"
    return rel[1:].max()


def _print_tracking(label, header, rows):
    """The tracking metrics of a speed_profile flight (as fwmav_cosim.metrics words them:
    wingbeat means, t >= 1 s), printed for the record; returns them."""
    col = {name: rows[:, header.index(name)] for name in
           ("time", "plant.vx_mean", "plant.vz_mean", "plant.chi_mean", "reference.vx_ref",
            "controller.chi_ref")}
    settled = col["time"] >= 1.0
    vx = np.abs(col["plant.vx_mean"] - col["reference.vx_ref"])[settled].max()
    vz = np.abs(col["plant.vz_mean"])[settled].max()
    chi = np.degrees(np.abs(col["plant.chi_mean"] - col["controller.chi_ref"]))[settled].max()
    print(f"\ntracking, {label}: max |vx - vx_ref| = {vx:.6g} m/s, max |vz| = {vz:.6g} m/s, "
          f"max |chi - chi_ref| = {chi:.6g} deg")
    return vx, vz, chi


# ---- 1. Linux, no Python at all -------------------------------------------------------------

def _realpath(path):
    return Path(os.path.realpath(path))


def _loader_dirs():
    """The folders the dynamic loader searches: the defaults and /etc/ld.so.conf's."""
    dirs = ["/lib", "/usr/lib", "/lib64", "/usr/lib64", "/lib/x86_64-linux-gnu",
            "/usr/lib/x86_64-linux-gnu", "/usr/local/lib"]

    def read(path, depth=0):
        try:
            text = Path(path).read_text(errors="replace")
        except OSError:
            return
        for line in text.splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("include") and depth < 8:
                pattern = line.split(None, 1)[1]
                for found in sorted(glob.glob(os.path.join("/etc", pattern))):
                    read(found, depth + 1)
            elif line:
                dirs.append(line)
    read("/etc/ld.so.conf")
    return sorted({_realpath(d) for d in dirs if os.path.isdir(d)})


def _ldconfig_python_libraries():
    ldconfig = shutil.which("ldconfig", path="/usr/sbin:/sbin:/usr/bin:/bin")
    if not ldconfig:
        return []
    out = subprocess.run([ldconfig, "-p"], capture_output=True, text=True).stdout
    return [line.rsplit("=> ", 1)[1].strip() for line in out.splitlines()
            if "python" in line.lower() and "=> " in line]


def _python_cfg_paths():
    """executable, libpython, stdlib recorded in the Python FMUs' fwmav_python.cfg."""
    paths = set()
    for version in (2, 3):
        for fmu in PYTHON_DIR[version].glob("*.fmu"):
            with zipfile.ZipFile(fmu) as z:
                if "resources/fwmav_python.cfg" not in z.namelist():
                    continue
                for line in z.read("resources/fwmav_python.cfg").decode().splitlines():
                    key, _, value = line.partition("=")
                    if key in ("executable", "libpython", "stdlib") and value:
                        paths.add(value)
    return sorted(paths)


def _no_python_plan(keep):
    """What to hide: (folders to cover with an empty tmpfs, {folder: names to white out}).

    The folders are the Python installations and venvs (this interpreter's, pyenv's, the
    system's stdlib folders, the ones the Python FMUs recorded, fwmav-cosim's cache); the
    names are every *python* entry of the folders on PATH and every libpython* of the
    loader's folders (hidden by an overlay with whiteouts: a file cannot take a tmpfs).
    ``keep``: folders that must stay visible (the test's own), never covered."""
    home = Path.home()
    cfg = _python_cfg_paths()
    caches = [os.environ.get("FWMAV_CACHE_DIR"), os.environ.get("XDG_CACHE_HOME") and
              Path(os.environ["XDG_CACHE_HOME"]) / "fwmav-cosim"]
    candidates = [home / ".pyenv", home / ".cache" / "fwmav-cosim", *filter(None, caches),
                  ROOT / ".venv",
                  sys.prefix, sys.base_prefix, sys.exec_prefix, sys.base_exec_prefix,
                  _realpath(sys.executable).parent.parent,
                  *glob.glob("/usr/lib/python[23]*"), *glob.glob("/usr/local/lib/python[23]*"),
                  *glob.glob("/usr/lib64/python[23]*"),
                  *glob.glob(str(home / ".local/lib/python*"))]
    for path in cfg:
        p = Path(path)
        candidates += [p] if p.name.startswith("python") and p.parent.name == "lib" else []
        candidates += [p.parent.parent] if p.parent.name in ("bin", "lib") else []
    system = {Path(p) for p in ("/", "/usr", "/usr/local", "/opt", "/home", "/root", "/tmp",
                                "/etc", "/var", "/work", str(home))}
    essential = [*map(Path, ("/usr/bin", "/usr/sbin", "/etc")), *_loader_dirs(),
                 *map(_realpath, keep)]
    covered = []
    for c in sorted({_realpath(c) for c in candidates if os.path.isdir(c)},
                    key=lambda p: len(p.parts)):
        if c in system or any(e == c or c in e.parents for e in essential):
            continue
        if not any(c == k or k in c.parents for k in covered):
            covered.append(c)

    def hidden(p):
        return any(p == k or k in p.parents for k in covered)
    whiteouts = {}
    bins = {_realpath(d) for d in ["/usr/bin", "/usr/sbin", "/usr/local/bin", "/usr/local/sbin",
                                   *os.environ.get("PATH", "").split(os.pathsep)]
            if os.path.isdir(d)}
    for folder in sorted(bins):
        if not hidden(folder):
            names = sorted(n for n in os.listdir(folder) if "python" in n.lower())
            if names:
                whiteouts[folder] = names
    for folder in _loader_dirs():
        if not hidden(folder):
            names = [n for n in os.listdir(folder) if n.startswith("libpython")]
            if names:
                whiteouts[folder] = sorted({*whiteouts.get(folder, ()), *names})
    gone = sorted({*cfg, *_ldconfig_python_libraries(), sys.executable,
                   str(_realpath(sys.executable)),
                   *(str(f / n) for f, names in whiteouts.items() for n in names)})
    return covered, whiteouts, gone


NAMESPACE_SCRIPT = """#!/bin/sh
# generated by tests/test_portable_hosts.py; run as
#   unshare --mount --propagation private sh THIS COMMAND...
# hides every Python (mounts private to this namespace), checks that none is left, then
# execs COMMAND in a bare environment. Exit 97: a check failed.
set -eu
fail() {{ echo "no-python namespace: FAILED: $*" >&2; exit 97; }}
mount -t tmpfs fwmav-scratch {scratch}
{mounts}
export PATH=/usr/bin:/bin
for n in {commands}; do
  if command -v "$n" >/dev/null 2>&1; then fail "$n is found: $(command -v "$n")"; fi
done
for d in /usr/bin /usr/sbin /usr/local/bin /usr/local/sbin; do
  for f in "$d"/*[Pp]ython*; do
    if [ -e "$f" ] || [ -L "$f" ]; then fail "$f is visible"; fi
  done
done
for d in {loader_dirs}; do
  for f in "$d"/libpython*; do
    if [ -e "$f" ] || [ -L "$f" ]; then fail "$f is on the loader's path"; fi
  done
done
for p in {gone}; do
  if [ -e "$p" ] || [ -L "$p" ]; then fail "$p exists"; fi
done
for d in {covered}; do
  if [ -n "$(ls -A "$d")" ]; then fail "$d is not empty"; fi
done
for b in {inspected}; do
  ldd "$b" >/dev/null 2>&1 || fail "ldd $b failed"
  if ldd "$b" | grep -i python; then fail "$b needs a Python library"; fi
  if ldd "$b" | grep "not found"; then fail "$b misses a library"; fi
done
echo "no-python namespace: ok: {n_covered} folders covered, {n_whiteouts} files whited out;" \\
     "python3 not found, no libpython* on the loader's paths" >&2
exec env -i PATH=/usr/bin:/bin "$@"
"""


def _namespace_script(folder, covered, whiteouts, gone, inspected):
    """``folder``/no_python.sh (:data:`NAMESPACE_SCRIPT`): the folders ``covered`` by an
    empty read-only tmpfs, the ``whiteouts`` hidden by an overlay of their folder, then
    checked: no python command, no libpython* where the loader looks, none of the paths
    ``gone``, the covered folders empty, ldd of the ``inspected`` binaries without Python."""
    def words(paths):
        return " ".join(shlex.quote(str(p)) for p in paths)
    scratch = folder / "scratch"
    scratch.mkdir()
    mounts = []
    for i, (target, names) in enumerate(whiteouts.items()):   # overlays first: they would
        upper, work = scratch / f"upper{i}", scratch / f"work{i}"   # hide tmpfs below them
        mounts.append(f"mkdir {words([upper, work])}")
        mounts += [f"mknod {words([upper / n])} c 0 0" for n in names]   # a whiteout
        options = f"lowerdir={target},upperdir={upper},workdir={work}"
        mounts.append(f"mount -t overlay fwmav-nopython -o {shlex.quote(options)} "
                      f"{words([target])}")
    mounts += [f"mount -t tmpfs -o ro,size=4k,mode=755 fwmav-nopython {words([d])}"
               for d in covered]
    commands = ["python", "python2", "python3", *(f"python3.{k}" for k in range(30)), "pypy3"]
    script = folder / "no_python.sh"
    script.write_text(NAMESPACE_SCRIPT.format(
        scratch=words([scratch]), mounts="\n".join(mounts), commands=" ".join(commands),
        loader_dirs=words(_loader_dirs()), gone=words(gone), covered=words(covered),
        inspected=words(inspected), n_covered=len(covered),
        n_whiteouts=sum(map(len, whiteouts.values()))))
    return script


@pytest.fixture(scope="module")
def no_python(tmp_path_factory, hosts):
    """A function running argv inside the no-Python namespace: returns CompletedProcess."""
    unshare = shutil.which("unshare", path=BARE_ENV["PATH"])
    if not unshare:
        pytest.skip("unshare (util-linux) is not installed")
    probe = subprocess.run([unshare, "--mount", "--propagation", "private", "true"],
                           capture_output=True, text=True, env=BARE_ENV)
    if probe.returncode != 0:
        pytest.skip(f"unshare --mount is not permitted here: {probe.stderr.strip()}")
    folder = tmp_path_factory.mktemp("no_python")
    keep = [folder, Path(tempfile.gettempdir()), *hosts.values()]
    covered, whiteouts, gone = _no_python_plan(keep)
    required = [Path.home() / ".pyenv", ROOT / ".venv", Path.home() / ".cache" / "fwmav-cosim",
                Path(sys.prefix), Path(sys.base_prefix), *map(Path, glob.glob("/usr/lib/python3*")),
                *map(Path, glob.glob("/usr/local/lib/python3*"))]
    for path in map(_realpath, filter(os.path.isdir, required)):
        assert any(path == c or c in path.parents for c in covered), (path, covered)
    assert any("python3" in names for names in whiteouts.values()), whiteouts
    script = _namespace_script(folder, covered, whiteouts, gone, list(hosts.values()))

    def run(argv, timeout=600):
        return subprocess.run([unshare, "--mount", "--propagation", "private", "sh",
                               str(script), *map(str, argv)], env=BARE_ENV,
                              capture_output=True, text=True, timeout=timeout)
    run.covered, run.whiteouts = covered, whiteouts
    return run


@pytest.fixture(scope="module")
def speed_profile_rows(tmp_path_factory, hosts):
    """{(version, kind): (wiring file, header, rows)}: speed_profile flown by the C host
    outside any namespace from the portable and the Python FMUs."""
    folder = tmp_path_factory.mktemp("speed_profile")
    jobs = {}
    with ThreadPoolExecutor(max_workers=2) as pool:
        for version in (2, 3):
            for kind in ("portable", "python"):
                if kind == "python" and any(not (PYTHON_DIR[version] / f"{n}.fmu").is_file()
                                            for n in ("FwmavPlant", "FwmavController",
                                                      "SpeedReference")):
                    continue
                scenario = _scenario("speed_profile", kind, version, FLIGHT[version])
                wiring = _wire(scenario, folder / f"{kind}{version}", version)
                columns = _columns(scenario)
                jobs[version, kind] = (wiring, ["time"] + columns, pool.submit(
                    _fly, [hosts[version], wiring], columns=columns))
        return {key: (wiring, header, job.result()) for key, (wiring, header, job) in jobs.items()}


@pytest.mark.parametrize("version", [2, 3])
def test_portable_fmus_fly_with_no_python_on_the_machine_as_the_python_fmus(
        version, no_python, hosts, speed_profile_rows):
    """speed_profile (fixed 1 ms; FMI 2.0 Jacobi, FMI 3.0 the host's fixed mode) from the
    portable FMUs in the no-Python namespace = from the Python FMUs outside it (1e-9)."""
    _need_python_fmus(version)
    wiring, header, outside = speed_profile_rows[version, "portable"]
    start = time.perf_counter()
    run = no_python([hosts[version], wiring])
    elapsed = time.perf_counter() - start
    assert run.returncode == 0, run.stderr[-3000:]
    assert "no-python namespace: ok" in run.stderr, run.stderr[-3000:]
    inside = _rows(run.stdout, header[1:])
    assert len(inside) == round(FLIGHT[version] / 1e-3) + 1
    # the same binaries on the same machine: bit-equal to the run outside the namespace
    np.testing.assert_array_equal(inside, outside)
    python_rows = speed_profile_rows[version, "python"][2]
    print(f"\nFMI {version}.0: {len(no_python.covered)} folders covered "
          f"({', '.join(map(str, no_python.covered))}); "
          f"whited out: {dict((str(k), v) for k, v in no_python.whiteouts.items())}; "
          f"the namespace run took {elapsed:.2f} s")
    _report(f"FMI {version}.0 portable (no Python) vs Python FMUs", header, inside, python_rows,
            RTOL)
    ours = _print_tracking(f"C host, linux64, portable, no Python, FMI {version}.0", header, inside)
    theirs = _print_tracking(f"C host, linux64, Python FMUs, FMI {version}.0", header, python_rows)
    np.testing.assert_allclose(ours, theirs, rtol=1e-9)
    # it flew: the wing phase advanced about T x 24 Hz x 2 pi, and vx_mean followed vx_ref
    psi = inside[:, header.index("plant.psi")]
    assert 0.9 * FLIGHT[version] * 24 * 2 * np.pi < psi[-1] < 1.2 * FLIGHT[version] * 24 * 2 * np.pi
    if version == 2:
        vx = inside[:, header.index("plant.vx_mean")]
        assert 0.9 < vx.max() < 1.1 and abs(vx[-1]) < 0.01, (vx.max(), vx[-1])


@pytest.mark.parametrize("version", [2, 3])
def test_python_fmus_get_a_null_instance_and_one_clear_line_in_the_no_python_namespace(
        version, no_python, hosts, speed_profile_rows):
    """The "before": the same flight from the Python FMUs, in the same namespace."""
    _need_python_fmus(version)
    wiring, header, _ = speed_profile_rows[version, "python"]
    run = no_python([hosts[version], wiring], timeout=120)
    assert "no-python namespace: ok" in run.stderr, run.stderr[-3000:]
    assert run.returncode == 5, run.stderr[-3000:]   # both hosts: "instantiate returned NULL"
    assert run.stdout == ""
    first = wiring.read_text().splitlines()[0].split()[-1]      # instantiated first
    messages = [line for line in run.stderr.splitlines() if line.startswith(f"[{first}]")]
    print(f"\nFMI {version}.0 Python FMU without Python: {messages}")
    assert len(messages) == 1, run.stderr[-3000:]
    assert "does not exist" in messages[0] and "FWMAV_PYTHON" in messages[0], messages[0]
    assert f"{first} returned NULL" in run.stderr
    assert "Traceback" not in run.stderr


# ---- 2. Windows, under wine ---------------------------------------------------------------

def _wine_prefix():
    """A WINEPREFIX kept between runs (its creation takes seconds): $FWMAV_WINEPREFIX, else
    one in the temporary folder, per user."""
    return Path(os.environ.get("FWMAV_WINEPREFIX") or
                Path(tempfile.gettempdir()) / f"fwmav-cosim-wineprefix-{os.getuid()}")


def _windows_path(path):
    """wine's Z: drive is the Unix root."""
    return "Z:" + str(Path(path).resolve()).replace("/", "\\")


@pytest.fixture(scope="module")
def windows_hosts(tmp_path_factory, fmi_headers):
    """{2: cosim_host.exe, 3: fmi3_host.exe}, cross-compiled with mingw-w64 (static)."""
    mingw = shutil.which("x86_64-w64-mingw32-gcc")
    if not mingw:
        pytest.skip("x86_64-w64-mingw32-gcc is not installed (Debian: gcc-mingw-w64-x86-64)")
    if not shutil.which("wine"):
        pytest.skip("wine is not installed (Debian: wine, wine64)")
    folder = tmp_path_factory.mktemp("windows_hosts")
    out = {}
    for version, source in HOST_SOURCE.items():
        exe = folder / f"{source.stem}.exe"
        build = subprocess.run([mingw, "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror",
                                f"-I{fmi_headers}", "-static", "-o", str(exe), str(source)],
                               capture_output=True, text=True)
        assert build.returncode == 0, build.stderr
        out[version] = exe
    return out


@pytest.mark.parametrize("version", [2, 3])
def test_windows_binaries_under_wine_fly_as_the_linux_ones(version, windows_hosts,
                                                           speed_profile_rows):
    """The C host for Windows (LoadLibrary, binaries/win64 or x86_64-windows; FMI 2.0 a
    file:///Z:/ resource URI, FMI 3.0 a Z:\\ path) under wine: speed_profile (fixed 1 ms)
    from the FMUs' DLLs; the rows of their Linux binaries to 1e-9 (what differs is the C
    runtime's libm: mingw-w64's and msvcrt's against glibc's)."""
    wiring, header, linux_rows = speed_profile_rows[version, "portable"]
    lines = []
    for line in wiring.read_text().splitlines():
        if line.startswith("fmu "):
            word, folder, *rest = line.split(" ")
            assert (Path(folder) / "binaries" / BINARIES[version][1]).is_dir(), folder
            line = " ".join([word, _windows_path(folder), *rest])
        lines.append(line)
    windows_wiring = wiring.with_name("wiring_windows.txt")
    windows_wiring.write_text("\n".join(lines) + "\n")
    prefix = _wine_prefix()
    prefix.parent.mkdir(parents=True, exist_ok=True)
    env = {**BARE_ENV, "HOME": str(Path.home()), "WINEPREFIX": str(prefix), "WINEDEBUG": "-all",
           "WINEDLLOVERRIDES": "mscoree,mshtml="}   # no Mono/Gecko installer at the first start
    start = time.perf_counter()
    with open(f"{prefix}.lock", "w") as lock:    # one creation of the prefix at a time
        fcntl.flock(lock, fcntl.LOCK_EX)
        run = subprocess.run(["wine", str(windows_hosts[version]), _windows_path(windows_wiring)],
                             env=env, capture_output=True, text=True, timeout=300)
    elapsed = time.perf_counter() - start
    assert run.returncode == 0, f"wine: exit {run.returncode}\n{run.stderr[-3000:]}"
    z_drive = prefix / "dosdevices" / "z:"
    assert os.path.realpath(z_drive) == "/", f"{z_drive} is not the Unix root"
    rows = _rows(run.stdout, header[1:])
    print(f"\nwine run: {elapsed:.1f} s (WINEPREFIX {prefix})")
    worst = _report(f"FMI {version}.0 {BINARIES[version][1]} (wine) vs {BINARIES[version][0]}",
                    header, rows, linux_rows, RTOL)
    assert rows[-1, 0] == FLIGHT[version] and len(rows) == round(FLIGHT[version] / 1e-3) + 1
    print(f"max relative difference Windows vs Linux: {worst:.3g}")
    np.testing.assert_allclose(
        _print_tracking(f"C host, win64 (wine), portable, FMI {version}.0", header, rows),
        _print_tracking(f"C host, linux64, portable, FMI {version}.0", header, linux_rows),
        rtol=1e-9)


# ---- 3. compiled from sources/ ----------------------------------------------------------------

ALL_SOURCES = os.environ.get("FWMAV_TEST_ALL_SOURCES") == "1"
SOURCE_MODELS = NAMES if ALL_SOURCES else ("FwmavPlant", "FwmavController", "SpeedReference")
SOURCE_SCENARIOS = {       # scenario: stop time (together they fly all seven models)
    "speed_profile": 18.0, "fixed_gain": 6.0, "open_loop": 6.0, "sampled_lqr": 6.0,
    "gust_step_1ms": 13.0} if ALL_SOURCES else {"speed_profile": 18.0}
"""The models compiled from sources/ and the flights that check them: plant, controller and
reference (about 10 s of compiling); FWMAV_TEST_ALL_SOURCES=1 all seven (about 40 s)."""
COMPILERS = ("gcc", "clang")


def _sources(fmu):
    """(the .c files of sources/, every file of sources/) of a portable FMU."""
    with zipfile.ZipFile(fmu) as z:
        files = [n[len("sources/"):] for n in z.namelist()
                 if n.startswith("sources/") and not n.endswith("/")]
    return [n for n in files if n.endswith(".c")], files


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_the_source_lists_are_exactly_the_c_files_of_sources(name, version):
    fmu = PORTABLE_DIR[version] / f"{name}.fmu"
    c_files, files = _sources(fmu)
    others = [n for n in files if not n.endswith((".c", ".h")) and n != "buildDescription.xml"]
    assert not others, f"{fmu}: sources/ holds {others}"
    assert "/" not in "".join(files), files          # flat: `cc sources/*.c` compiles all
    with zipfile.ZipFile(fmu) as z:
        md = ET.fromstring(z.read("modelDescription.xml"))
        build = z.read("sources/buildDescription.xml") if version == 3 else None
    if version == 2:
        listed = [f.get("name") for f in md.find("CoSimulation").find("SourceFiles")]
    else:
        assert md.find("CoSimulation").find("SourceFiles") is None
        config = ET.fromstring(build).find("BuildConfiguration")
        assert config.get("modelIdentifier") == name
        listed = [f.get("name") for f in config.iter("SourceFile")]
        assert [lib.get("name") for lib in config.iter("Library")] == ["m"]
    assert len(listed) == len(set(listed)), listed
    assert sorted(listed) == sorted(c_files), (listed, c_files)


@pytest.fixture(scope="module")
def source_builds(tmp_path_factory, fmi_headers):
    """{(version, identifier, compiler): (shared library, compiler's stderr)}: every
    portable FMU compiled from its sources/ with `CC -shared -fPIC sources/*.c -I<FMI
    headers> -o X.so -lm`."""
    absent = [cc for cc in COMPILERS if not shutil.which(cc)]
    if absent:
        pytest.skip(f"{' and '.join(absent)} not installed: the sources are compiled with both")
    folder = tmp_path_factory.mktemp("source_builds")

    def build(version, name, cc):
        work = folder / f"{name}{version}"
        sources = sorted((work / "sources").glob("*.c"))
        target = folder / f"{name}{version}_{cc}.so"
        command = [shutil.which(cc), "-shared", "-fPIC", *map(str, sources), f"-I{fmi_headers}",
                   "-o", str(target), "-lm"]
        done = subprocess.run(command, capture_output=True, text=True)
        assert done.returncode == 0, f"{' '.join(command)}\n{done.stderr}"
        return target, done.stderr

    for version in (2, 3):
        for name in SOURCE_MODELS:
            with zipfile.ZipFile(PORTABLE_DIR[version] / f"{name}.fmu") as z:
                z.extractall(folder / f"{name}{version}")
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        jobs = {(v, n, cc): pool.submit(build, v, n, cc)
                for v in (2, 3) for n in SOURCE_MODELS for cc in COMPILERS}
        return {key: job.result() for key, job in jobs.items()}


@pytest.mark.parametrize("version", [2, 3])
def test_fmus_compiled_from_their_sources_fly_as_the_shipped_binaries(
        version, source_builds, hosts, tmp_path):
    """speed_profile (with FWMAV_TEST_ALL_SOURCES=1 also the scenarios of the other four
    models) flown by the host from the shipped binaries and from the binaries gcc and clang
    make of sources/ (-O0, no flags but -shared -fPIC): the same rows, 1e-12 relative;
    printed whether bit-equal."""
    warnings = {key: err for key, (_, err) in source_builds.items() if err.strip()}
    print(f"\ncompiler messages: {warnings or 'none'}")
    flown, results = set(), []
    for scenario_name, stop in SOURCE_SCENARIOS.items():
        scenario = _scenario(scenario_name, "portable", version, stop)
        columns = _columns(scenario)
        wiring = _wire(scenario, tmp_path / scenario_name / "shipped", version)
        argv = {"shipped": [hosts[version], wiring]}
        for cc in COMPILERS:
            lines = []
            for line in wiring.read_text().splitlines():
                if line.startswith("fmu "):
                    word, folder, identifier, *rest = line.split(" ")
                    copy = tmp_path / scenario_name / cc / Path(folder).name
                    shutil.copytree(folder, copy)
                    target = copy / "binaries" / BINARIES[version][0] / f"{identifier}.so"
                    built = source_builds[version, identifier, cc][0]
                    assert built.read_bytes() != target.read_bytes()   # not the shipped file
                    shutil.copyfile(built, target)
                    flown.add(identifier)
                    line = " ".join([word, str(copy), identifier, *rest])
                lines.append(line)
            cc_wiring = tmp_path / scenario_name / cc / "wiring.txt"
            cc_wiring.write_text("\n".join(lines) + "\n")
            argv[cc] = [hosts[version], cc_wiring]
        with ThreadPoolExecutor(max_workers=2) as pool:
            rows = dict(zip(argv, pool.map(lambda a: _fly(a, columns=columns), argv.values())))
        for cc in COMPILERS:
            worst = _report(f"FMI {version}.0 {scenario_name} ({stop:g} s): {cc} from sources/ "
                            "vs shipped", ["time"] + columns, rows[cc], rows["shipped"],
                            RTOL_SOURCES)
            results.append((scenario_name, cc, worst, np.array_equal(rows[cc], rows["shipped"])))
        assert np.all(np.isfinite(rows["shipped"])), scenario_name
    assert flown == set(SOURCE_MODELS)
    print("\n" + "\n".join(f"{s:<14} {cc:<5} max relative difference {w:.3g}  "
                           f"{'bit-equal' if eq else 'NOT bit-equal'}" for s, cc, w, eq in results))


# ---- 4. dependencies and size --------------------------------------------------------------

LINUX_LIBRARIES = {"libc.so.6", "libm.so.6"}
WINDOWS_DLLS = ("kernel32.dll", "msvcrt.dll", "ucrtbase.dll")   # and api-ms-win-crt-*.dll


def _binaries(version, platform_index, suffix):
    out = {}
    for name in NAMES:
        fmu = PORTABLE_DIR[version] / f"{name}.fmu"
        member = f"binaries/{BINARIES[version][platform_index]}/{name}{suffix}"
        with zipfile.ZipFile(fmu) as z:
            assert member in z.namelist(), f"{fmu} has no {member}"
            out[f"{fmu.relative_to(FMU_DIR)}:{member}"] = z.read(member)
    return out


@pytest.mark.parametrize("version", [2, 3])
def test_linux_binaries_need_only_libc_and_libm(version, tmp_path):
    readelf = shutil.which("readelf")
    if not readelf:
        pytest.skip("readelf (binutils) is not installed")
    report = {}
    for where, data in _binaries(version, 0, ".so").items():
        path = tmp_path / "x.so"
        path.write_bytes(data)
        out = subprocess.run([readelf, "-d", "-W", str(path)], capture_output=True, text=True,
                             check=True).stdout
        needed = [line.split("[", 1)[1].rstrip("]") for line in out.splitlines()
                  if "(NEEDED)" in line]
        report[where] = needed
        assert needed and set(needed) <= LINUX_LIBRARIES, (where, needed)
        assert "(RPATH)" not in out and "(RUNPATH)" not in out, (where, out)
    print("\n" + "\n".join(f"{w}: NEEDED {n}" for w, n in report.items()))


@pytest.mark.parametrize("version", [2, 3])
def test_windows_binaries_import_only_windows_system_dlls(version, tmp_path):
    objdump = shutil.which("x86_64-w64-mingw32-objdump")
    if not objdump:
        pytest.skip("x86_64-w64-mingw32-objdump is not installed "
                    "(Debian: binutils-mingw-w64-x86-64)")
    report = {}
    for where, data in _binaries(version, 1, ".dll").items():
        path = tmp_path / "x.dll"
        path.write_bytes(data)
        out = subprocess.run([objdump, "-p", str(path)], capture_output=True, text=True,
                             check=True).stdout
        dlls = [line.split(":", 1)[1].strip() for line in out.splitlines()
                if line.strip().startswith("DLL Name:")]
        report[where] = dlls
        bad = [d for d in dlls if d.lower() not in WINDOWS_DLLS
               and not d.lower().startswith("api-ms-win-crt-")]
        assert dlls and not bad, (where, dlls)
        assert "fmi2DoStep" in out or "fmi3DoStep" in out, f"{where} does not export DoStep"
    print("\n" + "\n".join(f"{w}: imports {d}" for w, d in report.items()))


@pytest.mark.parametrize("version", [2, 3])
def test_every_portable_fmu_is_at_most_2_mb(version):
    sizes = {n: (PORTABLE_DIR[version] / f"{n}.fmu").stat().st_size for n in NAMES}
    print("\n" + ", ".join(f"{n} {s / 1024:.0f} KiB" for n, s in sizes.items()))
    assert max(sizes.values()) <= MAX_FMU_BYTES, sizes
