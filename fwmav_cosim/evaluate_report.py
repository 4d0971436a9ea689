"""The report of ``fwmav-cosim evaluate``: ``report.md`` (one table setting the controllers
side by side, what failed and why) and its figures (tracking overlaid, the gust responses,
the Monte Carlo spread, the margins against speed)."""

import math
from pathlib import Path

__all__ = ["write_report", "report_table", "FIGURES"]

FIGURES = ("tracking.png", "gusts.png", "montecarlo.png", "margins.png")

_TRACKING_ROWS = (("max_abs_vx_error", "max \\|vx - vx_ref\\|", "m/s", "{:.4f}"),
                  ("rms_vx_error", "RMS vx - vx_ref", "m/s", "{:.4f}"),
                  ("max_abs_vz", "max \\|vz\\|", "m/s", "{:.4f}"),
                  ("rms_vz", "RMS vz", "m/s", "{:.4f}"),
                  ("max_abs_chi_error_deg", "max \\|chi - chi_ref\\|", "deg", "{:.3f}"),
                  ("rms_chi_error_deg", "RMS chi - chi_ref", "deg", "{:.3f}"))
_GUST_ROWS = (("peak_vx_error", "peak vx - vx_ref", "m/s", "{:+.4f}"),
              ("peak_vz", "peak vz", "m/s", "{:+.4f}"),
              ("peak_chi_error_deg", "peak chi - chi_ref", "deg", "{:+.3f}"),
              ("recovery_time_after_start", "recovery after the gust's start", "s", "{:.2f}"),
              ("recovery_time_after_end", "recovery after the gust's end", "s", "{:.2f}"))
_MC_ROWS = (("max_abs_vx_error", "max \\|vx - vx_ref\\|", "m/s", "{:.4f}"),
            ("max_abs_vz", "max \\|vz\\|", "m/s", "{:.4f}"),
            ("max_abs_chi_error_deg", "max \\|chi - chi_ref\\|", "deg", "{:.3f}"))
_MARGIN_ROWS = (("gain_margin", "gain margin (upper)", "", "{:.3f}"),
                ("gain_margin_lower", "gain margin (lower)", "", "{:.4f}"),
                ("delay_margin_s", "delay margin", "ms", "{:.3f}"))


def _fmt(value, fmt, scale=1.0):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return fmt.format(value * scale)


def _test_cell(test, key, fmt, kind):
    if test is None:
        return "-"
    if test.get("status") != "completed":
        return f"**{test.get('status')}**"
    block = test.get("metrics" if kind == "tracking" else "disturbance") or {}
    return _fmt(block.get(key), fmt)


def report_table(evaluation):
    """The side-by-side table of ``report.md``, as a list of Markdown lines."""
    from .evaluate import SUITE
    labels = list(evaluation["controllers"])
    ctrl = evaluation["controllers"]
    head = ["| | " + " | ".join(f"**{lab}**" if ctrl[lab].get("under_test") else lab
                                 for lab in labels) + " |",
            "|---|" + "---|" * len(labels)]
    lines = list(head)

    def section(title):
        lines.append(f"| *{title}* |" + " |" * len(labels))

    for item in SUITE:
        if item.name not in evaluation["suite"]:
            continue
        section(f"{item.name}: {item.title}")
        rows = _TRACKING_ROWS if item.kind == "tracking" else _GUST_ROWS
        for key, name, unit, fmt in rows:
            cells = [_test_cell(ctrl[lab].get("tests", {}).get(item.name), key, fmt, item.kind)
                     for lab in labels]
            lines.append(f"| {name} [{unit}] | " + " | ".join(cells) + " |")
    section("hover Monte Carlo: mean ± sd (worst) over the completed runs")
    lines.append("| completed runs | " + " | ".join(
        (f"{mc['counts'].get('completed', 0)} of {mc['runs']}" if mc.get("status") == "completed"
         else f"**{mc.get('status')}**") if (mc := ctrl[lab].get("montecarlo")) else "-"
        for lab in labels) + " |")
    for key, name, unit, fmt in _MC_ROWS:
        cells = []
        for lab in labels:
            mc = ctrl[lab].get("montecarlo") or {}
            st = (mc.get("statistics") or {}).get(key) or {}
            cells.append("-" if st.get("mean") is None else
                         f"{_fmt(st['mean'], fmt)} ± {_fmt(st['std'], fmt)} "
                         f"({_fmt(st['max'], fmt)})")
        lines.append(f"| {name} [{unit}] | " + " | ".join(cells) + " |")
    speeds = sorted({m.get("speed") for lab in labels for m in ctrl[lab].get("margins", [])
                     if m.get("speed") is not None})
    for speed in speeds:
        section(f"margins by flight at {speed:g} m/s ± resolution (design's Floquet margin)")
        for key, name, unit, fmt in _MARGIN_ROWS:
            scale = 1e3 if unit == "ms" else 1.0
            cells = []
            for lab in labels:
                m = next((m for m in ctrl[lab].get("margins", []) if m.get("speed") == speed),
                         None)
                if m is None:
                    cells.append("-")
                    continue
                if m.get("status") == "error":
                    cells.append("**error**")
                    continue
                beyond = (m.get("beyond") or {}).get(key)
                if beyond is not None:      # the search's cap reached: stable throughout
                    from .margins import DELAY_CAP_BEATS, GAIN_CAP
                    cells.append({"gain_margin": f"> {GAIN_CAP:g}",
                                  "gain_margin_lower": f"< 1/{GAIN_CAP:g}",
                                  "delay_margin_s": f"> {DELAY_CAP_BEATS:g} wingbeats"}[key])
                    continue
                cell = _fmt(m.get(key), fmt, scale)
                res = (m.get("resolution") or {}).get(key)
                if res is not None and cell != "-":
                    cell += f" ± {_fmt(res, '{:.1g}', scale)}"
                design = (ctrl[lab].get("design_margins") or {}).get(str(speed), {})
                if design.get(key) is not None:
                    cell += f" ({_fmt(design[key], fmt, scale)})"
                cells.append(cell)
            lines.append(f"| {name}{f' [{unit}]' if unit else ''} | " + " | ".join(cells)
                         + " |")
    return lines


def _failures(evaluation):
    from .evaluate import _problems
    lines = []
    for label in evaluation["controllers"]:
        for p in _problems(evaluation, label, full=True):
            head, _, rest = p.partition("\n")
            lines.append(f"- **{label}**: {head}")
            if rest.strip():
                lines += ["", "  ```", *("  " + ln for ln in rest.splitlines()), "  ```", ""]
    return lines


def write_report(evaluation, target):
    """Write ``report.md`` and :data:`FIGURES` into ``target``; returns the report's path."""
    target = Path(target)
    figures = _figures(evaluation, target)
    notes = evaluation.get("data") or []
    lines = [f"# Evaluation of {Path(evaluation['controller']).name}", "",
             f"Controllers: {', '.join(evaluation['controllers'])} (the one under test in "
             f"bold). Suite: {', '.join(evaluation['suite'])}; the hover Monte Carlo; margins "
             "measured by flight, the FMU a black box (docs/evaluate.md). "
             f"{'Quick suite. ' if evaluation.get('quick') else ''}"
             f"Wall time {evaluation.get('wall_time_s', 0):.1f} s.", ""]
    if notes:
        lines += ["**Stand-in data.** " + " ".join(notes), ""]
    lines += report_table(evaluation) + [""]
    lines += ["Tracking metrics: wingbeat means, t >= 1 s. Gust figures: from the gust's start; "
              "recovery: |vx - vx_ref| back within the scenario's band for good. Margins: "
              "the plant receives u0 + g (u - u0) (gain) or every command d later (delay); "
              "the resolution is half the final bracket; in parentheses the design stage's "
              "Floquet margin where the controller has one.", ""]
    failures = _failures(evaluation)
    lines += ["## What failed", ""] + (failures or ["Nothing: every test completed."]) + [""]
    for e in evaluation["controllers"].values():
        for w in e.get("warnings") or []:
            lines.append(f"- contract warning ({Path(e['path']).name}): {w}")
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    path = target / "report.md"
    path.write_text("\n".join(lines))
    return path


# ---------------------------------------------------------------- figures
def _figures(evaluation, target):
    """Draw :data:`FIGURES` that have data into ``target``; their names."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    note = " ".join(evaluation.get("data") or [])
    done = []
    for name, make in zip(FIGURES, (_tracking_figure, _gusts_figure, _montecarlo_figure,
                                    _margins_figure)):
        fig = make(evaluation, plt)
        if fig is None:
            continue
        if note:
            fig.text(0.01, 0.005, note, fontsize=6, color="0.4", va="bottom", wrap=True)
        fig.tight_layout(rect=(0, 0.03 if note else 0, 1, 1))
        fig.savefig(target / name, dpi=110)
        plt.close(fig)
        done.append(name)
    return done


def _tracking_figure(evaluation, plt):
    """speed_profile overlaid: the wingbeat-mean vx with vx_ref, chi - chi_ref.
    None if there is nothing to draw."""
    labels = list(evaluation["controllers"])
    ctrl = evaluation["controllers"]
    traces = [(lab, (ctrl[lab].get("tests", {}).get("speed_profile") or {}).get("trace"))
              for lab in labels]
    if any(t for _, t in traces):
        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        ref_drawn = False
        for lab, t in traces:
            if not t:
                continue
            axes[0].plot(t["time"], t["vx"], lw=1, label=lab)
            if not ref_drawn:
                axes[0].plot(t["time"], t["vx_ref"], "k--", lw=0.8, label="vx_ref")
                ref_drawn = True
            axes[1].plot(t["time"], t["chi_error_deg"], lw=1, label=lab)
        axes[0].set_ylabel("vx, wingbeat mean [m/s]")
        axes[1].set_ylabel("chi - chi_ref [deg]")
        axes[1].set_xlabel("time [s]")
        axes[0].legend(fontsize=7)
        axes[0].set_title("speed_profile: tracking (wingbeat means)")
        return fig
    return None


def _gusts_figure(evaluation, plt):
    """vx - vx_ref of each gust scenario, the controllers overlaid.
    None if there is nothing to draw."""
    labels = list(evaluation["controllers"])
    ctrl = evaluation["controllers"]
    gusts = [n for n in evaluation["suite"] if n.startswith("gust")]
    if gusts:
        fig, axes = plt.subplots(2, 2, figsize=(9, 6), squeeze=False)
        for ax, name in zip(axes.flat, gusts):
            for lab in labels:
                t = (ctrl[lab].get("tests", {}).get(name) or {}).get("trace")
                if t:
                    ax.plot(t["time"], t["vx_error"], lw=1, label=lab)
            ax.set_title(name, fontsize=9)
            ax.set_xlabel("time [s]")
            ax.set_ylabel("vx - vx_ref [m/s]")
        for ax in list(axes.flat)[len(gusts):]:
            ax.set_visible(False)
        if axes[0][0].get_legend_handles_labels()[0]:
            axes[0][0].legend(fontsize=7)
        return fig
    return None


def _montecarlo_figure(evaluation, plt):
    """The spread of the Monte Carlo metrics, a box per controller.
    None if there is nothing to draw."""
    labels = list(evaluation["controllers"])
    ctrl = evaluation["controllers"]
    rows = _MC_ROWS
    stats = [(lab, (ctrl[lab].get("montecarlo") or {}).get("statistics")) for lab in labels]
    if any(s for _, s in stats):
        fig, axes = plt.subplots(1, len(rows), figsize=(10, 3.6))
        for ax, (key, name, unit, _) in zip(axes, rows):
            boxes = []
            for lab, s in stats:
                st = (s or {}).get(key) or {}
                if st.get("n"):
                    boxes.append(dict(med=st["p50"], q1=st["p25"], q3=st["p75"],
                                      whislo=st["min"], whishi=st["max"], label=lab))
            if boxes:
                ax.bxp(boxes, showfliers=False)
                ax.tick_params(axis="x", labelrotation=20, labelsize=7)
            ax.set_ylabel(f"{name.replace(chr(92), '')} [{unit}]", fontsize=8)
        fig.suptitle("hover Monte Carlo: the same samples for every controller "
                     "(box: quartiles, whiskers: min and max)", fontsize=9)
        return fig
    return None


def _margins_figure(evaluation, plt):
    """The margins against speed: by flight (filled), the design's (open).
    None if there is nothing to draw."""
    labels = list(evaluation["controllers"])
    ctrl = evaluation["controllers"]
    if any(ctrl[lab].get("margins") for lab in labels):
        fig, axes = plt.subplots(1, 3, figsize=(10, 3.6))
        for k, (key, name, unit, _) in enumerate(_MARGIN_ROWS):
            scale = 1e3 if unit == "ms" else 1.0
            for j, lab in enumerate(labels):
                ms = [m for m in ctrl[lab].get("margins", []) if m.get(key) is not None]
                line, = axes[k].plot([m["speed"] for m in ms], [m[key] * scale for m in ms],
                                     "o-", label=f"{lab} (flight)")
                design = ctrl[lab].get("design_margins") or {}
                pts = [(float(s), d[key] * scale) for s, d in design.items()
                       if d.get(key) is not None]
                if pts:
                    axes[k].plot(*zip(*pts), "s", mfc="none", color=line.get_color(), ms=9,
                                 label=f"{lab} (design, Floquet)")
            axes[k].set_xlabel("reference speed [m/s]")
            axes[k].set_ylabel(f"{name}{f' [{unit}]' if unit else ' [-]'}")
        if axes[0].get_legend_handles_labels()[0]:
            axes[0].legend(fontsize=6)
        fig.suptitle("stability margins measured by flight (filled) and the design's "
                     "Floquet analysis (open)", fontsize=9)
        return fig
    return None
