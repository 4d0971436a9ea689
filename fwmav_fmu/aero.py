"""Quasi-steady blade-element aerodynamics with advance-ratio coefficients (paper Eqs. 2-3).

One wing is computed and X, Z, M doubled (longitudinal flight is symmetric). Body frame
b: x forward, y right wing, z down; all vectors below are body-frame components.

Geometry (docs/model.md section 2): the stroke plane contains y_b and is inclined at
beta = stroke_plane_angle to x_b, so it is horizontal at chi = beta::

    e_fwd = ( cos b, 0, sin b)    forward in the stroke plane
    n_sp  = (-sin b, 0, cos b)    stroke-plane normal, down at hover
    e_span = cos(phi) y_b - sin(phi) e_fwd          (phi > 0 swings the wing back)
    e_phi  = d e_span / d phi
    c_hat  = -cos(alpha) e_phi - sin(alpha) n_sp    (leading-edge direction)
    n      = e_span x c_hat                          (chord-plane normal)

The element at radius r sits on the feathering axis, p = hinge + r e_span.
"""
import math

from ._jit import njit
from .kinematics import feathering_angle, stroke_angle, stroke_rate
from .params import (P_ALPHAAMP, P_AEROSCALE, P_BETA, P_CALPHA, P_PHIAMP, P_RHO, P_SPAN,
                     P_XH, P_ZH)

__all__ = ["advance_ratio", "interpolate_k", "force_coefficients", "force_coefficients_sc",
           "wing_loads"]


@njit
def advance_ratio(vx, wind_x, f, phi_amp, span):
    """J = |vx - wind_x| / (4 phi_amp R f), paper Eq. 3 (mean tip speed 4 phi_amp R f)."""
    return abs(vx - wind_x) / (4.0 * phi_amp * span * f)


@njit
def interpolate_k(J, J_table, K_table):
    """Linear interpolation of the six K columns at J, clamped to the table's J range.

    Returns ((K_PL, K_VL, K_PD, K_VD, K_PM, K_VM), clamped).
    """
    n = J_table.shape[0]
    if n == 1 or J <= J_table[0]:
        i, s, clamped = 0, 0.0, J < J_table[0]
    elif J >= J_table[n - 1]:
        i, s, clamped = n - 2, 1.0, J > J_table[n - 1]
    else:
        i = 0
        while J_table[i + 1] < J:
            i += 1
        s, clamped = (J - J_table[i]) / (J_table[i + 1] - J_table[i]), False
    j = min(i + 1, n - 1)
    a, b = K_table[i], K_table[j]
    K = ((1 - s) * a[0] + s * b[0], (1 - s) * a[1] + s * b[1], (1 - s) * a[2] + s * b[2],
         (1 - s) * a[3] + s * b[3], (1 - s) * a[4] + s * b[4], (1 - s) * a[5] + s * b[5])
    return K, clamped


@njit
def force_coefficients(a, K):
    """C_L, C_D, C_M at angle of attack a in [0, pi/2], paper Eq. 2."""
    return force_coefficients_sc(math.sin(a), math.cos(a), K)


@njit
def force_coefficients_sc(sa, ca, K):
    """Paper Eq. 2 from sin(a) and cos(a) (the blade loop has them without trigonometry)."""
    c_lift = K[0] * sa * ca * ca + K[1] * sa * sa * ca
    c_drag = K[2] * sa * sa * ca + K[3] * sa * sa * sa
    c_moment = K[4] * sa * sa * ca + K[5] * sa * sa
    return c_lift, c_drag, c_moment


@njit
def wing_loads(u, w, q, chi, psi, f, phi0, alpha0, wind_x, wind_z,
               p, r_nodes, chord_w, chord2_w, J_table, K_table):
    """Aerodynamic X, Z (N) and M (N m) of BOTH wings about the CoM, body axes; and J.

    Each element's velocity through the air is body translation + pitch rotation + the
    wing's stroke motion - wind, its spanwise part dropped. Drag acts along -v; lift is
    perpendicular to v on the side of the chord-plane normal that opposes the motion.
    """
    beta = p[P_BETA]
    phi_amp = p[P_PHIAMP]
    phi = stroke_angle(psi, phi0, phi_amp)
    phidot = stroke_rate(psi, f, phi_amp)
    alpha = feathering_angle(psi, alpha0, p[P_ALPHAAMP], p[P_CALPHA])
    cb, sb = math.cos(beta), math.sin(beta)
    cp, sp = math.cos(phi), math.sin(phi)
    ca, sa = math.cos(alpha), math.sin(alpha)
    # unit vectors (x, y, z) in body axes
    es_x, es_y, es_z = -sp * cb, cp, -sp * sb              # e_span
    ep_x, ep_y, ep_z = -cp * cb, -sp, -cp * sb             # e_phi
    n_sp_x, n_sp_z = -sb, cb                               # n_sp (y = 0)
    ch_x = -ca * ep_x - sa * n_sp_x                        # c_hat
    ch_y = -ca * ep_y
    ch_z = -ca * ep_z - sa * n_sp_z
    nn_x = es_y * ch_z - es_z * ch_y                       # n = e_span x c_hat
    nn_y = es_z * ch_x - es_x * ch_z
    nn_z = es_x * ch_y - es_y * ch_x
    # wind in body axes; advance ratio from the global forward speed through the air
    cc, sc = math.cos(chi), math.sin(chi)
    wb_x = wind_x * cc - wind_z * sc
    wb_z = wind_x * sc + wind_z * cc
    vx = u * cc + w * sc
    J = advance_ratio(vx, wind_x, f, phi_amp, p[P_SPAN])
    Kt, _ = interpolate_k(J, J_table, K_table)
    scale = p[P_AEROSCALE]
    K = (Kt[0] * scale, Kt[1] * scale, Kt[2] * scale, Kt[3] * scale, Kt[4] * scale, Kt[5] * scale)
    half_rho = 0.5 * p[P_RHO]
    xh, zh = p[P_XH], p[P_ZH]
    fx = 0.0
    fz = 0.0
    my = 0.0
    for i in range(r_nodes.shape[0]):
        r = r_nodes[i]
        px = xh + r * es_x
        pz = zh + r * es_z
        # element velocity through the air: (u,0,w) + (0,q,0) x p + r phidot e_phi - wind
        vx_e = u + q * pz + r * phidot * ep_x - wb_x
        vy_e = r * phidot * ep_y
        vz_e = w - q * px + r * phidot * ep_z - wb_z
        v_c = vx_e * ch_x + vy_e * ch_y + vz_e * ch_z       # chordwise
        v_n = vx_e * nn_x + vy_e * nn_y + vz_e * nn_z       # normal to the chord plane
        speed2 = v_c * v_c + v_n * v_n
        if speed2 == 0.0:
            continue
        speed = math.sqrt(speed2)
        # angle of attack folded to [0, pi/2]: sin a = |v_n|/U, cos a = |v_c|/U
        c_lift, c_drag, c_moment = force_coefficients_sc(abs(v_n) / speed, abs(v_c) / speed, K)
        side = 1.0 if v_n * v_c > 0.0 else -1.0
        # per unit span: 1/2 rho U^2 c C (unit vector); unit vectors in (c_hat, n) basis:
        # v_hat = (v_c, v_n)/U ; lift_hat = side (v_n, -v_c)/U
        g = half_rho * speed * chord_w[i]
        f_c = g * (c_lift * side * v_n - c_drag * v_c)
        f_n = g * (-c_lift * side * v_c - c_drag * v_n)
        dfx = f_c * ch_x + f_n * nn_x
        dfz = f_c * ch_z + f_n * nn_z
        fx += dfx
        fz += dfz
        # pitching moment about the CoM: (p x F)_y = pz Fx - px Fz
        my += pz * dfx - px * dfz
        # feathering moment about the span axis, positive raising the local angle of attack
        if c_moment != 0.0:
            my += -side * half_rho * speed2 * chord2_w[i] * c_moment * es_y
    return 2.0 * fx, 2.0 * fz, 2.0 * my, J
