"""What an FMU holds, for ``fwmav-cosim info FMU``: its FMI version and interfaces, the
platforms it carries binaries for, its capability flags, what it needs to run, and every
variable with causality, variability, type, unit, start, min, max and description. Any FMU
(ours or not): only the FMI standard's files are read (modelDescription.xml, binaries/,
sources/), and ``resources/requirements.txt`` where a Python FMU carries one."""
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from .errors import OrchestratorError

__all__ = ["describe_fmu", "format_info"]

_INTERFACES = (("CoSimulation", "Co-Simulation"), ("ModelExchange", "Model Exchange"),
               ("ScheduledExecution", "Scheduled Execution"))
_FMI2_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
COLUMNS = ("name", "causality", "variability", "type", "unit", "start", "min", "max",
           "description")


def _variables(root, version):
    """One dict per variable (COLUMNS), in the modelDescription's order."""
    out = []
    for element in root.find("ModelVariables") if root.find("ModelVariables") is not None else ():
        if version == 2:
            typed = next((c for c in element if c.tag in _FMI2_TYPES), None)
            kind = typed.tag if typed is not None else "?"
            attrs = dict(typed.attrib) if typed is not None else {}
            default_variability = "continuous" if kind == "Real" else "discrete"
            start = attrs.get("start")
        else:
            kind, attrs = element.tag, dict(element.attrib)
            default_variability = "continuous" if kind.startswith("Float") else "discrete"
            start = attrs.get("start")
            if start is None:
                start_element = element.find("Start")
                start = start_element.get("value") if start_element is not None else None
        out.append({"name": element.get("name"),
                    "causality": element.get("causality", "local"),
                    "variability": element.get("variability", default_variability),
                    "type": kind, "unit": attrs.get("unit", ""), "start": start,
                    "min": attrs.get("min"), "max": attrs.get("max"),
                    "description": element.get("description", "")})
    return out


def _needs(names, root, interfaces):
    """(needsExecutionTool, what the FMU needs where it runs, in words)."""
    needs_tool = any(root.find(tag).get("needsExecutionTool") == "true" for tag, _ in interfaces)
    if "resources/requirements.txt" in names:
        return needs_tool, "a Python with the packages of resources/requirements.txt:"
    if needs_tool:
        return True, "an execution tool (needsExecutionTool is true)"
    return False, "nothing but the C runtime of its platform (needsExecutionTool is false)"


def describe_fmu(path):
    """A dict of what the FMU at ``path`` holds; OrchestratorError if it is not an FMU."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            md = z.read("modelDescription.xml")
            requirements = (z.read("resources/requirements.txt").decode("utf-8", "replace")
                            if "resources/requirements.txt" in names else None)
    except FileNotFoundError:
        raise OrchestratorError(f"{path}: no such file (an .fmu file)") from None
    except IsADirectoryError:
        raise OrchestratorError(f"{path}: a folder, not an .fmu file") from None
    except zipfile.BadZipFile:
        raise OrchestratorError(f"{path}: not an FMU (not a zip archive)") from None
    except KeyError:
        raise OrchestratorError(f"{path}: not an FMU (no modelDescription.xml in it)") from None
    except OSError as exc:
        raise OrchestratorError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    try:
        root = ET.fromstring(md)
    except ET.ParseError as exc:
        raise OrchestratorError(f"{path}: its modelDescription.xml is not well-formed XML: "
                                f"{exc}") from None
    version = int(root.get("fmiVersion", "0").split(".")[0] or 0)
    interfaces = [(tag, label) for tag, label in _INTERFACES if root.find(tag) is not None]
    needs_tool, needs = _needs(names, root, interfaces)
    return {
        "file": str(path.resolve()),
        "fmi_version": root.get("fmiVersion"),
        "model_name": root.get("modelName"),
        "description": root.get("description", ""),
        "generation_tool": root.get("generationTool", ""),
        "token": root.get("instantiationToken") or root.get("guid"),
        "interfaces": {label: {k: v for k, v in root.find(tag).attrib.items()}
                       for tag, label in interfaces},
        "platforms": sorted({n.split("/")[1] for n in names
                             if n.startswith("binaries/") and n.count("/") >= 2
                             and not n.endswith("/")}),
        "sources": sorted(n[len("sources/"):] for n in names
                          if n.startswith("sources/") and not n.endswith("/")),
        "needs_execution_tool": needs_tool,
        "needs": needs,
        "requirements": [line.strip() for line in (requirements or "").splitlines()
                         if line.strip() and not line.strip().startswith("#")],
        "variables": _variables(root, version),
    }


def _cell(value):
    return "" if value is None else str(value)


def format_info(info):
    """The dict of :func:`describe_fmu` as text: a header, then the variables' table."""
    def field(label, text):
        lines.append(f"  {label:<14} {text}")
    lines = [f"{info['file']}"]
    field("model", f"{info['model_name']} (FMI {info['fmi_version']}"
          + (f", {info['generation_tool']}" if info["generation_tool"] else "") + ")")
    if info["description"]:
        field("description", info["description"])
    for label, flags in info["interfaces"].items():
        field(label, ", ".join(f"{k}={v}" for k, v in flags.items()))
    field("platforms", (", ".join(info["platforms"]) or "none (no binaries)")
          + (f"; sources/ ({len(info['sources'])} files) to compile it elsewhere"
             if info["sources"] else ""))
    field("needs", info["needs"])
    for requirement in info["requirements"]:
        field("", f"  {requirement}")
    rows = [[_cell(v[c]) for c in COLUMNS] for v in info["variables"]]
    widths = [max([len(c)] + [len(r[i]) for r in rows]) for i, c in enumerate(COLUMNS[:-1])]
    field("variables", str(len(rows)))
    header = [c.ljust(w) for c, w in zip(COLUMNS[:-1], widths)] + [COLUMNS[-1]]
    lines.append("    " + "  ".join(header))
    for row in rows:
        lines.append("    " + "  ".join([c.ljust(w) for c, w in zip(row[:-1], widths)]
                                        + [row[-1]]))
    return "\n".join(lines)
