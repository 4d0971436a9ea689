"""Writing a run's results: ``results.csv``, ``summary.json`` and the figures.

Tracking metrics are computed from wingbeat-averaged signals. When the plant's own
wingbeat means (``plant.vx_mean``, ``plant.vz_mean``, ``plant.chi_mean``: means over the last
completed wingbeat, from the plant's internal integration) were recorded, they are used, in
both stepping modes; this is what the controller sees. Otherwise the instantaneous signals
are averaged over a trailing window in which psi spans 2 pi (:func:`wingbeat_average`), which
needs fixed-step data. ``summary.json`` says which (``metrics.source``).
"""

import json
import math
from pathlib import Path

import numpy as np

from .master import CHI_REF_HOVER, CHI_REF_SLOPE

__all__ = ["wingbeat_average", "tracking_signals", "tracking_metrics", "summary",
           "write_results", "plot_controls", "plot_tracking"]

METRICS_FROM_TIME = 1.0
"""float: metrics ignore the first second (s after start_time), the initial transient."""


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
        chi_ref = CHI_REF_HOVER - CHI_REF_SLOPE * vx_ref
        source += "; chi_ref from the contract formula 70 deg - 20 deg/(m/s) * vx_ref"
    return dict(time=t, vx=vx, vz=vz, chi=chi, vx_ref=vx_ref, chi_ref=chi_ref, source=source)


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
        ``max_abs_chi_error_deg``, ``rms_chi_error_deg`` (deg), ``from_time`` and ``source``;
        the metric values are None when there are no samples after ``from_time``.
    """
    if from_time is None:
        from_time = result.scenario.start_time + METRICS_FROM_TIME
    sig = tracking_signals(result)
    keys = ["max_abs_vx_error", "rms_vx_error", "max_abs_vz", "rms_vz",
            "max_abs_chi_error_deg", "rms_chi_error_deg"]
    metrics = dict.fromkeys(keys)
    metrics["from_time"] = from_time
    if sig is None:
        metrics["source"] = "not available (plant velocities not recorded)"
        return metrics
    metrics["source"] = sig["source"]
    t = sig["time"]
    ev = sig["vx"] - sig["vx_ref"]
    ez = sig["vz"]
    ec = np.degrees(sig["chi"] - sig["chi_ref"])
    sel = (t >= from_time) & np.isfinite(ev) & np.isfinite(ez) & np.isfinite(ec)
    if not np.any(sel):
        return metrics
    ts = t[sel]
    for name, e in (("vx_error", ev), ("vz", ez), ("chi_error_deg", ec)):
        es = e[sel]
        metrics[f"max_abs_{name}"] = float(np.max(np.abs(es)))
        metrics[f"rms_{name}"] = _rms(ts, es)
    return metrics


def summary(result):
    """The ``summary.json`` content of a run, as a dict."""
    sc = result.scenario
    simulated = result.end_time - sc.start_time
    out = dict(
        scenario=sc.name, description=sc.description,
        source=str(sc.source) if sc.source else None,
        status=result.status, message=result.message,
        algorithm=sc.algorithm, stepping=sc.stepping, step=sc.step,
        start_time=sc.start_time, stop_time=sc.stop_time, end_time=result.end_time,
        n_steps=result.n_steps, n_samples=int(len(result.time)),
        wall_time_s=result.wall_time,
        real_time_factor=(simulated / result.wall_time) if result.wall_time > 0 else None,
        fmus={r: dict(path=str(s.path), guid=result.fmu_guids.get(r))
              for r, s in sc.fmus.items()},
        warnings=list(result.warnings),
        metrics=tracking_metrics(result),
    )
    from .disturbance import disturbance_metrics, has_disturbance
    if has_disturbance(sc):
        out["disturbance"] = disturbance_metrics(result)
    if result.error is not None:
        out["failed_fmu"] = dict(role=result.error.role, path=result.error.path,
                                 time=result.error.time, detail=result.error.detail)
    return out


def _json_safe(obj):
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_results(result, out_dir, plots=True):
    """Write ``<out_dir>/<scenario>/results.csv``, ``summary.json`` and the figures.

    Parameters
    ----------
    result : RunResult
        Also a failed or diverged run: what was recorded is written.
    out_dir : str or pathlib.Path
        Parent directory; created if needed.
    plots : bool, optional
        Write ``controls.png`` and ``tracking.png`` (skipped if there are < 2 samples).

    Returns
    -------
    pathlib.Path
        The scenario's result directory.
    """
    target = Path(out_dir) / result.scenario.name
    target.mkdir(parents=True, exist_ok=True)
    header = ",".join(["time [s]"] + [f"{c} [{u}]" if u else c
                                      for c, u in zip(result.columns, result.units)])
    table = np.column_stack([result.time, result.data]) if len(result.time) else \
        np.zeros((0, len(result.columns) + 1))
    np.savetxt(target / "results.csv", table, delimiter=",", header=header, comments="",
               fmt="%.10g")
    with open(target / "summary.json", "w") as fh:
        json.dump(_json_safe(summary(result)), fh, indent=2)
        fh.write("\n")
    if plots and len(result.time) >= 2:
        plot_controls(result, target / "controls.png")
        plot_tracking(result, target / "tracking.png")
    return target


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_controls(result, path):
    """Controls vs time in the style of the paper's Fig. 5: f [Hz], phi0 and alpha0 [deg].

    Parameters
    ----------
    result : RunResult
    path : str or pathlib.Path
        PNG file to write.
    """
    plt = _pyplot()
    t = result.time
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(6.4, 6.4))
    panels = [("f", "f [Hz]", 1.0), ("phi0", r"$\phi_0$ [deg]", 180 / math.pi),
              ("alpha0", r"$\alpha_0$ [deg]", 180 / math.pi)]
    for ax, (name, label, scale) in zip(axes, panels):
        y = result.column(f"controller.{name}")
        if y is not None:
            ax.plot(t, y * scale, drawstyle="steps-post", color="k", lw=1.0)
        else:
            ax.text(0.5, 0.5, f"controller.{name} not recorded", transform=ax.transAxes,
                    ha="center")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"{result.scenario.name}: wing kinematics commands ({result.status})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_tracking(result, path):
    """Tracking vs time in the style of the paper's Fig. 6.

    Upper panel: vx and vx_ref, vz and its 0 reference [m/s]; lower panel: chi and chi_ref
    [deg]. Thin lines are the instantaneous samples, thick lines the wingbeat averages.

    Parameters
    ----------
    result : RunResult
    path : str or pathlib.Path
        PNG file to write.
    """
    plt = _pyplot()
    sig = tracking_signals(result)
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(6.4, 5.6))
    t = result.time
    events = result.scenario.stepping == "events"
    if sig is not None:
        if not events:
            for name, color in (("plant.vx", "C0"), ("plant.vz", "C1")):
                y = result.column(name)
                if y is not None:
                    ax1.plot(t, y, color=color, lw=0.5, alpha=0.4)
            chi = result.column("plant.chi")
            if chi is not None:
                ax2.plot(t, np.degrees(chi), color="C0", lw=0.5, alpha=0.4)
        ax1.plot(t, sig["vx"], color="C0", lw=1.6, label=r"$v_x$ (wingbeat mean)")
        ax1.plot(t, sig["vx_ref"], "k--", lw=1.0, label=r"$v_{x,ref}$")
        ax1.plot(t, sig["vz"], color="C1", lw=1.6, label=r"$v_z$ (wingbeat mean)")
        ax1.plot(t, np.zeros_like(t), "k:", lw=1.0, label=r"$v_{z,ref} = 0$")
        ax2.plot(t, np.degrees(sig["chi"]), color="C0", lw=1.6, label=r"$\chi$ (wingbeat mean)")
        ax2.plot(t, np.degrees(sig["chi_ref"]), "k--", lw=1.0, label=r"$\chi_{ref}$")
        ax1.legend(fontsize=8, loc="best")
        ax2.legend(fontsize=8, loc="best")
    ax1.set_ylabel("velocity [m/s]")
    ax2.set_ylabel(r"$\chi$ [deg]")
    ax2.set_xlabel("time [s]")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
    ax1.set_title(f"{result.scenario.name}: tracking ({result.status})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
