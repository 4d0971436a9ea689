"""The wiring file of the C hosts (cosim_host.c for FMI 2.0, fmi3_host.c for FMI 3.0) for a
scenario: its FMUs in Gauss-Seidel order, their start values, connections, the recorded
plant variables and the run line (see the hosts' header comments)."""
from pathlib import Path

START_TYPE = {"String": "s", "Integer": "i", "Int32": "i", "Boolean": "b"}   # else Real: "r"


def write_wiring(scenario, folder, recorded, mode=None):
    """Write ``folder/wiring.txt`` for ``scenario`` and return its path.

    Parameters
    ----------
    scenario : fwmav_cosim.scenario.Scenario
    folder : Path
        Where the FMUs are unzipped (one sub-folder per role) and the file is written.
    recorded : iterable of str
        Recorded columns, ``role.variable`` (a bare name is the plant's).
    mode : str, optional
        fmi3_host.c only: "events" (early return, Event Mode) or "fixed"; the FMI 3.0 lines
        (mode, plant) are written only when it is given.
    """
    from fmpy import extract, read_model_description
    from fwmav_cosim.master import gauss_seidel_order
    from fwmav_cosim.scenario import effective_start
    folder = Path(folder)
    roles = gauss_seidel_order(scenario.fmus)
    lines, variables = [], {}
    for role in roles:
        spec = scenario.fmus[role]
        md = read_model_description(str(spec.path))
        variables[role] = {v.name: v for v in md.modelVariables}
        unzipped = extract(str(spec.path), unzipdir=str(folder / role))
        token = md.instantiationToken if mode else md.guid
        lines.append(f"fmu {unzipped} {md.coSimulation.modelIdentifier} {token} {role}")
        for name, value in effective_start(spec, md).items():
            var = variables[role][name]
            if var.type == "Boolean":
                value = int(value in (True, 1, "1", "true", "True"))
            lines.append(f"start {roles.index(role)} {START_TYPE.get(var.type, 'r')} "
                         f"{var.valueReference} {value}")
    for c in scenario.connections:
        lines.append(f"conn {roles.index(c.src_role)} {variables[c.src_role][c.src_var].valueReference}"
                     f" {roles.index(c.dst_role)} {variables[c.dst_role][c.dst_var].valueReference}")
    for column in recorded:
        role, name = column.split(".", 1) if "." in column else ("plant", column)
        lines.append(f"record {roles.index(role)} {variables[role][name].valueReference} "
                     f"{role}.{name}")
    if mode:
        lines += [f"mode {mode}", f"plant {roles.index('plant')}"]
    lines.append(f"run {scenario.start_time!r} {scenario.stop_time!r} {scenario.step!r}")
    path = folder / "wiring.txt"
    path.write_text("\n".join(lines) + "\n")
    return path
