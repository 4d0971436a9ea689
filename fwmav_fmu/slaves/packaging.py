"""Package the slaves into FMI 2.0 Co-Simulation FMUs (pythonfmu), then complete each
modelDescription: units and their definitions, ModelStructure (outputs and initial
unknowns with their dependencies), a default experiment.

Each FMU carries in its resources: its slave script, ``fwmav_boot.py``, a copy of the
``fwmav_fmu`` package (stamped with a hash of its content), its data files and
``fwmav_config.json`` (start values, file names). Its native library is our own export
layer (:mod:`.native`), not pythonfmu's: see that module for why.
"""
from __future__ import annotations

import json
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from ..plant import SIMULATION_STEPS_PER_BEAT
from ..params import DEFAULT_COEFFICIENTS, DEFAULT_VEHICLE, load_coefficients, load_vehicle
from . import fwmav_boot, interface, native
from .scripts import slave_script

PACKAGE_DIR = Path(__file__).resolve().parent.parent
SLAVES_DIR = Path(__file__).resolve().parent

CONTROLLERS = ("FwmavController", "TrimController", "FixedGainController")
SAMPLED_CONTROLLER = "FwmavSampledLQR"          # built when its schedule file exists
SAMPLED_SCHEDULE = "sampled_lqr_schedule.json"
DEFAULT_PROFILE = "0:0, 2:0, 6:1, 10:1, 14:0, 18:0"


def package_stamp() -> str:
    """Hash of the package's sources and data: names its FMUs' copy of it in a process and
    its stable import folder (:func:`.fwmav_boot.content_stamp`)."""
    return fwmav_boot.content_stamp(PACKAGE_DIR)


def _stage_package(staging: Path, stamp: str) -> Path:
    target = staging / "fwmav_fmu"
    shutil.copytree(PACKAGE_DIR, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "native"))
    (target / "_stamp.txt").write_text(stamp + "\n")
    return target


STAND_IN_NOTE = "STAND-IN data (not the paper's values; docs/model.md section 4)"
"""Appended to the modelDescription's description of an FMU built from stand-in data: the
orchestrator labels its figures and summary.json with it."""


def stand_in_note(vehicle_data, coefficients_path):
    """:data:`STAND_IN_NOTE` if the vehicle or the K(J) table is marked stand-in, else None."""
    table = load_coefficients(coefficients_path)
    return STAND_IN_NOTE if vehicle_data.stand_in or table.stand_in else None


RUNTIME_PACKAGES = ("numpy", "scipy", "numba", "pythonfmu")
RUNTIME_PACKAGES_FMI3 = ("numpy", "scipy", "numba", "pythonfmu3")
"""What the Python an FMU runs in needs (numba only for speed), written with the build's
versions into each FMU's ``resources/requirements.txt`` (docs/ssp.md, "On another machine")."""


def requirements_text(fmi_version=2):
    """``resources/requirements.txt``: the runtime packages pinned to this build's versions."""
    from importlib.metadata import PackageNotFoundError, version
    lines = ["# the Python this FMU runs in (FWMAV_PYTHON on another machine) needs these;",
             "# the versions it was built and tested with: pip install -r requirements.txt"]
    for name in RUNTIME_PACKAGES_FMI3 if fmi_version == 3 else RUNTIME_PACKAGES:
        try:
            lines.append(f"{name}=={version(name)}")
        except PackageNotFoundError:
            lines.append(name)
    return "\n".join(lines) + "\n"


def _build(name, staging, config, extra_files, dest, xml_fixer, default_stop=18.0, step=1e-3,
           library=None, ranges=False, note=None, fmi_version=2):
    (staging / "fwmav_config.json").write_text(json.dumps(config, indent=1))
    shutil.copy2(SLAVES_DIR / "fwmav_boot.py", staging / "fwmav_boot.py")
    script = staging / f"{name}.py"
    script.write_text(slave_script(name, fmi_version))
    (staging / "requirements.txt").write_text(requirements_text(fmi_version))
    project = [staging / "fwmav_fmu", staging / "fwmav_boot.py", staging / "fwmav_config.json",
               staging / "requirements.txt", *extra_files]
    dest.mkdir(parents=True, exist_ok=True)
    if fmi_version == 3:
        from pythonfmu3.builder import FmuBuilder
        fmu = Path(FmuBuilder.build_FMU(script, dest=dest, project_files=project,
                                        canGetAndSetFMUState=True))
        complete_model_description3(fmu, xml_fixer, default_stop, step, ranges=ranges, note=note)
    else:
        from pythonfmu.builder import FmuBuilder
        fmu = Path(FmuBuilder.build_FMU(script, dest=dest, project_files=project,
                                        canGetAndSetFMUstate=True))
        complete_model_description(fmu, xml_fixer, default_stop, step, ranges=ranges, note=note)
    install_export_layer(fmu, library or native.build_library(staging / "native"))
    return fmu


def install_export_layer(fmu: Path, library: Path | None = None):
    """Replace pythonfmu's native library in ``fmu`` by our export layer (in place).

    Works on any FMU that ``pythonfmu build`` made (a user's controller too); ``library``
    is the compiled layer (default: compiled once into the system's temporary folder).
    """
    fmu = Path(fmu)
    if library is None:
        library = native.build_library(Path(tempfile.gettempdir()) / "fwmav-cosim-native")
    with zipfile.ZipFile(fmu) as zin:
        entries = {info.filename: zin.read(info.filename) for info in zin.infolist()}
    root = ET.fromstring(entries["modelDescription.xml"])
    native.install(entries, root.find("CoSimulation").get("modelIdentifier"), library,
                        fmi_version=int(root.get("fmiVersion", "2.0").split(".")[0]))
    _write_zip(fmu, entries)


def build_all_fmus(schedule_path, out_dir, vehicle=None, coefficients=None, quiet=False,
                   fmi_version=2):
    """Build FwmavPlant, the three controllers (and FwmavSampledLQR if
    ``sampled_lqr_schedule.json`` lies beside ``schedule_path``), SpeedReference and GustWind
    into ``out_dir``, as FMI ``fmi_version`` (2 or 3) Co-Simulation FMUs."""
    schedule_path = Path(schedule_path)
    schedule = json.loads(schedule_path.read_text())
    hover = min(schedule["points"], key=lambda p: abs(p["speed"]))
    vehicle_path = Path(vehicle or DEFAULT_VEHICLE)
    coefficients_path = Path(coefficients or DEFAULT_COEFFICIENTS)
    vehicle_data = load_vehicle(vehicle_path)
    stamp = package_stamp()
    trim = hover["trim"]
    written = []
    with tempfile.TemporaryDirectory(prefix="fwmav_fmu_build_") as tmp:
        tmp = Path(tmp)
        library = native.build_library(tmp / "native")
        # plant: starts on the hover trim orbit; vehicle parameters from the vehicle file
        stage = tmp / "plant"
        stage.mkdir()
        _stage_package(stage, stamp)
        shutil.copy2(vehicle_path, stage / "vehicle.toml")
        shutil.copy2(coefficients_path, stage / "coefficients.csv")
        start = {"u_start": trim["u"], "w_start": trim["w"], "q_start": trim["q"],
                 "chi_start": trim["chi"], "x_start": 0.0, "z_start": 0.0, "psi_start": 0.0,
                 "f": trim["f"], "phi0": trim["phi0"], "alpha0": trim["alpha0"],
                 "aero_scale": 1.0, "steps_per_beat": SIMULATION_STEPS_PER_BEAT}
        start.update({k: getattr(vehicle_data, k) for k in interface.PLANT_VEHICLE})
        config = {"vehicle": "vehicle.toml", "coefficients": "coefficients.csv", "start": start}
        written.append(_build("FwmavPlant", stage, config,
                              [stage / "vehicle.toml", stage / "coefficients.csv"], Path(out_dir),
                              _plant_structure, library=library, ranges=True, fmi_version=fmi_version,
                              note=stand_in_note(vehicle_data, coefficients_path)))
        for name in CONTROLLERS:
            stage = tmp / name
            stage.mkdir()
            _stage_package(stage, stamp)
            shutil.copy2(schedule_path, stage / "gain_schedule.json")
            config = {"schedule": "gain_schedule.json",
                      "start": {"f": trim["f"], "phi0": trim["phi0"], "alpha0": trim["alpha0"],
                                "chi_ref": hover["chi_ref"], "chi_mean": trim["mean"]["chi"],
                                "u_mean": trim["mean"]["u"], "w_mean": trim["mean"]["w"]}}
            written.append(_build(name, stage, config, [stage / "gain_schedule.json"],
                                  Path(out_dir), _no_feedthrough, library=library,
                                  fmi_version=fmi_version))
        # the sampled-data LQR (fwmav_fmu/sampled_lqr.py), from its own schedule file beside
        sampled = schedule_path.parent / SAMPLED_SCHEDULE
        if sampled.exists():
            stage = tmp / SAMPLED_CONTROLLER
            stage.mkdir()
            _stage_package(stage, stamp)
            shutil.copy2(sampled, stage / SAMPLED_SCHEDULE)
            config = {"schedule": SAMPLED_SCHEDULE, "start": config["start"]}
            written.append(_build(SAMPLED_CONTROLLER, stage, config, [stage / SAMPLED_SCHEDULE],
                                  Path(out_dir), _no_feedthrough, library=library,
                                  fmi_version=fmi_version))
        stage = tmp / "reference"
        stage.mkdir()
        _stage_package(stage, stamp)
        written.append(_build("SpeedReference", stage, {"profile": DEFAULT_PROFILE},
                              [], Path(out_dir), _reference_structure, library=library,
                              fmi_version=fmi_version))
        written.append(build_wind_fmu(out_dir, tmp / "wind", stamp, library=library,
                                      fmi_version=fmi_version))
    return written


def build_wind_fmu(out_dir, staging=None, stamp=None, library=None, fmi_version=2):
    """Build ``GustWind.fmu`` (no wind by default) into ``out_dir``; returns its path."""
    stamp = stamp or package_stamp()
    with tempfile.TemporaryDirectory(prefix="fwmav_wind_build_") as tmp:
        stage = Path(staging) if staging is not None else Path(tmp) / "wind"
        stage.mkdir(parents=True, exist_ok=True)
        _stage_package(stage, stamp)
        config = {"shape": "none", "start": {"amplitude_x": 0.0, "amplitude_z": 0.0,
                                             "start_time": 0.0, "duration": 0.0}}
        return _build("GustWind", stage, config, [], Path(out_dir), _reference_structure,
                      library=library, fmi_version=fmi_version)


# ---- modelDescription completion -------------------------------------------------------

def _unit_of(name, tables):
    for table in tables:
        for entry in table:
            if entry[0] == name:
                return entry[2]
    return None


def _plant_structure(variables):
    """Plant outputs depend on no input; initial outputs on the start parameters."""
    start_params = [i for i, v in variables if v.get("causality") == "parameter"]
    return {"output_deps": [], "initial_deps": start_params}


def _no_feedthrough(variables):
    return {"output_deps": [], "initial_deps": None}


def _reference_structure(variables):
    params = [i for i, v in variables if v.get("causality") == "parameter"]
    return {"output_deps": [], "initial_deps": params}


def _set_range(sv):
    """min and max of a plant parameter from :data:`interface.PLANT_RANGES` (factors on the
    vehicle's value are multiplied by the variable's start value, the vehicle file's)."""
    element = sv.find("Real")
    if element is None:
        element = sv.find("Integer")
    if element is None or sv.get("causality") != "parameter":
        return
    start = element.get("start")
    bounds = interface.parameter_range(sv.get("name"), float(start) if start else None)
    if bounds is None:
        return
    if start is not None and not bounds[0] <= float(start) <= bounds[1]:
        raise ValueError(f"{sv.get('name')} = {start}: the default is outside its range "
                         f"[{bounds[0]!r}, {bounds[1]!r}] (interface.PLANT_RANGES)")
    fmt = repr if element.tag == "Real" else (lambda v: str(int(v)))
    element.set("min", fmt(bounds[0]))
    element.set("max", fmt(bounds[1]))


def _units_and_experiment(root, cosim, model_variables, used_units, stop_time, step):
    """Replace the modelDescription's UnitDefinitions (``used_units`` with their SI base-unit
    exponents), DefaultExperiment and ModelStructure (the caller writes the new one), in the
    schema's order (both versions): CoSimulation, UnitDefinitions, TypeDefinitions,
    LogCategories, DefaultExperiment, ModelVariables, ModelStructure."""
    for old in root.findall("UnitDefinitions") + root.findall("DefaultExperiment") + \
            root.findall("ModelStructure"):
        root.remove(old)
    units = ET.Element("UnitDefinitions")
    for unit in used_units:
        u = ET.SubElement(units, "Unit", name=unit)
        exps = interface.UNITS[unit]
        if exps:
            ET.SubElement(u, "BaseUnit", {k: str(v) for k, v in exps.items()})
    root.insert(list(root).index(cosim) + 1, units)
    root.insert(list(root).index(model_variables),
                ET.Element("DefaultExperiment", startTime="0.0", stopTime=repr(stop_time),
                           stepSize=repr(step)))


def complete_model_description(fmu: Path, structure, stop_time: float, step: float,
                               ranges=False, note=None):
    """Rewrite ``modelDescription.xml`` inside ``fmu`` with units, ModelStructure and a
    DefaultExperiment; with ``ranges``, the plant parameters' min and max
    (:data:`interface.PLANT_RANGES`); ``note`` is appended to the model's description."""
    with zipfile.ZipFile(fmu) as zin:
        entries = {info.filename: zin.read(info.filename) for info in zin.infolist()}
    root = ET.fromstring(entries["modelDescription.xml"])
    tables = [interface.PLANT, [interface.PLANT_STEPS_PER_BEAT], interface.CONTROLLER,
              interface.REFERENCE, interface.WIND]
    if note and note not in root.get("description", ""):
        root.set("description", f"{root.get('description', '')}; {note}".lstrip("; "))
    model_variables = root.find("ModelVariables")
    used_units = []
    indexed = []
    for index, sv in enumerate(model_variables.findall("ScalarVariable"), start=1):
        indexed.append((index, sv.attrib))
        real = sv.find("Real")
        unit = _unit_of(sv.get("name"), tables)
        if real is not None and unit is not None:
            real.set("unit", unit)
            if unit not in used_units:
                used_units.append(unit)
        if sv.get("causality") == "output":
            sv.set("initial", "calculated") if sv.get("initial") is None else None
        if ranges:
            _set_range(sv)
    # FMU states serialize (serial.c): a blob of another model, build or size is refused
    root.find("CoSimulation").set("canSerializeFMUstate", "true")
    _units_and_experiment(root, root.find("CoSimulation"), model_variables, used_units,
                          stop_time, step)
    spec = structure(indexed)
    ms = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(ms, "Outputs")
    initial = ET.SubElement(ms, "InitialUnknowns")
    for index, attrib in indexed:
        if attrib.get("causality") != "output":
            continue
        deps = spec["output_deps"]
        ET.SubElement(outputs, "Unknown", index=str(index),
                      dependencies=" ".join(map(str, deps)))
        init_deps = spec["initial_deps"]
        kw = {"index": str(index)}
        if init_deps is not None:
            kw["dependencies"] = " ".join(map(str, init_deps))
        ET.SubElement(initial, "Unknown", kw)
    ET.indent(root)
    entries["modelDescription.xml"] = ET.tostring(root, xml_declaration=True, encoding="UTF-8")
    _write_zip(fmu, entries)


RETURNS_EARLY = ("FwmavPlant",)
"""The FMI 3.0 models whose fmi3DoStep returns early (at the half-wingbeat crossings)."""


def _set_range3(element):
    """min and max of an FMI 3.0 plant parameter (as :func:`_set_range`)."""
    if element.tag not in ("Float64", "Int32") or element.get("causality") != "parameter":
        return
    start = element.get("start")
    bounds = interface.parameter_range(element.get("name"), float(start) if start else None)
    if bounds is None:
        return
    fmt = repr if element.tag == "Float64" else (lambda v: str(int(v)))
    element.set("min", fmt(bounds[0]))
    element.set("max", fmt(bounds[1]))


def complete_model_description3(fmu: Path, structure, stop_time: float, step: float,
                                ranges=False, note=None, event_mode=True):
    """The FMI 3.0 counterpart of :func:`complete_model_description` (pythonfmu3's
    modelDescription): units on the Float64 variables and their definitions, the
    ModelStructure with dependencies (value references), a DefaultExperiment, Event Mode
    (``hasEventMode``: the plant's half-wingbeat crossings are events)."""
    with zipfile.ZipFile(fmu) as zin:
        entries = {info.filename: zin.read(info.filename) for info in zin.infolist()}
    root = ET.fromstring(entries["modelDescription.xml"])
    tables = [interface.PLANT, [interface.PLANT_STEPS_PER_BEAT], interface.CONTROLLER,
              interface.REFERENCE, interface.WIND]
    if note and note not in root.get("description", ""):
        root.set("description", f"{root.get('description', '')}; {note}".lstrip("; "))
    cosim = root.find("CoSimulation")
    cosim.set("hasEventMode", "true" if event_mode else "false")
    cosim.set("canHandleVariableCommunicationStepSize", "true")
    cosim.set("canSerializeFMUState", "true")          # serial.c
    if root.get("modelName") in RETURNS_EARLY:
        cosim.set("mightReturnEarlyFromDoStep", "true")
    model_variables = root.find("ModelVariables")
    used_units, indexed = [], []
    for element in model_variables:
        indexed.append((int(element.get("valueReference")), element.attrib))
        unit = _unit_of(element.get("name"), tables)
        if element.get("causality") == "independent":
            unit = "s"
        if element.tag == "Float64" and unit is not None:
            element.set("unit", unit)
            if unit not in used_units:
                used_units.append(unit)
        if element.get("causality") == "output" and element.get("initial") is None:
            element.set("initial", "calculated")
        if ranges:
            _set_range3(element)
    _units_and_experiment(root, cosim, model_variables, used_units, stop_time, step)
    spec = structure(indexed)
    ms = ET.SubElement(root, "ModelStructure")
    outputs = [vr for vr, attrib in indexed if attrib.get("causality") == "output"]
    for vr in outputs:
        ET.SubElement(ms, "Output", valueReference=str(vr),
                      dependencies=" ".join(map(str, spec["output_deps"])))
    for vr in outputs:
        kw = {"valueReference": str(vr)}
        if spec["initial_deps"] is not None:
            kw["dependencies"] = " ".join(map(str, spec["initial_deps"]))
        ET.SubElement(ms, "InitialUnknown", kw)
    ET.indent(root)
    entries["modelDescription.xml"] = ET.tostring(root, xml_declaration=True, encoding="UTF-8")
    _write_zip(fmu, entries)


def _write_zip(fmu: Path, entries: dict):
    tmp = fmu.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
        for name, data in entries.items():
            zout.writestr(name, data)
    tmp.replace(fmu)


# ---- users' own FMUs ---------------------------------------------------------------------

class PackagingError(Exception):
    """A user's script cannot be packaged (missing file, no slave class, build failure)."""


ROLE_STRUCTURE = {"plant": _plant_structure, "controller": _no_feedthrough,
                  "reference": _reference_structure}
"""The ModelStructure each contract role gets (outputs depend on no input)."""


def add_contract_units(fmu, role="controller", stop_time=18.0, step=1e-3, event_mode=None):
    """Complete a pythonfmu- or pythonfmu3-built FMU's modelDescription for a contract role,
    the way the project's own FMUs are completed (:func:`complete_model_description`, FMI 3.0:
    :func:`complete_model_description3`): the contract's unit on every variable named in
    :mod:`interface`, unit definitions, ModelStructure, a default experiment. ``event_mode``
    (FMI 3.0): declare Event Mode (the slave acts in ``update_discrete_states``). Pure
    Python on the zip; returns the FMU's path."""
    if role not in ROLE_STRUCTURE:
        raise PackagingError(f"role {role!r}: must be one of {', '.join(ROLE_STRUCTURE)}")
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zin:
        version = ET.fromstring(zin.read("modelDescription.xml")).get("fmiVersion", "2.0")
    if version.startswith("3"):
        complete_model_description3(fmu, ROLE_STRUCTURE[role], stop_time, step,
                                    event_mode=bool(event_mode))
    else:
        complete_model_description(fmu, ROLE_STRUCTURE[role], stop_time, step)
    return fmu


def script_fmi_version(text):
    """3 if a slave script's classes derive from pythonfmu3's ``Fmi3Slave``, else 2."""
    import re
    return 3 if re.search(r"\bFmi3Slave\b", text) else 2


PROJECT_FILE_HINT = (
    ". pythonfmu instantiates the slave once while building, in a temporary folder: a file "
    "the slave opens must be packaged with --project-file FILE and opened from the FMU's "
    "resources folder, Path(self.resources) / 'FILE' (docs/interface.md, \"Files your FMU "
    "opens at run time\")")


def package_script(script, dest=".", role="controller", project_files=()):
    """Package a user's pythonfmu slave script as an FMU and add the contract's units.

    Parameters
    ----------
    script : path of the ``.py`` file with one ``Fmi2Slave`` subclass (an FMI 2.0 FMU) or
        one pythonfmu3 ``Fmi3Slave`` subclass (an FMI 3.0 FMU; Event Mode if it defines
        ``update_discrete_states``)
    dest : folder the ``.fmu`` goes to (created if needed)
    role : the contract role: ``controller`` (default), ``plant`` or ``reference``
    project_files : files or folders the script needs at run time (put in ``resources/``)

    Returns
    -------
    pathlib.Path of the written FMU
    """
    script = Path(script)
    if not script.is_file() or script.suffix != ".py":
        what = ("a folder" if script.is_dir() else "not a .py file" if script.is_file()
                else "no such Python script")
        raise PackagingError(f"{script}: {what}; give a .py file with one pythonfmu "
                             "Fmi2Slave or pythonfmu3 Fmi3Slave subclass")
    text = script.read_text()
    version = script_fmi_version(text)
    if version == 3:
        from pythonfmu3.builder import FmuBuilder
    else:
        from pythonfmu.builder import FmuBuilder
    if role not in ROLE_STRUCTURE:
        raise PackagingError(f"role {role!r}: must be one of {', '.join(ROLE_STRUCTURE)}")
    files = [Path(f) for f in project_files]
    for f in files:
        if not f.exists():
            raise PackagingError(f"project file {f}: not found")
    try:
        fmu = Path(FmuBuilder.build_FMU(script.resolve(), dest=Path(dest),
                                        project_files=[f.resolve() for f in files]))
    except Exception as exc:  # pythonfmu raises plain exceptions (and runs the script)
        hint = PROJECT_FILE_HINT if isinstance(exc, FileNotFoundError) else ""
        raise PackagingError(f"{script}: {'pythonfmu3' if version == 3 else 'pythonfmu'} "
                             f"could not build it: {type(exc).__name__}: {exc}{hint}") from exc
    # FMI 3.0: Event Mode only where the slave acts in it (else a host that uses it would
    # see the slave's update one step late)
    add_contract_units(fmu, role, event_mode="def update_discrete_states" in text)
    try:
        install_export_layer(fmu)       # the project's export layer replaces pythonfmu's
    except native.ExportBuildError as exc:
        raise PackagingError(f"{script}: {exc}") from exc
    return fmu
