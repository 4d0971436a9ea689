"""Stability beyond cycle averaging: Floquet analysis of the trim orbit and of the
sampled-data closed loop (no FMI here).

Open loop. The trim orbit is periodic with T = 1/f (psi = 2 pi f t drives the wings). The
monodromy matrix M = d x(T) / d x(0) of (u, w, q, chi) at the trim controls (central
differences of one simulated wingbeat, paper Eq. 4) has the Floquet multipliers mu = eig(M)
and the exponents log(mu) / T (1/s, principal branch: |Im| <= pi f), the time-periodic
counterpart of eig(A) of the cycle-averaged model (paper Eq. 5, 8).

Closed loop. The controller (paper Eq. 17, ``control_law``) updates at every crossing of a
multiple of pi from the wingbeat means and holds its commands in between. Its state at an
update instant (just after the update at psi = 2 pi k) is::

    z = (u, w, q, chi,                 plant state
         H (6),  D,                    the mean filter: integrals of (u, w, q, chi, vx, vz)
                                       over the last half wingbeat, and its duration (s)
         S (3),                        the integral term of Eq. 17
         c_oldest, ..., c_newest)      held commands (f, phi0, alpha0) still to act: one
                                       without delay; more with an extra delay of the update

and the sampled-data map z_k -> z_(k+1) over one wingbeat (two updates) is linearised about
the trim orbit by central differences of the very ``Plant`` and ``ScheduledController``
objects the FMUs wrap, stepped the way the orchestrator's event stepping steps them
(``closed_loop``). Its eigenvalues are the sampled-data multipliers; the loop is stable when
their spectral radius r < 1. The gain margin scales [K K_I] by a factor, the delay margin
postpones every command by a fixed extra time. The commands' switching times and the
controller's update times need no coordinates of their own: at the trim orbit every command
equals the trim, so moving a switch changes nothing to first order.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .closed_loop import EVENT_MARGIN
from .control_law import GainSchedule, ScheduledController
from .params import Model
from .plant import Plant
from .trim import DEFAULT_STEPS_PER_BEAT, TrimPoint, simulate_wingbeat

__all__ = ["monodromy", "floquet_exponents", "sort_modes", "OpenLoopFloquet", "open_loop_floquet",
           "SampledDataLoop", "SampledDataResult", "sampled_data_analysis", "point_schedule",
           "spectral_radius", "largest_stable_gain", "smallest_stable_gain", "largest_stable_delay",
           "wingbeat_errors", "decay_rate"]

# central-difference steps: plant state (u, w m/s; q rad/s; chi rad), as in the trim search
STATE_STEPS = np.array([1e-6, 1e-6, 1e-5, 1e-7])
# commands and the integral term (f Hz; phi0, alpha0 rad)
COMMAND_STEPS = np.array([1e-5, 1e-7, 1e-7])
# half-wingbeat integrals of (u, w, q, chi, vx, vz): mean steps times the half-beat duration
MEAN_STEPS = np.array([1e-6, 1e-6, 1e-5, 1e-7, 1e-6, 1e-6])
DURATION_STEP = 1e-9          # s
STEP_STUDY_FACTOR = 10.0      # the step study repeats the differences with steps x 10
MARGIN_CAP_GAIN = 1024.0      # gain factors probed up to this
MARGIN_REL_TOL = 1e-3         # margins to 0.1 %


# ---------------------------------------------------------------- generic tools
def monodromy(period_map, x0, steps):
    """Central-difference Jacobian of ``period_map`` (x -> x after one period) at ``x0``."""
    x0 = np.asarray(x0, float)
    steps = np.broadcast_to(np.asarray(steps, float), x0.shape)
    columns = []
    for j, h in enumerate(steps):
        e = np.zeros_like(x0)
        e[j] = h
        columns.append((np.asarray(period_map(x0 + e)) - np.asarray(period_map(x0 - e))) / (2 * h))
    return np.column_stack(columns)


def floquet_exponents(multipliers, period):
    """log(mu) / T (1/s), principal branch: Im in (-pi/T, pi/T]."""
    return np.log(np.asarray(multipliers, complex)) / period


def sort_modes(multipliers, period):
    """Multipliers and exponents of the same modes, sorted by the exponent's real part (=
    by |mu|), ascending; ties by imaginary part."""
    mu = np.asarray(multipliers, complex)
    with np.errstate(divide="ignore"):         # a zero multiplier: exponent -inf
        lam = floquet_exponents(mu, period)
    order = np.lexsort((lam.imag, lam.real))
    return mu[order], lam[order]


def spectral_radius(matrix):
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def _pairs(values):
    return [[float(np.real(v)), float(np.imag(v))] for v in values]


# ---------------------------------------------------------------- open loop
@dataclass
class OpenLoopFloquet:
    monodromy: np.ndarray
    multipliers: np.ndarray      # sorted with the exponents
    exponents: np.ndarray        # 1/s
    step_study: dict             # max |change| of the exponents (1/s) with steps x10 and 2x RK4 steps

    def to_dict(self):
        return {"multipliers": _pairs(self.multipliers), "exponents": _pairs(self.exponents),
                "step_study": self.step_study}


def open_loop_floquet(model: Model, trim: TrimPoint, steps_per_beat=DEFAULT_STEPS_PER_BEAT,
                      step_study=True) -> OpenLoopFloquet:
    """Monodromy matrix of (u, w, q, chi) over one wingbeat of the trim orbit, its multipliers
    and Floquet exponents; the step study repeats it with 10x larger differences and with
    twice the RK4 steps."""
    arrays = model.arrays()
    period = 1.0 / trim.f

    def exponents(spb, scale):
        M = monodromy(lambda x: simulate_wingbeat(arrays, x, trim.controls, spb)[0],
                      trim.state0, STATE_STEPS * scale)
        mu, lam = sort_modes(np.linalg.eigvals(M), period)
        return M, mu, lam

    M, mu, lam = exponents(steps_per_beat, 1.0)
    study = {}
    if step_study:
        study = {"differences_x10": float(np.max(np.abs(exponents(steps_per_beat, STEP_STUDY_FACTOR)[2] - lam))),
                 "rk4_steps_x2": float(np.max(np.abs(exponents(2 * steps_per_beat, 1.0)[2] - lam)))}
    return OpenLoopFloquet(M, mu, lam, study)


# ---------------------------------------------------------------- sampled-data loop
def point_schedule(trim: TrimPoint, K, K_I, gain=1.0) -> GainSchedule:
    """A one-point schedule: the trim and ``gain`` x [K K_I] at every reference speed."""
    return GainSchedule([{"speed": trim.speed,
                          "trim": {"f": trim.f, "phi0": trim.phi0, "alpha0": trim.alpha0,
                                   "mean": dict(trim.means)},
                          "K": (gain * np.asarray(K)).tolist(),
                          "K_I": (gain * np.asarray(K_I)).tolist()}],
                        source=f"trim at U = {trim.speed:g} m/s")


class SampledDataLoop:
    """Plant + controller stepped from one half-wingbeat update to the next, with an optional
    extra delay of every command; the one-wingbeat map of the state ``z`` (module docstring)
    and its Jacobian at the trim orbit.

    Parameters
    ----------
    model, trim : the vehicle and the trim orbit to linearise about
    K, K_I : the scheduled gains at this speed
    gain : factor on [K K_I]
    delay : extra delay (s, >= 0) between an update and the command reaching the plant
    plant : a plant object with ``Plant``'s interface (default ``Plant(model, steps_per_beat)``)
    controller_factory : callable gain -> a controller with ``ScheduledController``'s
        interface (``reset``, ``step``, ``controls``, ``integral_term``, ``get_state``,
        ``set_state``; optionally ``memory``, its last issued commands, newest last, which
        become coordinates of z where the command pipe does not hold them); default: Eq. 17
        with ``gain`` x [K K_I] (K, K_I are then unused)
    """

    def __init__(self, model: Model | None, trim: TrimPoint, K, K_I, gain=1.0, delay=0.0,
                 steps_per_beat=DEFAULT_STEPS_PER_BEAT, plant=None, controller_factory=None):
        if not (delay >= 0 and math.isfinite(delay)):
            raise ValueError(f"delay = {delay!r} s: must be finite and >= 0")
        self.trim = trim
        self.speed = trim.speed
        self.delay = float(delay)
        self.plant = plant if plant is not None else Plant(model, steps_per_beat)
        if controller_factory is None:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="reference speed", category=UserWarning)
                self.controller = ScheduledController(point_schedule(trim, K, K_I, gain))
        else:
            self.controller = controller_factory(gain)
        half_beat = 0.5 / trim.f
        # commands still acting after an update: the one in force and those in the pipe
        self.n_commands = 1 if self.delay == 0 else int(math.floor(self.delay / half_beat)) + 2
        # commands the controller remembers that the pipe no longer holds: own coordinates
        self.n_memory = len(getattr(self.controller, "memory", ()))
        self.n_extra = max(0, self.n_memory - self.n_commands)
        self.size = 14 + 3 * (self.n_commands + self.n_extra)
        self.steps = np.concatenate([STATE_STEPS, MEAN_STEPS * half_beat, [DURATION_STEP],
                                     COMMAND_STEPS, np.tile(COMMAND_STEPS, self.n_commands + self.n_extra)])
        self.plant.reset(np.array([*trim.state0, 0.0, 0.0, 0.0]))
        self.controller.reset(0.0, 0.0, self.speed)
        self.issued = [(-math.inf, self.controller.controls.copy())]
        self._apply_due()
        # warm up on the orbit: the first update comes after one wingbeat, the mean filter
        # and the command pipe fill over the next ones
        warmup = 2 * (2 + int(math.ceil(self.delay * trim.f)) + 1)
        self._run_updates(warmup)
        self._nominal = self._snapshot()
        self.z0 = self.pack()

    # -- stepping (as closed_loop.run_closed_loop's event stepping, plus the delay line)
    def _apply_due(self):
        now = self.plant.time + 1e-12
        for issued_at, command in reversed(self.issued):
            if issued_at + self.delay <= now:
                self.plant.controls[:] = command
                return

    def _run_updates(self, n_updates):
        done = 0
        while True:
            t = self.plant.time
            if self.controller.step(t, self.plant.state[6], self.plant.means, self.speed):
                self.issued = (self.issued + [(t, self.controller.controls.copy())])[-(self.n_commands + 1):]
                done += 1
            self._apply_due()
            if done == n_updates:
                return
            t_next = t + self.plant.time_to_next_crossing() + EVENT_MARGIN
            pending = [s + self.delay for s, _ in self.issued if s + self.delay > t + 1e-12]
            if pending:
                t_next = min(t_next, min(pending))
            self.plant.advance(t_next)

    def _snapshot(self):
        return (self.plant.get_state(), self.controller.get_state(),
                [(s, c.copy()) for s, c in self.issued])

    def _restore(self, snap):
        plant, controller, issued = snap
        self.plant.set_state(plant)
        self.controller.set_state(controller)
        self.issued = [(s, c.copy()) for s, c in issued]

    # -- the state z
    def pack(self):
        last, previous = self.plant.history[-1], self.plant.history[-2]
        commands = [c for _, c in self.issued[-self.n_commands:]]
        extra = self.controller.memory[:self.n_extra] if self.n_extra else []
        return np.concatenate([self.plant.y[:4], last[2:] - previous[2:], [last[0] - previous[0]],
                               self.controller.integral_term, *commands, *extra])

    def _perturb(self, dz):
        self.plant.y[:4] += dz[:4]
        previous = self.plant.history[-2]
        previous[2:] -= dz[4:10]
        previous[0] -= dz[10]
        self.controller.integral_term = self.controller.integral_term + dz[11:14]
        window = self.issued[-self.n_commands:]
        for i, (_, command) in enumerate(window):
            command += dz[14 + 3 * i:17 + 3 * i]
            back = len(window) - i                     # 1: the newest
            if back <= self.n_memory:                  # the controller remembers it too
                self.controller.memory[-back] += dz[14 + 3 * i:17 + 3 * i]
        base = 14 + 3 * self.n_commands
        for e in range(self.n_extra):
            self.controller.memory[e] += dz[base + 3 * e:base + 3 * e + 3]
        self.controller.controls = self.issued[-1][1].copy()
        self._apply_due()

    def map(self, z):
        """z after one wingbeat (two updates) of the nonlinear loop, from z (near ``z0``)."""
        self._restore(self._nominal)
        self._perturb(np.asarray(z, float) - self.z0)
        self._run_updates(2)
        return self.pack()

    def jacobian(self, step_scale=1.0):
        """The linearised one-wingbeat map at the trim orbit (central differences)."""
        return monodromy(self.map, self.z0, self.steps * step_scale)


def _radius(model, trim, K, K_I, gain=1.0, delay=0.0, steps_per_beat=DEFAULT_STEPS_PER_BEAT,
            controller_factory=None):
    return spectral_radius(SampledDataLoop(model, trim, K, K_I, gain, delay, steps_per_beat,
                                           controller_factory=controller_factory).jacobian())


def _boundary(radius_at, stable, unstable, tol):
    """The root of r - 1 between a stable and an unstable value (Brent's method, to relative
    ``tol``): the stability boundary."""
    from scipy.optimize import brentq
    return brentq(lambda v: radius_at(v) - 1.0, stable, unstable,
                  xtol=tol * 1e-3, rtol=tol)


def largest_stable_gain(radius_at, cap=MARGIN_CAP_GAIN, tol=MARGIN_REL_TOL):
    """The first factor k > 1 on [K K_I] where r reaches 1 (doubling from 1, then Brent's
    method); None if r(1) >= 1, math.inf if still stable at ``cap``."""
    if radius_at(1.0) >= 1:
        return None
    lo = 1.0
    while lo < cap:
        hi = min(2 * lo, cap)
        if radius_at(hi) >= 1:
            return _boundary(radius_at, lo, hi, tol)
        lo = hi
    return math.inf


def smallest_stable_gain(radius_at, tol=MARGIN_REL_TOL):
    """The first factor k < 1 where r reaches 1 (halving from 1, then Brent's method); 0.0 if
    stable down to 1/1024, None if r(1) >= 1."""
    if radius_at(1.0) >= 1:
        return None
    hi = 1.0
    while hi > 1.0 / 1024:
        lo = hi / 2
        if radius_at(lo) >= 1:
            return _boundary(radius_at, hi, lo, tol)
        hi = lo
    return 0.0


def largest_stable_delay(radius_at, half_beat, cap_beats=40, tol=MARGIN_REL_TOL):
    """The first extra delay d (s) where r reaches 1 (steps of a quarter wingbeat from 0,
    then Brent's method); None if r(0) >= 1, math.inf beyond ``cap_beats`` wingbeats."""
    if radius_at(0.0) >= 1:
        return None
    lo, step = 0.0, half_beat / 2
    while lo < cap_beats * 2 * half_beat:
        hi = lo + step
        if radius_at(hi) >= 1:
            return _boundary(radius_at, lo, hi, tol)
        lo = hi
    return math.inf


@dataclass
class SampledDataResult:
    jacobian: np.ndarray
    multipliers: np.ndarray          # sorted by |mu| (exponent real part), ascending
    spectral_radius: float
    gain_margin: float | None
    gain_margin_lower: float | None
    delay_margin_s: float | None
    continuous_mapped: np.ndarray    # exp(lambda T) of the continuous LQR closed loop
    step_study: float                # max |change| of the multipliers with steps x10
    averaged_plant: dict | None = None   # the same loop on the cycle-averaged plant (A, B)

    def to_dict(self):
        def finite(v):
            return None if v is None or not math.isfinite(v) else float(v)
        return {"multipliers": _pairs(self.multipliers), "spectral_radius": self.spectral_radius,
                "gain_margin": finite(self.gain_margin),
                "gain_margin_lower": finite(self.gain_margin_lower),
                "delay_margin_s": finite(self.delay_margin_s),
                "continuous_lqr_exp_lambda_T": _pairs(self.continuous_mapped),
                "step_study": self.step_study,
                **({"cycle_averaged_plant": {k: finite(v) for k, v in self.averaged_plant.items()}}
                   if self.averaged_plant is not None else {})}


def sampled_data_analysis(model: Model, trim: TrimPoint, K, K_I, continuous_eigenvalues,
                          steps_per_beat=DEFAULT_STEPS_PER_BEAT, margins=True,
                          A=None, B=None, C=None, controller_factory=None) -> SampledDataResult:
    """Multipliers, spectral radius, gain margins and delay margin of the sampled-data loop at
    ``trim`` with gains K, K_I; ``continuous_eigenvalues`` (of the LQR closed loop) are mapped
    by exp(lambda T) for comparison. Given the cycle-averaged A, B and C, the same margins of
    the sampled-data loop closed around that linear plant (closed form) are added: what the
    sampling alone does, without the orbit's periodicity. ``controller_factory``: another
    controller (``SampledDataLoop``), whose gains the gain margin then scales."""
    period = 1.0 / trim.f
    loop = SampledDataLoop(model, trim, K, K_I, steps_per_beat=steps_per_beat,
                           controller_factory=controller_factory)
    J = loop.jacobian()
    mu, _ = sort_modes(np.linalg.eigvals(J), period)
    coarse, _ = sort_modes(np.linalg.eigvals(loop.jacobian(STEP_STUDY_FACTOR)), period)
    r = float(np.max(np.abs(mu)))
    gain = gain_low = delay = None
    if margins:
        known = {(1.0, 0.0): r}

        def radius(gain, delay):
            if (gain, delay) not in known:     # the searches revisit their brackets' ends
                known[gain, delay] = _radius(model, trim, K, K_I, gain, delay, steps_per_beat,
                                             controller_factory)
            return known[gain, delay]

        def by_gain(k):
            return radius(float(k), 0.0)

        def by_delay(d):
            return radius(1.0, float(d))
        gain = largest_stable_gain(by_gain)
        gain_low = smallest_stable_gain(by_gain)
        delay = largest_stable_delay(by_delay, 0.5 * period)
    mapped = np.sort_complex(np.exp(np.asarray(continuous_eigenvalues, complex) * period))
    averaged = None
    if A is not None:
        means0 = np.array([trim.means[k] for k in ("u", "w", "q", "chi", "vx", "vz")])

        def radius_averaged(gain=1.0, delay=0.0):
            return spectral_radius(averaged_plant_sampled_map(
                A, B, C, gain * np.asarray(K), gain * np.asarray(K_I), trim.f, means0, delay))
        averaged = {"spectral_radius": radius_averaged()}
        if margins:
            averaged.update(gain_margin=largest_stable_gain(radius_averaged),
                            gain_margin_lower=smallest_stable_gain(radius_averaged),
                            delay_margin_s=largest_stable_delay(lambda d: radius_averaged(1.0, d),
                                                                0.5 * period))
    return SampledDataResult(J, mu, r, gain, gain_low, delay, mapped,
                             float(np.max(np.abs(coarse - mu))), averaged)


# ---------------------------------------------------------------- cycle-averaged plant, closed form
def _segment_matrices(A, B, s):
    """Phi = e^(A s), Gamma = int_0^s e^(A r) dr B, Psi = int_0^s e^(A r) dr and
    Lam = int_0^s Gamma(r) dr, from one matrix exponential of (x, u, int x) (Van Loan)."""
    from scipy.linalg import expm
    n, m = B.shape
    big = np.zeros((2 * n + m, 2 * n + m))
    big[:n, :n] = A
    big[:n, n:n + m] = B
    big[n + m:, :n] = np.eye(n)               # d(int x)/dt = x
    E = expm(big * s)
    return E[:n, :n], E[:n, n:n + m], E[n + m:, :n], E[n + m:, n:n + m]


def averaged_plant_sampled_map(A, B, C, K, K_I, f0, means0, delay):
    """The closed form of the sampled-data map for the cycle-averaged linear plant
    dx/dt = A x + B u (Eq. 8) at a fixed wingbeat frequency f0 under Eq. 17 with half-wingbeat
    updates and an extra command delay, in SampledDataLoop's coordinates (x, H, D, S,
    commands oldest..newest), from matrix exponentials. ``means0``: the nominal wingbeat
    means (u, w, q, chi, vx, vz); C: Eq. 13."""
    h = 0.5 / f0
    G = np.vstack([np.eye(4), C[:2]])           # (u, w, q, chi, vx, vz) from x
    j = int(math.floor(delay / h))
    r = delay - j * h
    n_cmd = 1 if delay == 0 else j + 2
    size = 14 + 3 * n_cmd
    F = np.zeros((size, size))
    ix, iH, iD, iS = slice(0, 4), slice(4, 10), 10, slice(11, 14)

    def cmd(i):
        return slice(14 + 3 * i, 17 + 3 * i)
    # plant over the half wingbeat: command cmd(0) on [0, r), cmd(1) on [r, h) (or cmd(0) throughout)
    first, second = (0, 0) if n_cmd == 1 else (0, 1)
    P1, G1, S1, L1 = _segment_matrices(A, B, r)
    P2, G2, S2, L2 = _segment_matrices(A, B, h - r)
    X = np.zeros((4, size))                     # x after the half wingbeat
    X[:, ix] = P2 @ P1
    X[:, cmd(first)] += P2 @ G1
    X[:, cmd(second)] += G2
    Ix = np.zeros((4, size))                    # int of x over it
    Ix[:, ix] = S1 + S2 @ P1
    Ix[:, cmd(first)] += L1 + S2 @ G1
    Ix[:, cmd(second)] += L2
    H_new = G @ Ix
    F[ix] = X
    F[iH] = H_new
    # D' = h: no dependence. Means over the last wingbeat and the update (Eq. 17)
    Hold = np.zeros((6, size))
    Hold[:, iH] = np.eye(6)
    Dold = np.zeros((1, size))
    Dold[0, iD] = 1.0
    mean = (H_new + Hold - np.outer(means0, Dold)) / (2 * h)   # d[(H' + H) / (D' + D)]
    error = mean[[4, 5, 3]]                     # (vx, vz, chi)
    S_new = np.zeros((3, size))
    S_new[:, iS] = np.eye(3)
    S_new += h * K_I @ error
    F[iS] = S_new
    c_new = -K @ mean[:4] - S_new
    for i in range(n_cmd - 1):                  # the pipe shifts by one
        F[cmd(i), cmd(i + 1)] = np.eye(3)
    F[cmd(n_cmd - 1)] = c_new
    return F @ F


# ---------------------------------------------------------------- simulation check
def wingbeat_errors(model: Model, trim: TrimPoint, K, K_I, gain=1.0, n_beats=60,
                    perturbation=(0.01, 0.0, 0.0, 0.0), steps_per_beat=DEFAULT_STEPS_PER_BEAT,
                    controller_factory=None):
    """Closed-loop simulation (``closed_loop.run_closed_loop``, event stepping) from the trim
    orbit's phase-0 state plus ``perturbation`` of (u, w, q, chi), at constant reference
    ``trim.speed``. Returns the wingbeat-mean output error (vx - U, vz, chi - chi_ref) at each
    update at psi = 2 pi k, k = 2 .. n_beats (rows). ``controller_factory``: as in
    ``SampledDataLoop`` (default Eq. 17 with ``gain`` x [K K_I])."""
    from .closed_loop import run_closed_loop
    from .reference import Profile
    schedule = point_schedule(trim, K, K_I, gain) if controller_factory is None else None
    start = np.array([*trim.state0, 0.0, 0.0, 0.0])
    start[:4] += perturbation
    with warnings.catch_warnings():     # the one-point schedule is built at vx_ref = 0 first
        warnings.filterwarnings("ignore", message="reference speed", category=UserWarning)
        run = run_closed_loop(model, schedule, Profile([0.0], [trim.speed]),
                              (n_beats + 0.25) / trim.f, start, step=1.0, stepping="events",
                              steps_per_beat=steps_per_beat,
                              controller=None if controller_factory is None else controller_factory(gain))
    half = np.floor(run["psi"] / math.pi + 1e-12).astype(int)
    rows = [i for i in range(1, len(half)) if half[i] > half[i - 1] and half[i] % 2 == 0 and half[i] >= 4]
    return np.column_stack([run["vx_mean"][rows] - trim.speed, run["vz_mean"][rows],
                            run["chi_mean"][rows] - trim.chi_ref])


def decay_rate(errors, first=0):
    """Least-squares slope of log |e_k| (Euclidean norm of the rows) per wingbeat, from row
    ``first`` on: log |mu| of a dominant mode."""
    norms = np.linalg.norm(np.asarray(errors)[first:], axis=1)
    k = np.arange(len(norms))
    return float(np.polyfit(k, np.log(norms), 1)[0])
