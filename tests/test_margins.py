"""Margins by flight (fwmav_cosim.margins, issue 24): the black-box method against closed
forms. The multipliers identified from a free response are those of the system that made it;
on the cycle-averaged linear plant under the sampled Eq. 17 controller (the closed form of
tests/test_floquet.py, floquet.averaged_plant_sampled_map), the margins found by bisection on
the identified growth rate equal the analytic ones (the root of spectral radius = 1) within
the resolution the search reports."""
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from fwmav_cosim import margins as mg
from fwmav_cosim.exchange import Actuation
from fwmav_fmu import floquet as fq
from fwmav_fmu.linearize import output_matrix


def _free_response(M, n, observe, seed=0, steady=None):
    """n samples of y_k = observe(z_k) + steady, z_(k+1) = M z_k, from a random z_0."""
    z = np.random.default_rng(seed).normal(size=M.shape[0]) * 1e-3
    rows = []
    for _ in range(n):
        rows.append(observe(z))
        z = M @ z
    y = np.array(rows)
    return y + (steady if steady is not None else 0.0)


def test_identified_multipliers_are_the_system_s():
    """A 6-state system with a complex pair, two real modes and a fast pair, seen through 3
    channels about a steady value nobody knows: the identified multipliers are its
    eigenvalues (the fast pair, 0.05, dies in the skipped rows)."""
    rng = np.random.default_rng(3)
    mu = np.array([0.97 * np.exp(0.4j), 0.97 * np.exp(-0.4j), 0.9, -0.6, 0.05 + 0.02j,
                   0.05 - 0.02j])
    real_form = np.zeros((6, 6))
    real_form[:2, :2] = [[mu[0].real, -mu[0].imag], [mu[0].imag, mu[0].real]]
    real_form[2, 2], real_form[3, 3] = 0.9, -0.6
    real_form[4:, 4:] = [[0.05, -0.02], [0.02, 0.05]]
    T = rng.normal(size=(6, 6))
    M = T @ real_form @ np.linalg.inv(T)
    C = rng.normal(size=(3, 6))
    y = _free_response(M, 80, lambda z: C @ z, steady=np.array([24.0, 1.2, -0.03]))
    got = mg.multipliers(y)
    want = mu[:4]
    for m in want:              # the fast pair, cut by the rank, biases the others a little
        assert np.min(np.abs(got - m)) < 1e-5, (m, got)
    assert abs(got[0]) == pytest.approx(0.97, abs=1e-7)
    assert mg.growth_rate(y) == pytest.approx(math.log(0.97), abs=1e-7)


def test_no_motion_and_too_short_records():
    assert len(mg.multipliers(np.ones((50, 3)))) == 0
    assert mg.growth_rate(np.ones((50, 3))) == -math.inf
    assert len(mg.multipliers(np.random.default_rng(0).normal(size=(5, 2)))) == 0


@pytest.fixture(scope="module")
def hover_loop(small_design):
    """The closed-form wingbeat map of the hover design point: M(gain, delay)."""
    point = next(p for p in small_design.points if p.trim.speed == 0.0)
    trim = point.trim
    C = output_matrix(trim.chi_ref, trim.speed)
    means0 = np.concatenate([trim.mean_state, [trim.speed, 0.0]])

    def M(gain=1.0, delay=0.0):
        return fq.averaged_plant_sampled_map(point.A, point.B, C, gain * point.K,
                                             gain * point.K_I, trim.f, means0, delay)
    return M, 1.0 / trim.f


def _observe(z):
    """What a flight samples: the plant's state and the newest command."""
    return np.concatenate([z[:4], z[-3:]])


def _probe(M, gain, delay, value):
    y = _free_response(M(gain, delay), mg.FLIGHT_BEATS, _observe)
    mu = mg.multipliers(y)
    return mg.Probe(value, math.log(abs(mu[0])), abs(mu[0]), "completed")


def _radius(M, gain=1.0, delay=0.0):
    return float(np.max(np.abs(np.linalg.eigvals(M(gain, delay)))))


@pytest.mark.parametrize("which", ["gain", "gain_lower", "delay"])
def test_black_box_margins_equal_the_closed_form_within_the_resolution(hover_loop, which):
    M, period = hover_loop
    assert _radius(M) < 1
    if which == "delay":
        steps = [0.25 * period * k for k in range(1, 33)]
        value, half, probes = mg.find_margin(lambda d: _probe(M, 1.0, d, d), 0.0, steps,
                                             mg.DEFAULT_RESOLUTION)
        lo = max(s for s in [0.0] + steps if s < value and _radius(M, 1.0, s) < 1)
        exact = brentq(lambda d: _radius(M, 1.0, d) - 1, lo, value + 0.25 * period,
                       xtol=1e-12)
    else:
        steps = [2.0 ** (k if which == "gain" else -k) for k in range(1, 7)]
        value, half, probes = mg.find_margin(lambda g: _probe(M, g, 0.0, g), 1.0, steps,
                                             mg.DEFAULT_RESOLUTION)
        bracket = (1.0, value * 1.5) if which == "gain" else (value / 1.5, 1.0)
        exact = brentq(lambda g: _radius(M, g) - 1, *bracket, xtol=1e-12)
    assert half is not None and 0 < half <= mg.DEFAULT_RESOLUTION * value
    assert abs(value - exact) <= half + 1e-9 * exact, (value, exact, half)
    # and far tighter in fact: the identified growth is the exact one
    assert abs(value - exact) < 1e-4 * exact
    assert len(probes) < 20


def test_find_margin_edges():
    def probe(value):
        return mg.Probe(value, value - 3.0, None, "completed")  # unstable from 3 on
    assert mg.find_margin(probe, 4.0, [5.0], 0.01)[0] is None            # start unstable
    assert mg.find_margin(lambda v: mg.Probe(v, -1.0, None, "completed"), 1.0,
                          [2.0, 4.0], 0.01)[0] == math.inf
    assert mg.find_margin(lambda v: mg.Probe(v, -1.0, None, "completed"), 1.0,
                          [0.5, 0.25], 0.01)[0] == 0.0
    value, half, _ = mg.find_margin(probe, 1.0, [2.0, 4.0], 0.001)
    assert value == pytest.approx(3.0, abs=1e-12) and 0 < half <= 0.004 / 2 + 1e-12

    def diverging(value):       # a flight that left its bounds counts as unstable
        return mg.Probe(value, math.inf if value >= 3.0 else -0.1, None,
                        "diverged" if value >= 3.0 else "completed")
    value, half, _ = mg.find_margin(diverging, 1.0, [2.0, 4.0], 0.001)
    assert 3.0 - 2 * half <= value <= 3.0 + 2 * half


@pytest.mark.parametrize("kwargs, message", [
    (dict(gain=math.nan), "actuation gain"),
    (dict(delay=-1e-3), "actuation delay"),
    (dict(delay=math.inf), "actuation delay"),
])
def test_actuation_refuses_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Actuation(**kwargs)
