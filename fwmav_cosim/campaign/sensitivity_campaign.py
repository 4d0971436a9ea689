"""A sensitivity campaign: the ``[sensitivity]`` design run on the cluster as Monte Carlo
runs are (:func:`.execute.run_campaign`), then analysed (:func:`.sensitivity.analyze`) and
written with its figures (docs/sensitivity.md)."""

import json
import time as _time

from .execute import run_campaign, scratch_or_folder
from .figures import figure_note, plot_sensitivity
from .sensitivity import analyze, parse_sensitivity, sensitivity_design
from .store import campaign_folder, stored_campaign, write_table_files
from .summary import summarize

__all__ = ["run_sensitivity", "write_sensitivity"]


def run_sensitivity(scenario, method=None, samples=None, seed=None, workers=2, scheduler=None,
                    client=None, progress=None, prepared=None, out_dir=None, resume=False,
                    resume_command=None, batch_size=None, tls=None, flush_seconds=1.0,
                    connect_timeout=None):
    """Run a sensitivity campaign's design on the cluster, each finished batch on disk.

    ``method``, ``samples``, ``seed`` override the ``[sensitivity]`` table (on resume they
    default to the stored campaign's); the other parameters are those of
    :func:`.montecarlo.run_montecarlo`. Returns ``(plan, result)``: the
    :class:`.sensitivity.SensitivityPlan` and the :class:`.execute.CampaignResult`.
    """
    import shutil

    from ..master import prepare
    t_start = _time.perf_counter()
    mds = (prepared or prepare(scenario))[0]
    stored = (stored_campaign(campaign_folder(out_dir, scenario.name, "sensitivity")) or {}) \
        if resume and out_dir is not None else {}
    plan = parse_sensitivity(scenario, mds, method or stored.get("method"),
                             samples if samples is not None else stored.get("samples"),
                             seed if seed is not None else stored.get("seed"))
    target, scratch = scratch_or_folder(out_dir, scenario.name, "sensitivity")
    try:
        result = run_campaign(scenario, sensitivity_design(plan), mds, target, workers=workers,
                              scheduler=scheduler, client=client, progress=progress,
                              resume=resume, resume_command=resume_command,
                              batch_size=batch_size, tls=tls, flush_seconds=flush_seconds,
                              connect_timeout=connect_timeout, t_start=t_start)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    if scratch is not None:
        result.target = None
    return plan, result


def write_sensitivity(plan, result, out_dir, plots=True, notes=()):
    """Write ``<out_dir>/<name>_sensitivity/``: ``runs.parquet`` and ``runs.csv`` (the runs),
    ``summary.json`` (as Monte Carlo's), ``sensitivity.json`` (:func:`.sensitivity.analyze`,
    with the stand-in ``notes``) and, if ``plots``, one figure per metric with indices.

    Returns
    -------
    (pathlib.Path, dict)
        The campaign's directory and the analysis.
    """
    target = campaign_folder(out_dir, result.scenario.name, "sensitivity")
    target.mkdir(parents=True, exist_ok=True)
    write_table_files(result.rows, target, result.schema)
    analysis = analyze(plan, result)
    analysis["data_notes"] = list(notes)
    for name, content in (("summary.json", summarize(result)), ("sensitivity.json", analysis)):
        with open(target / name, "w") as fh:
            json.dump(content, fh, indent=2, allow_nan=False, default=str)
            fh.write("\n")
    if plots:
        for old in list(target.glob("sobol_*.png")) + list(target.glob("morris_*.png")):
            old.unlink()
        plot_sensitivity(result, analysis, target, figure_note(list(notes)))
    return target, analysis
