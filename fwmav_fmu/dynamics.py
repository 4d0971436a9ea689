"""3-DOF longitudinal equations of motion (paper Eq. 4) and their integrator.

State vector y (13): u, w, q, chi, x, z, psi, and the running integrals of
u, w, q, chi, vx, vz over time (for wingbeat means, integrated with the same accuracy).

    X - m g sin(chi) = m (du/dt + q w)
    Z + m g cos(chi) = m (dw/dt - q u)
    M = Iyy dq/dt,  dchi/dt = q,  dpsi/dt = 2 pi f
    dx/dt = vx = u cos chi + w sin chi,  dz/dt = vz = -u sin chi + w cos chi

Integrator: classical RK4 on a fixed grid in wing phase (``steps_per_beat`` steps a
wingbeat, grid anchored at psi = 0, so multiples of pi are grid points and wingbeat means
are exact integrals between them). A step that ends elsewhere (a communication point) is
shortened to land on it; the next step returns to the grid. Controls and wind are held
constant over a call.
"""
import math

import numpy as np

from ._jit import njit
from .aero import wing_loads
from .params import P_G, P_IYY, P_MASS

__all__ = ["N_STATE", "STATE_NAMES", "MEAN_NAMES", "N_CROSSING_COLUMNS", "GRID_STALLED", "rhs", "advance",
           "cycle_mean_loads", "global_velocity"]

N_STATE = 13
STATE_NAMES = ("u", "w", "q", "chi", "x", "z", "psi")
MEAN_NAMES = ("u", "w", "q", "chi", "vx", "vz")
I_PSI = 6
I_INTEGRALS = 7
# a crossing record: t, psi, then the six integrals at that instant
N_CROSSING_COLUMNS = 8
GRID_TOLERANCE = 1e-9        # in grid steps: a phase this close below a grid point is on it
GRID_STALLED = -2            # advance's answer when the phase grid stalls (far from psi = 0)


@njit
def global_velocity(u, w, chi):
    """vx, vz (vz positive down) from body velocity and pitch (docs/model.md section 1)."""
    c, s = math.cos(chi), math.sin(chi)
    return u * c + w * s, -u * s + w * c


@njit
def rhs(y, f, phi0, alpha0, wind_x, wind_z, p, r_nodes, chord_w, chord2_w, J_table, K_table,
        dy):
    """dy/dt of the state vector into ``dy`` (paper Eq. 4)."""
    u, w, q, chi = y[0], y[1], y[2], y[3]
    X, Z, M, _ = wing_loads(u, w, q, chi, y[I_PSI], f, phi0, alpha0, wind_x, wind_z,
                            p, r_nodes, chord_w, chord2_w, J_table, K_table)
    m, g = p[P_MASS], p[P_G]
    c, s = math.cos(chi), math.sin(chi)
    vx, vz = u * c + w * s, -u * s + w * c
    dy[0] = X / m - g * s - q * w
    dy[1] = Z / m + g * c + q * u
    dy[2] = M / p[P_IYY]
    dy[3] = q
    dy[4] = vx
    dy[5] = vz
    dy[6] = 2.0 * math.pi * f
    dy[7] = u
    dy[8] = w
    dy[9] = q
    dy[10] = chi
    dy[11] = vx
    dy[12] = vz


@njit
def _rk4_step(y, h, f, phi0, alpha0, wind_x, wind_z, p, r, cw, c2w, Jt, Kt, k1, k2, k3, k4, tmp):
    rhs(y, f, phi0, alpha0, wind_x, wind_z, p, r, cw, c2w, Jt, Kt, k1)
    for i in range(N_STATE):
        tmp[i] = y[i] + 0.5 * h * k1[i]
    rhs(tmp, f, phi0, alpha0, wind_x, wind_z, p, r, cw, c2w, Jt, Kt, k2)
    for i in range(N_STATE):
        tmp[i] = y[i] + 0.5 * h * k2[i]
    rhs(tmp, f, phi0, alpha0, wind_x, wind_z, p, r, cw, c2w, Jt, Kt, k3)
    for i in range(N_STATE):
        tmp[i] = y[i] + h * k3[i]
    rhs(tmp, f, phi0, alpha0, wind_x, wind_z, p, r, cw, c2w, Jt, Kt, k4)
    for i in range(N_STATE):
        y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit
def advance(y, t, t_end, f, phi0, alpha0, wind_x, wind_z, steps_per_beat,
            p, r_nodes, chord_w, chord2_w, J_table, K_table, crossings, loads):
    """Integrate ``y`` in place from time t to t_end (> t) at constant controls and wind.

    Each time the phase passes a multiple of pi the row (t, psi, integrals) is written into
    ``crossings``, a ring: crossing j into row j % len(crossings), so that the memory of a
    call does not depend on its length (the last len(crossings) crossings are kept; a call
    whose count is at most len(crossings) fills rows 0 .. n - 1 in order). The aerodynamic X,
    Z, M and J at the final state go into ``loads`` (4,). Returns the number of crossings, or
    GRID_STALLED if the grid stalls: beyond about 2^24 grid steps of phase the rounding of
    k h_grid can exceed GRID_TOLERANCE, and the next grid point computed is k again (the
    same empty step, for ever, before this check: psi = 16445 rad with 10000 steps a
    wingbeat, 44 s of flight at 60 Hz).
    """
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    tmp = np.empty(N_STATE)
    omega = 2.0 * math.pi * f
    h_grid = 2.0 * math.pi / steps_per_beat
    half = steps_per_beat // 2
    psi_start = y[I_PSI]
    psi_end = psi_start + omega * (t_end - t)
    n_cross = 0
    k_previous = -(2 ** 62)
    while True:
        psi = y[I_PSI]
        k = math.floor(psi / h_grid + GRID_TOLERANCE) + 1
        if k <= k_previous:
            return GRID_STALLED
        k_previous = k
        target = k * h_grid
        last = target >= psi_end
        if last:
            target = psi_end
        h = (target - psi) / omega
        if h > 0.0:
            _rk4_step(y, h, f, phi0, alpha0, wind_x, wind_z, p, r_nodes, chord_w, chord2_w,
                      J_table, K_table, k1, k2, k3, k4, tmp)
        y[I_PSI] = target
        t_now = t_end if last else t + (target - psi_start) / omega
        on_grid = (not last) or abs(psi_end - k * h_grid) <= GRID_TOLERANCE * h_grid
        if last and on_grid:
            # an end this close to grid point k is on it: psi is k h_grid exactly, so whoever
            # reads psi (a controller's half-wingbeat clock) sees the crossing counted here
            y[I_PSI] = k * h_grid
        if on_grid and k % half == 0:
            row = n_cross % crossings.shape[0]
            crossings[row, 0] = t_now
            crossings[row, 1] = target
            for i in range(6):
                crossings[row, 2 + i] = y[I_INTEGRALS + i]
            n_cross += 1
        if last:
            X, Z, M, J = wing_loads(y[0], y[1], y[2], y[3], y[I_PSI], f, phi0, alpha0,
                                    wind_x, wind_z, p, r_nodes, chord_w, chord2_w,
                                    J_table, K_table)
            loads[0] = X
            loads[1] = Z
            loads[2] = M
            loads[3] = J
            return n_cross


@njit
def cycle_mean_loads(u, w, q, chi, f, phi0, alpha0, n_samples,
                     p, r_nodes, chord_w, chord2_w, J_table, K_table):
    """Wingbeat-mean X, Z, M with the body moving at constant (u, w, q, chi).

    The loads are periodic in psi, so the uniform (trapezoidal) rule converges spectrally.
    """
    sx = 0.0
    sz = 0.0
    sm = 0.0
    for i in range(n_samples):
        psi = 2.0 * math.pi * i / n_samples
        X, Z, M, _ = wing_loads(u, w, q, chi, psi, f, phi0, alpha0, 0.0, 0.0,
                                p, r_nodes, chord_w, chord2_w, J_table, K_table)
        sx += X
        sz += Z
        sm += M
    return sx / n_samples, sz / n_samples, sm / n_samples
