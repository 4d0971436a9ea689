"""``fwmav-cosim evaluate CONTROLLER.fmu``: a controller FMU scored beside the shipped ones
(docs/evaluate.md).

The suite, each a shipped scenario with the controller swapped in (:data:`SUITE`): the
``speed_profile`` tracking, the same at a fixed 1 ms step, the four gust scenarios, and the
hover Monte Carlo (:data:`MONTE_CARLO_RUNS` runs, the same samples for every controller);
then the stability margins measured by flight at :data:`~.margins.MARGIN_SPEEDS`, the FMU a
black box (:mod:`margins`). Flights and margin searches run as tasks on the dask cluster
(the campaigns' cluster: ``--workers`` or ``--scheduler``), the FMUs' bytes sent once.

A controller that breaks the contract, fails in a step or diverges gets an evaluation that
says which test, when and why. Everything about the plant (its trim orbit at each speed,
from the build's ``design/gain_schedule.json``) is the plant's data; nothing about the
controller is read but its FMU.
"""

import dataclasses
import json
import math
import time as _time
from pathlib import Path

import numpy as np

from .contract import check_fmu
from .description import fmi_major, read_description
from .errors import ContractError, OrchestratorError, ScenarioError
from .margins import (DEFAULT_RESOLUTION, FLIGHT_BEATS, MARGIN_SPEEDS, PERTURBATION,
                      margin_actuation, margins_at)
from .metrics import disturbance_metrics, has_disturbance, tracking_errors, tracking_metrics, \
    event_signals

__all__ = ["SuiteItem", "SUITE", "QUICK_SUITE", "MONTE_CARLO", "MONTE_CARLO_RUNS",
           "QUICK_MONTE_CARLO_RUNS", "MARGIN_EVENT_SLACK", "Controller", "shipped_controllers",
           "evaluate", "EXIT_PASSED", "EXIT_FAILED"]

EXIT_PASSED, EXIT_FAILED = 0, 1
"""Exit codes: every test of the controller under test completed; or it diverged, failed in
a step or broke the contract in at least one (the evaluation is written in both cases)."""


@dataclasses.dataclass(frozen=True)
class SuiteItem:
    """One test of the suite: a shipped scenario, overrides, what it scores."""
    name: str
    scenario: str
    overrides: tuple = ()
    kind: str = "tracking"          # "tracking" or "gust"
    title: str = ""


SUITE = (
    SuiteItem("speed_profile", "speed_profile", (), "tracking",
              "speed profile 0 - 1 - 0 m/s, event stepping"),
    SuiteItem("speed_profile_1ms_step", "speed_profile",
              (("stepping", "fixed"), ("step", 1e-3)), "tracking",
              "speed profile at a fixed 1 ms step (commands up to 1 ms late)"),
    SuiteItem("gust_step_hover", "gust_step_hover", (), "gust", "0.3 m/s step gust at hover"),
    SuiteItem("gust_cosine_hover", "gust_cosine_hover", (), "gust",
              "1-cosine gust at hover"),
    SuiteItem("gust_step_1ms", "gust_step_1ms", (), "gust", "step gust at 1 m/s"),
    SuiteItem("gust_cosine_1ms", "gust_cosine_1ms", (), "gust", "1-cosine gust at 1 m/s"),
)
QUICK_SUITE = ("speed_profile", "gust_step_hover")
MONTE_CARLO = "montecarlo_hover"
MONTE_CARLO_RUNS, QUICK_MONTE_CARLO_RUNS = 64, 16
QUICK_MARGIN_SPEEDS, QUICK_RESOLUTION = (0.0,), 0.01
MARGIN_EVENT_SLACK = 1e-6
"""The margin flights' ``event_slack``: the controller acts at the crossing itself, as the
design's analysis has it (the scenarios' 1e-3 makes it act up to 21 us late, which lowers the
paper's controller's gain margin by 0.3 %)."""
SHIPPED = (("paper LQR", "speed_profile"), ("sampled-data LQR", "sampled_lqr"))
"""The shipped controllers the FMU is set beside: a label and a scenario that flies it."""
_DESIGN_FILES = {"FwmavController": "gain_schedule.json",
                 "FwmavSampledLQR": "sampled_lqr_schedule.json"}
_TRACE_POINTS = 1500


@dataclasses.dataclass
class Controller:
    """A controller of the evaluation: its label and FMU file."""
    label: str
    path: Path
    under_test: bool = False


# ---------------------------------------------------------------- scenarios of the suite
def _scenario(name, controller, fmu_dir, fmu_kind, fmi_version, overrides=(), set_values=None):
    from .scenario import load_scenario, with_overrides
    sc = load_scenario(name, fmu_dir=fmu_dir, fmu={"controller": str(controller.path)},
                       set_values=set_values, fmu_kind=fmu_kind)
    return with_overrides(sc, fmi_version=fmi_version, **dict(overrides))


def shipped_controllers(fmu_dir=None, fmu_kind="auto", fmi_version=2):
    """The shipped controllers' FMUs (the paper's LQR, the sampled-data LQR) as found for
    this FMI version and kind."""
    from .scenario import load_scenario, with_overrides
    out = []
    for label, scenario in SHIPPED:
        sc = with_overrides(load_scenario(scenario, fmu_dir=fmu_dir, fmu_kind=fmu_kind),
                            fmi_version=fmi_version)
        out.append(Controller(label, Path(sc.fmus["controller"].path)))
    return out


def _design_folder(plant_path):
    for parent in list(Path(plant_path).resolve().parents)[:4]:
        if (parent / "design" / "gain_schedule.json").is_file():
            return parent / "design"
    return None


def _trim_at(points, speed):
    """The plant's trim orbit at ``speed`` (phase-0 state and controls), from the design's
    points (linear between two scheduled speeds)."""
    speeds = [p["speed"] for p in points]
    keys = ("u", "w", "q", "chi", "f", "phi0", "alpha0")
    if not min(speeds) <= speed <= max(speeds):
        raise OrchestratorError(f"speed {speed:g} m/s is outside the trim table "
                                f"({min(speeds):g} to {max(speeds):g} m/s)")
    return {k: float(np.interp(speed, speeds, [p["trim"][k] for p in points])) for k in keys}


def _margin_scenarios(controller, speeds, fmu_dir, fmu_kind, fmi_version, trims):
    """speed -> (scenario, wingbeat period) of the margin flights."""
    out = {}
    for speed in speeds:
        trim = trims[speed]
        sets = [f"reference.profile=0:{speed!r}", f"plant.u_start={trim['u'] + PERTURBATION!r}",
                f"plant.w_start={trim['w']!r}", f"plant.q_start={trim['q']!r}",
                f"plant.chi_start={trim['chi']!r}"]
        sc = _scenario("speed_profile", controller, fmu_dir, fmu_kind, fmi_version,
                       set_values=sets)
        from .scenario import with_overrides
        sc = with_overrides(sc, stop_time=(FLIGHT_BEATS + 0.3) / trim["f"],
                            event_slack=MARGIN_EVENT_SLACK)
        sc = dataclasses.replace(sc, name=f"margins_{speed:g}")
        out[speed] = (sc, 1.0 / trim["f"])
    return out


# ---------------------------------------------------------------- the tasks (on the workers)
def _trace(result):
    sig = event_signals(result)
    if sig is None:
        return None
    t, ev, ez, ec = tracking_errors(sig)
    keep = np.isfinite(ev)
    step = max(1, int(math.ceil(np.count_nonzero(keep) / _TRACE_POINTS)))
    idx = np.flatnonzero(keep)[::step]

    def clean(a):
        return [None if not math.isfinite(x) else float(x) for x in np.asarray(a)[idx]]
    return dict(time=clean(t), vx=clean(sig["vx"]), vx_ref=clean(sig["vx_ref"]),
                vx_error=clean(ev), vz=clean(ez), chi_error_deg=clean(ec))


def _run_entry(scenario):
    from .master import run_scenario
    try:
        result = run_scenario(scenario)
    except (ScenarioError, ContractError) as exc:
        return dict(status="error", message=str(exc))
    entry = dict(status=result.status, message=result.message, end_time=result.end_time,
                 n_steps=result.n_steps, wall_time_s=result.wall_time,
                 metrics=tracking_metrics(result), trace=_trace(result))
    if result.error is not None:
        entry["failed_fmu"] = dict(role=result.error.role, time=result.error.time,
                                   detail=result.error.detail)
    if has_disturbance(scenario):
        entry["disturbance"] = disturbance_metrics(result)
    return entry


def _margins_entry(scenario, speed, period, resolution):
    from .master import prepare, run_scenario
    prepared = prepare(scenario)

    def fly(gain, delay, u0):
        return run_scenario(scenario, prepared=prepared,
                            actuation=None if u0 is None else margin_actuation(gain, delay, u0))
    return margins_at(speed, fly, period, resolution).to_dict()


def run_task(kind, scenario, digests, blobs, args):
    """A dask task of the evaluation: ``kind`` ``run`` (a scenario) or ``margins`` (the
    margins at one speed), on this worker's copies of the FMUs; never raises (an error is
    the entry's status)."""
    import tempfile
    from .campaign.cluster import materialize_fmus
    try:
        try:
            from distributed import get_worker
            local = get_worker().local_directory
        except (ImportError, ValueError):
            local = tempfile.gettempdir()
        scenario = materialize_fmus(scenario, digests, blobs, local)
        if kind == "run":
            return _run_entry(scenario)
        return _margins_entry(scenario, *args)
    except Exception as exc:        # noqa: BLE001 - an evaluation reports, it does not crash
        return dict(status="error", message=f"{type(exc).__name__}: {exc}")


# ---------------------------------------------------------------- the evaluation
def _not_a_file(path):
    """Why ``path`` is no FMU file: a folder (an extracted FMU?) or nothing there."""
    return ("a folder, not an FMU file (give the .fmu archive)" if path.is_dir()
            else "no such FMU file")


def _check_controller(path):
    """(FMI version, warnings) of a controller FMU; ContractError if it breaks the contract,
    OrchestratorError (exit 2) if it is no FMU that can be read."""
    path = Path(path)
    if not path.is_file():
        raise OrchestratorError(f"{path}: {_not_a_file(path)}")
    try:
        md = read_description(path)
    except Exception as exc:        # noqa: BLE001 - fmpy raises plain exceptions
        raise OrchestratorError(f"{path}: not an FMU that can be read ({exc})") from None
    warnings = [str(p) for p in check_fmu(path, "controller", md)]
    return fmi_major(md), warnings


def _label(path, taken):
    label = Path(path).stem
    n = 2
    while label in taken:
        label = f"{Path(path).stem} ({n})"
        n += 1
    return label


def evaluate(controller, against=None, out_dir="results", quick=False, workers=2,
             scheduler=None, fmu_dir=None, fmu_kind="auto", resolution=None, progress=None,
             tls=None, connect_timeout=None):
    """Evaluate a controller FMU beside others.

    Parameters
    ----------
    controller : str or pathlib.Path
        The controller FMU under test (FMI 2.0 or 3.0).
    against : list of path, optional
        FMUs to set beside it; None: the shipped controllers (:data:`SHIPPED`) of the same
        FMI version.
    out_dir : path
        Parent of ``<name>_evaluation/``.
    quick : bool
        A shorter suite (:data:`QUICK_SUITE`, :data:`QUICK_MONTE_CARLO_RUNS` runs, margins at
        hover only, resolution :data:`QUICK_RESOLUTION`).
    workers, scheduler, tls, connect_timeout :
        The dask cluster (as ``montecarlo``: ``tls`` the ``tls_ca_file``, ``tls_cert``,
        ``tls_key`` of a ``tls://`` scheduler, ``connect_timeout`` in s).
    resolution : float, optional
        Relative resolution of the margins; None: :data:`~.margins.DEFAULT_RESOLUTION`
        (quick: :data:`QUICK_RESOLUTION`).
    progress : bool or None
        A progress bar over the tasks (None: if stderr is a TTY).

    Returns
    -------
    (dict, pathlib.Path, int)
        The evaluation (``evaluation.json``'s content), its folder and the exit code.
    """
    started = _time.perf_counter()
    controller = Path(controller)
    if not controller.is_file():
        raise OrchestratorError(f"{controller}: {_not_a_file(controller)}")
    resolution = resolution or (QUICK_RESOLUTION if quick else DEFAULT_RESOLUTION)
    if not (0 < resolution < 0.5):
        raise OrchestratorError(f"--resolution {resolution!r}: must be in (0, 0.5), a "
                                "relative width such as 0.002")
    evaluation = dict(controller=str(controller), quick=quick, resolution=resolution,
                      controllers={}, suite=[s.name for s in SUITE
                                             if not quick or s.name in QUICK_SUITE])
    controllers, fmi_version = _controllers(evaluation, controller, against, fmu_dir,
                                            fmu_kind)
    under_test = controllers[0]
    evaluation["data"] = _data_notes(fmu_dir, fmu_kind, fmi_version)
    target = Path(out_dir) / f"{controller.stem}_evaluation"
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OrchestratorError(f"--out {out_dir}: cannot create {target} "
                                f"({exc.strerror})") from None

    suite = [s for s in SUITE if not quick or s.name in QUICK_SUITE]
    speeds = QUICK_MARGIN_SPEEDS if quick else MARGIN_SPEEDS
    runs = QUICK_MONTE_CARLO_RUNS if quick else MONTE_CARLO_RUNS
    from .campaign.cluster import open_client
    client, cluster = open_client(workers=workers, scheduler=scheduler, **(tls or {}),
                                  connect_timeout=connect_timeout)
    try:
        _run_suite(evaluation, controllers, suite, speeds, runs, resolution, fmu_dir, fmu_kind,
                   fmi_version, target, client, progress)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    evaluation["wall_time_s"] = _time.perf_counter() - started
    from .results import json_safe
    (target / "evaluation.json").write_text(json.dumps(json_safe(evaluation), indent=1) + "\n")
    from .evaluate_report import write_report
    write_report(evaluation, target)
    return evaluation, target, (EXIT_FAILED if _problems(evaluation, under_test.label)
                                else EXIT_PASSED)


def _register(evaluation, c):
    """Enter controller ``c`` into the evaluation with its contract check; its FMI version,
    or None if it breaks the contract."""
    e = evaluation["controllers"].setdefault(c.label, dict(path=str(c.path),
                                                           under_test=c.under_test))
    try:
        e["fmi_version"], e["warnings"] = _check_controller(c.path)
    except ContractError as exc:
        e["contract"] = str(exc)
        return None
    return e["fmi_version"]


def _controllers(evaluation, controller, against, fmu_dir, fmu_kind):
    """The controllers of the evaluation, the one under test first, registered; and the FMI
    version of the run (the one under test's; 2 if it breaks the contract)."""
    under_test = Controller(_label(controller, set()), controller, True)
    fmi_version = _register(evaluation, under_test) or 2
    if against is None:
        others = shipped_controllers(fmu_dir, fmu_kind, fmi_version)
    else:
        others = [Controller(_label(p, set()), Path(p)) for p in against]
    controllers, taken = [under_test], {under_test.label}
    for c in others:
        if c.path.resolve() == controller.resolve():
            continue
        if against is not None:
            c.label = _label(c.path, taken)
        taken.add(c.label)
        controllers.append(c)
        _register(evaluation, c)
    return controllers, fmi_version


def _data_notes(fmu_dir, fmu_kind, fmi_version):
    """The stand-in label of the plant the suite flies (its modelDescription says so)."""
    from .master import stand_in_notes
    from .scenario import load_scenario, with_overrides
    sc = with_overrides(load_scenario("speed_profile", fmu_dir=fmu_dir, fmu_kind=fmu_kind),
                        fmi_version=fmi_version)
    return stand_in_notes(sc, {"plant": read_description(sc.fmus["plant"].path)})


def _short(text, limit=240):
    """The first line of a message (an FMU's log, with its traceback, stays in the
    evaluation's files), at most ``limit`` characters."""
    line = str(text or "").strip().splitlines()[0] if str(text or "").strip() else ""
    return line if len(line) <= limit else line[:limit - 3] + "..."


def _problems(evaluation, label, full=False):
    """What went wrong for a controller: a list of "test: why" (first lines only, unless
    ``full``)."""
    cut = (lambda t: str(t or "")) if full else _short
    e = evaluation["controllers"][label]
    out = []
    if e.get("contract"):
        out.append(f"contract: {cut(e['contract'])}")
    for name, t in e.get("tests", {}).items():
        if t.get("status") != "completed":
            out.append(f"{name}: {t.get('status')}: {cut(t.get('message'))}")
    mc = e.get("montecarlo")
    if mc and mc.get("status") != "completed":
        out.append(f"{MONTE_CARLO}: {mc.get('status')}: {cut(mc.get('message'))}")
    elif mc and mc.get("counts", {}).get("completed", 0) < mc.get("runs", 0):
        out.append(f"{MONTE_CARLO}: {mc['runs'] - mc['counts'].get('completed', 0)} of "
                   f"{mc['runs']} runs did not complete")
    for m in e.get("margins", []):
        if m.get("status") == "error" or m.get("verdict") in ("unstable", "failed"):
            out.append(f"margins at {m.get('speed', '?')} m/s: "
                       f"{cut('; '.join(m.get('notes') or [m.get('message', '')]))}")
    return out


def _run_suite(evaluation, controllers, suite, speeds, runs, resolution, fmu_dir, fmu_kind,
               fmi_version, target, client, progress):
    from distributed import as_completed
    from .campaign.cluster import portable_scenario
    blobs, futures, meta = {}, [], {}
    plant_design = None
    for c in controllers:
        e = evaluation["controllers"][c.label]
        e["tests"], e["margins"] = {}, []
        if e.get("contract"):
            continue
        for item in suite:
            try:
                sc = _scenario(item.scenario, c, fmu_dir, fmu_kind, fmi_version, item.overrides)
            except OrchestratorError as exc:
                e["tests"][item.name] = dict(status="error", message=str(exc))
                continue
            meta[("run", c.label, item.name)] = portable_scenario(sc, blobs)
        try:
            margin_scs, plant_design = _margins_plan(c, speeds, fmu_dir, fmu_kind, fmi_version,
                                                     plant_design)
        except OrchestratorError as exc:
            e["margins"] = [dict(speed=s, status="error", message=str(exc)) for s in speeds]
            margin_scs = {}
        for speed, (sc, period) in margin_scs.items():
            meta[("margins", c.label, speed)] = (*portable_scenario(sc, blobs),
                                                  (speed, period, resolution))
        design = _design_margins(c.path, speeds)
        if design:
            e["design_margins"] = design
    blob_future = client.scatter(blobs, broadcast=True) if blobs else {}
    keys = {}
    for key, value in meta.items():
        sc, digests, *args = value
        fut = client.submit(run_task, key[0], sc, digests, blob_future,
                            args[0] if args else (), pure=False)
        futures.append(fut)
        keys[fut.key] = key
    bar = _bar(len(futures) + len(controllers), progress)
    try:
        _montecarlo(evaluation, controllers, runs, fmu_dir, fmu_kind, fmi_version, target,
                    client, bar)
        for fut in as_completed(futures):
            key = keys[fut.key]
            try:
                value = fut.result()
            except Exception as exc:    # noqa: BLE001 - a lost worker: the entry says so
                value = dict(status="error", message=f"{type(exc).__name__}: {exc}")
            e = evaluation["controllers"][key[1]]
            if key[0] == "run":
                e["tests"][key[2]] = value
            else:
                value.setdefault("speed", key[2])
                e["margins"].append(value)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    for e in evaluation["controllers"].values():
        e["margins"].sort(key=lambda m: m.get("speed", 0.0))
        e["tests"] = {s.name: e["tests"][s.name] for s in suite if s.name in e["tests"]}


def _bar(total, progress):
    if progress is False or not total:
        return None
    import sys
    from tqdm import tqdm
    return tqdm(total=total, desc="evaluate: tests, margin searches, Monte Carlo", unit="task",
                file=sys.stderr, disable=None if progress is None else False, leave=False)


def _margins_plan(controller, speeds, fmu_dir, fmu_kind, fmi_version, known):
    """The margin flights' scenarios and the plant's design folder (found once)."""
    from .scenario import load_scenario, with_overrides
    if known is None:
        plant = with_overrides(load_scenario("speed_profile", fmu_dir=fmu_dir,
                                             fmu_kind=fmu_kind), fmi_version=fmi_version)
        folder = _design_folder(plant.fmus["plant"].path)
        if folder is None:
            raise OrchestratorError(
                f"no design/gain_schedule.json beside {plant.fmus['plant'].path} (the plant's "
                "trim orbit at each speed, from the build): run 'fwmav-cosim build'")
        points = json.loads((folder / "gain_schedule.json").read_text())["points"]
        known = (folder, {s: _trim_at(points, s) for s in speeds})
    return _margin_scenarios(controller, speeds, fmu_dir, fmu_kind, fmi_version,
                             known[1]), known


def _design_margins(path, speeds):
    """The design stage's Floquet margins of a shipped controller (its schedule's
    ``sampled_data``), by speed; {} for any other FMU."""
    name = _DESIGN_FILES.get(Path(path).stem)
    folder = _design_folder(path) if name else None
    if folder is None or not (folder / name).is_file():
        return {}
    points = json.loads((folder / name).read_text())["points"]
    out = {}
    for p in points:
        if p["speed"] in speeds and p.get("sampled_data"):
            sd = p["sampled_data"]
            out[str(p["speed"])] = {k: sd.get(k) for k in ("gain_margin", "gain_margin_lower",
                                                          "delay_margin_s", "spectral_radius")}
            out[str(p["speed"])]["source"] = f"design/{name}"
    return out


def _montecarlo(evaluation, controllers, runs, fmu_dir, fmu_kind, fmi_version, target, client,
                bar=None):
    from .campaign.montecarlo import run_montecarlo, write_montecarlo
    from .campaign.summary import summarize
    for c in controllers:
        e = evaluation["controllers"][c.label]
        if bar is not None and c is not controllers[0]:
            bar.update(1)
        if e.get("contract"):
            continue
        try:
            sc = _scenario(MONTE_CARLO, c, fmu_dir, fmu_kind, fmi_version)
            mc = run_montecarlo(sc, runs=runs, client=client, progress=False)
            folder = write_montecarlo(mc, target / "montecarlo" / _slug(c.label), plots=False)
        except OrchestratorError as exc:
            e["montecarlo"] = dict(status="error", message=str(exc), runs=runs)
            continue
        s = summarize(mc)
        if bar is not None and c is controllers[-1]:
            bar.update(1)
        e["montecarlo"] = dict(status="completed", runs=runs, seed=s["seed"],
                               counts=s["status_counts"], folder=str(folder),
                               statistics=s["statistics"], failures=s["failures"][:5],
                               runs_per_second=s["runs_per_second"])


def _slug(label):
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in label)
