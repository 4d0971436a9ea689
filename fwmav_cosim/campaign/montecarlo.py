"""Monte Carlo campaigns: the ``[montecarlo]`` plan run on the cluster, then the summary
and the figures (docs/montecarlo.md).

A scenario's ``[montecarlo]`` table declares uncertain start values::

    [montecarlo]
    seed = 1                 # default 0; --seed overrides
    runs = 100               # default number of runs; --runs overrides
    plan = "random"          # or "lhs", "sobol"; --plan overrides
    [montecarlo.parameters]
    "plant.mass" = { dist = "normal", mean_rel = 1.0, std_rel = 0.05 }
    "wind.amplitude_x" = { dist = "uniform", low = 0.0, high = 0.5 }

Every run's values are drawn up front in the client (:mod:`.plans`), run by
:func:`.execute.run_campaign` (the cluster, the store, resume), and reduced by
:mod:`.summary` and :mod:`~fwmav_cosim.campaign.figures`.
"""

import json
import time as _time

from ..errors import ScenarioError
from .execute import CampaignResult, run_campaign, scratch_or_folder
from .figures import figure_note, plot_montecarlo
from .plans import PLANS, CampaignDesign, check_seed, parse_montecarlo, sample
from .store import campaign_folder, stored_campaign, write_table_files
from .summary import summarize

__all__ = ["MonteCarloResult", "run_montecarlo", "write_montecarlo", "runs_per_second",
           "montecarlo_design"]

MonteCarloResult = CampaignResult
"""A Monte Carlo campaign's result (:class:`.execute.CampaignResult`)."""


def montecarlo_design(scenario, mds, runs=None, seed=None, plan=None, stored=None):
    """The :class:`.execute.CampaignDesign` of a scenario's ``[montecarlo]`` table.

    ``runs``, ``seed``, ``plan`` (None: the table's, or on resume the ``stored``
    campaign's) override the table.
    """
    mc_plan = parse_montecarlo(scenario, mds)
    stored = stored or {}
    runs = runs if runs is not None else stored.get("runs", mc_plan.runs)
    if runs is None or isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ScenarioError(f"{scenario.label}: number of runs {runs!r}: give --runs N (>= 1) "
                            "or [montecarlo] runs")
    seed = check_seed(seed if seed is not None else stored.get("seed", mc_plan.seed))
    plan = plan if plan is not None else stored.get("plan", mc_plan.plan)
    if plan not in PLANS:
        raise ScenarioError(f"plan = {plan!r}: must be one of {', '.join(map(repr, PLANS))}")
    samples = sample(mc_plan, runs, seed, plan)
    return CampaignDesign(
        kind="montecarlo", table="montecarlo", names=mc_plan.names, samples=samples,
        seed=seed, outputs=mc_plan.outputs, identity=dict(plan=plan),
        metadata=dict(parameters=[p.describe() for p in mc_plan.parameters],
                      outputs=list(mc_plan.outputs)))


def run_montecarlo(scenario, runs=None, seed=None, workers=2, scheduler=None, client=None,
                   progress=None, prepared=None, out_dir=None, resume=False,
                   resume_command=None, batch_size=None, tls=None, flush_seconds=1.0,
                   connect_timeout=None, plan=None):
    """Run a Monte Carlo campaign, writing each batch of finished runs to disk.

    Parameters
    ----------
    scenario : Scenario
    runs : int, optional
        Number of runs; None means ``[montecarlo] runs`` (on resume: the stored campaign's).
    seed : int, optional
        None means ``[montecarlo] seed``, default 0 (on resume: the stored campaign's).
    workers : int, optional
        Worker processes of the LocalCluster started when neither ``scheduler`` nor
        ``client`` is given (one thread each).
    scheduler : str, optional
        Address of an existing dask scheduler, ``tcp://host:port`` or ``tls://host:port``.
    client : dask.distributed.Client, optional
        Use this client (and its cluster) as is.
    progress : bool or None, optional
        tqdm bar over the finished runs: True always, None if stderr is a TTY, False never.
    prepared : tuple, optional
        :func:`fwmav_cosim.master.prepare` of the scenario; None means call it.
    out_dir : str or pathlib.Path, optional
        Parent of the campaign's folder ``<name>_montecarlo``; None: a temporary folder,
        removed at the end.
    resume : bool, optional
        Continue the campaign in ``out_dir``: run only the runs not on disk yet.
    resume_command : str, optional
        The command line that resumes, for the messages.
    batch_size : int, optional
        Runs per dask task; None means :func:`.execute.default_batch_size`.
    tls : dict, optional
        ``tls_ca_file``, ``tls_cert``, ``tls_key`` for a ``tls://`` scheduler.
    flush_seconds : float, optional
        Finished runs wait at most about this long in memory before they are written.
    connect_timeout : float, optional
        Seconds to reach ``scheduler``; None: dask's default.
    plan : str, optional
        Sampling plan (:data:`.plans.PLANS`); None means ``[montecarlo] plan``, default
        ``random`` (on resume: the stored campaign's).

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    ScenarioError
        On a bad ``[montecarlo]`` table, or no number of runs.
    OrchestratorError
        A bad cluster option, an unreachable scheduler, or a campaign folder that does not
        fit (``resume`` without a campaign, or another campaign).
    CampaignInterrupted
        On Ctrl-C (KeyboardInterrupt): the finished runs are on disk.
    """
    import shutil

    from ..master import prepare
    t_start = _time.perf_counter()
    mds = (prepared or prepare(scenario))[0]
    stored = stored_campaign(campaign_folder(out_dir, scenario.name, "montecarlo")) \
        if resume and out_dir is not None else None
    design = montecarlo_design(scenario, mds, runs, seed, plan, stored)
    target, scratch = scratch_or_folder(out_dir, scenario.name, "montecarlo")
    try:
        result = run_campaign(scenario, design, mds, target, workers=workers,
                              scheduler=scheduler, client=client, progress=progress,
                              resume=resume, resume_command=resume_command,
                              batch_size=batch_size, tls=tls, flush_seconds=flush_seconds,
                              connect_timeout=connect_timeout, t_start=t_start)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    if scratch is not None:
        result.target = None
    return result


def write_montecarlo(mc, out_dir, plots=True, notes=()):
    """Write ``<out_dir>/<name>_montecarlo/``: ``runs.parquet`` (units in the schema's
    metadata) and ``runs.csv`` (one row per run: index, sampled parameters, status, message,
    end time, failed FMU role, metrics, wall time), ``summary.json`` and, if ``plots``,
    ``histograms.png`` and ``scatter.png`` (``notes``: FMUs on stand-in data, printed on
    the figures).

    Returns
    -------
    pathlib.Path
        The campaign's directory.
    """
    target = campaign_folder(out_dir, mc.scenario.name, "montecarlo")
    target.mkdir(parents=True, exist_ok=True)
    write_table_files(mc.rows, target, mc.schema)
    with open(target / "summary.json", "w") as fh:
        json.dump(summarize(mc), fh, indent=2, allow_nan=False, default=str)
        fh.write("\n")
    if plots and mc.rows:
        plot_montecarlo(mc, target, figure_note(list(notes)))
    return target


def runs_per_second(scenario, runs, workers=2, scheduler=None, batch_size=None):
    """Throughput of Monte Carlo runs.

    Parameters
    ----------
    scenario : Scenario, str or pathlib.Path
        A scenario, or a file / shipped name for :func:`fwmav_cosim.scenario.load_scenario`.
    runs : int
        Runs to time (the scenario's ``[montecarlo]`` parameters are sampled, or the
        nominal scenario if it has none).
    workers : int
        Worker processes of a new LocalCluster (when ``scheduler`` is None).
    scheduler : str, optional
        An existing cluster's address instead.
    batch_size : int, optional
        Runs per task (:func:`.execute.default_batch_size` if None).

    Returns
    -------
    float
        ``runs`` / seconds from the first submission to the last result. Not counted: the
        cluster's start-up and a warm-up campaign of two runs per worker thread (each
        worker's first FMU load: imports and the numba cache); counted: the campaign's own
        set-up on each worker (FMU bytes written, scenario prepared, FMUs instantiated).
    """
    from ..master import prepare
    from ..scenario import load_scenario
    from .cluster import cluster_threads, open_client
    if not hasattr(scenario, "fmus"):
        scenario = load_scenario(scenario)
    prepared = prepare(scenario)
    client, cluster = open_client(workers, scheduler)
    try:
        if cluster is not None:
            client.wait_for_workers(workers)
        threads = cluster_threads(client)[1]
        run_montecarlo(scenario, runs=2 * threads, client=client, progress=False,
                       prepared=prepared, batch_size=1)
        mc = run_montecarlo(scenario, runs=runs, client=client, progress=False,
                            prepared=prepared, batch_size=batch_size)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return runs / mc.wall_time
