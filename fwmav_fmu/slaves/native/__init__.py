"""The FMUs' export layer: the C library (``fmi2_functions.c``, the FMI 2.0 API, and
``fmi3_functions.c``, the FMI 3.0 API, over the core in ``instance.c``, ``model.c`` and
``python_runtime.c``; see ``fwmav_export.h``), compiled here with the system's C compiler,
and ``bridge.py``, its Python half. It replaces the native libraries of pythonfmu 0.7 and
pythonfmu3 in every FMU we build; the slaves keep pythonfmu's ``Fmi2Slave`` and pythonfmu3's
``Fmi3Slave`` APIs. One library serves both versions; the FMU's variable table says which
version it is, and the other version's entry points refuse to instantiate it.

:func:`install` puts the layer into an FMU's zip entries: the library as
``binaries/linux64/<model>.so`` (FMI 2.0) or ``binaries/x86_64-linux/<model>.so`` (FMI 3.0),
and in ``resources/`` the bridge, ``fwmav_model.txt`` (the variable table and GUID or
instantiation token the C layer checks every call against, from the modelDescription),
``fwmav_python.cfg`` (the Python this build runs on, see ``python_runtime.py``) and
``fwmav_python_runtime.py`` (to describe another Python named by ``$FWMAV_PYTHON``).
"""
from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree as ET

from . import python_runtime

HERE = Path(__file__).resolve().parent
SOURCES = tuple(HERE / name for name in ("fmi2_functions.c", "fmi3_functions.c", "checks.c",
                                          "instance.c", "model.c", "python_runtime.c", "log.c",
                                          "serial.c"))
HEADER = HERE / "fwmav_export.h"
BRIDGE = HERE / "bridge.py"
RUNTIME = HERE / "python_runtime.py"

# what goes into resources/ besides the slave's own files
BRIDGE_NAME = "fwmav_bridge.py"
RUNTIME_NAME = "fwmav_python_runtime.py"
CONFIG_NAME = "fwmav_python.cfg"
MODEL_NAME = "fwmav_model.txt"


class ExportBuildError(RuntimeError):
    """The export library could not be compiled (message says why and what to do)."""


def platform_folder(fmi_version=2) -> str:
    """The binaries/ folder of this platform: ``linux64`` (FMI 2.0), ``x86_64-linux`` (3.0)."""
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        raise ExportBuildError(f"the FMU export layer is built for linux64 only (this is "
                               f"{sys.platform} {platform.machine()})")
    return "x86_64-linux" if fmi_version == 3 else "linux64"


def fmi_headers() -> Path:
    """The FMI 2.0 and 3.0 headers (the standard's own, as shipped by fmpy)."""
    import fmpy
    path = Path(fmpy.__file__).resolve().parent / "c-code"
    for header in ("fmi2Functions.h", "fmi3Functions.h"):
        if not (path / header).exists():
            raise ExportBuildError(f"FMI header {header} not found in {path} (reinstall fmpy)")
    return path


def compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise ExportBuildError("no C compiler found (looked for $CC, cc, gcc): the FMUs' export "
                               "layer is C; install gcc (Debian: apt-get install gcc)")
    return cc


def source_stamp() -> str:
    digest = hashlib.sha256()
    for path in (*SOURCES, HEADER, BRIDGE, RUNTIME):
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def compile_command(target: Path, extra=()) -> list:
    """The compiler command that builds the library into ``target`` (warnings on; the tests
    add ``-Werror``)."""
    return [compiler(), "-shared", "-fPIC", "-O2", "-std=c11", "-Wall", "-Wextra", *extra,
            "-fvisibility=hidden", f"-I{fmi_headers()}", f"-I{HERE}", "-o", str(target),
            *map(str, SOURCES), "-ldl", "-lpthread", "-lm"]


def build_library(out_dir: Path) -> Path:
    """Compile the export library into ``out_dir`` (reused while the source is unchanged)."""
    platform_folder()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"libfwmav_fmi-{source_stamp()}.so"
    if target.exists():
        return target
    tmp = target.with_suffix(f".{os.getpid()}.tmp")
    command = compile_command(tmp)
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise ExportBuildError(f"compiling the FMU export layer failed:\n  {' '.join(command)}\n"
                               f"{result.stderr.strip()}")
    os.replace(tmp, target)
    return target


def python_config() -> str:
    """``fwmav_python.cfg`` for the Python running this build."""
    return ("# The Python this FMU was built with; $FWMAV_PYTHON=<python executable> overrides it\n"
            + python_runtime.describe())


def model_table(model_description: bytes) -> str:
    """``fwmav_model.txt``: the FMI version, the GUID (FMI 3.0: the instantiation token),
    whether a set input can change another value (the ModelStructure's output dependencies),
    one line per variable (value reference, type, causality, variability, name) and one per
    declared min/max: what the C layer checks each call against."""
    root = ET.fromstring(model_description)
    version = int(root.get("fmiVersion", "2.0").split(".")[0])
    if version == 3:
        variables = [(el, el) for el in root.find("ModelVariables")]
        outputs = root.findall("ModelStructure/Output")
        token = root.get("instantiationToken")
    else:
        variables = [(sv, next(child for child in sv if child.tag in _FMI2_TYPES))
                     for sv in root.find("ModelVariables").findall("ScalarVariable")]
        outputs = root.findall("ModelStructure/Outputs/Unknown")
        token = root.get("guid")
    # a set input changes nothing else the host can read when every output depends on no
    # input (ModelStructure) and there are no locals, calculated or tunable parameters (the
    # ModelStructure's dependencies do not list tunable parameters)
    independent = (len(outputs) == sum(sv.get("causality") == "output" for sv, _ in variables)
                   and all(u.get("dependencies") is not None and not u.get("dependencies").strip()
                           for u in outputs)
                   and not any(sv.get("causality", "local") in ("local", "calculatedParameter")
                               or sv.get("variability") == "tunable" for sv, _ in variables))
    lines = ["# fwmav-cosim export layer: this FMU's variables, from its modelDescription.xml",
             f"fmi_version {version}",
             f"guid {token}",
             f"outputs_independent_of_inputs {int(independent)}"]
    for sv, element in variables:
        kind = _KIND.get(element.tag)
        if kind is None:
            raise ValueError(f"variable {sv.get('name')}: type {element.tag} is not supported "
                             "by the export layer (Real/Float64, Integer/Int32, Boolean, String)")
        default_variability = "continuous" if kind == "Real" else "discrete"
        lines.append(f"var {sv.get('valueReference')} {kind} {sv.get('causality', 'local')} "
                     f"{sv.get('variability', default_variability)} {sv.get('name')}")
        low, high = element.get("min"), element.get("max")
        if kind in ("Real", "Integer") and (low is not None or high is not None):
            lines.append(f"range {sv.get('valueReference')} {low if low is not None else '-inf'} "
                         f"{high if high is not None else 'inf'}")
    return "\n".join(lines) + "\n"


_FMI2_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
_KIND = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean",
         "String": "String", "Float64": "Real", "Int32": "Integer"}
"""modelDescription type -> the C layer's (an FMI 3.0 Float64 is a Real, an Int32 an Integer)."""


def install(entries: dict, model_identifier: str, library: Path, fmi_version=2) -> None:
    """Put the export layer into an FMU's zip ``entries`` (name -> bytes), in place.

    pythonfmu's libraries for other platforms are removed: they carry the defects this
    layer replaces, and the FMU claims only the platform it was built for. Call it after
    the modelDescription is final (the variable table is taken from it)."""
    for name in [n for n in entries if n.startswith("binaries/")
                 or (fmi_version == 3 and n.startswith("sources/"))]:
        del entries[name]       # pythonfmu3's C++ sources are not what the FMU runs
    entries[f"binaries/{platform_folder(fmi_version)}/{model_identifier}.so"] = \
        Path(library).read_bytes()
    entries[f"resources/{BRIDGE_NAME}"] = BRIDGE.read_bytes()
    entries[f"resources/{RUNTIME_NAME}"] = RUNTIME.read_bytes()
    entries[f"resources/{CONFIG_NAME}"] = python_config().encode()
    entries[f"resources/{MODEL_NAME}"] = model_table(entries["modelDescription.xml"]).encode()
    add_bytecode(entries)


def add_bytecode(entries: dict) -> None:
    """Put the compiled bytecode of the Python files at the top of ``resources/`` (the
    bridge, the slave script, ``fwmav_boot.py``) into ``resources/__pycache__/``, as
    checked-hash ``.pyc`` files of the Python building the FMU (PEP 552).

    The C layer loads the bridge and the bridge the slave script at the first instantiation
    after the binary's last instance was freed, so at every run of a host that frees its
    instances; an FMU's extraction folder has no bytecode, and under ``-B`` or
    ``PYTHONDONTWRITEBYTECODE`` (dask's workers) none is ever written: each run compiled
    the three files again (about 15 ms a run of three FMUs). A checked-hash file is used
    only if the source's hash matches (extraction does not keep modification times), and
    only by the same Python version (its cache tag is in the name); any other Python, or an
    edited source, compiles the source as before."""
    import importlib.util
    import marshal
    tag = sys.implementation.cache_tag
    if tag is None:
        return
    for name in [n for n in entries if n.startswith("resources/") and n.endswith(".py")
                 and n.count("/") == 1]:
        source = entries[name]
        stem = name[len("resources/"):-len(".py")]
        try:
            code = compile(source, stem + ".py", "exec", dont_inherit=True)
        except SyntaxError:
            continue                    # the layer reports it when the FMU loads it
        header = (importlib.util.MAGIC_NUMBER + (0b11).to_bytes(4, "little")  # hash, checked
                  + importlib.util.source_hash(source))
        entries[f"resources/__pycache__/{stem}.{tag}.pyc"] = header + marshal.dumps(code)
