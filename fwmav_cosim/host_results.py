"""Reading a result CSV written by any co-simulation host into a :class:`~.master.RunResult`,
so that :mod:`metrics` scores it as it scores our own runs (``fwmav-cosim metrics``).

What differs between hosts, and what is done about it (docs/orchestrator.md, "Scoring another
host's result"):

- **Column names.** Ours: ``plant.vx_mean [m/s]``. ecos: ``plant::vx_mean[REAL]``. OMSimulator:
  ``<model>.<system>.plant.vx_mean``. fmpy and fmusim (one FMU): ``"vx_mean"``. libcosim's file
  observer: one file per component (``plant_<date>_<time>.csv``) with bare names. A name is
  read as ``role.variable`` from its last two parts (``::`` and ``.`` separate them); a bare
  name belongs to the file's role: the one given as ``ROLE=FILE``, else the role the file's
  name starts with (libcosim), else the only role of the scenario whose FMU declares every
  bare name of the file.
- **Units in headers.** ``[unit]`` or ``(unit)`` suffixes are read. A type tag (``[REAL]``)
  is ignored; a unit equal to the FMU's is kept; ``deg`` where the FMU declares ``rad`` is
  converted; any other unit is refused, naming the column.
- **Repeated times.** A host that records before and after each event (FMI 3.0 Event Mode)
  writes two rows at one time. The last row at each time is kept: the values after the
  event, which hold from then on, and the row our master records.
- **Strings.** libcosim and ecos write String values (the reference's ``profile``, which has
  commas) unquoted, so such rows have more fields than the header: only the columns before
  the first non-numeric one are read from them.
- **Print precision.** libcosim prints 6 significant digits, ecos 6 decimals, OMSimulator 12
  significant digits, our ``results.csv`` 10: the figures differ from ours by that much.
- **Which vx_ref.** The reference's output (``reference.vx_ref``) is used where recorded. A
  controller's *input* ``vx_ref`` lags it by one communication step under a Jacobi master
  (libcosim, ecos): the input is set from the reference's output of the step before. Where
  neither is recorded, vx_ref is computed from the scenario's reference profile (the
  ``profile`` parameter, docs/interface.md) at each row's time.
"""

import csv
import math
import re
from pathlib import Path

import numpy as np

from .errors import OrchestratorError

__all__ = ["HostResultError", "TIME_NAMES", "parse_column", "read_host_results"]


class HostResultError(OrchestratorError):
    """A result file that cannot be read or matched to the scenario's roles."""


TIME_NAMES = ("time", "t")
"""Column names (case-insensitive) read as the time, s."""
_COUNTERS = ("stepcount", "iterations", "step", "iteration")     # row counters, not signals
_TYPE_TAGS = {"real", "integer", "boolean", "string", "float64", "float32", "int32", "int64",
              "enumeration"}
_SUFFIX = re.compile(r"^(?P<name>.*?)\s*(?:\[(?P<b>[^\]]*)\]|\((?P<p>[^)]*)\))\s*$")


def parse_column(text):
    """(parts, unit) of one header cell: ``'plant::vx_mean[REAL]'`` -> (['plant', 'vx_mean'],
    '') , ``'plant.chi [rad]'`` -> (['plant', 'chi'], 'rad'); a type tag is no unit."""
    text = text.strip().strip('"').strip()
    unit = ""
    m = _SUFFIX.match(text)
    if m and not text.startswith("der("):
        text, unit = m["name"], (m["b"] if m["b"] is not None else m["p"]).strip()
        if unit.lower() in _TYPE_TAGS:
            unit = ""
    parts = [p for p in re.split(r"::|\.", text) if p != ""]
    return parts, unit


def _split_role(path_text, roles):
    """(role or None, path) of a ``ROLE=FILE`` argument; a ``WORD=FILE`` whose WORD is no
    role and whose whole text names no file is refused, naming the roles."""
    role, sep, rest = str(path_text).partition("=")
    if sep and role in roles and rest:
        return role, Path(rest)
    if sep and rest and role.isidentifier() and not Path(path_text).exists():
        raise HostResultError(f"{path_text}: {role!r} is no role of the scenario (its roles: "
                              f"{', '.join(roles)}); ROLE=FILE names the role of a file's "
                              "bare column names")
    return None, Path(path_text)


def _read_rows(path):
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise HostResultError(f"{path}: cannot read it ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise HostResultError(f"{path}: not UTF-8 text (byte {exc.start}): a result CSV "
                              "is expected") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if len(lines) < 2:
        raise HostResultError(f"{path}: {'empty' if not lines else 'a header and no rows'}"
                              ": a result CSV with a header and rows is expected")
    delimiter = ","
    if lines[0].count(";") > lines[0].count(","):
        delimiter = ";"
    elif "\t" in lines[0] and "," not in lines[0]:
        delimiter = "\t"
    rows = list(csv.reader(lines, delimiter=delimiter, skipinitialspace=True))
    return rows[0], rows[1:]


def _number(cell):
    s = cell.strip().strip('"')
    low = s.lower()
    if low in ("true", "false"):
        return 1.0 if low == "true" else 0.0
    if s == "":
        return math.nan
    return float(s)


def _parses(cell):
    try:
        _number(cell)
        return True
    except ValueError:
        return False


def _table(path, header, rows, notes):
    """(float array rows x columns, the indices of the columns read, rows kept).

    Text columns (String variables) are not read. A row with more fields than the header (an
    unquoted text value with commas) is read up to its first text field only; a last row
    with fewer fields (a host stopped while writing) is dropped with a note."""
    width = len(header)
    if rows and len(rows[-1]) < width:
        notes.append(f"{path.name}: the last row has {len(rows[-1])} of {width} fields "
                     "(a host stopped while writing it?): dropped")
        rows = rows[:-1]
    text, first_text = set(), width
    for row in rows[:50]:
        bad = [j for j, cell in enumerate(row[:width]) if not _parses(cell)]
        if bad:
            first_text = min(first_text, bad[0])
            if len(row) == width:
                text.update(bad)
    wide = any(len(r) > width for r in rows)
    usable = [j for j in range(width) if j not in text and (not wide or j < first_text)]
    data = np.full((len(rows), width), np.nan)
    for i, row in enumerate(rows):
        if len(row) < width:
            raise HostResultError(f"{path}: row {i + 2} has {len(row)} fields where the "
                                  f"header has {width}")
        for j in usable:
            try:
                data[i, j] = _number(row[j])
            except ValueError:
                raise HostResultError(f"{path}: row {i + 2}, column {header[j].strip()!r}: "
                                      f"{row[j]!r} is not a number") from None
    return data, usable


def _variables_of(scenario, role, cache):
    """name -> (unit, causality, type) of the variables of a role's FMU (its
    modelDescription)."""
    if role not in cache:
        from .description import read_description
        try:
            md = read_description(scenario.fmus[role].path)
        except Exception as exc:        # noqa: BLE001 - any unreadable FMU: no names known
            cache[role] = None
            cache.setdefault("_errors", []).append(f"{role}: {exc}")
        else:
            units = {}
            for v in md.modelVariables:
                unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None)
                units[v.name] = (unit or "", v.causality, v.type)
            cache[role] = units
    return cache[role]


def _file_role(path, given, bare, scenario, cache):
    if given:
        return given, f"given as {given}={path.name}"
    roles = sorted(scenario.fmus, key=len, reverse=True)
    stem = path.stem
    for role in roles:
        if stem == role or stem.startswith(role + "_"):
            return role, "the file's name"
    if not bare:
        return None, ""
    fits = [r for r in scenario.fmus
            if (names := _variables_of(scenario, r, cache)) is not None
            and all(b in names for b in bare)]
    listed = ", ".join(bare[:3]) + (", ..." if len(bare) > 3 else "")
    if len(fits) == 1:
        return fits[0], f"the only role whose FMU has {listed}"
    # a host records a component's outputs: of the FMUs that declare every name, the one
    # whose outputs they all are (vx_mean is the plant's output, the controller's input)
    outputs = [r for r in fits if all(_variables_of(scenario, r, cache)[b][1] == "output"
                                      for b in bare)]
    if len(outputs) == 1:
        return outputs[0], f"the only role whose FMU has {listed} as outputs"
    roles_text = ", ".join(scenario.fmus)
    reason = (f"the FMUs of {', '.join(fits)} all declare them" if fits else
              "no FMU of the scenario declares all of them")
    raise HostResultError(f"{path}: columns {', '.join(bare[:4])} name no role ({reason}); "
                          f"give the file as ROLE={path} (roles: {roles_text})")


def _keep_last_per_time(time, data):
    """Rows with a repeated time keep only the last one: (time, data, dropped)."""
    if len(time) < 2:
        return time, data, 0
    last = np.ones(len(time), bool)
    last[:-1] = time[1:] != time[:-1]
    return time[last], data[last], int(len(time) - np.count_nonzero(last))


def read_host_results(files, scenario):
    """A :class:`~.master.RunResult` of the rows of one or more result CSVs of any host.

    Parameters
    ----------
    files : list of str or pathlib.Path
        Result files, each optionally ``ROLE=FILE`` (a file whose columns carry no role).
        Several files (libcosim writes one a component) are joined on their times.
    scenario : Scenario
        The scenario that was flown: its roles, FMUs, start time and disturbance.

    Returns
    -------
    result : RunResult
        Status ``completed``; columns ``role.variable`` with their units.
    notes : list of str
        What was done to read it (roles inferred, rows dropped, units converted, columns
        not read).

    Raises
    ------
    HostResultError
        A file that cannot be read, has no time column, whose columns match no role, or a
        unit that is not the FMU's.
    """
    from .master import RunResult
    notes, cache, tables = [], {}, []
    for item in files:
        tables.append(_read_file(item, scenario, cache, notes))
    return _join(tables, scenario, notes, RunResult), notes


def _read_file(item, scenario, cache, notes):
    """One result file as (path, time, columns, units, values), its notes into ``notes``."""
    given, path = _split_role(item, scenario.fmus)
    header, rows = _read_rows(path)
    parsed = [parse_column(h) for h in header]
    time_col = next((j for j, (p, _) in enumerate(parsed)
                     if len(p) >= 1 and p[-1].lower() in TIME_NAMES), None)
    if time_col is None:
        raise HostResultError(f"{path}: no time column (a column named "
                              f"{' or '.join(TIME_NAMES)}; header: "
                              f"{', '.join(header[:6])}{', ...' if len(header) > 6 else ''})")
    data, usable = _table(path, header, rows, notes)
    skipped = [header[j] for j in range(len(header)) if j not in usable]
    if skipped:
        notes.append(f"{path.name}: not read (text values): {', '.join(skipped)}")
    bare = [p[-1] for j, (p, _) in enumerate(parsed) if j != time_col and len(p) == 1
            and p[0].lower() not in _COUNTERS and j in usable]
    role, how = _file_role(path, given, bare, scenario, cache)
    if role and bare:
        notes.append(f"{path.name}: bare column names read as role {role!r} ({how})")
    columns, units, keep = [], [], []
    for j, (parts, unit) in enumerate(parsed):
        if j == time_col or not parts:
            continue
        read = _column(path, header[j], parts, unit, role, scenario, cache, notes,
                       [row[j] for row in rows if j < len(row)] if j not in usable else None)
        if read is not None:
            columns.append(read[0])
            units.append(read[1])
            keep.append((j, read[2]))
    t = data[:, time_col]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise HostResultError(f"{path}: the time column is not finite and non-decreasing")
    values = np.column_stack([data[:, j] * f for j, f in keep]) if keep else \
        np.zeros((len(t), 0))
    t, values, dropped = _keep_last_per_time(t, values)
    if dropped:
        notes.append(f"{path.name}: {dropped} rows at a repeated time dropped (a host "
                     "writing a row before and after each communication point or event): "
                     "the last row at each time kept")
    return path, t, columns, units, values


def _column(path, cell, parts, unit, role, scenario, cache, notes, text_cells):
    """(``role.variable``, unit, factor to SI) of one header cell, or None for a column that
    names no role of the scenario, a row counter or a String variable's text
    (``text_cells``: the column's cells when it holds text, else None)."""
    if len(parts) == 1:
        if parts[0].lower() in _COUNTERS or role is None:
            return None
        r, var = role, parts[0]
    else:
        r, var = parts[-2], parts[-1]
        if r not in scenario.fmus:
            return None
    declared = _variables_of(scenario, r, cache)
    known = declared[var] if declared and var in declared else None
    if text_cells is not None:
        text = next((c for c in text_cells if not _parses(c)), None)
        if known is not None and known[2] != "String" and text is not None:
            raise HostResultError(f"{path}: column {cell.strip()!r} ({r}.{var}, a "
                                  f"{known[2]} of its FMU): {text!r} is not a number")
        return None
    fmu_unit = known[0] if known is not None else None
    factor = 1.0
    if unit and fmu_unit is not None and unit != fmu_unit:
        if unit == "deg" and fmu_unit == "rad":
            factor = math.pi / 180.0
            notes.append(f"{path.name}: {cell.strip()} converted from deg to rad")
        else:
            raise HostResultError(f"{path}: column {cell.strip()!r} is in {unit!r}, the FMU "
                                  f"of {r!r} declares {var} in {fmu_unit!r}")
    return f"{r}.{var}", (fmu_unit if fmu_unit is not None else unit), factor


def _join(tables, scenario, notes, RunResult):
    time = tables[0][1]
    for _, t, *_ in tables[1:]:
        time = np.intersect1d(time, t)
    for path, t, *_ in tables:
        if len(t) != len(time):
            notes.append(f"{path.name}: {len(t) - len(time)} rows at times the other files "
                         "lack, not used")
    columns, units, blocks = [], [], []
    for path, t, cols, us, values in tables:
        rows = np.searchsorted(t, time)
        for c, u, j in zip(cols, us, range(len(cols))):
            if c in columns:
                continue                 # the first file naming a column gives it
            columns.append(c)
            units.append(u)
            blocks.append(values[rows, j])
    if not any(c.startswith("plant.") for c in columns):
        raise HostResultError("no column of the plant found in "
                              f"{', '.join(str(p) for p, *_ in tables)}: the tracking metrics "
                              "need plant.vx_mean, plant.vz_mean, plant.chi_mean (or plant.vx, "
                              "vz, chi and psi)")
    data = np.column_stack(blocks) if blocks else np.zeros((len(time), 0))
    result = RunResult(scenario=scenario, columns=columns, units=units, time=time, data=data,
                       status="completed", n_steps=max(len(time) - 1, 0))
    _add_reference(result, scenario, notes)
    return result


def _reference_profile(scenario):
    """(role, profile text) of the scenario's speed reference, or (None, None)."""
    for c in scenario.connections:
        if c.dst_var == "vx_ref" and c.src_var == "vx_ref":
            role = c.src_role
            spec = scenario.fmus.get(role)
            if spec is None:
                continue
            if "profile" in spec.start:
                return role, str(spec.start["profile"])
            from .description import read_description
            try:
                md = read_description(spec.path)
            except Exception:           # noqa: BLE001 - no description: no profile
                return role, None
            for v in md.modelVariables:
                if v.name == "profile":
                    return role, v.start
            return role, None
    return None, None


def _add_reference(result, scenario, notes):
    """Where the reference's output vx_ref is not recorded, it from the scenario's profile at
    each row's time (a controller's input vx_ref lags it by a step under a Jacobi master)."""
    if "reference.vx_ref" in result.columns:
        return
    lagging = "controller.vx_ref" in result.columns
    role, text = _reference_profile(scenario)
    if role != "reference" or text is None:
        if lagging:
            notes.append("vx_ref: the controller's input (controller.vx_ref), not the "
                         "reference's output: under a Jacobi master it lags one step")
        return
    from fwmav_fmu.reference import ProfileError, parse_profile   # the contract's format
    try:
        profile = parse_profile(text)
    except ProfileError as exc:
        raise HostResultError(f"the scenario's {role}.profile {text!r}: {exc}") from None
    result.columns.append(f"{role}.vx_ref")
    result.units.append("m/s")
    result.data = np.column_stack([result.data, np.interp(result.time, profile.times,
                                                          profile.values)])
    notes.append(f"vx_ref: the reference's output is not recorded; computed from the "
                 f"scenario's {role}.profile {text!r} at each row's time"
                 + (" (the recorded controller.vx_ref, an input, lags it by one step under "
                    "a Jacobi master: not used)" if lagging else ""))
