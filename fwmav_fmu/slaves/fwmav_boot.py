"""Import the FMU's own build of ``fwmav_fmu``, under a name of that build's own.

This file travels at the top of each FMU's resources; the slave script loads it by path
(never through ``sys.modules``, where another FMU's copy could be). One process may hold
FMUs of several builds (an FMU of last month's build beside today's): each must run its own
physics. So an FMU's copy of the package is imported as ``_fwmav_fmu_<stamp>``, where the
stamp (``resources/fwmav_fmu/_stamp.txt``) is a hash of the package's content
(:func:`content_stamp`): FMUs of one build share one import, FMUs of two builds never do.
The package imports itself only relatively (``tests/test_fmu_builds.py`` checks it), so a
copy under another name is a complete package. The one exception: when the host itself runs
``fwmav_fmu`` with the same content (the orchestrator in-process, the build), the FMU uses
the host's import rather than loading the same code twice.

numba keys its on-disk cache by the source file's path, and an FMU is extracted to a fresh
temporary folder at every load, so code imported straight from the resources would be
recompiled (seconds) at every load. The package is copied once to ``$FWMAV_CACHE_DIR``
(default ``~/.cache/fwmav-cosim``) under a folder named by its stamp and imported from
there; if that cannot be written, from a private temporary copy (correct, slower to start).
Nothing is put on ``sys.path``: the package is imported from its folder by location.
"""
import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path

PACKAGE = "fwmav_fmu"
STAMP_FILE = "_stamp.txt"
STAMPED_SUFFIXES = (".py", ".toml", ".csv", ".json", ".c", ".h")


def content_stamp(package_dir) -> str:
    """A hash of the package's sources and data (what a build stamps its FMUs' copy with)."""
    package_dir = Path(package_dir)
    digest = hashlib.sha256()
    for path in sorted(package_dir.rglob("*")):
        if (path.is_file() and "__pycache__" not in path.parts and path.name != STAMP_FILE
                and path.suffix in STAMPED_SUFFIXES):
            digest.update(str(path.relative_to(package_dir).as_posix()).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_root() -> Path:
    if os.environ.get("FWMAV_CACHE_DIR"):
        return Path(os.environ["FWMAV_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fwmav-cosim"


def import_name(stamp) -> str:
    """The module name of the build ``stamp``'s package in a process."""
    return f"_{PACKAGE}_{stamp}"


def fmu_stamp(resources) -> str:
    """The stamp of the package an FMU ships (``resources/fwmav_fmu/_stamp.txt``)."""
    stamp = (Path(resources) / PACKAGE / STAMP_FILE).read_text().strip()
    if not stamp.isalnum():
        raise ImportError(f"{Path(resources) / PACKAGE / STAMP_FILE}: stamp {stamp!r} is not "
                          "a build stamp (letters and digits): repackage the FMU")
    return stamp


def _host_package_if_same(stamp):
    """The host's own ``fwmav_fmu`` if it has the content of build ``stamp``, else None."""
    host = sys.modules.get(PACKAGE)
    folder = Path(getattr(host, "__file__", None) or "").parent
    if host is None or not folder.is_dir():
        return None
    own = folder / STAMP_FILE
    try:
        theirs = own.read_text().strip() if own.is_file() else content_stamp(folder)
    except OSError:
        return None
    return host if theirs == stamp else None


def _stable_copy(source: Path, stamp: str) -> Path:
    """A folder holding ``fwmav_fmu/`` of build ``stamp`` that outlives the extraction."""
    target = cache_root() / f"{PACKAGE}-{stamp}"
    try:
        if not (target / PACKAGE / STAMP_FILE).exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=target.parent))
            shutil.copytree(source, staging / PACKAGE, ignore=shutil.ignore_patterns("__pycache__"))
            try:
                os.rename(staging, target)     # atomic; another process may have won
            except OSError:
                shutil.rmtree(staging, ignore_errors=True)
        return target
    except OSError:
        private = Path(tempfile.mkdtemp(prefix=f"{PACKAGE}-{stamp}-"))
        shutil.copytree(source, private / PACKAGE, ignore=shutil.ignore_patterns("__pycache__"))
        return private


def package(resources):
    """The module of the ``fwmav_fmu`` build the FMU in ``resources`` ships, imported once
    per process and build."""
    stamp = fmu_stamp(resources)
    name = import_name(stamp)
    if name in sys.modules:
        return sys.modules[name]
    host = _host_package_if_same(stamp)
    if host is not None:
        return host
    folder = _stable_copy(Path(resources) / PACKAGE, stamp) / PACKAGE
    spec = importlib.util.spec_from_file_location(
        name, folder / "__init__.py", submodule_search_locations=[str(folder)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


def modules(resources, *names):
    """The submodules ``names`` (``"slaves.adapters"``, ...) of the FMU's own build."""
    root = package(resources)
    return [importlib.import_module(f"{root.__name__}.{n}") for n in names]
