"""Equations of motion and the integrator: analytic limits, convergence, periodicity,
windowed means and the state round trip."""
import math

import numpy as np
import pytest

from fwmav_fmu.errors import FwmavError
from fwmav_fmu.plant import Plant
from fwmav_fmu.trim import DEFAULT_STEPS_PER_BEAT, simulate_wingbeat


def test_free_fall_without_aerodynamics(model):
    """With the aerodynamic coefficients scaled to ~0 the body falls: vz = g t, x const,
    z = g t^2 / 2, no rotation, whatever the pitch."""
    plant = Plant(model.with_(aero_scale=1e-14))
    chi = math.radians(40)
    plant.reset([0, 0, 0, chi, 0, 0, 0])
    plant.controls[:] = (25.0, 0.0, math.pi / 2)
    plant.advance(0.2)
    vx, vz = plant.velocity()
    g = model.vehicle.g
    assert vz == pytest.approx(g * 0.2, rel=1e-9)
    assert abs(vx) < 1e-9
    assert plant.state[5] == pytest.approx(g * 0.2 ** 2 / 2, rel=1e-9)
    assert plant.state[3] == pytest.approx(chi, abs=1e-12)


def test_time_step_convergence(model, hover_trim):
    """RK4 on the phase grid: the one-wingbeat error shrinks under refinement (faster than
    first order), and 100 steps a wingbeat is within 1e-5 of the converged state."""
    arrays = model.arrays()
    reference, _ = simulate_wingbeat(arrays, hover_trim.state0, hover_trim.controls, 6400)
    errors = {n: np.abs(simulate_wingbeat(arrays, hover_trim.state0, hover_trim.controls, n)[0]
                        - reference).max() for n in (25, 50, 100, 200)}
    assert errors[25] > errors[50] > errors[100] > errors[200]
    assert errors[25] / errors[100] > 100          # > 2nd order over this range
    assert errors[100] < 1e-5


def test_one_wingbeat_from_trim_returns_to_start(model, hover_trim):
    """The Plant, stepped with uneven communication steps, comes back to the trim state
    after exactly one wingbeat; the trim residual itself is below 1e-9."""
    assert hover_trim.residual < 1e-9
    plant = Plant(model, DEFAULT_STEPS_PER_BEAT)      # the trim's own discretisation
    plant.reset([*hover_trim.state0, 0.0, 0.0, 0.0])
    plant.controls[:] = hover_trim.controls
    period = 1.0 / hover_trim.f
    for t in np.cumsum([0.13, 0.31, 0.07, 0.29, 0.2]) * period:
        plant.advance(t)
    assert plant.state[6] == pytest.approx(2 * math.pi, rel=1e-12)
    np.testing.assert_allclose(plant.state[:4], hover_trim.state0, atol=2e-6)


def test_windowed_means_match_the_trim_orbit(model):
    from fwmav_fmu.trim import trim_at
    trim = trim_at(model, 0.6)
    plant = Plant(model, DEFAULT_STEPS_PER_BEAT)
    plant.reset([*trim.state0, 0.0, 0.0, 0.0])
    plant.controls[:] = trim.controls
    dt = 1.7e-3
    t = 0.0
    while plant.state[6] < 2.2 * math.pi:
        t += dt
        plant.advance(t)
    means = plant.mean_dict()
    assert means["vx"] == pytest.approx(0.6, abs=1e-6)
    assert means["chi"] == pytest.approx(trim.chi_ref, abs=1e-6)
    assert abs(means["vz"]) < 1e-6
    for key in ("u", "w", "q", "chi"):
        assert means[key] == pytest.approx(trim.means[key], abs=2e-6)


def test_accuracy_holds_whatever_the_communication_step(model, hover_trim):
    """0.2 s of flight at the default 64 steps a wingbeat, communicated every 1 ms, 10 ms or
    50 ms (partial steps land on each point): each within the same small error of a
    converged (1600 steps a wingbeat) run."""
    def run(dt, steps=None):
        plant = Plant(model) if steps is None else Plant(model, steps)
        plant.reset([*hover_trim.state0, 0.0, 0.0, 0.0])
        plant.controls[:] = hover_trim.controls + [0.3, 0.01, 0.0]
        for k in range(1, int(round(0.2 / dt)) + 1):
            plant.advance(k * dt)
        return plant.state.copy()
    converged = run(0.05, steps=1600)
    for dt in (1e-3, 1e-2, 0.05):
        np.testing.assert_allclose(run(dt), converged, rtol=2e-5, atol=1e-6)


def test_state_round_trip_is_bitwise(model, hover_trim):
    plant = Plant(model)
    plant.reset([*hover_trim.state0, 0.0, 0.0, 0.0])
    plant.controls[:] = hover_trim.controls
    plant.advance(0.05)
    saved = plant.get_state()
    plant.advance(0.1)
    first = (plant.state.copy(), plant.means.copy())
    plant.set_state(saved)
    plant.advance(0.1)
    assert np.array_equal(plant.state, first[0]) and np.array_equal(plant.means, first[1])


def test_bad_controls_are_named(model):
    plant = Plant(model)
    plant.controls[:] = (0.0, 0.0, 1.5)
    with pytest.raises(FwmavError, match=r"f = 0\.0 Hz"):
        plant.advance(0.01)
    plant.controls[:] = (25.0, float("nan"), 1.5)
    with pytest.raises(FwmavError, match=r"phi0 = nan"):
        plant.advance(0.01)
    with pytest.raises(FwmavError, match="steps_per_beat = 7"):
        Plant(model, steps_per_beat=7)
