"""One run of a campaign: the scenario with a sample's start values, flown, reduced to a row.

A row holds ``index``, the sampled values by name, ``status`` (``completed``, ``diverged``,
``failed``: an FMU error, ``error``: anything else raised, ``lost``: with its worker),
``message`` (FMUs named by file name, never by a worker's copy), ``end_time``,
``failed_fmu``, the tracking metrics (:data:`METRIC_KEYS`), the disturbance figures
(:data:`DISTURBANCE_KEYS`) when the scenario has a gust, the end values of the campaign's
``outputs``, and ``wall_time_s``. The same code runs in a dask worker and in-process.
"""

import dataclasses
import time as _time
from pathlib import Path

from .parameters import out_of_range

__all__ = ["METRIC_KEYS", "DISTURBANCE_KEYS", "METRIC_UNITS", "run_one", "scenario_for_run",
           "table_columns", "column_units", "lost_row", "metric_columns"]

METRIC_KEYS = ("max_abs_vx_error", "rms_vx_error", "max_abs_vz", "rms_vz",
               "max_abs_chi_error_deg", "rms_chi_error_deg")
"""Tracking metrics recorded per run (:func:`fwmav_cosim.metrics.tracking_metrics`)."""

DISTURBANCE_KEYS = ("peak_vx_error", "peak_vz", "peak_chi_error_deg",
                    "recovery_time_after_start", "recovery_time_after_end")
"""Disturbance figures recorded per run when the scenario has a gust
(:func:`fwmav_cosim.metrics.disturbance_metrics`)."""

METRIC_UNITS = {
    "max_abs_vx_error": "m/s", "rms_vx_error": "m/s", "max_abs_vz": "m/s", "rms_vz": "m/s",
    "max_abs_chi_error_deg": "deg", "rms_chi_error_deg": "deg",
    "peak_vx_error": "m/s", "peak_vz": "m/s", "peak_chi_error_deg": "deg",
    "recovery_time_after_start": "s", "recovery_time_after_end": "s",
}
"""Units of the metric columns (:data:`METRIC_KEYS`, :data:`DISTURBANCE_KEYS`)."""

_MESSAGE_CHARS = 400


def scenario_for_run(scenario, names, values):
    """The scenario with the sampled start values (they replace any ``start`` or
    ``perturb`` entry of the same variable), without its campaign tables."""
    fmus = dict(scenario.fmus)
    for name, value in zip(names, values):
        role, var = name.split(".")
        spec = fmus[role]
        start = dict(spec.start)
        start[var] = float(value)
        perturb = {k: v for k, v in spec.perturb.items() if k != var}
        fmus[role] = dataclasses.replace(spec, start=start, perturb=perturb)
    return dataclasses.replace(scenario, fmus=fmus, montecarlo=None, sensitivity=None)


def _short(text):
    text = " | ".join(line.strip() for line in str(text).splitlines() if line.strip())
    return text if len(text) <= _MESSAGE_CHARS else text[:_MESSAGE_CHARS - 3] + "..."


def _portable_message(text, scenario):
    """``text`` with each FMU's path (a worker's copy) replaced by its file name and each
    extraction folder by ``<file name>``: the same message on every worker."""
    from ..fmu import extraction_folders
    for path, folder in extraction_folders():
        text = text.replace(str(folder), f"<{Path(path).name}>")
    for spec in scenario.fmus.values():
        text = text.replace(str(spec.path), spec.path.name)
    return text


def _metric_values(result, gust, outputs):
    """The row's metrics of a flown run, and a warning of the tracking metrics (or "")."""
    from ..metrics import disturbance_metrics, tracking_metrics
    m = tracking_metrics(result)
    values = {k: m.get(k) for k in METRIC_KEYS}
    if gust:
        d = disturbance_metrics(result)
        values.update({k: d.get(k) for k in DISTURBANCE_KEYS})
    for name in outputs:
        column = result.column(name)
        values[name] = float(column[-1]) if column is not None and len(column) else None
    return values, m.get("warning") or ""


def run_one(index, scenario, names, values, prepared=None, instances=None, outputs=(),
            table="montecarlo"):
    """One run of a campaign (executed in a dask worker; also callable directly).

    Parameters
    ----------
    index : int
    scenario : Scenario
    names : list of str
        Sampled parameters, ``role.variable``.
    values : sequence of float
        Their values for this run.
    prepared : tuple, optional
        :func:`fwmav_cosim.master.prepare` of ``scenario`` (valid for every run: the
        samples change start values only); None means call it.
    instances : dict, optional
        FMU instances kept between runs (:func:`fwmav_cosim.master.run_scenario`); None:
        fresh instances.
    outputs : sequence of str
        FMU outputs whose end value is recorded as a metric.
    table : str
        The campaign's table (``montecarlo``, ``sensitivity``), for the messages.

    Returns
    -------
    dict
        The row (see the module's docstring).
    """
    from ..master import prepare, run_scenario
    from ..metrics import has_disturbance
    row = {"index": int(index), **{n: float(v) for n, v in zip(names, values)}}
    wall0 = _time.perf_counter()
    gust = has_disturbance(scenario)
    metrics = dict.fromkeys(METRIC_KEYS + (DISTURBANCE_KEYS if gust else ()) + tuple(outputs))
    try:
        prepared = prepared if prepared is not None else prepare(scenario)
        refused = out_of_range(scenario, names, values, prepared[0], table)
        if refused is not None:
            row.update(status="failed", message=_short(refused[1]),
                       end_time=scenario.start_time, failed_fmu=refused[0])
        else:
            result = run_scenario(scenario_for_run(scenario, names, values), progress=False,
                                  prepared=prepared, instances=instances)
            row.update(status=result.status,
                       message=_short(_portable_message(result.message, scenario)),
                       end_time=result.end_time,
                       failed_fmu=result.error.role if result.error is not None else "")
            found, warning = _metric_values(result, gust, outputs)
            metrics.update(found)
            if warning and not row["message"]:
                row["message"] = _short(f"warning: {warning}")
    except Exception as exc:                # never lose a run: record why it did not run
        row.update(status="error",
                   message=_short(_portable_message(f"{type(exc).__name__}: {exc}", scenario)),
                   end_time=None, failed_fmu="")
    row.update(metrics)
    row["wall_time_s"] = _time.perf_counter() - wall0
    return row


def table_columns(names, gust, outputs=()):
    """The columns of a campaign's runs table, in order."""
    return (["index"] + list(names) + ["status", "message", "end_time", "failed_fmu"]
            + list(METRIC_KEYS) + (list(DISTURBANCE_KEYS) if gust else []) + list(outputs)
            + ["wall_time_s"])


def metric_columns(columns):
    """The metric columns among a runs table's ``columns``, in order."""
    fixed = {"index", "status", "message", "end_time", "failed_fmu", "wall_time_s"}
    start = columns.index("failed_fmu") + 1
    return [c for c in columns[start:] if c not in fixed]


def column_units(names, outputs, model_descriptions):
    """Unit by column: the metrics', and the sampled parameters' and outputs' from their
    FMU's modelDescription."""
    from ..fmu import variable_unit
    units = {"end_time": "s", "wall_time_s": "s", **METRIC_UNITS}
    for name in list(names) + list(outputs):
        role, var = name.split(".")
        units[name] = variable_unit({v.name: v for v in model_descriptions[role].modelVariables},
                                    role, var)
    return units


def lost_row(index, names, values, exc):
    """The row of a run lost with its worker (after dask's retries)."""
    return {"index": int(index), **{n: float(v) for n, v in zip(names, values)},
            "status": "lost", "message": _short(f"{type(exc).__name__}: {exc}"),
            "end_time": None, "failed_fmu": "", "wall_time_s": None}
