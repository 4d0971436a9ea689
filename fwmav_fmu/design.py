"""Controller design: trim sweep, linearisation, LQR with integral action (paper Eqs.
10-16), the gain schedule file and its figures.

    x~ = (du, dw, dq, dchi, int e_vx, int e_vz, int e_chi)
    d x~/dt = [[A, 0], [C, 0]] x~ + [[B_u], [0]] u        (Eqs. 11-12)
    K~ = [K  K_I] = lqr(A~, B~, Q, R)                     (Eq. 16, python-control)

With ``floquet=True`` (the default) each point also gets the Floquet analysis of its trim
orbit and of the sampled-data closed loop (``floquet.py``).

Q defaults to diag(1, 1, 1e-4, 0.01, 10, 10, 20): the paper prints six entries
(1, 1, 1e-4, 0.01, 10, 20) for seven states; we read the integral weights as 10, 10, 20.
R defaults to diag(100, 100, 100) (Eq. 14).
"""
from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .linearize import linearize, output_matrix
from .params import Model
from .trim import DEFAULT_STEPS_PER_BEAT, TrimPoint, trim_sweep

__all__ = ["DEFAULT_Q", "DEFAULT_R", "DEFAULT_SPEEDS", "DesignPoint", "Design", "augment",
           "lqr_gains", "design_schedule", "write_schedule", "plot_design"]

DEFAULT_Q = (1.0, 1.0, 1e-4, 0.01, 10.0, 10.0, 20.0)
DEFAULT_R = (100.0, 100.0, 100.0)
DEFAULT_SPEEDS = tuple(round(0.1 * i, 10) for i in range(11))
ENVELOPE_SPEEDS = tuple(round(0.1 * i, 10) for i in range(21))


@dataclass
class DesignPoint:
    trim: TrimPoint
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    K: np.ndarray
    K_I: np.ndarray
    riccati: np.ndarray
    open_loop: np.ndarray
    closed_loop: np.ndarray
    floquet: object = None          # floquet.OpenLoopFloquet of the trim orbit
    sampled_data: object = None     # floquet.SampledDataResult of the closed loop


@dataclass
class Design:
    points: list
    failures: list
    Q: np.ndarray
    R: np.ndarray
    envelope: dict = field(default_factory=dict)
    model: Model | None = None
    seconds: float = 0.0


def augment(A, B, C):
    """A~, B~ of paper Eq. 11: integral of y = C x appended to the state."""
    n, m = A.shape[0], B.shape[1]
    p = C.shape[0]
    A_aug = np.block([[A, np.zeros((n, p))], [C, np.zeros((p, p))]])
    B_aug = np.vstack([B, np.zeros((p, m))])
    return A_aug, B_aug


def lqr_gains(A, B, C, Q, R):
    """K (3x4), K_I (3x3), Riccati solution S and closed-loop eigenvalues (python-control)."""
    import control
    A_aug, B_aug = augment(A, B, C)
    K_aug, S, E = control.lqr(A_aug, B_aug, Q, R)
    K_aug = np.asarray(K_aug)
    n = A.shape[0]
    return K_aug[:, :n], K_aug[:, n:], np.asarray(S), np.asarray(E)


def _diag(values, size, name):
    arr = np.asarray(values, float)
    if arr.ndim == 1:
        if arr.size != size:
            raise ValueError(f"{name} needs {size} diagonal entries, got {arr.size}")
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise ValueError(f"{name} must be {size}x{size}, got {arr.shape}")
    return arr


def design_schedule(model: Model, speeds=DEFAULT_SPEEDS, Q=DEFAULT_Q, R=DEFAULT_R,
                    steps_per_beat=DEFAULT_STEPS_PER_BEAT, envelope_speeds=ENVELOPE_SPEEDS,
                    progress=True, floquet=True) -> Design:
    """Trim, linearise and design the LQR at each speed; also probe the trim envelope.

    Parameters
    ----------
    speeds : schedule speeds, m/s (sorted, >= 0)
    Q, R : diagonal entries (7 and 3) or full matrices
    envelope_speeds : speeds to probe for trim existence (not scheduled); None skips it
    progress : show a progress bar (tqdm) on stderr
    floquet : also run the Floquet analysis of the orbit and of the sampled-data loop
    """
    started = time.perf_counter()
    Q = _diag(Q, 7, "Q")
    R = _diag(R, 3, "R")
    speeds = [float(s) for s in speeds]
    if not speeds or any(s < 0 for s in speeds) or any(np.diff(speeds) <= 0):
        raise ValueError(f"speeds {speeds}: need a non-empty increasing list of values >= 0")
    bar = _progress_bar(len(speeds), "trim + LQR", progress)
    points = []

    def on_trim(speed, result):
        bar.set_postfix_str(f"U={speed:.2f} m/s " + ("ok" if isinstance(result, TrimPoint) else "FAILED"))
        bar.update(1)

    trims, failures = trim_sweep(model, speeds, steps_per_beat, progress=on_trim)
    bar.close()
    for trim in trims:
        A, B = linearize(model, trim)
        C = output_matrix(trim.chi_ref, trim.speed)
        K, K_I, S, E = lqr_gains(A, B, C, Q, R)
        A_aug, B_aug = augment(A, B, C)
        riccati = A_aug.T @ S + S @ A_aug - S @ B_aug @ np.linalg.solve(R, B_aug.T) @ S + Q
        points.append(DesignPoint(trim, A, B, C, K, K_I, riccati, np.linalg.eigvals(A), E))
    if floquet and points:
        from .floquet import open_loop_floquet, sampled_data_analysis
        bar = _progress_bar(len(points), "Floquet", progress)
        for p in points:
            bar.set_postfix_str(f"U={p.trim.speed:.2f} m/s")
            p.floquet = open_loop_floquet(model, p.trim, steps_per_beat)
            p.sampled_data = sampled_data_analysis(model, p.trim, p.K, p.K_I, p.closed_loop,
                                                   steps_per_beat, A=p.A, B=p.B, C=p.C)
            bar.update(1)
        bar.close()
    envelope = {}
    if envelope_speeds is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env_trims, env_fail = trim_sweep(model, envelope_speeds, steps_per_beat)
        ok = sorted(t.speed for t in env_trims)
        envelope = {"probed": list(envelope_speeds), "trimmed": ok,
                    "failed": [{"speed": f.speed, "residual": f.residual, "reason": f.reason}
                               for f in env_fail],
                    "contiguous_from_hover": _contiguous(list(envelope_speeds), ok)}
    return Design(points, failures, Q, R, envelope, model, time.perf_counter() - started)


def _contiguous(probed, ok):
    top = None
    for s in probed:
        if s in ok:
            top = s
        else:
            break
    return [probed[0], top] if top is not None else None


def _progress_bar(total, desc, enabled):
    try:
        from tqdm import tqdm
        return tqdm(total=total, desc=desc, disable=not enabled, unit="speed")
    except ImportError:               # pragma: no cover
        class _Plain:
            def __init__(self):
                self.n = 0

            def update(self, k):
                self.n += k
                if enabled:
                    print(f"{desc}: {self.n}/{total}", flush=True)

            def set_postfix_str(self, s):
                pass

            def close(self):
                pass
        return _Plain()


def _eigs(values):
    return [{"re": float(np.real(v)), "im": float(np.imag(v))} for v in values]


def schedule_dict(design: Design) -> dict:
    """The content of ``gain_schedule.json`` (SI units, angles in rad)."""
    model = design.model
    points = []
    for p in design.points:
        t = p.trim
        points.append({
            "speed": t.speed, "chi_ref": t.chi_ref,
            "trim": {"f": t.f, "phi0": t.phi0, "alpha0": t.alpha0,
                     "u": t.u, "w": t.w, "q": t.q, "chi": t.chi,
                     "mean": t.means, "residual": t.residual},
            "A": p.A.tolist(), "B": p.B.tolist(), "C": p.C.tolist(),
            "Q": design.Q.tolist(), "R": design.R.tolist(),
            "K": p.K.tolist(), "K_I": p.K_I.tolist(),
            "open_loop_eigenvalues": _eigs(p.open_loop),
            "closed_loop_eigenvalues": _eigs(p.closed_loop),
            "riccati_residual": float(np.max(np.abs(p.riccati))),
        })
        if p.floquet is not None:
            points[-1]["floquet"] = p.floquet.to_dict()
        if p.sampled_data is not None:
            points[-1]["sampled_data"] = p.sampled_data.to_dict()
    meta = {}
    if model is not None:
        meta = {"vehicle": model.vehicle.source, "coefficients": model.table.source,
                "stand_in_vehicle_fields": list(model.vehicle.stand_in),
                "coefficients_stand_in": model.table.stand_in,
                "quadrature_nodes": model.n_nodes,
                "note": "Computed with stand-in parameters where marked: not the paper's numbers."}
    return {"points": points,
            "failures": [{"speed": f.speed, "residual": f.residual, "reason": f.reason}
                         for f in design.failures],
            "envelope": design.envelope,
            "units": {"speed": "m/s", "angles": "rad", "f": "Hz",
                      "state": "(u m/s, w m/s, q rad/s, chi rad)",
                      "controls": "(f Hz, phi0 rad, alpha0 rad)",
                      "floquet": "multipliers per wingbeat, exponents 1/s, delay_margin_s s "
                                 "(keys: docs/floquet.md)"},
            "Q_reading": "paper prints 6 entries for 7 states; read as diag(1, 1, 1e-4, 0.01, 10, 10, 20)",
            "model": meta, "design_seconds": design.seconds}


def write_schedule(design: Design, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(schedule_dict(design), indent=1))
    tmp.replace(path)
    return path


def plot_design(design: Design, out_dir) -> list:
    """Figures: trimmed kinematics (paper Fig. 2), K (Fig. 3), K_I (Fig. 4), open-loop
    eigenvalues vs speed. Returns the written paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    U = np.array([p.trim.speed for p in design.points])
    written = []
    note = "stand-in coefficients and vehicle parameters (not the paper's values)"

    fig, axes = plt.subplots(3, 1, figsize=(6, 7), sharex=True)
    for ax, values, label in zip(axes, (
            [p.trim.f for p in design.points],
            [math.degrees(p.trim.phi0) for p in design.points],
            [math.degrees(p.trim.alpha0) for p in design.points]),
            ("f (Hz)", "phi0 (deg)", "alpha0 (deg)")):
        ax.plot(U, values, "o-")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("flight speed U (m/s)")
    fig.suptitle(f"Trimmed wing kinematics (cf. paper Fig. 2)\n{note}", fontsize=9)
    fig.tight_layout()
    written.append(_save(fig, out_dir / "trim_kinematics.png"))

    # the unit of gain (i, j) is unit(control i) / unit(state j): u = -K x - K_I int(e)
    states = [("u", "m/s"), ("w", "m/s"), ("q", "rad/s"), ("chi", "rad")]
    integrals = [("int vx", "m"), ("int vz", "m"), ("int chi", "rad s")]
    controls = [("f", "Hz"), ("phi0", "rad"), ("alpha0", "rad")]
    for name, arr_of, cols, title in (
            ("gains_K.png", lambda p: p.K, states, "K (cf. paper Fig. 3)"),
            ("gains_KI.png", lambda p: p.K_I, integrals, "K_I (cf. paper Fig. 4)")):
        G = np.array([arr_of(p) for p in design.points])
        fig, axes = plt.subplots(1, 3, figsize=(11, 3.6), sharex=True)
        for i, ax in enumerate(axes):
            for j, (col, unit) in enumerate(cols):
                ax.plot(U, G[:, i, j], "o-", ms=3, label=f"{col} [{controls[i][1]}/({unit})]")
            ax.set_title(f"row {controls[i][0]}")
            ax.set_xlabel("U (m/s)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
        fig.suptitle(f"Components of {title}, each in its unit (legend); {note}", fontsize=9)
        fig.tight_layout()
        written.append(_save(fig, out_dir / name))

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ev = np.array([np.sort_complex(p.open_loop) for p in design.points])
    for j in range(ev.shape[1]):
        ax1.plot(U, ev[:, j].real, "o-", ms=3)
    ax1.axhline(0, color="k", lw=0.8)
    ax1.set_xlabel("U (m/s)")
    ax1.set_ylabel("Re(lambda) (1/s)")
    ax1.set_title("open-loop eigenvalues, real parts")
    sc = ax2.scatter(ev.real.ravel(), ev.imag.ravel(), c=np.repeat(U, ev.shape[1]), cmap="viridis")
    ax2.axvline(0, color="k", lw=0.8)
    ax2.set_xlabel("Re(lambda) (1/s)")
    ax2.set_ylabel("Im(lambda) (rad/s)")
    ax2.set_title("complex plane (colour: U m/s)")
    fig.colorbar(sc, ax=ax2)
    fig.suptitle(note, fontsize=9)
    fig.tight_layout()
    written.append(_save(fig, out_dir / "open_loop_eigenvalues.png"))
    if all(p.floquet is not None for p in design.points):
        written.append(_plot_floquet(design, U, out_dir, note))
    if all(p.sampled_data is not None for p in design.points):
        written.append(_plot_sampled_data(design, U, out_dir, note))
    return written


def _plot_floquet(design, U, out_dir, note):
    """Floquet exponents of the trim orbit against the cycle-averaged eigenvalues."""
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for values, style, label in (
            ([np.sort_complex(p.open_loop) for p in design.points], "-", "cycle-averaged eig(A)"),
            ([np.sort_complex(p.floquet.exponents) for p in design.points], "o", "Floquet log(mu)/T")):
        ev = np.array(values)
        for j in range(ev.shape[1]):
            kwargs = {"label": label} if j == 0 else {}
            ax1.plot(U, ev[:, j].real, style, color="C0" if style == "-" else "C3", ms=4, **kwargs)
            ax2.plot(U, ev[:, j].imag, style, color="C0" if style == "-" else "C3", ms=4, **kwargs)
    ax1.axhline(0, color="k", lw=0.8)
    ax1.set_ylabel("real part (1/s)")
    ax2.set_ylabel("imaginary part (rad/s)")
    for ax in (ax1, ax2):
        ax.set_xlabel("U (m/s)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="center right")
    fig.suptitle("Open loop: Floquet exponents of the periodic trim orbit vs the cycle-averaged "
                 f"model\n{note}", fontsize=9)
    fig.tight_layout()
    return _save(fig, out_dir / "floquet_vs_averaged.png")


def _plot_sampled_data(design, U, out_dir, note):
    """Spectral radius, gain and delay margins of the sampled-data loop vs speed, and the
    multipliers at the first speed against exp(lambda T) of the continuous LQR loop."""
    import matplotlib.pyplot as plt
    sd = [p.sampled_data for p in design.points]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    ax = axes[0, 0]
    ax.plot(U, [s.spectral_radius for s in sd], "o-", label="sampled-data r")
    ax.plot(U, [np.max(np.abs(s.continuous_mapped)) for s in sd], "x--",
            label="max |exp(lambda T)|, continuous LQR")
    ax.axhline(1, color="k", lw=0.8)
    ax.set_ylabel("spectral radius, one wingbeat")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    ax.plot(U, [np.nan if s.gain_margin is None else s.gain_margin for s in sd], "o-",
            label="largest stable factor on [K K_I]")
    ax.plot(U, [np.nan if s.gain_margin_lower is None else s.gain_margin_lower for s in sd], "s-",
            label="smallest stable factor")
    if all(s.averaged_plant for s in sd):
        for key, marker in (("gain_margin", "o"), ("gain_margin_lower", "s")):
            ax.plot(U, [np.nan if s.averaged_plant.get(key) is None else s.averaged_plant[key]
                        for s in sd], marker + "--", color="gray", mfc="none", ms=4,
                    label="same loop, cycle-averaged plant" if key == "gain_margin" else None)
    ax.axhline(1, color="k", lw=0.8)
    ax.set_ylim(bottom=0)
    ax.set_ylabel("gain factor")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    ax.plot(U, [np.nan if s.delay_margin_s is None else 1e3 * s.delay_margin_s for s in sd], "o-",
            label="delay margin")
    if all(s.averaged_plant for s in sd):
        ax.plot(U, [np.nan if s.averaged_plant.get("delay_margin_s") is None
                    else 1e3 * s.averaged_plant["delay_margin_s"] for s in sd], "o--",
                color="gray", mfc="none", ms=4, label="same loop, cycle-averaged plant")
    ax.plot(U, [500.0 / p.trim.f for p in design.points], "k:", label="half a wingbeat")
    ax.set_ylabel("extra command delay (ms)")
    ax.legend(fontsize=8)
    for ax in (axes[0, 0], axes[0, 1], axes[1, 0]):
        ax.set_xlabel("U (m/s)")
        ax.grid(True, alpha=0.3)
    ax = axes[1, 1]
    theta = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(theta), np.sin(theta), "k-", lw=0.8)
    first = sd[0]
    ax.plot(first.multipliers.real, first.multipliers.imag, "o", mfc="none", label="sampled-data")
    ax.plot(first.continuous_mapped.real, first.continuous_mapped.imag, "x",
            label="exp(lambda T), continuous LQR")
    ax.set_aspect("equal")
    ax.set_xlabel("Re(multiplier) (1, per wingbeat)")
    ax.set_ylabel("Im(multiplier) (1)")
    ax.set_title(f"multipliers at U = {design.points[0].trim.speed:g} m/s", fontsize=9)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(True, alpha=0.3)
    fig.suptitle(f"Sampled-data closed loop (Eq. 17, half-wingbeat updates) over one wingbeat\n{note}",
                 fontsize=9)
    fig.tight_layout()
    return _save(fig, out_dir / "sampled_data_stability.png")


def _save(fig, path):
    import matplotlib.pyplot as plt
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
