"""The FMU interface contract (docs/interface.md) as data, and a checker for FMUs against it.

The orchestrator knows the FMUs only through this table: variable names, causality, type
and unit per role. :func:`check_fmu` reads an FMU's ``modelDescription.xml`` and lists every
departure from its role's contract before anything is run.
"""

import difflib
from dataclasses import dataclass
from pathlib import Path


from .description import read_description
from .errors import ContractError

__all__ = [
    "Port", "ContractProblem", "CONTRACT", "CLOSED_LOOP_CONNECTIONS", "ROLES",
    "contract_problems", "check_fmu", "contract_outputs", "contract_unit", "closest",
    "unit_fix", "PACKAGE_HELPER",
]

PACKAGE_HELPER = "fwmav-cosim package-controller"
"""str: the command that packages a pythonfmu script and adds the contract's units."""


@dataclass(frozen=True)
class Port:
    """One variable of a role's contract.

    Parameters
    ----------
    name : str
        FMI variable name.
    causality : str
        FMI 2.0 causality: ``input``, ``output`` or ``parameter``.
    type : str
        FMI type: ``Real``, ``Integer``, ``Boolean`` or ``String``.
    unit : str
        SI unit as written in docs/interface.md (``""`` for none, ``"1"`` for dimensionless).
    required : bool
        True: missing or wrong is an error; False: only a warning (optional-but-expected).
    """

    name: str
    causality: str
    type: str = "Real"
    unit: str = ""
    required: bool = True


@dataclass(frozen=True)
class ContractProblem:
    """A departure of an FMU from its role's contract.

    Parameters
    ----------
    severity : str
        ``error`` (the FMU cannot play the role) or ``warning``.
    variable : str
        The contract variable concerned.
    message : str
        Human-readable description.
    kind : str
        ``"no_unit"`` for a contract variable that declares no unit (the fix is the same
        for all: :func:`unit_fix`), else ``""``.
    """

    severity: str
    variable: str
    message: str
    kind: str = ""

    def __str__(self):
        return f"{self.severity}: {self.message}"


def _ports(causality, names, unit, required=True, type_="Real"):
    return [Port(n, causality, type_, unit, required) for n in names]


_MEANS = [("u_mean", "m/s"), ("w_mean", "m/s"), ("q_mean", "rad/s"), ("chi_mean", "rad"),
          ("vx_mean", "m/s"), ("vz_mean", "m/s")]

CONTRACT = {
    "plant": (
        _ports("input", ["f"], "Hz") + _ports("input", ["phi0", "alpha0"], "rad")
        + _ports("input", ["wind_x", "wind_z"], "m/s", required=False)
        + _ports("output", ["u", "w"], "m/s") + _ports("output", ["q"], "rad/s")
        + _ports("output", ["chi"], "rad") + _ports("output", ["vx", "vz"], "m/s")
        + _ports("output", ["x", "z"], "m") + _ports("output", ["psi"], "rad")
        + [Port(n, "output", "Real", u) for n, u in _MEANS]
        + _ports("output", ["X", "Z"], "N") + _ports("output", ["M"], "N.m")
        + _ports("output", ["J"], "1")
        + [Port(n, "parameter", "Real", u, False) for n, u in
           [("u_start", "m/s"), ("w_start", "m/s"), ("q_start", "rad/s"), ("chi_start", "rad"),
            ("x_start", "m"), ("z_start", "m"), ("psi_start", "rad")]]
    ),
    "controller": (
        _ports("input", ["vx_ref"], "m/s")
        + [Port(n, "input", "Real", u) for n, u in _MEANS]
        + _ports("input", ["psi"], "rad")
        + _ports("output", ["f"], "Hz") + _ports("output", ["phi0", "alpha0"], "rad")
        + _ports("output", ["chi_ref"], "rad", required=False)
    ),
    "reference": (
        _ports("output", ["vx_ref"], "m/s")
        + [Port("profile", "parameter", "String", "", False)]
    ),
}
"""dict of str to list of Port: the contract of each role (docs/interface.md tables)."""

ROLES = tuple(CONTRACT)
"""tuple of str: the roles the contract defines."""

CLOSED_LOOP_CONNECTIONS = (
    [("reference", "vx_ref", "controller", "vx_ref")]
    + [("plant", n, "controller", n) for n, _ in _MEANS]
    + [("plant", "psi", "controller", "psi")]
    + [("controller", n, "plant", n) for n in ("f", "phi0", "alpha0")]
)
"""list of (src_role, src_var, dst_role, dst_var): docs/interface.md, "Connections of the
closed loop"."""

_FMI_TYPES = {"Real", "Integer", "Boolean", "String", "Enumeration"}


def contract_outputs(role):
    """Names of the outputs of a role's contract (required and optional).

    Parameters
    ----------
    role : str
        A contract role; an unknown role gives an empty list.

    Returns
    -------
    list of str
    """
    return [p.name for p in CONTRACT.get(role, []) if p.causality == "output"]


def contract_unit(role, name):
    """Unit of a contract variable, or None if the variable is not in the role's contract."""
    for p in CONTRACT.get(role, []):
        if p.name == name:
            return p.unit
    return None


def closest(name, candidates):
    """Up to three close matches of ``name`` among ``candidates`` (difflib)."""
    return difflib.get_close_matches(name, list(candidates), n=3, cutoff=0.6)


def unit_fix(role):
    """The fix for contract variables without a unit, for messages."""
    option = "" if role == "controller" else f" --role {role}"
    return (f"pythonfmu's Real() takes no unit: package the script with "
            f"'{PACKAGE_HELPER} SCRIPT.py{option}' (or 'python -m fwmav_cosim "
            f"package-controller SCRIPT.py{option}'), which adds the contract's units "
            "(docs/interface.md)")


def _variable_unit(var):
    unit = getattr(var, "unit", None)
    if not unit and getattr(var, "declaredType", None) is not None:
        unit = getattr(var.declaredType, "unit", None)
    return unit or None


def contract_problems(model_description, role):
    """Compare a model description with the contract of a role.

    Parameters
    ----------
    model_description : fmpy.model_description.ModelDescription
        As returned by ``fmpy.read_model_description``.
    role : str
        One of :data:`ROLES`.

    Returns
    -------
    list of ContractProblem
        Errors first, then warnings; empty if the FMU honours the contract.
    """
    if role not in CONTRACT:
        raise ContractError(f"unknown role {role!r}: the contract defines {', '.join(ROLES)}")
    problems = []
    if model_description.coSimulation is None:
        problems.append(ContractProblem("error", "", "the FMU does not support FMI 2.0 "
                                        "Co-Simulation"))
    variables = {v.name: v for v in model_description.modelVariables}
    contract_names = {p.name for p in CONTRACT[role]}
    spare = [n for n in variables if n not in contract_names]
    for port in CONTRACT[role]:
        severity = "error" if port.required else "warning"
        var = variables.get(port.name)
        if var is None:
            matches = closest(port.name, spare)
            hint = (f" (did you mean {', '.join(repr(m) for m in matches)}?)" if matches
                    else "")
            problems.append(ContractProblem(
                severity, port.name,
                f"missing {port.causality} '{port.name}' ({port.type}, "
                f"{port.unit or 'no unit'}){hint}"))
            continue
        if var.causality != port.causality:
            problems.append(ContractProblem(
                severity, port.name,
                f"'{port.name}' has causality '{var.causality}', the contract requires "
                f"'{port.causality}'"))
        if var.type != port.type:
            problems.append(ContractProblem(
                severity, port.name,
                f"'{port.name}' has type {var.type}, the contract requires {port.type}"))
            continue
        if port.type != "Real" or not port.unit:
            continue
        unit = _variable_unit(var)
        if unit is None:
            problems.append(ContractProblem(
                severity, port.name,
                f"'{port.name}' declares no unit, the contract says '{port.unit}'", "no_unit"))
        elif unit != port.unit:
            problems.append(ContractProblem(
                severity, port.name,
                f"'{port.name}' declares unit '{unit}', the contract says '{port.unit}' "
                "(SI units throughout, angles in rad: docs/interface.md)"))
    problems.sort(key=lambda p: p.severity != "error")
    return problems


def check_fmu(path, role, model_description=None):
    """Check an FMU against the contract of a role, before anything is run.

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.fmu`` file.
    role : str
        One of :data:`ROLES`.
    model_description : fmpy.model_description.ModelDescription, optional
        Already read description; None means read it from ``path``.

    Returns
    -------
    list of ContractProblem
        The warnings (optional variables missing or off the contract); empty if none.

    Raises
    ------
    ContractError
        If there is any error; its message lists every problem, errors and warnings.
    """
    path = Path(path)
    if model_description is None:
        try:
            model_description = read_description(path)
        except Exception as exc:  # fmpy raises plain exceptions for unreadable files
            raise ContractError(f"{path}: cannot read modelDescription.xml: {exc}") from exc
    problems = contract_problems(model_description, role)
    errors = [p for p in problems if p.severity == "error"]
    if errors:
        lines = "\n".join(f"  - {p}" for p in problems)
        if any(p.kind == "no_unit" for p in errors):
            lines += f"\n  fix for the missing units: {unit_fix(role)}"
        raise ContractError(
            f"{path.name} does not honour the '{role}' contract ({len(errors)} error(s)):\n"
            f"{lines}", [str(p) for p in problems])
    return problems
