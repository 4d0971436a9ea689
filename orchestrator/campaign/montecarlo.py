"""Monte Carlo campaigns of a scenario on dask.distributed.

A scenario's ``[montecarlo]`` table declares uncertain start values (docs/montecarlo.md)::

    [montecarlo]
    seed = 1                 # default 0; --seed overrides
    runs = 100               # default number of runs; --runs overrides
    [montecarlo.parameters]
    "plant.mass" = { dist = "normal", mean_rel = 1.0, std_rel = 0.05 }
    "plant.Iyy" = { dist = "uniform", low_rel = 0.8, high_rel = 1.2 }
    "plant.x_hinge" = { dist = "normal", mean = 5e-3, std = 5e-4 }
    "plant.u_start" = { dist = "normal", perturb_std = 0.02 }
    "wind.amplitude_x" = { dist = "uniform", low = 0.0, high = 0.5 }

Every parameter is sampled up front in the client from ``numpy.random.Generator(PCG64(seed))``,
one row per run index (row i is drawn before row i + 1, so the first k rows do not depend
on the number of runs, and nothing depends on the number of workers or the completion
order). Each run is the scenario with those start values, run by
:func:`orchestrator.master.run_scenario` inside a dask task of a batch of runs
(:mod:`orchestrator.montecarlo_cluster`: the FMUs' bytes travel to the workers, each worker
keeps its FMU instances and resets them between runs). A run that fails, diverges or is
lost with its worker is recorded with its status and message. Finished runs are written to
``<out>/<name>_montecarlo/parts/`` as they come (:mod:`orchestrator.montecarlo_store`), so
an interrupted campaign resumes where it stopped; at the end ``runs.parquet``,
``runs.csv``, ``summary.json``, ``histograms.png`` and ``scatter.png``.
"""

import dataclasses
import json
import math
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import OrchestratorError, ScenarioError
from .montecarlo_store import METRIC_UNITS
from .scenario import Checker, effective_start, require_in_range

__all__ = ["DISTRIBUTIONS", "MonteCarloParameter", "MonteCarloPlan", "MonteCarloResult",
           "CampaignInterrupted", "parse_montecarlo", "sample", "scenario_for_run", "run_one",
           "run_montecarlo", "write_montecarlo", "summarize", "runs_per_second",
           "default_batch_size", "METRIC_KEYS", "DISTURBANCE_KEYS"]

# dist -> form -> (required keys, optional keys with defaults)
DISTRIBUTIONS = {
    "normal": {
        "absolute": (("mean", "std"), {}),
        "relative": (("mean_rel", "std_rel"), {}),
        "perturb": (("perturb_std",), {"perturb_mean": 0.0}),
    },
    "uniform": {
        "absolute": (("low", "high"), {}),
        "relative": (("low_rel", "high_rel"), {}),
        "perturb": (("perturb_low", "perturb_high"), {}),
    },
}
"""The distributions and their three forms: absolute values, relative to the nominal value
(``*_rel``, factors), or offsets added to it (``perturb_*``)."""

_TOP_KEYS = {"seed", "runs", "parameters"}

METRIC_KEYS = ("max_abs_vx_error", "rms_vx_error", "max_abs_vz", "rms_vz",
               "max_abs_chi_error_deg", "rms_chi_error_deg")
"""Tracking metrics recorded per run (:func:`orchestrator.metrics.tracking_metrics`)."""

DISTURBANCE_KEYS = ("peak_vx_error", "peak_vz", "peak_chi_error_deg",
                    "recovery_time_after_start", "recovery_time_after_end")
"""Disturbance figures recorded per run when the scenario has a gust
(:func:`orchestrator.metrics.disturbance_metrics`)."""

_MESSAGE_CHARS = 400


@dataclass(frozen=True)
class MonteCarloParameter:
    """One sampled start value.

    Parameters
    ----------
    name : str
        ``role.variable``.
    dist : str
        ``normal`` or ``uniform``.
    form : str
        ``absolute``, ``relative`` or ``perturb``.
    args : dict of str to float
        The distribution's numbers, as written (e.g. ``mean_rel``, ``std_rel``).
    nominal : float
        The value the scenario gives the variable without Monte Carlo (its start value,
        or the modelDescription's declared start plus any perturbation).
    """

    name: str
    dist: str
    form: str
    args: dict
    nominal: float

    @property
    def role(self):
        return self.name.split(".")[0]

    @property
    def variable(self):
        return self.name.split(".")[1]

    def value(self, z, u):
        """The sample from a standard normal ``z`` and a standard uniform ``u``."""
        a, n = self.args, self.nominal
        if self.dist == "normal":
            if self.form == "absolute":
                return a["mean"] + a["std"] * z
            if self.form == "relative":
                return n * (a["mean_rel"] + a["std_rel"] * z)
            return n + a["perturb_mean"] + a["perturb_std"] * z
        if self.form == "absolute":
            return a["low"] + (a["high"] - a["low"]) * u
        if self.form == "relative":
            return n * (a["low_rel"] + (a["high_rel"] - a["low_rel"]) * u)
        return n + a["perturb_low"] + (a["perturb_high"] - a["perturb_low"]) * u


@dataclass(frozen=True)
class MonteCarloPlan:
    """A validated ``[montecarlo]`` table: ``seed``, ``runs`` (None: not given) and the
    parameters in file order."""

    seed: int
    runs: int | None
    parameters: tuple

    @property
    def names(self):
        return [p.name for p in self.parameters]


def parse_montecarlo(scenario, model_descriptions):
    """Validate a scenario's ``[montecarlo]`` table against its FMUs.

    Parameters
    ----------
    scenario : Scenario
    model_descriptions : dict of str to ModelDescription
        By role (:func:`orchestrator.master.prepare`).

    Returns
    -------
    MonteCarloPlan
        With no parameters if the scenario has no ``[montecarlo]`` table.

    Raises
    ------
    ScenarioError
        Naming the field and what is allowed (the scenario's :class:`scenario.Checker`):
        unknown keys, unknown distributions or variables, a form mixed with another,
        std < 0, high < low, a relative form on a variable whose nominal value is 0, a
        variable that is not a Real parameter or input.
    """
    check = Checker(scenario.label)
    doc = scenario.montecarlo or {}
    check.unknown_keys(doc, _TOP_KEYS, "montecarlo")
    seed = check.integer(doc, "seed", "montecarlo", default=0, minimum=0)
    runs = check.integer(doc, "runs", "montecarlo", minimum=1)
    params = check.table(doc, "parameters", "montecarlo", default={},
                         usage='"role.variable" = { dist = ..., ... }')
    parameters = tuple(_parameter(check, scenario, model_descriptions, name, spec)
                       for name, spec in params.items())
    return MonteCarloPlan(seed, runs, parameters)


def _parameter(check, scenario, model_descriptions, name, spec):
    """One ``montecarlo.parameters."role.variable" = { dist = ..., ... }`` entry."""
    where = f'montecarlo.parameters."{name}"'
    role, var = check.reference(name, where)
    check.role(role, scenario.fmus, where, name)
    md = model_descriptions[role]
    variable = _sampled_variable(check, where, name, md, scenario.fmus[role].path.name, var)
    if not isinstance(spec, dict):
        check.fail(f"{where} = {spec!r}: must be an inline table {{ dist = 'normal' | "
                   "'uniform', ... }")
    dist = check.choice(spec, "dist", tuple(DISTRIBUTIONS), where=where)
    form = _form(check, where, dist, spec)
    required, optional = DISTRIBUTIONS[dist][form]
    args = {k: check.number(spec, k, where, required=True,
                            minimum=0 if k in _SPREADS else None) for k in required}
    args.update({k: check.number(spec, k, where, default=d, minimum=0 if k in _SPREADS else None)
                 for k, d in optional.items()})
    for low, high in (("low", "high"), ("low_rel", "high_rel"), ("perturb_low", "perturb_high")):
        if low in args and args[high] < args[low]:
            check.fail(f"{where}.{high} = {args[high]!r}: must be >= {low} = {args[low]!r}")
    nominal = _nominal(check, where, name, effective_start(scenario.fmus[role], md)
                       .get(var, variable.start), dist, form)
    return MonteCarloParameter(name, dist, form, args, nominal)


_SPREADS = ("std", "std_rel", "perturb_std")     # >= 0


def _sampled_variable(check, where, name, md, file_name, var):
    """The model variable a parameter samples: a Real parameter or input of its FMU."""
    variables = {v.name: v for v in md.modelVariables}
    if var not in variables:
        check.fail(f"{where}: unknown variable '{name}' in {file_name}"
                   f"{Checker.hint(var, variables)}")
    v = variables[var]
    if v.type != "Real" or v.causality not in ("parameter", "input"):
        check.fail(f"{where}: '{name}' is a {v.type} {v.causality}; only Real parameters and "
                   "inputs can be sampled")
    return v


def _form(check, where, dist, spec):
    """Which form of ``dist`` (absolute, relative, perturb) the keys of ``spec`` give."""
    forms = DISTRIBUTIONS[dist]
    keys = set(spec) - {"dist"}
    matching = [f for f, (req, opt) in forms.items() if keys & (set(req) | set(opt))]
    if len(matching) != 1:
        allowed = "; ".join(f"{f}: {', '.join(req + tuple(opt))}" for f, (req, opt) in
                            forms.items())
        check.fail(f"{where}: give the keys of exactly one form of a {dist} distribution "
                   f"(got {', '.join(sorted(keys)) or 'none'}); forms: {allowed}")
    form = matching[0]
    required, optional = forms[form]
    unknown = keys - set(required) - set(optional)
    if unknown:
        check.fail(f"{where}: unknown key(s) {', '.join(sorted(unknown))} for a {dist} "
                   f"distribution ({form} form: {', '.join(required + tuple(optional))})")
    missing = [k for k in required if k not in spec]
    if missing:
        check.fail(f"{where}: missing key(s) {', '.join(missing)} ({dist}, {form} form: "
                   f"{', '.join(required + tuple(optional))})")
    return form


def _nominal(check, where, name, value, dist, form):
    """The nominal value a relative or perturb form scales or offsets."""
    absolute = ", ".join(DISTRIBUTIONS[dist]["absolute"][0])
    try:
        nominal = float(value)
    except (TypeError, ValueError):
        nominal = math.nan
    if not math.isfinite(nominal) and form != "absolute":
        check.fail(f"{where}: '{name}' has no finite nominal value (no start value in the "
                   f"scenario nor a declared start); use the absolute form ({absolute})")
    if form == "relative" and nominal == 0.0:
        check.fail(f"{where}: '{name}' has the nominal value 0, so a relative distribution "
                   f"gives only 0; use the absolute ({absolute}) or perturb "
                   f"({', '.join(DISTRIBUTIONS[dist]['perturb'][0])}) form")
    return nominal


def sample(plan, runs, seed=None):
    """All sampled values, one row per run index.

    Parameters
    ----------
    plan : MonteCarloPlan
    runs : int
    seed : int, optional
        None means ``plan.seed``.

    Returns
    -------
    numpy.ndarray
        Shape (runs, len(plan.parameters)). Row i comes from the i-th draw of
        ``len(parameters)`` standard normals and then as many standard uniforms from
        ``Generator(PCG64(seed))``: the first k rows are the same for any ``runs >= k``.
    """
    rng = np.random.Generator(np.random.PCG64(plan.seed if seed is None else seed))
    n = len(plan.parameters)
    out = np.empty((runs, n))
    for i in range(runs):
        z = rng.standard_normal(n)
        u = rng.random(n)
        for j, p in enumerate(plan.parameters):
            out[i, j] = p.value(z[j], u[j])
    return out


def out_of_range(scenario, names, values, model_descriptions):
    """``(role, message)`` for the first sampled value outside its variable's
    modelDescription min and max (the scenario's own check, :func:`scenario.require_in_range`),
    else None: such a run is recorded as failed without being flown."""
    check = Checker(scenario.label)
    for name, value in zip(names, values):
        role, var = name.split(".")
        variable = {v.name: v for v in model_descriptions[role].modelVariables}[var]
        try:
            require_in_range(check, f'montecarlo.parameters."{name}": the sample', name,
                             float(value), variable)
        except ScenarioError as exc:
            return role, f"{exc} (not flown)"
    return None


def scenario_for_run(scenario, names, values):
    """The scenario with the sampled start values (they replace any ``start`` or
    ``perturb`` entry of the same variable)."""
    fmus = dict(scenario.fmus)
    for name, value in zip(names, values):
        role, var = name.split(".")
        spec = fmus[role]
        start = dict(spec.start)
        start[var] = float(value)
        perturb = {k: v for k, v in spec.perturb.items() if k != var}
        fmus[role] = dataclasses.replace(spec, start=start, perturb=perturb)
    return dataclasses.replace(scenario, fmus=fmus, montecarlo=None)


def _short(text):
    text = " | ".join(line.strip() for line in str(text).splitlines() if line.strip())
    return text if len(text) <= _MESSAGE_CHARS else text[:_MESSAGE_CHARS - 3] + "..."


def _portable_message(text, scenario):
    """``text`` with each FMU's path (a worker's copy) replaced by its file name and each
    extraction folder by ``<file name>``: the same message on every worker."""
    from .fmu import extraction_folders
    for path, folder in extraction_folders():
        text = text.replace(str(folder), f"<{Path(path).name}>")
    for spec in scenario.fmus.values():
        text = text.replace(str(spec.path), spec.path.name)
    return text


def run_one(index, scenario, names, values, prepared=None, instances=None):
    """One Monte Carlo run (executed in a dask worker; also callable directly).

    Parameters
    ----------
    index : int
    scenario : Scenario
    names : list of str
        Sampled parameters, ``role.variable``.
    values : sequence of float
        Their values for this run.
    prepared : tuple, optional
        :func:`orchestrator.master.prepare` of ``scenario`` (valid for every run: the
        samples change start values only); None means call it.
    instances : dict, optional
        FMU instances kept between runs (:func:`orchestrator.master.run_scenario`); None:
        fresh instances.

    Returns
    -------
    dict
        ``index``, the sampled values by name, ``status`` (``completed``, ``diverged``,
        ``failed``: an FMU error, or ``error``: anything else raised), ``message`` (FMUs
        named by file name, not by a worker's copy), ``end_time``, ``failed_fmu``, the
        tracking metrics (:data:`METRIC_KEYS`), the disturbance figures
        (:data:`DISTURBANCE_KEYS`) when the scenario has a gust, and ``wall_time_s``.
    """
    from .metrics import disturbance_metrics, has_disturbance
    from .master import run_scenario
    from .metrics import tracking_metrics
    row = {"index": int(index)}
    row.update({n: float(v) for n, v in zip(names, values)})
    wall0 = _time.perf_counter()
    gust = has_disturbance(scenario)
    metrics = dict.fromkeys(METRIC_KEYS + (DISTURBANCE_KEYS if gust else ()))
    try:
        if prepared is None:
            from .master import prepare
            prepared = prepare(scenario)
        refused = out_of_range(scenario, names, values, prepared[0])
        if refused is not None:
            row.update(status="failed", message=_short(refused[1]), end_time=scenario.start_time,
                       failed_fmu=refused[0])
            row.update(metrics)
            row["wall_time_s"] = _time.perf_counter() - wall0
            return row
        sc = scenario_for_run(scenario, names, values)
        result = run_scenario(sc, progress=False, prepared=prepared, instances=instances)
        row.update(status=result.status,
                   message=_short(_portable_message(result.message, scenario)),
                   end_time=result.end_time,
                   failed_fmu=result.error.role if result.error is not None else "")
        m = tracking_metrics(result)
        metrics.update({k: m.get(k) for k in METRIC_KEYS})
        if m.get("warning") and not row["message"]:
            row["message"] = _short(f"warning: {m['warning']}")
        if gust:
            d = disturbance_metrics(result)
            metrics.update({k: d.get(k) for k in DISTURBANCE_KEYS})
    except Exception as exc:                # never lose a run: record why it did not run
        row.update(status="error",
                   message=_short(_portable_message(f"{type(exc).__name__}: {exc}", scenario)),
                   end_time=None, failed_fmu="")
    row.update(metrics)
    row["wall_time_s"] = _time.perf_counter() - wall0
    return row


class CampaignInterrupted(OrchestratorError):
    """The campaign was stopped (Ctrl-C); what finished is on disk.

    Attributes: ``target`` (the campaign's folder), ``done`` and ``runs`` (runs finished of
    the campaign's total)."""

    def __init__(self, target, done, runs):
        self.target, self.done, self.runs = target, done, runs
        super().__init__(f"interrupted: {done} of {runs} runs are on disk in {target}")


@dataclass
class MonteCarloResult:
    """A campaign.

    Attributes
    ----------
    scenario : Scenario
    names : list of str
        Sampled parameters.
    samples : numpy.ndarray
        Runs x parameters.
    seed : int
    rows : list of dict
        One per run, sorted by index (read back from the campaign's folder).
    wall_time : float
        Seconds of this session from the first submission to the last result.
    workers : int
        Workers when the session started.
    target : pathlib.Path or None
        The campaign's folder (None: run without ``out_dir``, in a temporary folder).
    schema : pyarrow.Schema
        Of the runs table, with the units.
    sessions : list of dict
        Every session of the campaign (``campaign.json``), this one last.
    resumed : int
        Runs found done on disk when this session started.
    duplicates : int
        Results of a run that arrived more than once and were dropped (dask may deliver
        a result twice only in rare failure cases; a run is written once).
    time_to_first_run : float or None
        Seconds from the start of :func:`run_montecarlo` to the first finished run.
    task_failures : int
        Tasks of this session that failed as a whole (their workers kept dying: dask's
        ``KilledWorker``); their runs were run again one per task.
    """

    scenario: object
    names: list
    samples: np.ndarray
    seed: int
    rows: list
    wall_time: float
    workers: int
    target: Path | None = None
    schema: object = None
    sessions: list = dataclasses.field(default_factory=list)
    resumed: int = 0
    duplicates: int = 0
    time_to_first_run: float | None = None
    task_failures: int = 0

    @property
    def statuses(self):
        return [r["status"] for r in self.rows]


def _columns(names, gust):
    return (["index"] + list(names) + ["status", "message", "end_time", "failed_fmu"]
            + list(METRIC_KEYS) + (list(DISTURBANCE_KEYS) if gust else []) + ["wall_time_s"])


def _units(names, mds):
    from .fmu import variable_unit as _unit
    units = {"end_time": "s", "wall_time_s": "s", **METRIC_UNITS}
    for name in names:
        role, var = name.split(".")
        units[name] = _unit({v.name: v for v in mds[role].modelVariables}, role, var)
    return units


def _lost_row(index, names, values, exc):
    return {"index": int(index), **{n: float(v) for n, v in zip(names, values)},
            "status": "lost", "message": _short(f"{type(exc).__name__}: {exc}"),
            "end_time": None, "failed_fmu": "", "wall_time_s": None}


def default_batch_size(runs, threads):
    """Runs per dask task: enough to make the per-task overhead small (up to 8), few enough
    that every worker thread gets about 16 tasks (so a small campaign still spreads)."""
    return max(1, min(8, runs // max(1, 16 * threads)))


def _execute(client, bundle, samples, todo, store, batch_size, progress, label,
             flush_seconds, on_first):
    from collections import deque

    from dask.distributed import wait

    from .montecarlo_cluster import cluster_threads, run_batch
    queue = deque(todo[i:i + batch_size] for i in range(0, len(todo), batch_size))
    inflight = {}
    lost = {}
    counts = {}
    task_failures = [0]
    session = f"{bundle.token[:12]}-{_time.time_ns():x}"
    serial = [0]

    def submit(batch):
        serial[0] += 1
        items = [(int(i), samples[i].tolist()) for i in batch]
        fut = client.submit(run_batch, bundle.plugin_name, items, pure=False,
                            key=f"fwmav-mc-{session}-{serial[0]}-{batch[0]}")
        inflight[fut] = batch

    bar = None
    if progress is not False:
        import sys

        from tqdm import tqdm
        bar = tqdm(total=store.runs, initial=store.n_done, unit="run", file=sys.stderr,
                   desc=label, disable=None if progress is None else False)
    slots, slots_at = 0, -math.inf
    try:
        while queue or inflight:
            if _time.monotonic() - slots_at > 5.0:  # workers may join or leave; ask now and then
                slots, slots_at = 2 * cluster_threads(client)[1] + 2, _time.monotonic()
            while queue and len(inflight) < slots:
                submit(queue.popleft())
            try:
                done = wait(list(inflight), timeout=flush_seconds,
                            return_when="FIRST_COMPLETED").done
            except TimeoutError:
                done = ()
            for fut in done:
                batch = inflight.pop(fut)
                try:
                    rows = fut.result()
                except Exception as exc:        # its worker died (KilledWorker) or similar
                    task_failures[0] += 1
                    if len(batch) > 1:          # again one run per task: lose only the culprit
                        queue.extendleft([i] for i in reversed(batch))
                    else:
                        lost[batch[0]] = _lost_row(batch[0], bundle.names, samples[batch[0]],
                                                   exc)
                        counts["lost"] = counts.get("lost", 0) + 1
                        if bar is not None:
                            bar.update(1)
                    continue
                finally:
                    fut.release()
                for row in rows:
                    if store.add(row):
                        counts[row["status"]] = counts.get(row["status"], 0) + 1
                        if bar is not None:
                            bar.update(1)
                on_first()
            store.flush()
            if bar is not None and done:
                bar.set_postfix_str(", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    except KeyboardInterrupt:
        if inflight:
            try:
                client.cancel(list(inflight), force=True)
            except Exception:
                pass
        raise
    finally:
        if bar is not None:
            bar.close()
    return lost, task_failures[0]


def _hold_interrupts():
    """Ignore SIGINT and SIGTERM (main thread only) until the returned function is called."""
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}

    def restore():
        for s, handler in previous.items():
            signal.signal(s, handler)
    return restore


def _stored_campaign(out_dir, name):
    import json
    path = Path(out_dir) / f"{name}_montecarlo" / "campaign.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def run_montecarlo(scenario, runs=None, seed=None, workers=2, scheduler=None, client=None,
                   progress=None, prepared=None, out_dir=None, resume=False,
                   resume_command=None, batch_size=None, tls=None, flush_seconds=1.0,
                   connect_timeout=None):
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
        Its workers need this package installed; the FMU files travel with the work.
    client : dask.distributed.Client, optional
        Use this client (and its cluster) as is.
    progress : bool or None, optional
        tqdm bar over the finished runs: True always, None if stderr is a TTY, False never.
    prepared : tuple, optional
        :func:`orchestrator.master.prepare` of the scenario; None means call it.
    out_dir : str or pathlib.Path, optional
        Parent of the campaign's folder ``<name>_montecarlo`` (parts written as runs
        finish, ``campaign.json``; see :mod:`orchestrator.montecarlo_store`). None: a
        temporary folder, removed at the end.
    resume : bool, optional
        Continue the campaign in ``out_dir``: run only the runs not on disk yet.
    resume_command : str, optional
        The command line that resumes, for the messages.
    batch_size : int, optional
        Runs per dask task; None means :func:`default_batch_size`.
    tls : dict, optional
        ``tls_ca_file``, ``tls_cert``, ``tls_key`` for a ``tls://`` scheduler
        (:func:`orchestrator.montecarlo_cluster.open_client`).
    flush_seconds : float, optional
        Finished runs wait at most about this long in memory before they are written.
    connect_timeout : float, optional
        Seconds to reach ``scheduler`` (``--scheduler-timeout``); None: dask's default.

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
    import hashlib
    import shutil
    import tempfile

    from .master import prepare
    from .montecarlo_cluster import BundlePlugin, CampaignBundle, cluster_threads, open_client
    from .montecarlo_store import RunStore, table_schema
    t_start = _time.perf_counter()
    mds = (prepared or prepare(scenario))[0]
    plan = parse_montecarlo(scenario, mds)
    stored = _stored_campaign(out_dir, scenario.name) if resume and out_dir is not None else None
    if stored is not None:
        runs = stored.get("runs") if runs is None else runs
        seed = stored.get("seed") if seed is None else seed
    runs = runs if runs is not None else plan.runs
    if runs is None or isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ScenarioError(f"{scenario.label}: number of runs {runs!r}: give --runs N (>= 1) "
                            "or [montecarlo] runs")
    seed = plan.seed if seed is None else seed
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"seed = {seed!r}: must be an integer >= 0")
    if client is None and scheduler is None and (
            isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise OrchestratorError(f"workers = {workers!r}: must be an integer >= 1")
    if batch_size is not None and (isinstance(batch_size, bool) or
                                   not isinstance(batch_size, int) or batch_size < 1):
        raise OrchestratorError(f"batch_size = {batch_size!r}: must be an integer >= 1")
    samples = sample(plan, runs, seed)
    bundle = CampaignBundle.from_scenario(scenario, plan.names,
                                          hashlib.sha256(samples.tobytes()).hexdigest())
    gust = _has_gust(scenario)
    columns = _columns(plan.names, gust)
    units = _units(plan.names, mds)
    identity = dict(scenario=scenario.name, fingerprint=bundle.token, runs=runs, seed=seed,
                    parameters=plan.names, columns=columns)
    schema = table_schema(columns, units, metadata=dict(
        scenario=scenario.name, seed=seed, runs=runs, fingerprint=bundle.token,
        parameters=[dict(name=p.name, dist=p.dist, form=p.form, args=p.args,
                         nominal=p.nominal) for p in plan.parameters]))
    scratch = None
    if out_dir is None:
        scratch = Path(tempfile.mkdtemp(prefix="fwmav-mc-"))
        target = scratch / f"{scenario.name}_montecarlo"
    else:
        target = Path(out_dir) / f"{scenario.name}_montecarlo"
    try:
        store = RunStore(target, identity, schema, resume, resume_command, flush_seconds)
        resumed = store.n_done
        todo = [i for i in range(runs) if not store.done[i]]
        first = [None]

        def on_first():
            if first[0] is None:
                first[0] = _time.perf_counter() - t_start

        own = client is None
        cluster = None
        lost, n_workers, interrupted, task_failures = {}, 0, False, 0
        t0 = [None]                     # the first submission
        try:
            if todo:
                if own:
                    client, cluster = open_client(workers, scheduler, **(tls or {}),
                                                  connect_timeout=connect_timeout)
                store.begin()               # nothing is written before the cluster is there
                n_workers, threads, _ = cluster_threads(client)
                client.register_plugin(BundlePlugin(bundle), name=bundle.plugin_name)
                try:
                    t0[0] = _time.perf_counter()
                    lost, task_failures = _execute(client, bundle, samples, todo, store,
                                    batch_size or default_batch_size(len(todo), threads),
                                    progress, scenario.name, flush_seconds, on_first)
                finally:
                    try:
                        client.unregister_worker_plugin(bundle.plugin_name)
                    except Exception:
                        pass
            else:
                store.begin()
        except KeyboardInterrupt:
            interrupted = True
        finally:
            wall = _time.perf_counter() - t0[0] if t0[0] is not None else 0.0
            restore = _hold_interrupts()    # a second Ctrl-C does not cut the clean-up short
            try:
                if store.begun:
                    complete = not interrupted and not lost and store.n_done == runs
                    store.finish_session(wall, n_workers, interrupted, complete)
                if own and client is not None:
                    try:
                        client.close()
                        if cluster is not None:
                            cluster.close()
                    except Exception:
                        pass
            finally:
                restore()
        if interrupted:
            raise CampaignInterrupted(target, store.n_done, runs)
        rows = {r["index"]: r for r in store.read_rows()}
        rows.update({i: r for i, r in lost.items() if i not in rows})
        return MonteCarloResult(
            scenario=scenario, names=plan.names, samples=samples, seed=seed,
            rows=[rows[i] for i in sorted(rows)], wall_time=wall, workers=n_workers,
            target=None if scratch else target, schema=schema, sessions=store.sessions,
            resumed=resumed, duplicates=store.duplicates, time_to_first_run=first[0],
            task_failures=task_failures)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


def _has_gust(scenario):
    from .metrics import has_disturbance
    return has_disturbance(scenario)


def _stats(values):
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if not len(v):
        return dict(n=0, mean=None, std=None, min=None, p5=None, p25=None, p50=None,
                    p75=None, p95=None, max=None)
    p = np.percentile(v, [5, 25, 50, 75, 95])
    return dict(n=int(len(v)), mean=float(v.mean()),
                std=float(v.std(ddof=1)) if len(v) > 1 else 0.0, min=float(v.min()),
                p5=float(p[0]), p25=float(p[1]), p50=float(p[2]), p75=float(p[3]),
                p95=float(p[4]), max=float(v.max()))


def metric_columns(mc):
    """The metric columns present in the rows, in order."""
    keys = list(METRIC_KEYS) + [k for k in DISTURBANCE_KEYS
                                if any(k in r for r in mc.rows)]
    return keys


def summarize(mc):
    """The ``summary.json`` content of a campaign, as a dict: counts by status, success
    rate (share of ``completed`` runs), wall time and runs/s (over every session of the
    campaign: runs run / seconds), the sessions, and the statistics (n, mean, std, min, p5,
    p25, p50, p75, p95, max) of each metric over the completed runs."""
    n = len(mc.rows)
    counts = {}
    for s in mc.statuses:
        counts[s] = counts.get(s, 0) + 1
    completed = [r for r in mc.rows if r["status"] == "completed"]
    sc = mc.scenario
    sessions = mc.sessions or [dict(runs=n, wall_time_s=mc.wall_time, workers=mc.workers)]
    timed = [s for s in sessions if s.get("wall_time_s") is not None]   # not: a killed one
    wall = sum(s["wall_time_s"] for s in timed)
    ran = sum(s["runs"] for s in timed)
    return dict(
        scenario=sc.name, source=str(sc.source) if sc.source else None, runs=n,
        seed=mc.seed, workers=mc.workers, parameters=mc.names,
        status_counts=counts, success_rate=(len(completed) / n) if n else None,
        wall_time_s=wall, runs_per_second=(ran / wall) if wall else None,
        sessions=len(sessions), time_to_first_run_s=mc.time_to_first_run,
        task_failures=mc.task_failures, duplicates_dropped=mc.duplicates,
        stop_time=sc.stop_time, stepping=sc.stepping, step=sc.step,
        fmus={r: str(spec.path) for r, spec in sc.fmus.items()},
        command_line={k: v for k, v in sc.command_line.items() if k in ("fmu", "set")},
        statistics_over="completed runs",
        statistics={k: _stats([r.get(k) for r in completed]) for k in metric_columns(mc)},
        failures=[dict(index=r["index"], status=r["status"], message=r["message"])
                  for r in mc.rows if r["status"] not in ("completed",)][:50],
    )


def write_montecarlo(mc, out_dir, plots=True):
    """Write ``<out_dir>/<name>_montecarlo/``: ``runs.parquet`` (units in the schema's
    metadata) and ``runs.csv`` (one row per run: index, sampled parameters, status, message,
    end time, failed FMU role, metrics, wall time), ``summary.json`` and, if ``plots``,
    ``histograms.png`` and ``scatter.png``.

    Returns
    -------
    pathlib.Path
        The campaign's directory.
    """
    from .montecarlo_store import write_table_files
    target = Path(out_dir) / f"{mc.scenario.name}_montecarlo"
    target.mkdir(parents=True, exist_ok=True)
    write_table_files(mc.rows, target, mc.schema)
    with open(target / "summary.json", "w") as fh:
        json.dump(summarize(mc), fh, indent=2, allow_nan=False, default=str)
        fh.write("\n")
    if plots and mc.rows:
        _plot(mc, target)
    return target

def column_label(mc, name):
    """``name [unit]`` with the unit of the campaign's table (schema field metadata)."""
    unit = METRIC_UNITS.get(name, "")
    schema = getattr(mc, "schema", None)
    if schema is not None and name in schema.names:
        meta = schema.field(name).metadata or {}
        unit = meta.get(b"unit", unit.encode()).decode() or unit
    return f"{name} [{unit}]" if unit else name


def _plot(mc, target):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = metric_columns(mc)
    ok = [r for r in mc.rows if r["status"] == "completed"]
    ncol = 3
    nrow = math.ceil(len(keys) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3 * nrow), squeeze=False)
    for ax, k in zip(axes.flat, keys):
        v = [r.get(k) for r in ok if r.get(k) is not None and math.isfinite(r.get(k))]
        if v:
            ax.hist(v, bins=max(5, min(30, len(v) // 2)), color="C0", alpha=0.8)
        ax.set_title(column_label(mc, k), fontsize=9)
        ax.set_xlabel(column_label(mc, k), fontsize=8)
        ax.set_ylabel("runs")
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    fig.suptitle(f"{mc.scenario.name}: {len(ok)}/{len(mc.rows)} runs completed")
    fig.tight_layout()
    fig.savefig(target / "histograms.png", dpi=110)
    plt.close(fig)
    if not mc.names:
        return
    ys = ["rms_vx_error", "max_abs_chi_error_deg"] + \
        (["peak_vx_error"] if "peak_vx_error" in keys else [])
    fig, axes = plt.subplots(len(ys), len(mc.names), figsize=(3.2 * len(mc.names), 2.8 * len(ys)),
                             squeeze=False)
    colors = {"completed": "C0", "diverged": "C3", "failed": "k", "error": "k", "lost": "k"}
    for j, name in enumerate(mc.names):
        for i, y in enumerate(ys):
            ax = axes[i, j]
            for status, color in colors.items():
                pts = [(r[name], r.get(y)) for r in mc.rows if r["status"] == status
                       and r.get(y) is not None and math.isfinite(r.get(y))]
                if pts:
                    ax.scatter(*zip(*pts), s=10, color=color, label=status)
            if i == len(ys) - 1:
                ax.set_xlabel(column_label(mc, name), fontsize=9)
            if j == 0:
                ax.set_ylabel(column_label(mc, y), fontsize=9)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{mc.scenario.name}: metrics vs sampled parameters")
    fig.tight_layout()
    fig.savefig(target / "scatter.png", dpi=110)
    plt.close(fig)


def runs_per_second(scenario, runs, workers=2, scheduler=None, batch_size=None):
    """Throughput of Monte Carlo runs.

    Parameters
    ----------
    scenario : Scenario, str or pathlib.Path
        A scenario, or a file / shipped name for :func:`orchestrator.scenario.load_scenario`.
    runs : int
        Runs to time (the scenario's ``[montecarlo]`` parameters are sampled, or the
        nominal scenario if it has none).
    workers : int
        Worker processes of a new LocalCluster (when ``scheduler`` is None).
    scheduler : str, optional
        An existing cluster's address instead.
    batch_size : int, optional
        Runs per task (:func:`default_batch_size` if None).

    Returns
    -------
    float
        ``runs`` / seconds from the first submission to the last result. Not counted: the
        cluster's start-up and a warm-up campaign of two runs per worker thread (each
        worker's first FMU load: imports and the numba cache); counted: the campaign's own
        set-up on each worker (FMU bytes written, scenario prepared, FMUs instantiated).
    """
    from .master import prepare
    from .montecarlo_cluster import cluster_threads, open_client
    from .scenario import load_scenario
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
