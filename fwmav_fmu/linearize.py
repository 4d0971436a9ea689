"""Cycle-averaged small-perturbation model at a trim (paper Eqs. 5, 8, 9).

The usual cycle-average method: the wings flap one wingbeat with the trim controls (plus a
control perturbation) while the body moves at a constant velocity, the trim orbit's
wingbeat mean (u, w, q = 0, chi) plus a state perturbation. Aerodynamic derivatives are
central differences of the cycle-mean X, Z, M; gravity and kinematic terms are analytic:

    d(du)/dt = X_u du/m + ... - g cos(chi) dchi - w dq - q dw
    d(dw)/dt = Z_u du/m + ... - g sin(chi) dchi + u dq + q du
    d(dq)/dt = (M_u du + M_w dw + M_q dq + M_chi dchi) / Iyy,  d(dchi)/dt = dq

The chi column carries an aerodynamic part too (chi enters J through vx); it is zero for
a J-independent coefficient table.
"""
from __future__ import annotations

import math

import numpy as np

from .dynamics import cycle_mean_loads
from .params import Model
from .trim import TrimPoint

__all__ = ["cycle_mean_loads_at", "linearize", "output_matrix"]

N_CYCLE_SAMPLES = 256
# central-difference steps: du, dw (m/s), dq (rad/s), dchi (rad), df (Hz), dphi0, dalpha0 (rad)
STATE_STEPS = np.array([1e-4, 1e-4, 1e-3, 1e-4])
CONTROL_STEPS = np.array([1e-3, 1e-4, 1e-4])


def cycle_mean_loads_at(model: Model, state, controls, n_samples=N_CYCLE_SAMPLES):
    """Wingbeat-mean (X, Z, M) at constant body state (u, w, q, chi) and controls."""
    u, w, q, chi = state
    f, phi0, alpha0 = controls
    return np.array(cycle_mean_loads(u, w, q, chi, f, phi0, alpha0, n_samples, *model.arrays()))


def linearize(model: Model, trim: TrimPoint, n_samples=N_CYCLE_SAMPLES):
    """A (4x4) and B_u (4x3) of paper Eq. 8 at ``trim``; state (du, dw, dq, dchi),
    input (df, dphi0, dalpha0). SI units."""
    arrays = model.arrays()
    x0 = trim.mean_state.copy()
    x0[2] = 0.0                                   # the mean pitch rate of a periodic orbit
    c0 = trim.controls

    def loads(x, c):
        return np.array(cycle_mean_loads(x[0], x[1], x[2], x[3], c[0], c[1], c[2],
                                         n_samples, *arrays))

    d_state = np.empty((3, 4))
    for j, h in enumerate(STATE_STEPS):
        e = np.zeros(4)
        e[j] = h
        d_state[:, j] = (loads(x0 + e, c0) - loads(x0 - e, c0)) / (2 * h)
    d_control = np.empty((3, 3))
    for j, h in enumerate(CONTROL_STEPS):
        e = np.zeros(3)
        e[j] = h
        d_control[:, j] = (loads(x0, c0 + e) - loads(x0, c0 - e)) / (2 * h)

    v = model.vehicle
    scale = np.array([1 / v.mass, 1 / v.mass, 1 / v.Iyy])[:, None]
    u, w, q, chi = x0
    A = np.zeros((4, 4))
    A[:3, :] = d_state * scale                    # paper Eq. 5, aerodynamic part
    A[0, 1] += -q                                 # -q w
    A[0, 2] += -w
    A[0, 3] += -v.g * math.cos(chi)               # -g sin(chi)
    A[1, 0] += q                                  # +q u
    A[1, 2] += u
    A[1, 3] += -v.g * math.sin(chi)               # +g cos(chi)
    A[3, 2] = 1.0                                 # dchi/dt = q
    B = np.zeros((4, 3))
    B[:3, :] = d_control * scale                  # paper Eq. 9
    return A, B


def output_matrix(chi_ref: float, speed: float) -> np.ndarray:
    """C of paper Eq. 13: y = (d vx, d vz, d chi) = C (du, dw, dq, dchi)."""
    c, s = math.cos(chi_ref), math.sin(chi_ref)
    return np.array([[c, s, 0.0, 0.0],
                     [-s, c, 0.0, -speed],
                     [0.0, 0.0, 0.0, 1.0]])
