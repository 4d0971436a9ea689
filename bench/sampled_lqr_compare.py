#!/usr/bin/env python
"""Side by side: the paper's continuous LQR (FwmavController) and the sampled-data LQR on the
periodic model (FwmavSampledLQR, fwmav_fmu/sampled_lqr.py), after `python build.py`.

- margins at every speed: spectral radius, gain margins (upper, lower), delay margin, read
  from gain_schedule.json (``sampled_data``) and sampled_lqr_schedule.json (``sampled_data``),
  both computed by fwmav_fmu.floquet.sampled_data_analysis;
- speed_profile tracking (max and RMS of the vx, vz, chi errors of the wingbeat means, t >= 1 s);
- the four gust scenarios (peak deviations, recovery time);
- the montecarlo_hover campaign (spread of the metrics, runs that diverged or failed);
- figures: tracking_both.png (both designs on one plot), margins_sampled_vs_continuous.png.

    python bench/sampled_lqr_compare.py [--out results/sampled_lqr_compare] [--runs 64]

Every flight goes through the orchestrator's CLI (``python -m fwmav_cosim run`` /
``montecarlo``); the sampled-data variants of the shipped scenarios are the same TOML files
with the controller FMU swapped (written into the output folder). Stand-in data: the numbers
are this model's with the stand-in coefficients, not the paper's.
"""
from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
SCENARIOS = ROOT / "fwmav_cosim" / "scenarios"
DESIGN = ROOT / "fmus" / "design"
GUSTS = ("gust_step_hover", "gust_cosine_hover", "gust_step_1ms", "gust_cosine_1ms")
DESIGNS = {"continuous": "FwmavController.fmu", "sampled": "FwmavSampledLQR.fmu"}


def variant(name, design, out):
    """The shipped scenario ``name`` with the controller of ``design``, as a TOML file in ``out``
    (FMU paths made absolute)."""
    text = (SCENARIOS / f"{name}.toml").read_text()
    text = text.replace('"../../fmus/', f'"{ROOT / "fmus"}/')
    if design == "sampled":
        assert "FwmavController.fmu" in text, name
        text = text.replace("FwmavController.fmu", DESIGNS["sampled"])
        text = text.replace(f'name = "{name}"', f'name = "{name}_sampled_lqr"', 1)
    path = out / "scenarios" / f"{name}_{design}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def run(name, design, out):
    from fwmav_cosim.cli import main
    scenario = variant(name, design, out)
    dest = out / "runs" / design
    code = main(["run", str(scenario), "--out", str(dest), "--quiet", "--no-plots"])
    folder = next(p for p in dest.iterdir() if p.is_dir() and p.name.startswith(name)
                  and (p.name.endswith("_sampled_lqr") == (design == "sampled")))
    summary = json.loads((folder / "summary.json").read_text())
    summary["exit_code"] = code
    summary["folder"] = str(folder)
    return summary


def montecarlo(design, out, runs, workers):
    from fwmav_cosim.cli import main
    scenario = variant("montecarlo_hover", design, out)
    dest = out / "montecarlo" / design
    if dest.exists():
        shutil.rmtree(dest)
    code = main(["montecarlo", str(scenario), "--runs", str(runs), "--workers", str(workers),
                 "--out", str(dest), "--quiet", "--no-plots"])
    folder = next(p for p in dest.iterdir() if p.is_dir())
    with open(folder / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    status = [r["status"] for r in rows]

    def spread(key):
        values = np.array([float(r[key]) for r in rows if r.get(key) not in (None, "")])
        if not len(values):
            return None
        return {"mean": float(values.mean()), "std": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
                "min": float(values.min()), "max": float(values.max()), "n": int(len(values))}
    return {"exit_code": code, "runs": len(rows),
            "status_counts": {s: status.count(s) for s in sorted(set(status))},
            "max_abs_vx_error": spread("max_abs_vx_error"),
            "max_abs_chi_error_deg": spread("max_abs_chi_error_deg"),
            "rms_vx_error": spread("rms_vx_error"), "folder": str(folder)}


def margins():
    table = {}
    for design, file in (("continuous", "gain_schedule.json"), ("sampled", "sampled_lqr_schedule.json")):
        data = json.loads((DESIGN / file).read_text())
        table[design] = {f"{p['speed']:g}": {k: p["sampled_data"][k] for k in
                                           ("spectral_radius", "gain_margin", "gain_margin_lower",
                                            "delay_margin_s")}
                         for p in data["points"]}
    return table


def tracking_figure(summaries, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for design, style in (("continuous", "-"), ("sampled", "--")):
        folder = Path(summaries[design]["folder"])
        with open(folder / "results.csv") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            data = np.array([[float(v) for v in row] for row in reader])

        def col(prefix):
            return data[:, next(i for i, h in enumerate(header) if h.startswith(prefix + " "))]
        t = data[:, 0]
        label = {"continuous": "continuous LQR (paper, FwmavController)",
                 "sampled": "sampled-data LQR (FwmavSampledLQR)"}[design]
        axes[0].plot(t, col("plant.vx_mean"), style, label=label)
        axes[1].plot(t, col("plant.vz_mean"), style, label=label)
        axes[2].plot(t, np.degrees(col("plant.chi_mean")), style, label=label)
        if design == "continuous":
            axes[0].plot(t, col("reference.vx_ref"), "k:", lw=1, label="vx_ref")
            axes[2].plot(t, np.degrees(col("controller.chi_ref")), "k:", lw=1, label="chi_ref")
    for ax, ylabel in zip(axes, ("wingbeat-mean vx (m/s)", "wingbeat-mean vz (m/s)",
                                 "wingbeat-mean chi (deg)")):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("speed_profile, both designs\nstand-in coefficients and vehicle parameters "
                 "(not the paper's values)", fontsize=9)
    fig.tight_layout()
    path = out / "tracking_both.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def markdown(result):
    m = result["margins"]
    lines = ["| quantity | continuous LQR (paper, as it runs) | sampled-data LQR (periodic model) |",
             "|---|---|---|"]
    for U in ("0", "0.5", "1"):
        a, b = m["continuous"][U], m["sampled"][U]
        lines.append(f"| U = {U} m/s: r per wingbeat | {a['spectral_radius']:.5f} | {b['spectral_radius']:.5f} |")
        lines.append(f"| U = {U} m/s: gain margin upper (lower) | {a['gain_margin']:.3f} ({a['gain_margin_lower']:.3f}) "
                     f"| {b['gain_margin']:.3f} ({b['gain_margin_lower']:.3f}) |")
        lines.append(f"| U = {U} m/s: delay margin | {1e3 * a['delay_margin_s']:.2f} ms | {1e3 * b['delay_margin_s']:.2f} ms |")
    t = {d: result["speed_profile"][d]["metrics"] for d in DESIGNS}
    for key, unit, label in (("vx_error", "m/s", "vx - vx_ref"), ("vz", "m/s", "vz"),
                             ("chi_error_deg", "deg", "chi - chi_ref")):
        lines.append(f"| speed_profile {label}: max / RMS | {t['continuous'][f'max_abs_{key}']:.4f} / "
                     f"{t['continuous'][f'rms_{key}']:.4f} {unit} | {t['sampled'][f'max_abs_{key}']:.4f} / "
                     f"{t['sampled'][f'rms_{key}']:.4f} {unit} |")
    for g in GUSTS:
        cells = []
        for d in DESIGNS:
            s = result["gusts"][g][d]
            dist = s.get("disturbance") or {}
            rec = dist.get("recovery_time_after_end") or dist.get("recovery_time_after_start")
            rec_label = "after the gust" if dist.get("recovery_time_after_end") else "after the start"
            cells.append(f"{s['status']}: {dist.get('peak_vx_error', float('nan')):+.3f} m/s, "
                         f"{dist.get('peak_chi_error_deg', float('nan')):+.2f} deg, recovery "
                         + (f"{rec:.2f} s {rec_label}" if rec is not None else "none"))
        lines.append(f"| {g}: peak vx err, peak chi err, recovery | {cells[0]} | {cells[1]} |")
    mc = result["montecarlo"]
    cells = []
    for d in DESIGNS:
        s = mc[d]
        vx, chi = s["max_abs_vx_error"], s["max_abs_chi_error_deg"]
        cells.append(f"{s['status_counts']} of {s['runs']}; max abs vx err "
                     f"{vx['mean']:.3f} +- {vx['std']:.3f} (worst {vx['max']:.3f}) m/s, max abs chi err "
                     f"{chi['mean']:.2f} +- {chi['std']:.2f} (worst {chi['max']:.2f}) deg")
    lines.append(f"| montecarlo_hover | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "sampled_lqr_compare")
    parser.add_argument("--runs", type=int, default=64, help="Monte Carlo runs per design (default 64)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    result = {"note": "stand-in coefficients and vehicle parameters: this model's numbers, not the paper's",
              "margins": margins(), "speed_profile": {}, "gusts": {}, "montecarlo": {}}
    for d in DESIGNS:
        result["speed_profile"][d] = run("speed_profile", d, out)
    for g in GUSTS:
        result["gusts"][g] = {d: run(g, d, out) for d in DESIGNS}
    for d in DESIGNS:
        result["montecarlo"][d] = montecarlo(d, out, args.runs, args.workers)
    figures = [tracking_figure(result["speed_profile"], out)]
    margin_figure = DESIGN / "margins_sampled_vs_continuous.png"
    if margin_figure.exists():
        figures.append(Path(shutil.copy2(margin_figure, out / margin_figure.name)))
    table = markdown(result)
    (out / "comparison.json").write_text(json.dumps(result, indent=1, default=str))
    (out / "comparison.md").write_text(table + "\n")
    print(table)
    for f in figures:
        print(f"wrote {f}")
    print(f"wrote {out / 'comparison.json'}, {out / 'comparison.md'}")


if __name__ == "__main__":
    main()
