"""Export a scenario as an SSP 1.0 archive (System Structure and Parameterization).

The archive holds ``SystemStructure.ssd`` and ``resources/<role>.fmu``. The SSD has one
``ssd:Component`` per FMU (named by its role, so the same names work in libcosim, OMSimulator
or any SSP importer), an ``ssd:Connector`` for every connected variable and every variable
given a start value (``ssc:Real`` / ``ssc:Integer`` / ``ssc:Boolean`` / ``ssc:String``), the
``ssd:Connections``, inline ``ssd:ParameterBindings`` with the scenario's start values
(``ssv:Real`` ... ``ssv:String``, so the reference's ``profile`` string is carried), and a
``ssd:DefaultExperiment`` with the start and stop times plus an OSP annotation
(``osp:FixedStepAlgorithm baseStepSize``) giving the communication step to libcosim.

Not carried (no SSP equivalent): ``algorithm`` (SSP importers choose their own master;
libcosim's fixed-step algorithm is Jacobi-like), ``stepping = "events"``, ``[outputs]`` and
``[bounds]``.
"""

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from fmpy import read_model_description

from .errors import SspError
from .scenario import effective_start

__all__ = ["SSD_NS", "SSC_NS", "SSV_NS", "OSP_NS", "system_structure", "export_ssp"]

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"

_TYPES = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer",
          "Boolean": "Boolean", "String": "String"}


def _fmt(value, fmi_type):
    if fmi_type == "Boolean":
        return "true" if value else "false"
    if fmi_type == "Real":
        return repr(float(value))
    if fmi_type in ("Integer", "Enumeration"):
        return str(int(value))
    return str(value)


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
    d, c, v = f"{{{SSD_NS}}}", f"{{{SSC_NS}}}", f"{{{SSV_NS}}}"
    if model_descriptions is None:
        model_descriptions = {r: read_model_description(str(s.path))
                              for r, s in scenario.fmus.items()}
    root = ET.Element(d + "SystemStructureDescription",
                      dict(version="1.0", name=scenario.name))
    system = ET.SubElement(root, d + "System", dict(name=scenario.name))
    if scenario.description:
        system.set("description", scenario.description)
    elements = ET.SubElement(system, d + "Elements")
    for role, spec in scenario.fmus.items():
        variables = {mv.name: mv for mv in model_descriptions[role].modelVariables}
        names = [x.src_var for x in scenario.connections if x.src_role == role]
        names += [x.dst_var for x in scenario.connections if x.dst_role == role]
        start = effective_start(spec, model_descriptions[role])
        names += list(start)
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
            ET.SubElement(conn, c + _TYPES[mv.type])
        if start:
            bindings = ET.SubElement(comp, d + "ParameterBindings")
            binding = ET.SubElement(bindings, d + "ParameterBinding")
            values = ET.SubElement(binding, d + "ParameterValues")
            pset = ET.SubElement(values, v + "ParameterSet",
                                 dict(version="1.0", name=f"{role}_start_values"))
            params = ET.SubElement(pset, v + "Parameters")
            for name, value in start.items():
                mv = variables[name]
                p = ET.SubElement(params, v + "Parameter", dict(name=name))
                ET.SubElement(p, v + _TYPES[mv.type], dict(value=_fmt(value, mv.type)))
    connections = ET.SubElement(system, d + "Connections")
    for x in scenario.connections:
        ET.SubElement(connections, d + "Connection",
                      dict(startElement=x.src_role, startConnector=x.src_var,
                           endElement=x.dst_role, endConnector=x.dst_var))
    experiment = ET.SubElement(root, d + "DefaultExperiment",
                               dict(startTime=repr(scenario.start_time),
                                    stopTime=repr(scenario.stop_time)))
    annotations = ET.SubElement(experiment, d + "Annotations")
    annotation = ET.SubElement(annotations, c + "Annotation",
                               dict(type="com.opensimulationplatform"))
    algorithm = ET.SubElement(annotation, f"{{{OSP_NS}}}Algorithm")
    ET.SubElement(algorithm, f"{{{OSP_NS}}}FixedStepAlgorithm",
                  dict(baseStepSize=repr(scenario.step)))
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
