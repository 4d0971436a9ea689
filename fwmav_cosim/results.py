"""Writing a run's results: ``results.csv``, ``summary.json`` (with the metrics of
:mod:`metrics`) and the figures ``controls.png`` and ``tracking.png``."""

import json
import math
from pathlib import Path

import numpy as np

from .metrics import disturbance_metrics, has_disturbance, tracking_metrics, tracking_signals

__all__ = ["summary", "write_results", "plot_controls", "plot_tracking"]


def fmu_kinds_line(result):
    """What kind of FMU flew, in words: "portable FMUs" (no execution tool needed), "Python
    FMUs" (needsExecutionTool: they need a Python), or each role's."""
    needs = result.fmu_needs_tool
    if not needs:
        return ""
    if not any(needs.values()):
        return "portable FMUs (no Python needed)"
    if all(needs.values()):
        return "FMUs that need an execution tool (Python FMUs)"
    return "FMUs: " + ", ".join(f"{r} {'needs a tool' if n else 'portable'}" for r, n in needs.items())


def summary(result):
    """The ``summary.json`` content of a run, as a dict."""
    sc = result.scenario
    simulated = result.end_time - sc.start_time
    out = dict(
        scenario=sc.name, description=sc.description,
        source=str(sc.source) if sc.source else None,
        status=result.status, message=result.message,
        algorithm=sc.algorithm, stepping=sc.stepping, step=sc.step, record_step=sc.record_step,
        start_time=sc.start_time, stop_time=sc.stop_time, end_time=result.end_time,
        n_steps=result.n_steps, n_samples=int(len(result.time)),
        wall_time_s=result.wall_time,
        real_time_factor=(simulated / result.wall_time) if result.wall_time > 0 else None,
        fmus={r: dict(path=str(s.path), guid=result.fmu_guids.get(r),
                      needs_execution_tool=result.fmu_needs_tool.get(r))
              for r, s in sc.fmus.items()},
        command_line={k: v for k, v in sc.command_line.items() if k in ("fmu", "set")},
        warnings=list(result.warnings),
        data=list(getattr(result, "data_notes", [])),
        metrics=tracking_metrics(result),
    )
    if has_disturbance(sc):
        out["disturbance"] = disturbance_metrics(result)
    if result.error is not None:
        out["failed_fmu"] = dict(role=result.error.role, path=result.error.path,
                                 time=result.error.time, detail=result.error.detail)
    return out


def json_safe(obj):
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


RUN_FILES = ("results.csv", "summary.json", "controls.png", "tracking.png",
             "results_plot.png")
"""The files a run (and ``plot`` of its results.csv) writes into its folder."""


def remove_run_files(folder):
    """Remove an earlier run's files (:data:`RUN_FILES`) from ``folder``, so that it holds
    one run only: a run that writes no figure (it failed before its second sample, or
    ``--no-plots``) leaves none of the earlier run's behind."""
    for name in RUN_FILES:
        try:
            (Path(folder) / name).unlink()
        except FileNotFoundError:
            pass


def write_results(result, out_dir, plots=True, figures=None):
    """Write ``<out_dir>/<scenario>/results.csv``, ``summary.json`` and the figures.

    Parameters
    ----------
    result : RunResult
        Also a failed or diverged run: what was recorded is written.
    out_dir : str or pathlib.Path
        Parent directory; created if needed.
    plots : bool, optional
        Write ``controls.png`` and ``tracking.png`` (skipped if there are < 2 samples).
    figures : figures.FigureProcess, optional
        Draw them there (a process started before the run); in this process if it cannot.

    Returns
    -------
    pathlib.Path
        The scenario's result directory, holding this run's files only (an earlier run's
        :data:`RUN_FILES` are removed first).
    """
    target = Path(out_dir) / result.scenario.name
    target.mkdir(parents=True, exist_ok=True)
    remove_run_files(target)
    header = ",".join(["time [s]"] + [f"{c} [{u}]" if u else c
                                      for c, u in zip(result.columns, result.units)])
    table = np.column_stack([result.time, result.data]) if len(result.time) else \
        np.zeros((0, len(result.columns) + 1))
    np.savetxt(target / "results.csv", table, delimiter=",", header=header, comments="",
               fmt="%.10g")
    with open(target / "summary.json", "w") as fh:
        json.dump(json_safe(summary(result)), fh, indent=2)
        fh.write("\n")
    if plots and len(result.time) >= 2 and not (figures is not None and
                                                 figures.draw(result, target)):
        plot_controls(result, target / "controls.png")
        plot_tracking(result, target / "tracking.png")
    return target


def _figure(**kwargs):
    """A matplotlib Figure drawn straight to PNG: no pyplot (its import costs more than
    drawing), and fixed margins instead of tight_layout (which draws the figure once more
    to measure it: half the drawing time)."""
    from matplotlib.figure import Figure
    return Figure(**kwargs)


def _label_data(fig, result):
    """The "stand-in data" label of the FMUs that say so (``result.data_notes``), at the
    foot of a figure, as the design figures carry it."""
    notes = getattr(result, "data_notes", [])
    if notes:
        # below the time axis' label: the axes move up to leave it its own band
        fig.subplots_adjust(bottom=fig.subplotpars.bottom + 0.045)
        fig.text(0.5, 0.005, "; ".join(notes), ha="center", va="bottom", fontsize=6,
                 color="C3", wrap=True)


def plot_controls(result, path):
    """Controls vs time in the style of the paper's Fig. 5: f [Hz], phi0 and alpha0 [deg].

    Parameters
    ----------
    result : RunResult
    path : str or pathlib.Path
        PNG file to write.
    """
    t = result.time
    fig = _figure(figsize=(6.4, 6.4))
    axes = fig.subplots(3, 1, sharex=True)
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
    fig.subplots_adjust(left=0.13, right=0.97, top=0.94, bottom=0.09, hspace=0.12)
    _label_data(fig, result)
    fig.savefig(path, dpi=120)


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
    sig = tracking_signals(result)
    fig = _figure(figsize=(6.4, 5.6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = result.time
    sc = result.scenario
    instantaneous = sc.stepping != "events" or sc.record_step
    if sig is not None:
        if instantaneous:
            for name, color, label in (("plant.vx", "C0", r"$v_x$"), ("plant.vz", "C1", r"$v_z$")):
                y = result.column(name)
                if y is not None:
                    ax1.plot(t, y, color=color, lw=0.5, alpha=0.4,
                             label=f"{label} within the wingbeat")
            chi = result.column("plant.chi")
            if chi is not None:
                ax2.plot(t, np.degrees(chi), color="C0", lw=0.5, alpha=0.4,
                         label=r"$\chi$ within the wingbeat")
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
    fig.subplots_adjust(left=0.12, right=0.97, top=0.94, bottom=0.1, hspace=0.1)
    _label_data(fig, result)
    fig.savefig(path, dpi=120)
