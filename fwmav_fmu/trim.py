"""Periodic-orbit trim (paper Sec. 2.5; Kim et al. 2015), by Newton shooting.

Unknowns z = (u0, w0, q0, chi0, f, phi0, alpha0): the state at phase 0 and the controls.
Conditions (7): after one wingbeat the state returns to itself (u, w, q, chi), and over it
mean vx = U, mean vz = 0, mean chi = chi_ref(U) = 70 deg - 20 deg/(m/s) U (paper Eq. 7).
The Jacobian is taken by central differences of one-wingbeat simulations; steps are damped
(backtracking) so the residual norm never grows.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from .dynamics import MEAN_NAMES, N_CROSSING_COLUMNS, N_STATE, advance
from .errors import TrimError
from .params import Model
from .reference import chi_reference

__all__ = ["TrimPoint", "TrimFailure", "simulate_wingbeat", "trim_at",
           "trim_sweep", "DEFAULT_STEPS_PER_BEAT"]

DEFAULT_STEPS_PER_BEAT = 100       # the trim search and the design
RESIDUAL_TOLERANCE = 1e-9
@dataclass
class TrimPoint:
    """A converged trim: controls, the state at phase 0, and the orbit's wingbeat means."""
    speed: float
    chi_ref: float
    f: float
    phi0: float
    alpha0: float
    u: float
    w: float
    q: float
    chi: float
    means: dict = field(default_factory=dict)   # u, w, q, chi, vx, vz over the wingbeat
    residual: float = math.nan
    iterations: int = 0

    @property
    def controls(self) -> np.ndarray:
        return np.array([self.f, self.phi0, self.alpha0])

    @property
    def state0(self) -> np.ndarray:
        return np.array([self.u, self.w, self.q, self.chi])

    @property
    def mean_state(self) -> np.ndarray:
        """Wingbeat mean (u, w, q, chi) of the trim orbit: the linearisation point."""
        return np.array([self.means[k] for k in ("u", "w", "q", "chi")])

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TrimFailure:
    """A speed where the trim search failed: why, and how close it got."""
    speed: float
    residual: float
    reason: str


def simulate_wingbeat(arrays, state0, controls, steps_per_beat=DEFAULT_STEPS_PER_BEAT):
    """One wingbeat (psi 0 -> 2 pi) from ``state0`` = (u, w, q, chi) at constant controls.

    Returns the final (u, w, q, chi) and the wingbeat means of u, w, q, chi, vx, vz.
    """
    f, phi0, alpha0 = controls
    y = np.zeros(N_STATE)
    y[:4] = state0
    crossings = np.zeros((4, N_CROSSING_COLUMNS))
    advance(y, 0.0, 1.0 / f, f, phi0, alpha0, 0.0, 0.0, steps_per_beat, *arrays, crossings,
            np.zeros(4))
    return y[:4].copy(), y[7:13] * f


def _residual(z, speed, chi_ref, arrays, steps):
    f = z[4]
    if not (f > 0 and math.isfinite(f)):
        return np.full(7, np.inf)
    end, means = simulate_wingbeat(arrays, z[:4], z[4:], steps)
    vx_mean, vz_mean, chi_mean = means[4], means[5], means[3]
    return np.concatenate([end - z[:4], [vx_mean - speed, vz_mean, chi_mean - chi_ref]])


def _initial_guess(speed, chi_ref, f_guess=25.0):
    c, s = math.cos(chi_ref), math.sin(chi_ref)
    return np.array([speed * c, speed * s, 0.0, chi_ref, f_guess, 0.0, math.pi / 2])


# finite-difference steps for (u0, w0, q0, chi0, f, phi0, alpha0)
_FD_STEPS = np.array([1e-6, 1e-6, 1e-5, 1e-7, 1e-5, 1e-7, 1e-7])


def trim_at(model: Model, speed: float, guess=None, steps_per_beat=DEFAULT_STEPS_PER_BEAT,
            tol=RESIDUAL_TOLERANCE, max_iter=40) -> TrimPoint:
    """Trim at forward speed ``speed`` (m/s).

    Parameters
    ----------
    model : the vehicle, coefficient table and quadrature
    speed : reference forward speed U, m/s
    guess : optional (7,) starting point (u0, w0, q0, chi0, f, phi0, alpha0); None: a hover-like
        guess rotated to chi_ref
    steps_per_beat : RK4 steps a wingbeat (even)
    tol : residual (max norm, m/s, rad/s, rad) to reach

    Raises
    ------
    TrimError
        with the speed, the best residual and the reason, if Newton does not converge or
        the controls leave the physical range (f <= 0, |phi0| >= pi/2, alpha0 outside (0, pi)).
    """
    arrays = model.arrays()
    chi_ref = chi_reference(speed)
    z = np.array(guess, float) if guess is not None else _initial_guess(speed, chi_ref)
    r = _residual(z, speed, chi_ref, arrays, steps_per_beat)
    norm = float(np.max(np.abs(r)))
    iteration = 0                       # Newton steps taken
    while norm >= tol:
        if iteration == max_iter:
            raise TrimError(f"U = {speed:g} m/s: no convergence in {max_iter} iterations "
                            f"(residual {norm:.3g} > {tol:g})", residual=norm)
        iteration += 1
        jac = np.empty((7, 7))
        for j in range(7):
            dz = np.zeros(7)
            dz[j] = _FD_STEPS[j]
            jac[:, j] = (_residual(z + dz, speed, chi_ref, arrays, steps_per_beat)
                         - _residual(z - dz, speed, chi_ref, arrays, steps_per_beat)) / (2 * dz[j])
        if not np.all(np.isfinite(jac)):
            raise TrimError(f"U = {speed:g} m/s: non-finite Jacobian (residual {norm:.3g})", residual=norm)
        try:
            step = np.linalg.solve(jac, -r)
        except np.linalg.LinAlgError:
            raise TrimError(f"U = {speed:g} m/s: singular Jacobian (residual {norm:.3g})", residual=norm) from None
        lam = 1.0
        while lam > 1e-4:
            z_new = z + lam * step
            r_new = _residual(z_new, speed, chi_ref, arrays, steps_per_beat)
            norm_new = float(np.max(np.abs(r_new)))
            if norm_new < norm:
                break
            lam *= 0.5
        else:
            raise TrimError(f"U = {speed:g} m/s: Newton stalled at residual {norm:.3g} "
                            f"after {iteration} iterations", residual=norm)
        z, r, norm = z_new, r_new, norm_new
        _check_controls(z, speed, norm)
    _, means = simulate_wingbeat(arrays, z[:4], z[4:], steps_per_beat)
    return TrimPoint(speed=float(speed), chi_ref=chi_ref, f=z[4], phi0=z[5], alpha0=z[6],
                     u=z[0], w=z[1], q=z[2], chi=z[3],
                     means=dict(zip(MEAN_NAMES, map(float, means))),
                     residual=norm, iterations=iteration)


def _check_controls(z, speed, norm):
    f, phi0, alpha0 = z[4:]
    if not f > 0:
        raise TrimError(f"U = {speed:g} m/s: frequency went to f = {f:.3g} Hz <= 0", residual=norm)
    if not abs(phi0) < math.pi / 2:
        raise TrimError(f"U = {speed:g} m/s: phi0 = {math.degrees(phi0):.1f} deg beyond +-90 deg",
                        residual=norm)
    if not 0 < alpha0 < math.pi:
        raise TrimError(f"U = {speed:g} m/s: alpha0 = {math.degrees(alpha0):.1f} deg outside (0, 180) deg",
                        residual=norm)


def trim_sweep(model: Model, speeds, steps_per_beat=DEFAULT_STEPS_PER_BEAT, progress=None):
    """Trim at each speed in order, each search started from the previous trim.

    Returns (points, failures). A failed speed is reported (speed, residual, reason) with a
    warning and left out; the next speed starts again from the last success.

    progress : optional callable(speed, result) called after each speed
    """
    points, failures = [], []
    for speed in speeds:
        guess = None
        if points:
            # continuation from the last success: its phase-0 state turned to the new chi_ref
            last = points[-1]
            shift = speed - last.speed
            guess = np.concatenate([last.state0, last.controls])
            guess[3] += chi_reference(speed) - chi_reference(last.speed)
            guess[0] += shift * math.cos(chi_reference(speed))
            guess[1] += shift * math.sin(chi_reference(speed))
        try:
            point = trim_at(model, speed, guess=guess, steps_per_beat=steps_per_beat)
        except TrimError as exc:
            failure = TrimFailure(speed=float(speed), residual=exc.residual, reason=str(exc))
            failures.append(failure)
            warnings.warn(f"trim failed and is left out of the schedule: {exc}", stacklevel=2)
            if progress:
                progress(speed, failure)
            continue
        points.append(point)
        if progress:
            progress(speed, point)
    return points, failures

