"""Wing kinematics, paper Eq. 1 (theta = 0), driven by the wing phase psi.

    phi(psi)   = phi0 - phi_amp sin(psi)
    alpha(psi) = alpha0 - alpha_amp / tanh(C_alpha) * tanh(C_alpha cos(psi))

with d psi/dt = 2 pi f (the phase is a state, so a change of f keeps the motion continuous).
psi = 0 is mid-downstroke (wing moving forward), psi = pi mid-upstroke.
"""
import math

from ._jit import njit

__all__ = ["stroke_angle", "stroke_rate", "feathering_angle"]


@njit
def stroke_angle(psi, phi0, phi_amp):
    """Stroke position phi (rad), positive backwards; paper Eq. 1."""
    return phi0 - phi_amp * math.sin(psi)


@njit
def stroke_rate(psi, f, phi_amp):
    """d phi/dt (rad/s) at constant f."""
    return -phi_amp * math.cos(psi) * 2.0 * math.pi * f


@njit
def feathering_angle(psi, alpha0, alpha_amp, c_alpha):
    """Feathering angle alpha (rad) from the stroke plane; paper Eq. 1."""
    return alpha0 - alpha_amp / math.tanh(c_alpha) * math.tanh(c_alpha * math.cos(psi))
