"""Blade-element aerodynamics against independent facts: a hand-computed element,
symmetry, Galilean invariance of the wind, quadrature convergence."""
import math

import numpy as np
import pytest

from fwmav_fmu.aero import force_coefficients, wing_loads
from fwmav_fmu.linearize import cycle_mean_loads_at
from fwmav_fmu.params import quadrature_nodes


def test_one_blade_element_by_hand(model):
    """Mid-downstroke (psi = 0), body at rest, one quadrature node: the element moves
    forward in the stroke plane at r phi_amp 2 pi f; angle of attack = alpha0 - alpha_amp;
    lift is along -n_sp (up at hover), drag along -e_fwd."""
    m1 = model.with_(n_nodes=1)
    v = m1.vehicle
    p, r, cw, c2w, Jt, Kt = m1.arrays()
    f, alpha0 = 25.0, math.radians(90)
    X, Z, M, J = wing_loads(0.0, 0.0, 0.0, math.radians(70), 0.0, f, 0.0, alpha0, 0.0, 0.0,
                            p, r, cw, c2w, Jt, Kt)
    b = v.stroke_plane_angle
    e_fwd = np.array([math.cos(b), 0, math.sin(b)])
    n_sp = np.array([-math.sin(b), 0, math.cos(b)])
    speed = r[0] * v.phi_amp * 2 * math.pi * f
    aoa = alpha0 - v.alpha_amp
    K = model.table.K[0]
    c_lift = K[0] * math.sin(aoa) * math.cos(aoa) ** 2 + K[1] * math.sin(aoa) ** 2 * math.cos(aoa)
    c_drag = K[2] * math.sin(aoa) ** 2 * math.cos(aoa) + K[3] * math.sin(aoa) ** 3
    qc = 0.5 * v.rho * speed ** 2 * cw[0]
    force = 2 * qc * (c_lift * -n_sp + c_drag * -e_fwd)
    pos = np.array([v.x_hinge, 0, v.z_hinge]) + r[0] * np.array([0, 1, 0])
    moment = 2 * (pos[2] * force[0] / 2 - pos[0] * force[2] / 2)
    assert J == 0.0
    np.testing.assert_allclose([X, Z, M], [force[0], force[2], moment], rtol=1e-12, atol=1e-15)


def test_coefficients_shape():
    K = np.array([1.685, 3.06, 1.685, 3.06, 0.0, 0.0])
    c_lift, c_drag, _ = force_coefficients(math.pi / 4, K)
    assert c_lift == pytest.approx((1.685 + 3.06) / 2 ** 1.5)
    assert force_coefficients(0.0, K)[:2] == (0.0, 0.0)
    c_lift90, c_drag90, _ = force_coefficients(math.pi / 2, K)
    assert abs(c_lift90) < 1e-15 and c_drag90 == pytest.approx(3.06)


@pytest.mark.parametrize("chi_deg", [70.0, 55.0])
def test_hover_symmetry_no_horizontal_force_in_stroke_plane(model, chi_deg):
    """phi0 = 0, alpha0 = 90 deg, body at rest: down- and upstroke mirror each other, so
    the wingbeat-mean force along the stroke plane's forward direction vanishes."""
    X, Z, M = cycle_mean_loads_at(model, [0, 0, 0, math.radians(chi_deg)], [25.0, 0.0, math.pi / 2])
    b = model.vehicle.stroke_plane_angle
    along = X * math.cos(b) + Z * math.sin(b)
    normal = -X * math.sin(b) + Z * math.cos(b)
    assert abs(along) < 1e-12 * abs(normal)
    assert normal < 0                     # the mean force points up out of the stroke plane
    # ... and that is not an accident of symmetric settings: phi0 != 0 or alpha0 != 90 breaks it
    X2, Z2, _ = cycle_mean_loads_at(model, [0, 0, 0, math.radians(chi_deg)], [25.0, 0.0, math.radians(95)])
    assert abs(X2 * math.cos(b) + Z2 * math.sin(b)) > 1e-3 * abs(normal)


def test_wind_is_relative_motion(model):
    """Body moving forward at U in still air == body at rest in a wind of -U."""
    arrays = model.arrays()
    chi = math.radians(60)
    U = 0.7
    u, w = U * math.cos(chi), U * math.sin(chi)
    for psi in (0.3, 1.9, 4.0):
        moving = wing_loads(u, w, 0.0, chi, psi, 24.0, 0.01, 1.6, 0.0, 0.0, *arrays)
        windy = wing_loads(0.0, 0.0, 0.0, chi, psi, 24.0, 0.01, 1.6, -U, 0.0, *arrays)
        np.testing.assert_allclose(moving, windy, rtol=1e-12, atol=1e-16)


def test_quadrature_integrates_chord_moments_exactly():
    r, cw, c2w = quadrature_nodes(2.0, 0.5, 8)
    c0 = 4 * 0.5 / math.pi
    # int_0^R c dr = R c_bar (mean chord), int_0^R c r^2 dr = S R^2 r2^2 with r2^2 = 1/4
    assert cw.sum() == pytest.approx(2.0 * 0.5, rel=1e-13)
    assert (cw * r ** 2).sum() == pytest.approx(2.0 * 0.5 * 4.0 * 0.25, rel=1e-13)
    # int_0^R c^2 dr = c0^2 R * 2/3: c^2 carries (1-t), not (1-t)^(1/2), so the nodes built
    # for the forces integrate it only algebraically (it feeds only the K_PM, K_VM moment)
    errors = [abs(quadrature_nodes(2.0, 0.5, n)[2].sum() / (c0 ** 2 * 2.0 * 2 / 3) - 1) for n in (8, 32)]
    assert errors[1] < errors[0] < 1e-4


def test_quadrature_convergence_in_mean_forces(model, hover_trim):
    x, c = hover_trim.mean_state, hover_trim.controls
    reference = cycle_mean_loads_at(model.with_(n_nodes=64), x, c)
    scale = np.abs(reference[:2]).max()
    errors = [np.abs(cycle_mean_loads_at(model.with_(n_nodes=n), x, c) - reference).max() / scale
              for n in (2, 4, 16)]
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-6               # docs/model.md: converged to 1e-6 relative
