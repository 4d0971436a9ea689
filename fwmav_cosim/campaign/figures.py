"""A campaign's figures: Monte Carlo histograms and scatter plots, and per metric the Sobol'
indices (bars of S1 and ST with their confidence intervals) or the Morris screening
(mu* against sigma). Every axis names its column with its unit (from the runs table's
schema); the figures of FMUs on stand-in data say so."""

import math

from .summary import campaign_metrics, column_label, column_unit

__all__ = ["plot_montecarlo", "plot_sensitivity", "figure_note"]

_STATUS_COLORS = {"completed": "C0", "diverged": "C3", "failed": "k", "error": "k", "lost": "k"}


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def figure_note(notes):
    """The stand-in label of the figures, or "" (``notes``: ``"<FMU file>: <description>"``
    of the FMUs on stand-in data, :func:`fwmav_cosim.master.stand_in_notes`)."""
    if not notes:
        return ""
    files = ", ".join(n.split(":")[0] for n in notes)
    return (f"stand-in data ({files}): hawkmoth-like stand-ins, not the paper's values "
            "(docs/model.md section 4)")


def _finish(fig, note, path):
    if note:
        fig.text(0.5, 0.005, note[:160], ha="center", va="bottom", fontsize=7, color="0.35")
    fig.tight_layout(rect=(0, 0.03 if note else 0, 1, 1))
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)


def plot_montecarlo(result, target, note=""):
    """``histograms.png`` (each metric over the completed runs) and ``scatter.png`` (rms vx
    error, max chi error and, for gusts, the peak vx deviation against each sampled
    parameter, coloured by status) in ``target``."""
    _histograms(result, target, note)
    if result.names:
        _scatter(result, target, note)


def _histograms(result, target, note):
    plt = _pyplot()
    keys = campaign_metrics(result)
    ok = [r for r in result.rows if r["status"] == "completed"]
    ncol = 3
    nrow = max(1, math.ceil(len(keys) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3 * nrow), squeeze=False)
    for ax, k in zip(axes.flat, keys):
        v = [r.get(k) for r in ok if r.get(k) is not None and math.isfinite(r.get(k))]
        if v:
            ax.hist(v, bins=max(5, min(30, len(v) // 2)), color="C0", alpha=0.8)
        ax.set_title(column_label(result, k), fontsize=9)
        ax.set_xlabel(column_label(result, k), fontsize=8)
        ax.set_ylabel("runs")
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    fig.suptitle(f"{result.scenario.name}: {len(ok)}/{len(result.rows)} runs completed")
    _finish(fig, note, target / "histograms.png")


def _scatter(result, target, note):
    plt = _pyplot()
    keys = campaign_metrics(result)
    ys = [k for k in ("rms_vx_error", "max_abs_chi_error_deg", "peak_vx_error") if k in keys]
    ys = ys or keys[:3]
    if not ys:
        return
    names = result.names
    fig, axes = plt.subplots(len(ys), len(names), figsize=(3.2 * len(names), 2.8 * len(ys)),
                             squeeze=False)
    for j, name in enumerate(names):
        for i, y in enumerate(ys):
            ax = axes[i, j]
            for status, color in _STATUS_COLORS.items():
                pts = [(r[name], r.get(y)) for r in result.rows if r["status"] == status
                       and r.get(y) is not None and math.isfinite(r.get(y))]
                if pts:
                    ax.scatter(*zip(*pts), s=10, color=color, label=status)
            if i == len(ys) - 1:
                ax.set_xlabel(column_label(result, name), fontsize=9)
            if j == 0:
                ax.set_ylabel(column_label(result, y), fontsize=9)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{result.scenario.name}: metrics vs sampled parameters")
    _finish(fig, note, target / "scatter.png")


def plot_sensitivity(result, analysis, target, note=""):
    """One figure per metric with indices in ``target``: ``sobol_<metric>.png`` or
    ``morris_<metric>.png``. Returns the files written."""
    written = []
    for metric, entry in analysis["metrics"].items():
        if entry.get("indices") is None:
            continue
        path = target / f"{analysis['method']}_{metric}.png"
        if analysis["method"] == "sobol":
            _sobol_bars(result, analysis, metric, entry, path, note)
        else:
            _morris_plane(result, analysis, metric, entry, path, note)
        written.append(path)
    return written


def _sobol_bars(result, analysis, metric, entry, path, note):
    import numpy as np
    plt = _pyplot()
    names = analysis["parameters"]
    ix = entry["indices"]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(names) + 2), 3.6))
    for offset, key, label, color in ((-0.18, "S1", "first order S1", "C0"),
                                      (0.18, "ST", "total ST", "C1")):
        values = [ix[n][key] for n in names]
        half = [ix[n][f"{key}_conf"] for n in names]
        ax.bar(x + offset, values, 0.36, yerr=half, capsize=3, color=color, label=label)
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xticks(x, [column_label(result, n) for n in names], rotation=20, ha="right",
                  fontsize=8)
    ax.set_ylabel("Sobol' index [-] (share of the variance)")
    ax.set_title(f"{result.scenario.name}, {column_label(result, metric)}: Sobol' indices, "
                 f"{entry['runs']} runs (N = {analysis['samples']}), "
                 f"{analysis['confidence']:.0%} intervals", fontsize=9)
    ax.legend(fontsize=8)
    _finish(fig, note, path)


def _morris_plane(result, analysis, metric, entry, path, note):
    plt = _pyplot()
    unit = column_unit(result, metric)
    names = analysis["parameters"]
    ix = entry["indices"]
    fig, ax = plt.subplots(figsize=(5.6, 4.2))
    for k, n in enumerate(names):
        ax.errorbar(ix[n]["mu_star"], ix[n]["sigma"], xerr=ix[n]["mu_star_conf"], fmt="o",
                    color=f"C{k % 10}", capsize=3, label=n)
    top = max([ix[n]["mu_star"] + ix[n]["mu_star_conf"] for n in names] + [1e-300])
    ax.plot([0, top], [0, top], color="0.6", lw=0.8, ls="--")
    ax.set_xlabel(f"mu* [{unit}] (mean |elementary effect| over the range)" if unit else
                  "mu* (mean |elementary effect| over the range)")
    ax.set_ylabel(f"sigma [{unit}]" if unit else "sigma")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.set_title(f"{result.scenario.name}, {column_label(result, metric)}: Morris, "
                 f"{analysis['samples']} trajectories, {entry['runs']} runs", fontsize=9)
    ax.legend(fontsize=7)
    _finish(fig, note, path)
