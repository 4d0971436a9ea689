"""Export a scenario as an SSP 1.0 archive (System Structure and Parameterization).

The archive holds ``SystemStructure.ssd`` and ``resources/<role>.fmu``. The SSD has one
``ssd:Component`` per FMU (named by its role, so the same names work in libcosim, ecos,
OMSimulator or any SSP importer), an ``ssd:Connector`` for every connected variable and every
non-String parameter (``ssc:Real`` with the FMU's unit / ``ssc:Integer`` / ``ssc:Boolean``;
the units defined once in ``ssd:Units`` with their SI base-unit exponents), the
``ssd:Connections``, inline ``ssd:ParameterBindings`` with an SSV parameter set of every
parameter's value in our run (the FMU's defaults, such as the vehicle, with the scenario's
start values over them; ``ssv:Real`` / ``ssv:Integer`` / ``ssv:Boolean`` / ``ssv:String``)
and a ``ssd:DefaultExperiment`` with the start and stop times plus an OSP annotation
(``osp:FixedStepAlgorithm baseStepSize``) giving the communication step to libcosim. The
system carries OMSimulator's annotation (``org.openmodelica``: ``oms:SimulationInformation``
/ ``oms:FixedStepMaster``), without which OMSimulator cannot create the system.

String parameters (the reference's ``profile``): a binding names FMU variables, it needs no
connector (SSP 1.0, ``ParameterBinding``), and OMSimulator imports neither an ``ssc:String``
connector nor an ``ssv:String`` value. So a String parameter has no connector, and its
``ssv:String`` is written only when its value differs from the packed FMU's own start value
(the FMU starts from that value anyway, in every host). libcosim and ecos apply such a
binding; OMSimulator logs ``Unknown ParameterBinding-type`` and keeps the FMU's default
(docs/ssp.md, "OMSimulator").

Not carried (no SSP equivalent): ``algorithm`` (SSP importers choose their own master;
libcosim's, ecos's and OMSimulator's fixed-step masters are Jacobi-like),
``stepping = "events"``, ``[outputs]`` and ``[bounds]``.
"""

import zipfile
from decimal import Decimal
from pathlib import Path
from xml.etree import ElementTree as ET

from .errors import SspError
from .description import read_description
from .scenario import effective_start

__all__ = ["SSD_NS", "SSC_NS", "SSV_NS", "OSP_NS", "OMS_NS", "OMS_ANNOTATION_TYPE",
           "PARAMETER_SET", "system_structure", "export_ssp"]

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
# OMSimulator's own namespace (the targetNamespace of its schema/oms.xsd, as it exports it)
OMS_NS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
OMS_ANNOTATION_TYPE = "org.openmodelica"
# every component's parameter set has this one name: ecos applies a binding only when its
# set is named on its command line (``ecos simulate --parameterSet start_values``), and
# applies the named set to every instance that has one; libcosim applies them all anyway
PARAMETER_SET = "start_values"
# the relative tolerance OMSimulator writes by default (its --tolerance, 1e-4); the oms.xsd
# requires the attribute, and our FMUs step at a fixed step whatever it is
OMS_RELATIVE_TOLERANCE = "0.0001"

_TYPES = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer",
          "Boolean": "Boolean", "String": "String"}


def _fmt(value, fmi_type):
    if fmi_type == "Boolean":
        if isinstance(value, str):          # a modelDescription's start attribute
            return "true" if value.strip().lower() in ("true", "1") else "false"
        return "true" if value else "false"
    if fmi_type == "Real":
        return repr(float(value))
    if fmi_type in ("Integer", "Enumeration"):
        return str(int(value))
    return str(value)


_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def _unit_definitions(model_descriptions):
    """name -> fmpy BaseUnit (or None) of every unit the FMUs define."""
    units = {}
    for md in model_descriptions.values():
        for unit in md.unitDefinitions or ():
            units.setdefault(unit.name, unit.baseUnit)
    return units


def _add_units(root, used, definitions):
    """``ssd:Units`` (SSP 1.0) with a ``ssc:Unit`` and its ``ssc:BaseUnit`` per used unit."""
    if not used:
        return
    c = f"{{{SSC_NS}}}"
    units = ET.Element(f"{{{SSD_NS}}}Units")
    for name in used:
        unit = ET.SubElement(units, c + "Unit", dict(name=name))
        base = definitions.get(name)
        attrs = {k: str(getattr(base, k)) for k in _BASE_UNITS if base is not None
                 and getattr(base, k)}
        if base is not None and base.factor != 1.0:
            attrs["factor"] = repr(float(base.factor))
        if base is not None and base.offset:
            attrs["offset"] = repr(float(base.offset))
        ET.SubElement(unit, c + "BaseUnit", attrs)
    # schema order: System, Enumerations, Units, DefaultExperiment
    root.insert(list(root).index(root.find(f"{{{SSD_NS}}}System")) + 1, units)


def parameter_values(spec, model_description):
    """Every parameter's value in a run of ``spec``: the FMU's declared start values, with
    the scenario's start values and perturbations over them (and its start inputs)."""
    values = {v.name: v.start for v in model_description.modelVariables
              if v.causality == "parameter" and v.variability != "constant"
              and v.start is not None}
    values.update(effective_start(spec, model_description))
    return values


def _add_component(elements, scenario, role, spec, md, used_units):
    """The ``ssd:Component`` of one role: a connector for every connected variable and every
    parameter (its unit added to ``used_units``), and the parameter set of its values."""
    d, c = f"{{{SSD_NS}}}", f"{{{SSC_NS}}}"
    variables = {mv.name: mv for mv in md.modelVariables}
    names = [x.src_var for x in scenario.connections if x.src_role == role]
    names += [x.dst_var for x in scenario.connections if x.dst_role == role]
    connected = set(names)
    start = parameter_values(spec, md)
    # a String parameter gets no connector (OMSimulator imports no ssc:String connector)
    names += [n for n in start if n in connected or n not in variables
              or variables[n].type != "String"]
    start = _bound_values(start, variables)
    comp = ET.SubElement(elements, d + "Component",
                         dict(name=role, type="application/x-fmu-sharedlibrary",
                              source=f"resources/{role}.fmu"))
    connectors = ET.SubElement(comp, d + "Connectors")
    for name in dict.fromkeys(names):
        if name not in variables:
            raise SspError(f"{scenario.label}: '{role}.{name}' is not a variable of "
                           f"{spec.path.name}")
        mv = variables[name]
        kind = mv.causality if mv.causality in ("input", "output", "parameter") else \
            "calculatedParameter" if mv.causality == "calculatedParameter" else "inout"
        conn = ET.SubElement(connectors, d + "Connector", dict(name=name, kind=kind))
        unit = getattr(mv, "unit", None) if mv.type == "Real" else None
        ET.SubElement(conn, c + _TYPES[mv.type], dict(unit=unit) if unit else {})
        if unit and unit not in used_units:
            used_units.append(unit)
    if start:
        _add_parameter_set(comp, role, start, variables)


def _bound_values(start, variables):
    """``start`` less the String values equal to the FMU's own start value: OMSimulator cannot
    import an ``ssv:String`` (it logs ``Unknown ParameterBinding-type``), and the packed FMU
    starts from that value in every host."""
    return {name: value for name, value in start.items()
            if variables[name].type != "String" or value != variables[name].start}


def _add_parameter_set(comp, role, start, variables):
    """Inline ``ssd:ParameterBindings`` with an SSV parameter set of ``start``'s values."""
    d, v = f"{{{SSD_NS}}}", f"{{{SSV_NS}}}"
    bindings = ET.SubElement(comp, d + "ParameterBindings")
    binding = ET.SubElement(bindings, d + "ParameterBinding")
    values = ET.SubElement(binding, d + "ParameterValues")
    pset = ET.SubElement(values, v + "ParameterSet",
                         dict(version="1.0", name=PARAMETER_SET))
    params = ET.SubElement(pset, v + "Parameters")
    for name, value in start.items():
        mv = variables[name]
        p = ET.SubElement(params, v + "Parameter", dict(name=name))
        ET.SubElement(p, v + _TYPES[mv.type], dict(value=_fmt(value, mv.type)))


def _decimal(value):
    """A float as an ``xs:decimal`` literal (no exponent: 1e-05 -> 0.00001), exactly."""
    return format(Decimal(repr(float(value))), "f")


def _add_oms_annotation(system, scenario):
    """OMSimulator's system annotation: without one it finds no system type (its
    ``getSystemType``) and cannot add the system (``[NewSystem] internal error``). A
    weakly coupled system (``oms:FixedStepMaster``, solver ``oms-ma``: every FMU steps from
    the values of the last communication point, Jacobi-like) at the scenario's step."""
    d, c, o = f"{{{SSD_NS}}}", f"{{{SSC_NS}}}", f"{{{OMS_NS}}}"
    annotations = ET.SubElement(system, d + "Annotations")
    annotation = ET.SubElement(annotations, c + "Annotation", dict(type=OMS_ANNOTATION_TYPE))
    information = ET.SubElement(ET.SubElement(annotation, o + "Annotations"),
                                o + "SimulationInformation")
    ET.SubElement(information, o + "FixedStepMaster",
                  dict(description="oms-ma", stepSize=_decimal(scenario.step),
                       relativeTolerance=OMS_RELATIVE_TOLERANCE))


def _add_default_experiment(root, scenario):
    """Start and stop time, and the step as libcosim's OSP fixed-step annotation."""
    d, c = f"{{{SSD_NS}}}", f"{{{SSC_NS}}}"
    experiment = ET.SubElement(root, d + "DefaultExperiment",
                               dict(startTime=repr(scenario.start_time),
                                    stopTime=repr(scenario.stop_time)))
    annotations = ET.SubElement(experiment, d + "Annotations")
    annotation = ET.SubElement(annotations, c + "Annotation",
                               dict(type="com.opensimulationplatform"))
    algorithm = ET.SubElement(annotation, f"{{{OSP_NS}}}Algorithm")
    ET.SubElement(algorithm, f"{{{OSP_NS}}}FixedStepAlgorithm",
                  dict(baseStepSize=repr(scenario.step)))


def system_structure(scenario, model_descriptions=None):
    """Build the ``SystemStructure.ssd`` document of a scenario.

    Parameters
    ----------
    scenario : Scenario
    model_descriptions : dict of str to ModelDescription, optional
        By role; None means read them from the scenario's FMU files.

    Returns
    -------
    bytes
        The XML document, UTF-8.

    Raises
    ------
    SspError
        If a connected or parameterised variable is not in its FMU.
    """
    ET.register_namespace("ssd", SSD_NS)
    ET.register_namespace("ssc", SSC_NS)
    ET.register_namespace("ssv", SSV_NS)
    ET.register_namespace("osp", OSP_NS)
    ET.register_namespace("oms", OMS_NS)     # OMSimulator matches the prefixes literally
    d = f"{{{SSD_NS}}}"
    if model_descriptions is None:
        model_descriptions = {r: read_description(s.path)
                              for r, s in scenario.fmus.items()}
    root = ET.Element(d + "SystemStructureDescription",
                      dict(version="1.0", name=scenario.name))
    system = ET.SubElement(root, d + "System", dict(name=scenario.name))
    if scenario.description:
        system.set("description", scenario.description)
    elements = ET.SubElement(system, d + "Elements")
    used_units = []
    for role, spec in scenario.fmus.items():
        _add_component(elements, scenario, role, spec, model_descriptions[role], used_units)
    connections = ET.SubElement(system, d + "Connections")
    for x in scenario.connections:
        ET.SubElement(connections, d + "Connection",
                      dict(startElement=x.src_role, startConnector=x.src_var,
                           endElement=x.dst_role, endConnector=x.dst_var))
    _add_oms_annotation(system, scenario)
    _add_units(root, used_units, _unit_definitions(model_descriptions))
    _add_default_experiment(root, scenario)
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def export_ssp(scenario, out_path):
    """Write a scenario as an SSP 1.0 archive.

    Parameters
    ----------
    scenario : Scenario
    out_path : str or pathlib.Path
        The ``.ssp`` file to write (its directory is created if needed).

    Returns
    -------
    pathlib.Path
        ``out_path``.
    """
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    ssd = system_structure(scenario)
    with zipfile.ZipFile(out_path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", ssd)
        for role, spec in scenario.fmus.items():
            zf.write(spec.path, f"resources/{role}.fmu")
    return out_path
