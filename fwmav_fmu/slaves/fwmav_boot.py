"""Put the FMU's own copy of ``fwmav_fmu`` on a stable path and import it from there.

This file travels at the top of each FMU's resources. numba keys its on-disk cache by the
source file's path, and an FMU is extracted to a fresh temporary folder at every load, so
code imported straight from the resources would be recompiled (seconds) at every load. We
copy the package once to ``$FWMAV_CACHE_DIR`` (default ``~/.cache/fwmav-cosim``) under a
folder named by its content stamp, and import it from there. If that folder cannot be
written, the package is imported from the resources (correct, only slower to start).
The folder is on ``sys.path`` only while the package itself is imported: its submodules are
found through the package, and the host's ``sys.path`` is left as it was.
"""
import os
import shutil
import sys
import tempfile
from pathlib import Path


def cache_root() -> Path:
    if os.environ.get("FWMAV_CACHE_DIR"):
        return Path(os.environ["FWMAV_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fwmav-cosim"


def activate(resources) -> str:
    """Make ``import fwmav_fmu`` load the package shipped in ``resources``; returns its folder."""
    resources = Path(resources)
    if "fwmav_fmu" in sys.modules:          # already loaded by an earlier FMU or the host
        return str(Path(sys.modules["fwmav_fmu"].__file__).parent.parent)
    source = resources / "fwmav_fmu"
    stamp_file = source / "_stamp.txt"
    stamp = stamp_file.read_text().strip() if stamp_file.exists() else "unstamped"
    target = cache_root() / f"fwmav_fmu-{stamp}"
    try:
        if not (target / "fwmav_fmu" / "_stamp.txt").exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=target.parent))
            shutil.copytree(source, staging / "fwmav_fmu",
                            ignore=shutil.ignore_patterns("__pycache__"))
            try:
                os.rename(staging, target)     # atomic; another process may have won
            except OSError:
                shutil.rmtree(staging, ignore_errors=True)
        path = str(target)
    except OSError:
        path = str(resources)
    sys.path.insert(0, path)
    try:
        import fwmav_fmu  # noqa: F401 - the FMU's copy, first on the path
    finally:
        sys.path.remove(path)
    return path
