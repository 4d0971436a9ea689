"""The metrics of a run, from its recorded columns and its scenario only (no FMU internals):
the tracking metrics and the disturbance-rejection figures. ``results`` (summary.json,
figures), the CLI and Monte Carlo all take them from here.

**Tracking signals.** When the plant's own wingbeat means (``plant.vx_mean``,
``plant.vz_mean``, ``plant.chi_mean``: means over the last completed wingbeat, from the
plant's internal integration) were recorded, they are used, in both stepping modes; this is
what the controller sees. Otherwise the instantaneous signals are averaged over a trailing
window in which psi spans 2 pi (:func:`wingbeat_average`), which needs fixed-step data.
``metrics.source`` says which. Without a recorded ``controller.chi_ref`` the reference pitch
is the contract's formula (:func:`chi_reference`).

**Disturbance figures.** Peak deviations and recovery times after a gust. The gust's timing comes from the scenario's ``[disturbance]`` table when it gives
``start_time`` / ``end_time``, else from the recorded wind outputs (``<wind role>.wind_x``,
``.wind_z``): the gust starts at the first communication point with a non-zero wind and ends
at the first one after the last non-zero sample (the plant sees the wind that the source
held over each step, so these are the instants the plant's inputs change; with event
stepping they lie within one step, about 21 ms, of the FMU's nominal times).

``[disturbance]`` keys (all optional): ``wind_role`` (default: the role feeding
``plant.wind_x`` / ``plant.wind_z``, else ``wind``), ``start_time``, ``end_time`` (s),
``vx_tolerance`` (m/s, default 0.02, the recovery band).
"""

import math

import numpy as np

__all__ = ["METRICS_FROM_TIME", "chi_reference", "wingbeat_average", "tracking_signals",
           "event_signals",
           "tracking_errors", "tracking_metrics", "DEFAULT_VX_TOLERANCE", "wind_role",
           "has_disturbance", "gust_window", "recovery_time", "disturbance_metrics"]

METRICS_FROM_TIME = 1.0
"""float: metrics ignore the first second (s after start_time), the initial transient."""

CHI_REF_HOVER = math.radians(70.0)
CHI_REF_SLOPE = math.radians(20.0)


def chi_reference(vx_ref):
    """The contract's reference pitch: chi_ref = 70 deg - 20 deg/(m/s) * vx_ref, rad
    (docs/interface.md, the controller's ``chi_ref``; paper Eq. 7 with the stand-in trims)."""
    return CHI_REF_HOVER - CHI_REF_SLOPE * vx_ref


def wingbeat_average(time, psi, values):
    """Trailing moving average over one wingbeat (a window in which psi spans 2 pi).

    Parameters
    ----------
    time : array_like
        Sample times, s, increasing.
    psi : array_like
        Wing phase at the samples, rad (non-decreasing).
    values : array_like
        Signal at the samples.

    Returns
    -------
    numpy.ndarray
        At sample i, the trapezoidal mean of ``values`` over [t*, t_i], where psi(t*) =
        psi_i - 2 pi (linear interpolation); NaN where less than one wingbeat has elapsed.

    Notes
    -----
    .. math:: \\bar y(t_i) = \\frac{1}{t_i - t^*} \\int_{t^*}^{t_i} y\\,dt, \\quad
              \\psi(t^*) = \\psi(t_i) - 2\\pi
    """
    t = np.asarray(time, float)
    p = np.maximum.accumulate(np.asarray(psi, float))
    y = np.asarray(values, float)
    out = np.full_like(y, np.nan)
    if len(t) < 2:
        return out
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])
    target = p - 2.0 * math.pi
    ok = target >= p[0]
    t_star = np.interp(target[ok], p, t)
    i_star = np.interp(t_star, t, integral)
    width = t[ok] - t_star
    with np.errstate(invalid="ignore", divide="ignore"):
        out[ok] = np.where(width > 0, (integral[ok] - i_star) / width, np.nan)
    return out


def tracking_signals(result):
    """Wingbeat-averaged vx, vz, chi and the references, as used by the metrics and plots.

    Parameters
    ----------
    result : RunResult

    Returns
    -------
    dict or None
        Keys ``time``, ``vx``, ``vz``, ``chi``, ``vx_ref``, ``chi_ref`` (arrays, SI) and
        ``source`` (str); None if the plant's velocities were not recorded.
    """
    col = result.column
    t = result.time
    means = [col("plant.vx_mean"), col("plant.vz_mean"), col("plant.chi_mean")]
    if all(m is not None for m in means):
        vx, vz, chi = (np.array(m, dtype=float) for m in means)
        source = "plant wingbeat means (plant.vx_mean, plant.vz_mean, plant.chi_mean)"
        psi = col("plant.psi")
        if psi is not None and len(psi):
            # before a full wingbeat has been flown the plant's means cover less than one
            # (docs/interface.md): not a wingbeat mean yet, left out of metrics and plots
            early = psi - psi[0] < 2 * np.pi - 1e-9
            for m in (vx, vz, chi):
                m[early] = np.nan
    elif all(col(n) is not None for n in ("plant.vx", "plant.vz", "plant.chi", "plant.psi")):
        psi = col("plant.psi")
        vx, vz, chi = (wingbeat_average(t, psi, col(n))
                       for n in ("plant.vx", "plant.vz", "plant.chi"))
        source = "moving average over one wingbeat (psi span 2 pi) of the recorded samples"
    else:
        return None
    vx_ref = col("reference.vx_ref")
    if vx_ref is None:
        vx_ref = col("controller.vx_ref")
    if vx_ref is None:
        vx_ref = np.zeros_like(t)
    chi_ref = col("controller.chi_ref")
    if chi_ref is None:
        chi_ref = chi_reference(vx_ref)
        source += "; chi_ref from the contract formula 70 deg - 20 deg/(m/s) * vx_ref"
    return dict(time=t, vx=vx, vz=vz, chi=chi, vx_ref=vx_ref, chi_ref=chi_ref, source=source)


def event_signals(result):
    """:func:`tracking_signals` at the rows of the run's own communication points only
    (``result.events``): the metrics' samples, the same whatever ``record_step`` added."""
    sig = tracking_signals(result)
    events = getattr(result, "events", None)
    if sig is None or events is None or len(events) != len(result.time) or events.all():
        return sig
    return {k: (v[events] if isinstance(v, np.ndarray) and len(v) == len(events) else v)
            for k, v in sig.items()}


def tracking_errors(sig):
    """The tracking errors of :func:`tracking_signals`: (t, vx - vx_ref [m/s], vz [m/s],
    chi - chi_ref [deg]), NaN where the signals are not wingbeat means yet."""
    return (sig["time"], sig["vx"] - sig["vx_ref"], sig["vz"],
            np.degrees(sig["chi"] - sig["chi_ref"]))


def _rms(t, e):
    if len(t) < 2 or t[-1] <= t[0]:
        return float(np.sqrt(np.mean(e ** 2))) if len(e) else None
    return float(np.sqrt(np.trapezoid(e ** 2, t) / (t[-1] - t[0])))


def tracking_metrics(result, from_time=None):
    """Tracking metrics of a run, from the wingbeat-averaged signals.

    Parameters
    ----------
    result : RunResult
    from_time : float, optional
        Only samples at t >= from_time count; None means start_time + 1 s.

    Returns
    -------
    dict
        ``max_abs_vx_error``, ``rms_vx_error`` (m/s), ``max_abs_vz``, ``rms_vz`` (m/s),
        ``max_abs_chi_error_deg``, ``rms_chi_error_deg`` (deg), ``from_time``, ``source``,
        ``n_samples`` (the wingbeat-mean samples they come from: the run's own communication
        points at t >= from_time, never the extra ``record_step`` points) and ``warning``
        (None, or why the figures mean little or are missing: a single sample, or none
        after ``from_time``); the metric values are None when there are no samples after
        ``from_time``.
    """
    if from_time is None:
        from_time = result.scenario.start_time + METRICS_FROM_TIME
    sig = event_signals(result)
    keys = ["max_abs_vx_error", "rms_vx_error", "max_abs_vz", "rms_vz",
            "max_abs_chi_error_deg", "rms_chi_error_deg"]
    metrics = dict.fromkeys(keys)
    metrics.update(from_time=from_time, n_samples=0, warning=None)
    if sig is None:
        metrics["source"] = "not available (plant velocities not recorded)"
        return metrics
    metrics["source"] = sig["source"]
    t, ev, ez, ec = tracking_errors(sig)
    sel = (t >= from_time) & np.isfinite(ev) & np.isfinite(ez) & np.isfinite(ec)
    metrics["n_samples"] = int(np.count_nonzero(sel))
    if not np.any(sel):
        if np.any(t >= from_time):
            metrics["warning"] = (f"no tracking metrics: no wingbeat-mean sample at t >= "
                                  f"{from_time:g} s is finite")
        else:
            last = f"; its last is at t = {float(t[-1]):.6g} s" if len(t) else ""
            metrics["warning"] = (f"no tracking metrics: the run has no wingbeat-mean sample "
                                  f"at t >= {from_time:g} s (they count from "
                                  f"{METRICS_FROM_TIME:g} s after the start{last}): a longer "
                                  "run gives them")
        return metrics
    if metrics["n_samples"] == 1:
        metrics["warning"] = (f"the tracking metrics come from a single wingbeat-mean sample "
                              f"(t = {float(t[sel][0]):.6g} s; they count from t >= "
                              f"{from_time:g} s): a longer run gives meaningful figures")
    ts = t[sel]
    for name, e in (("vx_error", ev), ("vz", ez), ("chi_error_deg", ec)):
        es = e[sel]
        metrics[f"max_abs_{name}"] = float(np.max(np.abs(es)))
        metrics[f"rms_{name}"] = _rms(ts, es)
    return metrics


DEFAULT_VX_TOLERANCE = 0.02
"""float: m/s, |vx_mean - vx_ref| band that counts as recovered."""

_ACTIVE = 1e-12     # m/s: a recorded wind above this is "on"


def wind_role(scenario):
    """The role whose outputs disturb the plant, or None.

    ``[disturbance] wind_role`` if given; else the role connected to ``plant.wind_x`` or
    ``plant.wind_z``; else a role named ``wind``.
    """
    d = scenario.disturbance or {}
    if d.get("wind_role"):
        return d["wind_role"]
    for c in scenario.connections:
        if c.dst_role == "plant" and c.dst_var in ("wind_x", "wind_z"):
            return c.src_role
    return "wind" if "wind" in scenario.fmus else None


def has_disturbance(scenario):
    """True if the scenario has a ``[disturbance]`` table or a wind role."""
    return scenario.disturbance is not None or wind_role(scenario) is not None


def gust_window(result):
    """When the gust acts: (start, end, source).

    Returns
    -------
    start : float or None
        s; None if no timing is given and the recorded wind is zero throughout.
    end : float or None
        s; None if the gust lasts to the end of the run.
    source : str
        Where the timing came from.
    """
    sc = result.scenario
    d = sc.disturbance or {}
    start, end = d.get("start_time"), d.get("end_time")
    if start is not None:
        return start, end, "scenario [disturbance] table"
    role = wind_role(sc)
    cols = [result.column(f"{role}.{v}") for v in ("wind_x", "wind_z")] if role else []
    cols = [c for c in cols if c is not None]
    if not cols or not len(result.time):
        return None, end, "no wind recorded"
    magnitude = np.max(np.abs(np.column_stack(cols)), axis=1)
    active = np.flatnonzero(magnitude > _ACTIVE)
    if not len(active):
        return None, end, f"recorded {role}.wind_x/wind_z: zero throughout"
    t = result.time
    start = float(t[active[0]])
    if end is None and active[-1] + 1 < len(t):
        end = float(t[active[-1] + 1])
    return start, end, f"recorded {role}.wind_x/wind_z (first / after last non-zero sample)"


def recovery_time(t, error, tolerance, a, b, b_is_run_end):
    """Time after ``a`` from which ``|error| <= tolerance`` holds up to ``b``.

    Parameters
    ----------
    t, error : numpy.ndarray
        Samples (finite).
    tolerance : float
    a, b : float
        The window, s.
    b_is_run_end : bool
        True if ``b`` is the end of the run: a violation at the last sample then means
        "not recovered" (as it does for the last sample before a gust's end).

    Returns
    -------
    float or None
        0 if the error never left the band in the window; None if it had not come back
        into it (for good) by ``b``.
    """
    sel = (t >= a) & (t <= b)
    ts, es = t[sel], np.abs(error[sel])
    if not len(ts):
        return None
    bad = np.flatnonzero(es > tolerance)
    if not len(bad):
        return 0.0
    k = bad[-1]
    if k + 1 >= len(ts):
        return None
    return float(ts[k + 1] - a)


def _peak(t, e, sel):
    if not np.any(sel):
        return None, None
    i = np.flatnonzero(sel)[np.argmax(np.abs(e[sel]))]
    return float(e[i]), float(t[i])


def disturbance_metrics(result, tolerance=None):
    """Peak deviations and recovery times of a run after its gust.

    Parameters
    ----------
    result : RunResult
    tolerance : float, optional
        Recovery band on ``|vx_mean - vx_ref|``, m/s; None means the scenario's
        ``[disturbance] vx_tolerance`` or :data:`DEFAULT_VX_TOLERANCE`.

    Returns
    -------
    dict
        ``gust_start``, ``gust_end`` (s; None: lasts to the end), ``timing_source``;
        from the gust's start to the end of the run, the signed peak of each deviation and
        its time: ``peak_vx_error`` (wingbeat-mean vx - vx_ref, m/s), ``peak_vz`` (m/s),
        ``peak_chi_error_deg`` (deg), and ``*_time``; ``pre_gust_max_abs_vx_error`` (m/s, the
        second before the gust, for comparison); ``recovery_time_after_start`` (s: from the
        gust's start until vx stays within the band, up to the gust's end or the run's end)
        and ``recovery_time_after_end`` (s: from the gust's end to the run's end; None for
        a lasting gust); None where it did not recover; ``vx_tolerance``; ``note``.
    """
    sc = result.scenario
    if tolerance is None:
        tolerance = (sc.disturbance or {}).get("vx_tolerance") or DEFAULT_VX_TOLERANCE
    start, end, source = gust_window(result)
    out = dict(wind_role=wind_role(sc), gust_start=start, gust_end=end, timing_source=source,
               vx_tolerance=tolerance, peak_vx_error=None, peak_vx_error_time=None,
               peak_vz=None, peak_vz_time=None, peak_chi_error_deg=None,
               peak_chi_error_deg_time=None, pre_gust_max_abs_vx_error=None,
               recovery_time_after_start=None, recovery_time_after_end=None, note="")
    sig = event_signals(result)
    if sig is None or start is None:
        out["note"] = "no gust found" if sig is not None else "plant velocities not recorded"
        return out
    t, ev, ez, ec = tracking_errors(sig)
    ok = np.isfinite(ev) & np.isfinite(ez) & np.isfinite(ec)
    t, ev, ez, ec = t[ok], ev[ok], ez[ok], ec[ok]
    if not len(t):
        out["note"] = "no finite samples"
        return out
    run_end = float(t[-1])
    after = t >= start
    for key, e in (("peak_vx_error", ev), ("peak_vz", ez), ("peak_chi_error_deg", ec)):
        out[key], out[f"{key}_time"] = _peak(t, e, after)
    before = (t >= start - 1.0) & (t < start)
    if np.any(before):
        out["pre_gust_max_abs_vx_error"] = float(np.max(np.abs(ev[before])))
    ends_in_run = end is not None and end < run_end
    out["recovery_time_after_start"] = recovery_time(
        t, ev, tolerance, start, end if ends_in_run else run_end, not ends_in_run)
    if ends_in_run:
        out["recovery_time_after_end"] = recovery_time(t, ev, tolerance, end, run_end, True)
    notes = []
    if result.status != "completed":
        notes.append(f"run {result.status} at t = {result.end_time:.6g} s")
    if out["recovery_time_after_start"] is None:
        notes.append("vx not back within the band before the gust's end" if ends_in_run
                     else "vx not back within the band by the end of the run")
    if ends_in_run and out["recovery_time_after_end"] is None:
        notes.append("vx not back within the band by the end of the run")
    out["note"] = "; ".join(notes)
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in out.items()}
