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
:func:`orchestrator.master.run_scenario` inside a dask task: each worker process loads its
own FMU instances. A run that fails, diverges or is lost with its worker is recorded with
its status and message. Results: ``<out>/<name>_montecarlo/runs.csv``, ``summary.json``,
``histograms.png``, ``scatter.png``.
"""

import csv
import dataclasses
import json
import logging
import math
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import OrchestratorError, ScenarioError
from .scenario import closest, effective_start

__all__ = ["DISTRIBUTIONS", "MonteCarloParameter", "MonteCarloPlan", "MonteCarloResult",
           "parse_montecarlo", "sample", "scenario_for_run", "run_one", "run_montecarlo",
           "write_montecarlo", "runs_per_second", "METRIC_KEYS"]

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
"""Tracking metrics recorded per run (:func:`orchestrator.results.tracking_metrics`)."""

DISTURBANCE_KEYS = ("peak_vx_error", "peak_vz", "peak_chi_error_deg",
                    "recovery_time_after_start", "recovery_time_after_end")
"""Disturbance figures recorded per run when the scenario has a gust
(:func:`orchestrator.disturbance.disturbance_metrics`)."""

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


def _number(fail, table, key, where):
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value):
        fail(f"{where}.{key} = {value!r}: must be a finite number")
    return float(value)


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
        Naming the field and what is allowed: unknown keys, unknown distributions or
        variables, a form mixed with another, std < 0, high < low, a relative form on a
        variable whose nominal value is 0, a variable that is not a Real parameter or input.
    """
    label = scenario.label

    def fail(msg):
        raise ScenarioError(f"{label}: {msg}")

    doc = scenario.montecarlo or {}
    for key in doc:
        if key not in _TOP_KEYS:
            hint = closest(key, _TOP_KEYS)
            fail(f"unknown key 'montecarlo.{key}'"
                 f"{' (did you mean ' + repr(hint[0]) + '?)' if hint else ''}; allowed keys in "
                 f"[montecarlo]: {', '.join(sorted(_TOP_KEYS))}")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        fail(f"montecarlo.seed = {seed!r}: must be an integer >= 0")
    runs = doc.get("runs")
    if runs is not None and (isinstance(runs, bool) or not isinstance(runs, int) or runs < 1):
        fail(f"montecarlo.runs = {runs!r}: must be an integer >= 1")
    params_doc = doc.get("parameters", {})
    if not isinstance(params_doc, dict):
        fail("montecarlo.parameters must be a table: \"role.variable\" = { dist = ..., ... }")
    parameters = []
    for name, spec in params_doc.items():
        where = f"montecarlo.parameters.\"{name}\""
        if not isinstance(name, str) or name.count(".") != 1 or not all(name.split(".")):
            fail(f"{where}: the key must be 'role.variable'")
        role, var = name.split(".")
        if role not in scenario.fmus:
            fail(f"{where}: unknown role '{role}'; roles: {', '.join(scenario.fmus)}")
        md = model_descriptions[role]
        variables = {v.name: v for v in md.modelVariables}
        if var not in variables:
            hint = closest(var, variables)
            fail(f"{where}: unknown variable '{name}' in {scenario.fmus[role].path.name}"
                 f"{' (did you mean ' + ', '.join(repr(h) for h in hint) + '?)' if hint else ''}")
        v = variables[var]
        if v.type != "Real" or v.causality not in ("parameter", "input"):
            fail(f"{where}: '{name}' is a {v.type} {v.causality}; only Real parameters and "
                 "inputs can be sampled")
        if not isinstance(spec, dict):
            fail(f"{where} = {spec!r}: must be an inline table {{ dist = 'normal' | "
                 "'uniform', ... }")
        dist = spec.get("dist")
        if dist not in DISTRIBUTIONS:
            fail(f"{where}.dist = {dist!r}: must be one of "
                 f"{', '.join(repr(d) for d in DISTRIBUTIONS)}")
        forms = DISTRIBUTIONS[dist]
        keys = set(spec) - {"dist"}
        matching = [f for f, (req, opt) in forms.items() if keys & (set(req) | set(opt))]
        allowed = "; ".join(f"{f}: {', '.join(req + tuple(opt))}" for f, (req, opt) in
                            forms.items())
        if len(matching) != 1:
            fail(f"{where}: give the keys of exactly one form of a {dist} distribution "
                 f"(got {', '.join(sorted(keys)) or 'none'}); forms: {allowed}")
        form = matching[0]
        req, opt = forms[form]
        unknown = keys - set(req) - set(opt)
        if unknown:
            fail(f"{where}: unknown key(s) {', '.join(sorted(unknown))} for a {dist} "
                 f"distribution ({form} form: {', '.join(req + tuple(opt))})")
        missing = [k for k in req if k not in spec]
        if missing:
            fail(f"{where}: missing key(s) {', '.join(missing)} ({dist}, {form} form: "
                 f"{', '.join(req + tuple(opt))})")
        args = {k: _number(fail, spec, k, where) for k in req}
        args.update({k: _number(fail, spec, k, where) if k in spec else d
                     for k, d in opt.items()})
        for k in ("std", "std_rel", "perturb_std"):
            if k in args and args[k] < 0:
                fail(f"{where}.{k} = {args[k]!r}: must be >= 0")
        for lo, hi in (("low", "high"), ("low_rel", "high_rel"),
                       ("perturb_low", "perturb_high")):
            if lo in args and args[hi] < args[lo]:
                fail(f"{where}.{hi} = {args[hi]!r}: must be >= {lo} = {args[lo]!r}")
        nominal = effective_start(scenario.fmus[role], md).get(var, v.start)
        try:
            nominal = float(nominal)
        except (TypeError, ValueError):
            nominal = math.nan
        if not math.isfinite(nominal) and form != "absolute":
            fail(f"{where}: '{name}' has no finite nominal value (no start value in the "
                 f"scenario nor a declared start); use the absolute form "
                 f"({', '.join(forms['absolute'][0])})")
        if form == "relative" and nominal == 0.0:
            fail(f"{where}: '{name}' has the nominal value 0, so a relative distribution "
                 f"gives only 0; use the absolute ({', '.join(forms['absolute'][0])}) or "
                 f"perturb ({', '.join(forms['perturb'][0])}) form")
        parameters.append(MonteCarloParameter(name, dist, form, args, nominal))
    return MonteCarloPlan(seed, runs, tuple(parameters))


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


def run_one(index, scenario, names, values):
    """One Monte Carlo run (executed in a dask worker; also callable directly).

    Returns
    -------
    dict
        ``index``, the sampled values by name, ``status`` (``completed``, ``diverged``,
        ``failed``: an FMU error, or ``error``: anything else raised), ``message``,
        ``end_time``, ``failed_fmu``, the tracking metrics (:data:`METRIC_KEYS`), the
        disturbance figures (:data:`DISTURBANCE_KEYS`) when the scenario has a gust, and
        ``wall_time_s``.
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
        sc = scenario_for_run(scenario, names, values)
        result = run_scenario(sc, progress=False)
        row.update(status=result.status, message=_short(result.message),
                   end_time=result.end_time,
                   failed_fmu=result.error.role if result.error is not None else "")
        m = tracking_metrics(result)
        metrics.update({k: m.get(k) for k in METRIC_KEYS})
        if gust:
            d = disturbance_metrics(result)
            metrics.update({k: d.get(k) for k in DISTURBANCE_KEYS})
    except Exception as exc:                # never lose a run: record why it did not run
        row.update(status="error", message=_short(f"{type(exc).__name__}: {exc}"),
                   end_time=None, failed_fmu="")
    row.update(metrics)
    row["wall_time_s"] = _time.perf_counter() - wall0
    return row


@dataclass
class MonteCarloResult:
    """A campaign: ``rows`` (one dict per run, sorted by index), ``names`` (sampled
    parameters), ``samples`` (runs x parameters), ``seed``, ``wall_time`` (s, from the first
    submission to the last result), ``workers`` and ``scenario``."""

    scenario: object
    names: list
    samples: np.ndarray
    seed: int
    rows: list
    wall_time: float
    workers: int

    @property
    def statuses(self):
        return [r["status"] for r in self.rows]


def _client(workers, scheduler):
    from dask.distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler), None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _n_workers(client):
    try:
        return len(client.scheduler_info(n_workers=-1)["workers"])
    except TypeError:                           # older distributed
        return len(client.scheduler_info()["workers"])


def _execute(client, scenario, names, samples, progress):
    from dask.distributed import as_completed
    futures = {}
    for i, values in enumerate(samples):
        fut = client.submit(run_one, i, scenario, names, values.tolist(), pure=False,
                            key=f"mc-{scenario.name}-{i}-{_time.monotonic_ns()}")
        futures[fut] = i
    rows = {}
    bar = None
    if progress is not False:
        import sys

        from tqdm import tqdm
        bar = tqdm(total=len(futures), unit="run", file=sys.stderr, desc=scenario.name,
                   disable=None if progress is None else False)
    try:
        for fut in as_completed(list(futures)):
            i = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:            # the worker died (KilledWorker) or similar
                row = {"index": i, **{n: float(v) for n, v in zip(names, samples[i])},
                       "status": "lost", "message": _short(f"{type(exc).__name__}: {exc}"),
                       "end_time": None, "failed_fmu": "", "wall_time_s": None}
            rows[i] = row
            if bar is not None:
                bar.update(1)
                done = sum(r["status"] == "completed" for r in rows.values())
                bar.set_postfix_str(f"{done}/{len(rows)} completed")
    finally:
        if bar is not None:
            bar.close()
    return [rows[i] for i in sorted(rows)]


def run_montecarlo(scenario, runs=None, seed=None, workers=2, scheduler=None, client=None,
                   progress=None, prepared=None):
    """Run a Monte Carlo campaign.

    Parameters
    ----------
    scenario : Scenario
    runs : int, optional
        Number of runs; None means ``[montecarlo] runs``.
    seed : int, optional
        None means ``[montecarlo] seed`` (default 0).
    workers : int, optional
        Worker processes of the LocalCluster started when neither ``scheduler`` nor
        ``client`` is given (one thread each).
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:port``); its workers must be
        able to import ``orchestrator`` and read the FMU files at the same paths.
    client : dask.distributed.Client, optional
        Use this client (and its cluster) as is.
    progress : bool or None, optional
        tqdm bar over the completed runs: True always, None if stderr is a TTY, False never.
    prepared : tuple, optional
        :func:`orchestrator.master.prepare` of the scenario; None means call it.

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    ScenarioError
        On a bad ``[montecarlo]`` table, or no number of runs.
    """
    from .master import prepare
    mds = (prepared or prepare(scenario))[0]
    plan = parse_montecarlo(scenario, mds)
    runs = runs if runs is not None else plan.runs
    if runs is None or isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ScenarioError(f"{scenario.label}: number of runs {runs!r}: give --runs N (>= 1) "
                            "or [montecarlo] runs")
    seed = plan.seed if seed is None else seed
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"seed = {seed!r}: must be an integer >= 0")
    if client is None and scheduler is None and (not isinstance(workers, int) or workers < 1):
        raise OrchestratorError(f"workers = {workers!r}: must be an integer >= 1")
    samples = sample(plan, runs, seed)
    own = client is None
    cluster = None
    if own:
        client, cluster = _client(workers, scheduler)
    try:
        n_workers = _n_workers(client)
        t0 = _time.perf_counter()
        rows = _execute(client, scenario, plan.names, samples, progress)
        wall = _time.perf_counter() - t0
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
    return MonteCarloResult(scenario=scenario, names=plan.names, samples=samples, seed=seed,
                            rows=rows, wall_time=wall, workers=n_workers)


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
    rate (share of ``completed`` runs), wall time, runs/s, and the statistics (n, mean,
    std, min, p5, p25, p50, p75, p95, max) of each metric over the completed runs."""
    n = len(mc.rows)
    counts = {}
    for s in mc.statuses:
        counts[s] = counts.get(s, 0) + 1
    completed = [r for r in mc.rows if r["status"] == "completed"]
    sc = mc.scenario
    return dict(
        scenario=sc.name, source=str(sc.source) if sc.source else None, runs=n,
        seed=mc.seed, workers=mc.workers, parameters=mc.names,
        status_counts=counts, success_rate=(len(completed) / n) if n else None,
        wall_time_s=mc.wall_time, runs_per_second=(n / mc.wall_time) if mc.wall_time else None,
        stop_time=sc.stop_time, stepping=sc.stepping, step=sc.step,
        statistics_over="completed runs",
        statistics={k: _stats([r.get(k) for r in completed]) for k in metric_columns(mc)},
        failures=[dict(index=r["index"], status=r["status"], message=r["message"])
                  for r in mc.rows if r["status"] not in ("completed",)][:50],
    )


def _cell(value):
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if not math.isfinite(value) else repr(value)
    return str(value)


def write_montecarlo(mc, out_dir, plots=True):
    """Write ``<out_dir>/<name>_montecarlo/`` : ``runs.csv`` (one row per run: index,
    sampled parameters, status, message, end time, failed FMU role, metrics, wall time),
    ``summary.json`` and, if ``plots``, ``histograms.png`` and ``scatter.png``.

    Returns
    -------
    pathlib.Path
        The campaign's directory.
    """
    target = Path(out_dir) / f"{mc.scenario.name}_montecarlo"
    target.mkdir(parents=True, exist_ok=True)
    columns = (["index"] + mc.names + ["status", "message", "end_time", "failed_fmu"]
               + metric_columns(mc) + ["wall_time_s"])
    with open(target / "runs.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for r in mc.rows:
            writer.writerow([_cell(r.get(c)) for c in columns])
    with open(target / "summary.json", "w") as fh:
        json.dump(summarize(mc), fh, indent=2, allow_nan=False, default=str)
        fh.write("\n")
    if plots and mc.rows:
        _plot(mc, target)
    return target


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
        ax.set_title(k, fontsize=9)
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
                ax.set_xlabel(name, fontsize=9)
            if j == 0:
                ax.set_ylabel(y, fontsize=9)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{mc.scenario.name}: metrics vs sampled parameters")
    fig.tight_layout()
    fig.savefig(target / "scatter.png", dpi=110)
    plt.close(fig)


def runs_per_second(scenario, runs, workers):
    """Throughput of Monte Carlo runs on a LocalCluster of ``workers`` processes.

    Parameters
    ----------
    scenario : Scenario, str or pathlib.Path
        A scenario, or a file / shipped name for :func:`orchestrator.scenario.load_scenario`.
    runs : int
        Runs to time (the scenario's ``[montecarlo]`` parameters are sampled, or the
        nominal scenario if it has none).
    workers : int

    Returns
    -------
    float
        ``runs`` / seconds from the first submission to the last result. Not counted: the
        cluster's start-up and one warm-up run per worker (each worker's first FMU load:
        imports and the numba cache), so this is the steady-state rate.
    """
    from .master import prepare
    from .scenario import load_scenario
    if not hasattr(scenario, "fmus"):
        scenario = load_scenario(scenario)
    prepared = prepare(scenario)
    client, cluster = _client(workers, None)
    try:
        client.wait_for_workers(workers)
        nominal = dataclasses.replace(scenario, montecarlo=None)
        for addr in list(client.scheduler_info()["workers"]):
            client.submit(run_one, -1, nominal, [], [], pure=False, workers=[addr],
                          allow_other_workers=False).result()
        mc = run_montecarlo(scenario, runs=runs, client=client, progress=False,
                            prepared=prepared)
    finally:
        client.close()
        cluster.close()
    return runs / mc.wall_time
