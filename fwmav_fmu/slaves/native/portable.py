"""Portable FMUs: the shipped models with no Python on the target (issue 25).

A portable FMU is made from the Python FMU of the same model, so that the two cannot drift
apart: the same modelDescription (names, value references, units, ranges, start values,
ModelStructure, capability flags; only the GUID or instantiation token, the generation tool,
``needsExecutionTool`` and the source-file list differ), and the same data (the vehicle and
K(J) table, the schedule) read with the same Python code the Python FMU runs
(``params.load_model``, ``GainSchedule``, ``SampledSchedule``) and written into
``sources/fwmav_data.c`` as exact hexadecimal literals, with the variable table and the start
values. Its binary is the export layer's API file (``fmi2_functions.c`` or
``fmi3_functions.c``), ``checks.c`` and ``log.c`` (the same as the Python FMUs'), over the C
back end ``cmodel/c_instance.c`` and the model's glue and physics (``cmodel/``: ports of the
Python model, kept equal to it by ``tests/test_c_plant_equivalence.py`` and
``tests/test_c_laws_equivalence.py``). Compiled here for linux64 (gcc) and win64 (Debian's
mingw-w64, its runtime linked in statically); the sources go into ``sources/`` so that an
importer on another platform compiles it (docs/portable.md).
"""
from __future__ import annotations

import concurrent.futures
import json
import os
import shutil
import subprocess
import tempfile
import threading
import uuid
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from . import ExportBuildError, HERE, HEADER, fmi_headers, model_table

CMODEL = HERE / "cmodel"

KINDS = {"FwmavPlant": "plant", "FwmavController": "scheduled", "TrimController": "trim",
         "FixedGainController": "fixed_gain", "FwmavSampledLQR": "sampled",
         "SpeedReference": "reference", "GustWind": "gust"}
"""Model identifier -> the kind of C model (the shipped models; a user's Python controller
has no C form)."""

_GLUE = {"plant": ("model_plant.c", "plant_core.c"), "reference": ("model_reference.c", "laws.c"),
         "gust": ("model_gust.c", "laws.c")}
_CONTROLLER = ("model_controller.c", "laws.c")
_LAW = {"scheduled": "FW_LAW_SCHEDULED", "trim": "FW_LAW_TRIM", "fixed_gain": "FW_LAW_SCHEDULED",
        "sampled": "FW_LAW_SAMPLED"}   # glue.h's enum, by name
_HEADERS = (HEADER, CMODEL / "cmodel.h", CMODEL / "glue.h", CMODEL / "plant_core.h",
            CMODEL / "laws.h", CMODEL / "pyformat.h")
DATA_FILE = "fwmav_data.c"

PLATFORMS = {
    # name: (FMI 2.0 folder, FMI 3.0 folder, suffix, compiler, its flags, link flags)
    "linux64": ("linux64", "x86_64-linux", ".so", "gcc", ["-fPIC", "-fvisibility=hidden"],
                ["-s", "-lm"]),
    "win64": ("win64", "x86_64-windows", ".dll", "x86_64-w64-mingw32-gcc",
              ["-D__USE_MINGW_ANSI_STDIO=1"], ["-static", "-static-libgcc", "-s", "-lm"]),
}
"""What the build makes: the binaries/ folders, the compiler and the flags of each platform."""

GENERATION_TOOL = "fwmav-cosim portable C model"


class PortableError(ExportBuildError):
    """A portable FMU could not be made (the message says why and what to do)."""


# ---- the generated data ----------------------------------------------------------------------

def _c_double(x: float) -> str:
    x = float(x)
    if x != x:
        return "NAN"
    if x in (float("inf"), float("-inf")):
        return "INFINITY" if x > 0 else "-INFINITY"
    return x.hex()


def _c_string(text: str) -> str:
    out = []
    for byte in text.encode("utf-8"):
        ch = chr(byte)
        out.append(ch if 32 <= byte < 127 and ch not in '"\\?' else f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _doubles(name: str, values, per_line=4) -> str:
    values = [_c_double(v) for v in values] or ["0.0"]
    lines = [", ".join(values[i:i + per_line]) for i in range(0, len(values), per_line)]
    return f"const double {name}[] = {{\n    " + ",\n    ".join(lines) + "};\n"


def _variable_table(model_description: bytes) -> tuple[list, str]:
    """The variables (vr, type, causality, variability, name, min, max) and the C of the
    generated ``fw_data_model`` (the lines model.c reads from fwmav_model.txt for the Python
    FMUs, from the same function)."""
    types = {"Real": "T_REAL", "Integer": "T_INTEGER", "Boolean": "T_BOOLEAN", "String": "T_STRING"}
    causalities = {"parameter": "C_PARAMETER", "calculatedParameter": "C_CALCULATED",
                   "input": "C_INPUT", "output": "C_OUTPUT", "local": "C_LOCAL",
                   "independent": "C_INDEPENDENT"}
    variabilities = {"constant": "V_CONSTANT", "fixed": "V_FIXED", "tunable": "V_TUNABLE",
                     "discrete": "V_DISCRETE", "continuous": "V_CONTINUOUS"}
    version, guid, independent, variables = 2, None, 0, {}
    for line in model_table(model_description).splitlines():
        word, _, rest = line.partition(" ")
        if word == "fmi_version":
            version = int(rest)
        elif word == "guid":
            guid = rest
        elif word == "outputs_independent_of_inputs":
            independent = int(rest)
        elif word == "var":
            vr, kind, causality, variability, name = rest.split(" ", 4)
            variables[int(vr)] = [kind, causality, variability, name, float("-inf"), float("inf")]
        elif word == "range":
            vr, low, high = rest.split()
            variables[int(vr)][4:6] = float(low), float(high)
    if sorted(variables) != list(range(len(variables))):
        raise PortableError("the modelDescription's value references have gaps: the C variable "
                            "table needs 0 .. n-1")
    rows, real_vrs = [], []
    for vr in range(len(variables)):
        kind, causality, variability, name, low, high = variables[vr]
        index = len(real_vrs) if kind == "Real" else -1
        if kind == "Real":
            real_vrs.append(vr)
        rows.append(f"    {{{types[kind]}, {causalities[causality]}, {variabilities[variability]}, "
                    f"{index}, {_c_double(low)}, {_c_double(high)}, (char *){_c_string(name)}}},")
    text = ("static Variable variables[] = {\n" + "\n".join(rows) + "\n};\n"
            f"static unsigned real_vrs[] = {{{', '.join(map(str, real_vrs)) or '0'}}};\n"
            f"const Model fw_data_model = {{{version}, (char *){_c_string(guid)}, "
            f"{int(not independent)}, {len(variables)}, variables, {len(real_vrs)}, real_vrs}};\n")
    return [(vr, *variables[vr]) for vr in range(len(variables))], text


def _start_values(variables, root, config) -> str:
    """The values a fresh instance holds: the Python slave's (core.py: the config's start, else
    0; the Integer and String parameters as its modelDescription declares them)."""
    starts = config.get("start", {})
    declared = {}
    for element in root.find("ModelVariables"):
        name = element.get("name")
        start = element.get("start")
        for child in element:
            if child.get("start") is not None:
                start = child.get("start")
            if child.tag == "Start":
                start = child.get("value")
        declared[name] = start
    reals, ints, strings = [], [], []
    for vr, kind, _causality, _variability, name, _low, _high in variables:
        if kind == "Real":
            reals.append(float(starts.get(name, 0.0)) if name != "time" else 0.0)
        ints.append(str(int(declared.get(name) or 0)) if kind in ("Integer", "Boolean") else "0")
        strings.append(_c_string(declared.get(name) or "") if kind == "String" else "NULL")
    return (_doubles("fw_data_start_reals", reals)
            + f"const int fw_data_start_ints[] = {{{', '.join(ints)}}};\n"
            + f"const char *const fw_data_start_strings[] = {{{', '.join(strings)}}};\n")


def _plant_data(resources: Path, config) -> str:
    """params.Model.arrays() of the vehicle and table the Python FMU loads (aero_scale and the
    vehicle parameters are the FMU's parameters, set at initialisation)."""
    from ...params import load_model
    model = load_model(resources / config["vehicle"], resources / config["coefficients"])
    p, r, cw, c2w, J, K = model.arrays()
    if len(r) > 64 or len(J) > 1024:
        raise PortableError(f"{len(r)} blade elements and {len(J)} table rows: the C plant takes "
                            "at most 64 and 1024 (cmodel/plant_core.h)")
    def braces(values):
        return "{" + ", ".join(_c_double(v) for v in values) + "}"
    return ("const FwPlantModel fw_data_plant = {\n"
            f"    {braces(p)},\n    {len(r)}, {braces(r)},\n    {braces(cw)},\n    {braces(c2w)},\n"
            f"    {len(J)}, {braces(J)},\n"
            "    {" + ", ".join(braces(row) for row in K) + "}};\n")


def _schedule_data(kind: str, resources: Path, config) -> str:
    """The schedule as the Python controller interpolates it (its ``_table`` rows)."""
    from ...control_law import GainSchedule
    from ...sampled_lqr import SampledSchedule
    path = resources / config["schedule"]
    schedule = (SampledSchedule if kind == "sampled" else GainSchedule).from_json(path)
    if kind == "fixed_gain":
        schedule = schedule.restricted_to(0.0)
    rows = schedule._table
    if len(rows) > 256:
        raise PortableError(f"{path.name}: {len(rows)} schedule points; the C controller takes "
                            "at most 256 (cmodel/laws.h)")
    return (f"const int fw_data_law = {_LAW[kind]};\n"
            f"const int fw_data_schedule_n = {rows.shape[0]}, fw_data_schedule_row_size = {rows.shape[1]};\n"
            + _doubles("fw_data_schedule_speeds", schedule.speeds)
            + _doubles("fw_data_schedule_rows", rows.ravel())
            + f"const char fw_data_schedule_source[] = {_c_string(path.name + ' (in the FMU)')};\n")


def generate_data(entries: dict, identifier: str) -> str:
    """``fwmav_data.c`` of the portable form of the Python FMU whose zip ``entries`` are given."""
    kind = KINDS[identifier]
    md = entries["modelDescription.xml"]
    root = ET.fromstring(md)
    config = json.loads(entries.get("resources/fwmav_config.json", b"{}"))
    variables, table = _variable_table(md)
    text = [f"/* {DATA_FILE}: generated by fwmav_fmu/slaves/native/portable.py from the Python FMU "
            f"{identifier}\n * (its modelDescription.xml and resources/); do not edit. */\n",
            '#include <math.h>\n\n#include "cmodel.h"\n#include "glue.h"\n#include "laws.h"\n\n', table,
            _start_values(variables, root, config)]
    if kind in ("plant", "scheduled", "trim", "fixed_gain", "sampled"):
        with tempfile.TemporaryDirectory(prefix="fwmav_portable_") as tmp:
            resources = Path(tmp)
            for name, data in entries.items():
                if name.startswith("resources/") and "/" not in name[len("resources/"):]:
                    (resources / name[len("resources/"):]).write_bytes(data)
            text.append(_plant_data(resources, config) if kind == "plant"
                        else _schedule_data(kind, resources, config))
    return "".join(text)


# ---- sources, compilation, the FMU -------------------------------------------------------------

def source_files(identifier: str, fmi_version: int) -> list[Path]:
    """The shared C files of a portable FMU (fwmav_data.c is generated beside them): the API,
    the instance core, pyformat.c (Python's repr / format for every FMU's messages), the
    model's glue and physics."""
    kind = KINDS[identifier]
    api = HERE / ("fmi3_functions.c" if fmi_version == 3 else "fmi2_functions.c")
    glue = _GLUE.get(kind, _CONTROLLER)
    return [api, HERE / "checks.c", HERE / "log.c", HERE / "serial.c",
            CMODEL / "c_instance.c",
            CMODEL / "pyformat.c", *(CMODEL / name for name in glue)]


def compile_command(platform: str, sources, include: Path, target: Path, link=True) -> list:
    """The compiler command that builds ``target`` for ``platform`` from ``sources`` (warnings
    on; ``link`` False: one object file). No fused multiply-add (plant_core.c and laws.c
    say so too): the C model rounds as the Python one does."""
    *_, compiler, flags, libraries = PLATFORMS[platform]
    return [compiler, "-shared" if link else "-c", "-O2", "-std=gnu11", "-ffp-contract=off",
            "-Wall", "-Wextra", *flags, f"-I{fmi_headers()}", f"-I{include}", f"-I{HERE}",
            f"-I{CMODEL}", "-o", str(target), *map(str, sources), *(libraries if link else ())]


def compilers_missing(platforms=tuple(PLATFORMS)) -> list:
    return [PLATFORMS[p][3] for p in platforms if shutil.which(PLATFORMS[p][3]) is None]


def _run(command, what):
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise PortableError(f"{what} failed:\n  {' '.join(command)}\n{done.stderr.strip()}")


class ObjectCache:
    """The shared sources compiled once per platform for a whole build (each FMU then
    compiles only its fwmav_data.c and links): a build of the 14 FMUs compiles 11 files per
    platform instead of 14 times 8. The flags are :func:`compile_command`'s."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self._lock = threading.Lock()
        self._objects = {}

    def object(self, platform: str, source: Path) -> Path:
        key = (platform, source)
        with self._lock:
            entry = self._objects.get(key)
            owner = entry is None
            if owner:
                entry = self._objects[key] = [threading.Event(), None]   # done, its error
        event, target = entry[0], self.folder / platform / (source.stem + ".o")
        if owner:
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                _run(compile_command(platform, [source], CMODEL, target, link=False),
                     f"compiling {source.name} for {platform}")
            except PortableError as exc:
                entry[1] = exc
                raise
            finally:
                event.set()
        event.wait()
        if entry[1] is not None:
            raise entry[1]          # the compiler's own message, for every FMU that needs it
        return target


def _compile(platform, sources, include, target, objects=None):
    """The binary of ``sources`` for ``platform`` (the shared ones from ``objects`` if given)."""
    if objects is None:
        _run(compile_command(platform, sources, include, target), f"compiling the portable FMU for {platform}")
        return target.read_bytes()
    *shared, data = sources
    data_object = target.with_suffix(".data.o")
    _run(compile_command(platform, [data], include, data_object, link=False),
         f"compiling {data.name} for {platform}")
    *_, compiler, flags, link = PLATFORMS[platform]
    _run([compiler, "-shared", *flags, "-o", str(target), str(data_object),
          *(str(objects.object(platform, s)) for s in shared), *link],
         f"linking the portable FMU for {platform}")
    return target.read_bytes()


def _source_list_fmi2(root, names):
    cosim = root.find("CoSimulation")
    for old in cosim.findall("SourceFiles"):
        cosim.remove(old)
    files = ET.SubElement(cosim, "SourceFiles")
    for name in names:
        ET.SubElement(files, "File", name=name)


ANNOTATION_TOOL = "fwmav-cosim"


def _annotate_portable_of(root, version, python_token):
    """Say in the modelDescription which Python FMU this portable one was made from
    (``<PortableOf of="its guid"/>``, an FMI 2.0 VendorAnnotation or FMI 3.0 Annotation,
    which other tools ignore): the orchestrator then flies a portable build only beside the
    very Python FMU it was made from, never a leftover of another build."""
    if version == 3:
        holder = root.find("Annotations")
        if holder is None:
            holder = ET.SubElement(root, "Annotations")     # last: after ModelStructure
        tool = ET.SubElement(holder, "Annotation", type=ANNOTATION_TOOL)
    else:
        holder = root.find("VendorAnnotations")
        if holder is None:
            holder = ET.Element("VendorAnnotations")        # before ModelVariables
            root.insert(list(root).index(root.find("ModelVariables")), holder)
        tool = ET.SubElement(holder, "Tool", name=ANNOTATION_TOOL)
    ET.SubElement(tool, "PortableOf", of=python_token)


def build_description(identifier: str, names) -> bytes:
    """FMI 3.0's sources/buildDescription.xml."""
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    config = ET.SubElement(root, "BuildConfiguration", modelIdentifier=identifier,
                           description="any C99/C11 compiler with GNU extensions (gcc, clang); "
                                       "link libm")
    files = ET.SubElement(config, "SourceFileSet", language="C99")
    for name in names:
        ET.SubElement(files, "SourceFile", name=name)
    ET.SubElement(config, "Library", name="m")
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


README = """This is a portable FMU of fwmav-cosim: its binaries need no Python (only the C runtime
and libm). The model's data (vehicle, K(J) table, schedule) is compiled in: see
sources/fwmav_data.c, generated from the Python FMU of the same model. The files in this
folder are that data as the Python FMU carries it, for reference and provenance (stand-in
labels included); the binaries do not read them, so editing them changes nothing: rebuild
with `fwmav-cosim build --vehicle ... --coefficients ...` instead. docs/portable.md.
"""


def make_portable(python_fmu: Path, dest: Path, platforms=tuple(PLATFORMS),
                  objects: ObjectCache | None = None) -> Path:
    """The portable FMU of ``python_fmu`` (one of :data:`KINDS`), written into ``dest``
    (the shared sources compiled through ``objects`` if given, else with the FMU's)."""
    python_fmu = Path(python_fmu)
    with zipfile.ZipFile(python_fmu) as zin:
        entries = {info.filename: zin.read(info.filename) for info in zin.infolist()}
    root = ET.fromstring(entries["modelDescription.xml"])
    version = int(root.get("fmiVersion", "2.0").split(".")[0])
    identifier = root.find("CoSimulation").get("modelIdentifier")
    if identifier not in KINDS:
        raise PortableError(f"{python_fmu}: {identifier} has no C model (the portable FMUs are "
                            f"those of {', '.join(KINDS)})")
    missing = compilers_missing(platforms)
    if missing:
        raise PortableError(f"no {' or '.join(missing)} on PATH: the portable FMUs are "
                            "cross-compiled with it (Debian: apt-get install gcc-mingw-w64-x86-64)")
    sources = source_files(identifier, version)
    # the modelDescription of the Python FMU, with what is not true of this one changed
    token = "instantiationToken" if version == 3 else "guid"
    python_token = root.get(token)
    root.set(token, str(uuid.uuid5(uuid.NAMESPACE_URL, python_token + "/portable")))
    _annotate_portable_of(root, version, python_token)
    root.set("generationTool", GENERATION_TOOL)
    root.find("CoSimulation").set("needsExecutionTool", "false")
    names = [p.name for p in sources] + [DATA_FILE]
    if version == 2:
        _source_list_fmi2(root, names)
    md = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    data = generate_data({**entries, "modelDescription.xml": md}, identifier)
    out = {"modelDescription.xml": md}
    with tempfile.TemporaryDirectory(prefix="fwmav_portable_build_") as tmp:
        tmp = Path(tmp)
        (tmp / DATA_FILE).write_text(data)
        for header in _HEADERS:
            shutil.copy2(header, tmp / header.name)
        all_sources = [*sources, tmp / DATA_FILE]
        jobs = {}
        with concurrent.futures.ThreadPoolExecutor(max_workers=len(platforms)) as pool:
            for platform in platforms:
                folder2, folder3, suffix, *_ = PLATFORMS[platform]
                target = tmp / f"{platform}{suffix}"
                folder = folder3 if version == 3 else folder2
                jobs[f"binaries/{folder}/{identifier}{suffix}"] = pool.submit(
                    _compile, platform, all_sources, tmp, target, objects)
            for name, job in jobs.items():
                out[name] = job.result()
        for path in [*sources, *_HEADERS]:
            out[f"sources/{path.name}"] = path.read_bytes()
        out[f"sources/{DATA_FILE}"] = data.encode()
    if version == 3:
        out["sources/buildDescription.xml"] = build_description(identifier, names)
    for name, content in entries.items():      # the data, for provenance (README)
        if name.count("/") == 1 and name.startswith("resources/") \
                and name.endswith((".toml", ".csv", ".json")) and name != "resources/fwmav_config.json":
            out[name] = content
    out["resources/ReadMe.txt"] = README.encode()
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    target = dest / python_fmu.name
    tmp_target = target.with_suffix(f".{os.getpid()}.tmp")
    with zipfile.ZipFile(tmp_target, "w", zipfile.ZIP_DEFLATED) as zout:
        for name, content in out.items():
            zout.writestr(name, content)
    os.replace(tmp_target, target)
    return target


def available_platforms(warn=print) -> tuple:
    """The platforms whose compiler is here; linux64 is required, a missing win64
    cross-compiler is a warning (the FMUs then carry linux64 binaries only)."""
    found = tuple(p for p in PLATFORMS if not compilers_missing((p,)))
    if "linux64" not in found:
        raise PortableError(f"no {PLATFORMS['linux64'][3]} on PATH: the portable FMUs are C "
                            "(Debian: apt-get install gcc)")
    if len(found) < len(PLATFORMS):
        warn(f"fmus: WARNING no {' or '.join(compilers_missing())} on PATH: the portable FMUs "
             "get linux64 binaries only, no win64 (Debian: apt-get install gcc-mingw-w64-x86-64)")
    return found


def build_portable_fmus(python_fmus, dest: Path, platforms=None) -> list[Path]:
    """The portable FMUs of those ``python_fmus`` that have a C model, into ``dest``
    (``platforms`` None: :func:`available_platforms`)."""
    platforms = available_platforms() if platforms is None else tuple(platforms)
    fmus = [Path(fmu) for fmu in python_fmus if Path(fmu).stem in KINDS]
    with tempfile.TemporaryDirectory(prefix="fwmav_portable_objects_") as tmp:
        objects = ObjectCache(Path(tmp))
        workers = max(1, (os.cpu_count() or 2) // len(platforms))
        with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(lambda fmu: make_portable(fmu, dest, platforms, objects), fmus))
