"""A controller designed for the loop as it runs: discrete-time LQR with integral action on the
linearised half-wingbeat maps of the periodic trim orbit (no FMI here).

The controller of the paper (Eqs. 10-17) is designed on the cycle-averaged continuous model
and runs sampled: it updates at every crossing of a multiple of pi, from wingbeat means, and
holds its commands (docs/floquet.md). This design starts from the loop as it runs.

Plant between two updates (commands c held over half wingbeat number k, of parity
p = k mod 2: p = 0 from psi = 2 pi j to 2 pi j + pi, p = 1 from there to 2 pi (j + 1)),
linearised about the trim orbit by central differences of ``plant.Plant`` (paper Eq. 4)::

    dx_(k+1)  = Phi_p dx_k + Gamma_p dc_k                       (S1)
    deta_(k+1) = deta_k + Cy_p dx_k + Dy_p dc_k                  (S2)

x = (u, w, q, chi) at the update instant, eta the integral of y = (vx - U, vz, chi - chi_ref)
(the discrete counterpart of the paper's Eq. 11-13 integral state), Cy_p, Dy_p the
derivatives of its integral over the half wingbeat (whose duration 1/(2 f) follows f).

Weights (S3): the paper's continuous cost int (x~' Q x~ + u' R u) dt of Eq. 14, evaluated
exactly over a half wingbeat with the input held, on the cycle-averaged augmented model
(A~, B~ of Eq. 11; Van Loan's matrix exponential): Qd, Rd and the cross term Nd. The same Q, R
as the continuous design, so the two designs minimise the same cost; only the model differs.

Gains (S4): the plant is 2-periodic in k. Lifted over one wingbeat (state at p = 0, inputs
(c_0, c_1)), it is time-invariant; ``control.dlqr`` of the lifted system gives the periodic
Riccati solution P_0 at p = 0 and the gain K_0; the gain of the second half is the one-step
Riccati gain K_1 = (Rd + G1' P_0 G1)^-1 (G1' P_0 F1 + Nd') with F1, G1 of (S1-S2) at p = 1.

Controller (S5-S7): it receives only the wingbeat means (docs/interface.md). From the mean
over the last wingbeat dm_k and its own last two commands it reconstructs the state exactly
for the linear model (a dead-beat reconstruction; the mean is a linear function of
x_(k-2), c_(k-2), c_(k-1) by S1 and the half-wingbeat integrals)::

    dx_k = Rm_p dm_k + Ra_p dc_(k-2) + Rb_p dc_(k-1)            (S5)
    zeta_k = s_k + 1/2 (Sm_p dm_k + Sa_p dc_(k-2) + Sb_p dc_(k-1)),
    s_k = s_(k-1) + dt_k e_k                                    (S6)
    c_k = c_trim - K_p (dx_k, zeta_k)                           (S7)

(p: the parity of the half wingbeat that just ended for S5-S6, of the one starting for S7.)
s is the measured integral of the wingbeat-mean error e of Eq. 17; zeta adds half the
last half wingbeat's integral of y, so that zeta equals eta of (S2) to first order (the
orbit's y integrates to zero over a wingbeat): the integral action acts on measurements, so a
constant offset is still removed whatever the model error.
"""
from __future__ import annotations

import bisect
import json
import math
import time
import warnings
from pathlib import Path

import numpy as np

from . import diagnostics
from .control_law import HalfWingbeatClock, read_schedule_points
from .errors import ScheduleError
from .floquet import COMMAND_STEPS, STATE_STEPS, sampled_data_analysis
from .plant import Plant
from .reference import chi_reference
from .trim import DEFAULT_STEPS_PER_BEAT, TrimPoint

__all__ = ["HalfBeatMaps", "half_beat_maps", "augmented_maps", "discretised_weights",
           "periodic_dlqr", "reconstruction", "design_point", "SampledSchedule",
           "SampledLQRController", "point_factory", "design_sampled_schedule",
           "write_sampled_schedule", "plot_margin_comparison", "SCHEDULE_FILE"]

SCHEDULE_FILE = "sampled_lqr_schedule.json"
MEAN_KEYS = ("u", "w", "q", "chi", "vx", "vz")
# blocks of one schedule row, interpolated together (name, shape)
BLOCKS = (("controls", (3,)), ("mean", (6,)), ("K", (2, 3, 7)), ("Rm", (2, 4, 6)),
          ("Ra", (2, 4, 3)), ("Rb", (2, 4, 3)), ("Sm", (2, 3, 6)), ("Sa", (2, 3, 3)),
          ("Sb", (2, 3, 3)))


# ---------------------------------------------------------------- the half-wingbeat maps (S1-S2)
class HalfBeatMaps:
    """Jacobians of one half wingbeat of parity p (0, 1) with the commands held.

    Every attribute is a list indexed by p.

    Attributes
    ----------
    Phi, Gamma : d x_end / d (x, c), 4x4, 4x3
    Hx, Hc : d (integrals of u, w, q, chi, vx, vz over the half) / d (x, c), 6x4, 6x3
    dD : d (duration) / d c, (3,) (for Plant only f: -1 / (2 f^2); 0 for a plant whose
        phase does not follow f)
    Cy, Dy : d (integral of y = (vx - U, vz, chi - chi_ref)) / d (x, c), 3x4, 3x3
    x_star : the orbit's state at the start of each half
    """

    def __init__(self, **fields):
        self.__dict__.update(fields)


def half_beat_maps(trim: TrimPoint, plant_factory, state_start=None) -> HalfBeatMaps:
    """Central differences of two half wingbeats of ``plant_factory()`` (a ``Plant`` or any
    object with its ``reset`` / ``advance`` / ``y`` / ``controls``) about the trim orbit.

    Parameters
    ----------
    trim : the orbit (controls, speed, chi_ref, its phase-0 state unless ``state_start``)
    plant_factory : callable returning a fresh plant
    state_start : (u, w, q, chi) at psi = 0 (default ``trim.state0``)
    """
    plant = plant_factory()
    c0 = trim.controls
    x0 = trim.state0 if state_start is None else np.asarray(state_start, float)

    def half(x, c, parity):
        # one half wingbeat: from psi = parity * pi to the next multiple of pi (the duration
        # follows the plant's phase rate: 1 / (2 f) for Plant)
        plant.reset(np.array([*x, 0.0, 0.0, parity * math.pi]))
        plant.controls = np.array(c, float)
        plant.advance(plant.time_to_next_crossing())
        return np.concatenate([plant.y[:4], plant.y[7:13], [plant.time]])

    x_star = [x0, half(x0, c0, 0)[:4]]
    out = {k: [] for k in ("Phi", "Gamma", "Hx", "Hc", "dD", "Cy", "Dy")}
    for p in (0, 1):
        def column(vector_x, vector_c, h):
            return (half(x_star[p] + vector_x * h, c0 + vector_c * h, p)
                    - half(x_star[p] - vector_x * h, c0 - vector_c * h, p)) / (2 * h)
        jx = np.column_stack([column(np.eye(4)[j], np.zeros(3), STATE_STEPS[j]) for j in range(4)])
        jc = np.column_stack([column(np.zeros(4), np.eye(3)[j], COMMAND_STEPS[j]) for j in range(3)])
        out["Phi"].append(jx[:4])
        out["Gamma"].append(jc[:4])
        out["Hx"].append(jx[4:10])
        out["Hc"].append(jc[4:10])
        dD = jc[10]
        out["dD"].append(dD)
        # y = (vx - U, vz, chi - chi_ref): rows vx, vz, chi of the integrals, minus the
        # constants times the duration
        out["Cy"].append(jx[4:10][[4, 5, 3]] - np.outer([trim.speed, 0.0, trim.chi_ref], jx[10]))
        out["Dy"].append(jc[4:10][[4, 5, 3]] - np.outer([trim.speed, 0.0, trim.chi_ref], dD))
    return HalfBeatMaps(x_star=x_star, **out)


def augmented_maps(maps: HalfBeatMaps, p):
    """F_p, G_p of (S1-S2): state (dx, deta) (7), input dc (3)."""
    F = np.block([[maps.Phi[p], np.zeros((4, 3))], [maps.Cy[p], np.eye(3)]])
    G = np.vstack([maps.Gamma[p], maps.Dy[p]])
    return F, G


# ---------------------------------------------------------------- weights (S3) and gains (S4)
def discretised_weights(A_aug, B_aug, Q, R, h):
    """Qd, Rd, Nd of (S3): int_0^h of the continuous cost x' Q x + u' R u along
    dx/dt = A_aug x + B_aug u with u held, as [x_0; u]' [[Qd, Nd], [Nd', Rd]] [x_0; u]
    (Van Loan 1978, with the held input as a state)."""
    from scipy.linalg import expm
    n, m = B_aug.shape
    F = np.zeros((n + m, n + m))
    F[:n, :n] = A_aug
    F[:n, n:] = B_aug
    W = np.zeros((n + m, n + m))
    W[:n, :n] = Q
    W[n:, n:] = R
    big = np.block([[-F.T, W], [np.zeros_like(F), F]]) * h
    E = expm(big)
    Phi = E[n + m:, n + m:]
    total = Phi.T @ E[:n + m, n + m:]
    total = 0.5 * (total + total.T)
    return total[:n, :n], total[n:, n:], total[:n, n:]


def periodic_dlqr(F, G, Qd, Rd, Nd):
    """Gains K_0, K_1 and Riccati solutions P_0, P_1 of the 2-periodic LQ problem
    x_(k+1) = F_p x_k + G_p c_k, cost sum [x; c]' [[Qd, Nd], [Nd', Rd]] [x; c] (S4).

    ``control.dlqr`` solves the lifted (one-wingbeat) problem; K_1 and P_1 follow by one
    Riccati step from P_0. Returns (K_0, K_1, P_0, P_1, lifted closed-loop eigenvalues,
    the lifted K_0's difference from the one-step K_0 (a check))."""
    import control
    n, m = G[0].shape
    # lifted: x_2 = F1 F0 x_0 + F1 G0 c_0 + G1 c_1; cost of both halves in z = (x_0, c_0, c_1)
    A_L = F[1] @ F[0]
    B_L = np.hstack([F[1] @ G[0], G[1]])
    W = np.block([[Qd, Nd], [Nd.T, Rd]])
    L0 = np.hstack([np.eye(n + m), np.zeros((n + m, m))])
    L1 = np.block([[F[0], G[0], np.zeros((n, m))], [np.zeros((m, n + m)), np.eye(m)]])
    Z = L0.T @ W @ L0 + L1.T @ W @ L1
    Z = 0.5 * (Z + Z.T)
    K_L, P0, E = control.dlqr(A_L, B_L, Z[:n, :n], Z[n:, n:], Z[:n, n:])
    K_L, P0 = np.asarray(K_L), np.asarray(P0)

    def gain(P, p):
        return np.linalg.solve(Rd + G[p].T @ P @ G[p], G[p].T @ P @ F[p] + Nd.T)
    K1 = gain(P0, 1)
    P1 = Qd + F[1].T @ P0 @ F[1] - (F[1].T @ P0 @ G[1] + Nd) @ K1
    K0 = gain(P1, 0)
    return K0, K1, P0, P1, np.asarray(E), float(np.max(np.abs(K0 - K_L[:m])))


def reconstruction(maps: HalfBeatMaps, means0, f0, p_end):
    """Rm, Ra, Rb (S5) and Sm, Sa, Sb (S6) when the half of parity ``p_end`` has just ended
    (and the one before, parity 1 - p_end, preceded it). ``means0``: the orbit's wingbeat
    means (6), f0 its frequency."""
    a, b = 1 - p_end, p_end
    # w = (dx_(k-2), dc_(k-2), dc_(k-1)) -> dx_(k-1), dx_k, dm_k, dI_k
    x1 = np.hstack([maps.Phi[a], maps.Gamma[a], np.zeros((4, 3))])
    xk = maps.Phi[b] @ x1 + np.hstack([np.zeros((4, 7)), maps.Gamma[b]])
    Ha = np.hstack([maps.Hx[a], maps.Hc[a], np.zeros((6, 3))])
    Hb = maps.Hx[b] @ x1 + np.hstack([np.zeros((6, 7)), maps.Hc[b]])
    dD = np.concatenate([np.zeros(4), maps.dD[a], maps.dD[b]])
    m = f0 * (Ha + Hb - np.outer(means0, dD))          # d[(H_a + H_b) / (D_a + D_b)]
    I = maps.Cy[b] @ x1 + np.hstack([np.zeros((3, 7)), maps.Dy[b]])
    left = np.linalg.pinv(m[:, :4])                      # dx_(k-2) from dm (least squares)

    def reduce(target):
        base = target[:, :4] @ left
        return base, target[:, 4:7] - base @ m[:, 4:7], target[:, 7:] - base @ m[:, 7:]
    Rm, Ra, Rb = reduce(xk)
    Sm, Sa, Sb = reduce(I)
    return Rm, Ra, Rb, Sm, Sa, Sb


def design_point(trim: TrimPoint, A, B, C, Q, R, plant_factory, state_start=None,
                 means0=None) -> dict:
    """The sampled-data design at one trim (S1-S7): one ``points`` entry of the schedule file,
    without its analysis.

    Parameters
    ----------
    trim : the trim orbit
    A, B, C : the cycle-averaged model (Eqs. 8, 9, 13), for the weights (S3) only
    Q, R : the continuous weights (7x7, 3x3), as for ``design.lqr_gains``
    plant_factory : callable returning a fresh plant (``Plant``'s interface) for S1-S2
    state_start : (u, w, q, chi) at psi = 0; None: ``trim.state0``
    means0 : the orbit's wingbeat means (u, w, q, chi, vx, vz); None: ``trim.means``
    """
    from .design import augment
    maps = half_beat_maps(trim, plant_factory, state_start)
    F, G = zip(*(augmented_maps(maps, p) for p in (0, 1)))
    A_aug, B_aug = augment(A, B, C)
    Qd, Rd, Nd = discretised_weights(A_aug, B_aug, Q, R, 0.5 / trim.f)
    K0, K1, P0, P1, E, check = periodic_dlqr(F, G, Qd, Rd, Nd)
    means0 = np.array([trim.means[k] for k in MEAN_KEYS]) if means0 is None else np.asarray(means0)
    recon = [reconstruction(maps, means0, trim.f, p) for p in (0, 1)]
    entry = {"speed": trim.speed, "chi_ref": trim.chi_ref,
             "trim": {"f": trim.f, "phi0": trim.phi0, "alpha0": trim.alpha0,
                      "u": trim.u, "w": trim.w, "q": trim.q, "chi": trim.chi,
                      "mean": dict(zip(MEAN_KEYS, means0.tolist())), "residual": trim.residual},
             "K": [K0.tolist(), K1.tolist()],
             "Phi": [F[0].tolist(), F[1].tolist()], "Gamma": [G[0].tolist(), G[1].tolist()],
             "Qd": Qd.tolist(), "Rd": Rd.tolist(), "Nd": Nd.tolist(),
             "P": [P0.tolist(), P1.tolist()],
             "lifted_closed_loop_multipliers": [[float(v.real), float(v.imag)] for v in
                                                sorted(E, key=abs)],
             "lifted_gain_check": check}
    for name, i in (("Rm", 0), ("Ra", 1), ("Rb", 2), ("Sm", 3), ("Sa", 4), ("Sb", 5)):
        entry[name] = [recon[0][i].tolist(), recon[1][i].tolist()]
    return entry


# ---------------------------------------------------------------- the schedule and the law
class SampledSchedule:
    """The sampled-data design's tables vs reference speed, linearly interpolated (clamped at
    the ends, with one warning), as ``control_law.GainSchedule``.

    Parameters
    ----------
    points : list of dicts as in ``sampled_lqr_schedule.json``'s ``points``
    source : where they came from, for messages
    gain : factor on K_0, K_1 (the margin searches)
    """

    def __init__(self, points, source="<sampled schedule>", gain=1.0):
        if not points:
            raise ScheduleError(f"{source}: the schedule has no points")
        try:
            points = sorted(points, key=lambda p: p["speed"])
            rows = []
            for p in points:
                blocks = {"controls": [p["trim"][k] for k in ("f", "phi0", "alpha0")],
                          "mean": [p["trim"]["mean"][k] for k in MEAN_KEYS],
                          **{k: p[k] for k, _ in BLOCKS[2:]}}
                row = []
                for name, shape in BLOCKS:
                    arr = np.asarray(blocks[name], float)
                    if arr.shape != shape:
                        raise ScheduleError(f"{source}: '{name}' at U = {p['speed']} has shape "
                                            f"{arr.shape}, expected {shape}")
                    row.append((gain * arr if name == "K" else arr).ravel())
                rows.append(np.concatenate(row))
        except KeyError as exc:
            raise ScheduleError(f"{source}: a point lacks the key {exc}") from None
        self.speeds = np.array([p["speed"] for p in points], float)
        if np.any(np.diff(self.speeds) <= 0):
            raise ScheduleError(f"{source}: speeds must be distinct, got {self.speeds.tolist()}")
        self._table = np.array(rows)
        self._speeds = self.speeds.tolist()
        self.source = source
        self._warned = False

    @classmethod
    def from_json(cls, path):
        return cls(read_schedule_points(path, "sampled-data schedule"), source=str(path))

    def at(self, speed):
        """A dict of the BLOCKS interpolated linearly at reference speed ``speed`` (m/s)."""
        s = self._speeds
        if not s[0] <= speed <= s[-1]:
            if not self._warned:
                diagnostics.warn(f"reference speed vx_ref = {speed:g} m/s outside the "
                                 f"schedule [{s[0]:g}, {s[-1]:g}] m/s ({self.source}); trims "
                                 "and gains clamped to the nearest end", stacklevel=3)
                self._warned = True
            row = self._table[0 if speed < s[0] else -1]
        elif len(s) == 1:
            row = self._table[0]
        else:
            i = min(bisect.bisect_right(s, speed) - 1, len(s) - 2)
            t = (speed - s[i]) / (s[i + 1] - s[i])
            row = (1.0 - t) * self._table[i] + t * self._table[i + 1]
        out, k = {}, 0
        for name, shape in BLOCKS:
            size = int(np.prod(shape))
            out[name] = row[k:k + size].reshape(shape)
            k += size
        return out


class SampledLQRController(HalfWingbeatClock):
    """The sampled-data LQR (S5-S7), with ``control_law.ScheduledController``'s interface:
    ``reset``, ``step`` (once every half wingbeat, driven by psi), ``controls``,
    ``integral_term`` (s of S6), ``memory`` (the last two issued commands, newest last),
    ``get_state`` / ``set_state``.

    Parameters
    ----------
    schedule : a :class:`SampledSchedule`
    """

    def __init__(self, schedule: SampledSchedule):
        self.schedule = schedule
        self.reset(0.0, 0.0, 0.0)

    def reset(self, time, psi, vx_ref):
        """Start at ``time`` with phase ``psi``: controls = trim at ``vx_ref``, s = 0."""
        self.controls = self.schedule.at(vx_ref)["controls"].copy()
        self.integral_term = np.zeros(3)
        self.memory = [self.controls.copy(), self.controls.copy()]
        self._start_clock(time, psi)

    def step(self, time, psi, means, vx_ref):
        """Called at every communication point; updates once if psi passed a multiple of pi.

        means : (u, w, q, chi, vx, vz) over the last completed wingbeat
        Returns True if the controls were updated.
        """
        dt = self._due(time, psi)
        if dt is None:
            return False
        half = self.last_half                   # the half wingbeat that starts now
        table = self.schedule.at(vx_ref)
        means = np.asarray(means, float)
        error = np.array([means[4] - vx_ref, means[5], means[3] - chi_reference(vx_ref)])
        ended = (half - 1) % 2                  # parity of the half that just ended
        dm = means - table["mean"]
        dc_old, dc_last = (c - table["controls"] for c in self.memory)
        dx = table["Rm"][ended] @ dm + table["Ra"][ended] @ dc_old + table["Rb"][ended] @ dc_last  # S5
        self.integral_term = self.integral_term + dt * error                                        # S6
        dI = table["Sm"][ended] @ dm + table["Sa"][ended] @ dc_old + table["Sb"][ended] @ dc_last
        zeta = self.integral_term + 0.5 * dI
        starting = half % 2
        self.controls = table["controls"] - table["K"][starting] @ np.concatenate([dx, zeta])      # S7
        self.memory = [self.memory[1], self.controls.copy()]
        self.updates += 1
        return True

    def get_state(self):
        return (self.controls.copy(), self.integral_term.copy(), [c.copy() for c in self.memory],
                self.psi_start, self.last_half, self.last_time, self.updates)

    def set_state(self, state):
        c, s, memory, self.psi_start, self.last_half, self.last_time, self.updates = state
        self.controls, self.integral_term = c.copy(), s.copy()
        self.memory = [m.copy() for m in memory]


def point_factory(entry):
    """gain -> a SampledLQRController of the one-point schedule ``entry`` with gain x K."""
    def make(gain=1.0):
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="reference speed", category=UserWarning)
            return SampledLQRController(SampledSchedule([entry], source=f"U = {entry['speed']:g}",
                                                        gain=gain))
    return make


# ---------------------------------------------------------------- the whole schedule
def design_sampled_schedule(design, analysis=True, progress=False,
                            steps_per_beat=DEFAULT_STEPS_PER_BEAT):
    """The sampled-data design at every point of ``design`` (a ``design.Design``, its Q and R),
    with, if ``analysis``, ``floquet.sampled_data_analysis`` of the new loop (the same code
    and the same margin searches as the continuous design's ``sampled_data``).
    ``steps_per_beat``: RK4 steps a wingbeat of the half-wingbeat maps and the analysis (as
    the design's). Returns the content of ``sampled_lqr_schedule.json``."""
    from .design import schedule_dict
    started = time.perf_counter()
    model = design.model
    steps = steps_per_beat
    points = []
    for p in design.points:
        entry = design_point(p.trim, p.A, p.B, p.C, design.Q, design.R,
                             lambda: Plant(model, steps))
        if analysis:
            result = sampled_data_analysis(model, p.trim, None, None, p.closed_loop, steps,
                                           controller_factory=point_factory(entry))
            entry["sampled_data"] = {k: v for k, v in result.to_dict().items()
                                     if k != "continuous_lqr_exp_lambda_T"}
        points.append(entry)
        if progress:
            print(f"sampled-data LQR: U = {p.trim.speed:g} m/s done", flush=True)
    base = schedule_dict(design)
    return {"points": points, "failures": base["failures"],
            "units": {**base["units"],
                      "K": "rows (f, phi0, alpha0); columns (du, dw, dq, dchi, eta_vx, eta_vz, "
                           "eta_chi), eta in m, m, rad s",
                      "Rm, Ra, Rb, Sm, Sa, Sb": "index 0/1: the half wingbeat that just ended "
                                                "(0: psi 2 pi j .. 2 pi j + pi)",
                      "K index": "0/1: the half wingbeat starting (parity as above)"},
            "weights": {"Q": design.Q.tolist(), "R": design.R.tolist(),
                        "mapping": "the continuous cost of Eq. 14 (same Q, R) integrated exactly "
                                   "over a half wingbeat with held inputs on the cycle-averaged "
                                   "augmented model (Van Loan): Qd, Rd, Nd (docs/sampled_lqr.md)"},
            "model": base["model"], "design_seconds": time.perf_counter() - started}


def write_sampled_schedule(content: dict, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(content, indent=1))
    tmp.replace(path)
    return path


def plot_margin_comparison(design, content, out_dir) -> Path:
    """Spectral radius, gain margins (upper, lower) and delay margin against speed for both
    designs (the continuous design's ``sampled_data`` and this one's), from the same
    analysis code. Returns the written path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    U = np.array([p.trim.speed for p in design.points])
    ours = [e["sampled_data"] for e in content["points"]]
    theirs = [p.sampled_data.to_dict() for p in design.points]

    def col(rows, key, scale=1.0):
        return [np.nan if r.get(key) is None else scale * r[key] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for rows, style, color, label in ((theirs, "o-", "C0", "continuous LQR (paper), as it runs"),
                                      (ours, "s--", "C1", "sampled-data LQR, periodic model")):
        axes[0].plot(U, col(rows, "spectral_radius"), style, color=color, label=label)
        axes[1].plot(U, col(rows, "gain_margin"), style, color=color, label=label + ": upper")
        axes[1].plot(U, col(rows, "gain_margin_lower"), style, color=color, mfc="none",
                     label=label + ": lower")
        axes[2].plot(U, col(rows, "delay_margin_s", 1e3), style, color=color, label=label)
    axes[0].set_ylabel("spectral radius per wingbeat")
    axes[1].set_ylabel("gain factor on the feedback gains")
    axes[1].set_yscale("log")
    axes[1].axhline(1, color="k", lw=0.8)
    axes[2].set_ylabel("delay margin (ms)")
    axes[2].set_yscale("log")
    for ax in axes:
        ax.set_xlabel("U (m/s)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Sampled-data closed loop, both designs (floquet.sampled_data_analysis)\n"
                 "stand-in coefficients and vehicle parameters (not the paper's values)", fontsize=9)
    fig.tight_layout()
    path = Path(out_dir) / "margins_sampled_vs_continuous.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
