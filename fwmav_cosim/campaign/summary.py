"""What a campaign's runs say, as numbers: counts by status, throughput over the sessions,
statistics of every metric over the completed runs (``summary.json``), and the units of
the table's columns for labels."""

import math

import numpy as np

from .runs import METRIC_UNITS, metric_columns

__all__ = ["summarize", "statistics", "campaign_metrics", "column_unit", "column_label"]


def statistics(values):
    """n, mean, std (ddof 1), min, p5, p25, p50, p75, p95, max of the finite ``values``."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if not len(v):
        return dict(n=0, mean=None, std=None, min=None, p5=None, p25=None, p50=None,
                    p75=None, p95=None, max=None)
    p = np.percentile(v, [5, 25, 50, 75, 95])
    return dict(n=int(len(v)), mean=float(v.mean()),
                std=float(v.std(ddof=1)) if len(v) > 1 else 0.0, min=float(v.min()),
                p5=float(p[0]), p25=float(p[1]), p50=float(p[2]), p75=float(p[3]),
                p95=float(p[4]), max=float(v.max()))


def campaign_metrics(result):
    """The metric columns of a campaign's table, in order (tracking metrics, disturbance
    figures when the scenario has a gust, the recorded outputs)."""
    return metric_columns(list(result.schema.names))


def column_unit(result, name):
    """The unit of column ``name`` of the campaign's table (schema field metadata), else the
    metric's known unit, else ""."""
    unit = METRIC_UNITS.get(name, "")
    schema = getattr(result, "schema", None)
    if schema is not None and name in schema.names:
        meta = schema.field(name).metadata or {}
        unit = meta.get(b"unit", unit.encode()).decode() or unit
    return unit


def column_label(result, name):
    """``name [unit]`` with the unit of the campaign's table."""
    unit = column_unit(result, name)
    return f"{name} [{unit}]" if unit else name


def _throughput(result):
    sessions = result.sessions or [dict(runs=len(result.rows), wall_time_s=result.wall_time,
                                        workers=result.workers)]
    timed = [s for s in sessions if s.get("wall_time_s") is not None]   # not: a killed one
    wall = sum(s["wall_time_s"] for s in timed)
    ran = sum(s["runs"] for s in timed)
    return len(sessions), wall, (ran / wall) if wall else None


def summarize(result):
    """The ``summary.json`` content of a campaign, as a dict: counts by status, success
    rate (share of ``completed`` runs), wall time and runs/s (over every session of the
    campaign: runs run / seconds), the sessions, and the statistics (n, mean, std, min, p5,
    p25, p50, p75, p95, max) of each metric over the completed runs."""
    n = len(result.rows)
    counts = {}
    for s in result.statuses:
        counts[s] = counts.get(s, 0) + 1
    completed = [r for r in result.rows if r["status"] == "completed"]
    sc = result.scenario
    sessions, wall, rate = _throughput(result)
    design = result.design
    return dict(
        scenario=sc.name, source=str(sc.source) if sc.source else None, runs=n,
        seed=result.seed, **(design.identity if design is not None else {}),
        workers=result.workers, parameters=result.names,
        status_counts=counts, success_rate=(len(completed) / n) if n else None,
        wall_time_s=wall, runs_per_second=rate,
        sessions=sessions, time_to_first_run_s=result.time_to_first_run,
        task_failures=result.task_failures, duplicates_dropped=result.duplicates,
        stop_time=sc.stop_time, stepping=sc.stepping, step=sc.step,
        fmus={r: str(spec.path) for r, spec in sc.fmus.items()},
        command_line={k: v for k, v in sc.command_line.items() if k in ("fmu", "set")},
        statistics_over="completed runs",
        statistics={k: statistics([r.get(k) for r in completed])
                    for k in campaign_metrics(result)},
        failures=[dict(index=r["index"], status=r["status"], message=r["message"])
                  for r in result.rows if r["status"] not in ("completed",)][:50],
    )
