"""Floquet analysis of the trim orbit and of the sampled-data closed loop (fwmav_fmu.floquet),
against closed forms: LTI monodromy = expm(A T); Liouville's formula for the vehicle's orbit;
a linear plant under the Eq. 17 controller = the analytic discrete-time closed loop (with and
without an extra command delay); and against the nonlinear closed-loop simulation."""
import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from fwmav_fmu import floquet as fq
from fwmav_fmu.dynamics import N_STATE, rhs
from fwmav_fmu.linearize import output_matrix


# ---------------------------------------------------------------- generic monodromy
def _hover_like_matrix():
    # an unstable oscillatory pair and two stable real modes, as the vehicle's eig(A)
    rng = np.random.default_rng(3)
    V = rng.normal(size=(4, 4))
    D = np.array([[2.0, 9.3, 0, 0], [-9.3, 2.0, 0, 0], [0, 0, -16.0, 0], [0, 0, 0, -3.6]])
    return V @ D @ np.linalg.inv(V)


@pytest.mark.parametrize("forcing", [0.0, 0.7])
def test_lti_monodromy_is_expm_and_exponents_are_eig(forcing):
    """dx/dt = (A + forcing cos(2 pi t / T) (A + 3 I)) x: the forcing commutes with A and
    integrates to zero over a period, so the monodromy is expm(A T) in both cases."""
    A = _hover_like_matrix()
    T = 1 / 24.0
    F = A + 3 * np.eye(4)

    def period_map(x0):
        sol = solve_ivp(lambda t, x: (A + forcing * math.cos(2 * math.pi * t / T) * F) @ x,
                        (0, T), x0, rtol=1e-12, atol=1e-14, method="DOP853")
        return sol.y[:, -1]
    M = fq.monodromy(period_map, np.array([0.3, -0.1, 0.2, 0.05]), 1e-4)
    np.testing.assert_allclose(M, expm(A * T), rtol=1e-8, atol=1e-9)
    mu, lam = fq.sort_modes(np.linalg.eigvals(M), T)
    np.testing.assert_allclose(lam, np.sort_complex(np.linalg.eigvals(A)), atol=1e-6)
    np.testing.assert_allclose(mu, np.exp(lam * T), rtol=1e-12)


def test_exponents_use_the_principal_branch():
    T = 0.04
    lam = fq.floquet_exponents([np.exp(complex(-1.0, 3 * math.pi / 2)), -0.5], T)
    assert abs(lam[0].imag) <= math.pi / T and lam[1].imag == pytest.approx(math.pi / T)
    assert lam[0] == pytest.approx(complex(-1.0, -math.pi / 2) / T)


# ---------------------------------------------------------------- the vehicle's orbit
def _orbit_trace_mean(model, trim, n=400):
    """(1/T) int_0^T trace(d f / d x)(x(t), t) dt along the trim orbit (Liouville: = the sum
    of the Floquet exponents), trace by central differences of the right-hand side."""
    from fwmav_fmu.plant import Plant
    arrays = model.arrays()
    plant = Plant(model, steps_per_beat=800)
    plant.reset(np.array([*trim.state0, 0.0, 0.0, 0.0]))
    plant.controls[:] = trim.controls
    traces = []
    dy_p, dy_m = np.empty(N_STATE), np.empty(N_STATE)
    for k in range(n):
        if k:
            plant.advance(k / (n * trim.f))
        y = plant.y.copy()
        trace = 0.0
        for i, h in enumerate((1e-6, 1e-6, 1e-5, 1e-7)):
            yp, ym = y.copy(), y.copy()
            yp[i] += h
            ym[i] -= h
            rhs(yp, *trim.controls, 0.0, 0.0, *arrays, dy_p)
            rhs(ym, *trim.controls, 0.0, 0.0, *arrays, dy_m)
            trace += (dy_p[i] - dy_m[i]) / (2 * h)
        traces.append(trace)
    return float(np.mean(traces))      # periodic integrand: the uniform rule is spectral


@pytest.mark.parametrize("speed", [0.0, 1.0])
def test_orbit_floquet_exponents(model, speed, small_design):
    point = next(p for p in small_design.points if p.trim.speed == speed)
    result = fq.open_loop_floquet(model, point.trim)
    lam = result.exponents
    # Liouville: sum of exponents = orbit mean of the Jacobian's trace
    assert np.sum(lam).real == pytest.approx(_orbit_trace_mean(model, point.trim), rel=1e-4)
    assert abs(np.sum(lam).imag) < 1e-9
    # converged: differences x10 and twice the RK4 steps move the exponents little
    assert result.step_study["differences_x10"] < 1e-5
    assert result.step_study["rk4_steps_x2"] < 1e-2
    # sorted by real part, multipliers aligned with the exponents
    assert np.all(np.diff(lam.real) >= 0)
    np.testing.assert_allclose(np.exp(lam / point.trim.f), result.multipliers, rtol=1e-12)
    # the same structure as the cycle-averaged model: one unstable oscillatory pair, two
    # stable real modes
    for values in (lam, np.linalg.eigvals(point.A)):
        unstable = values[values.real > 0]
        assert len(unstable) == 2 and np.all(np.abs(unstable.imag) > 1)
        assert np.sum(np.abs(values[values.real < 0].imag) < 1e-9) == 2


# ---------------------------------------------------------------- linear plant, analytic loop
class LinearPlant:
    """dx/dt = A (x - x0) + B (c - c0) with psi = 2 pi f0 t, integrated exactly (matrix
    exponentials), with Plant's bookkeeping interface: state, history of the crossings of a
    multiple of pi (t, psi, integrals of u, w, q, chi, vx, vz), wingbeat means, controls.
    vx, vz are the outputs linearised at x0 (rows of C, Eq. 13) about (U, 0)."""

    def __init__(self, A, B, x0, c0, f0, U, C):
        self.A, self.B, self.x0, self.c0, self.f0 = A, B, np.asarray(x0, float), np.asarray(c0, float), f0
        self.G = np.vstack([np.eye(4), C[:2]])          # (u, w, q, chi, vx, vz) = G0 + G (x - x0)
        self.G0 = np.concatenate([self.x0, [U, 0.0]])
        self.controls = self.c0.copy()
        self.reset(np.array([*self.x0, 0, 0, 0]))

    def reset(self, state7, time=0.0):
        self.y = np.zeros(13)
        self.y[:7] = state7
        self.time = self.start_time = float(time)
        self.history = []
        self.means = self.G0 + self.G @ (self.y[:4] - self.x0)

    @property
    def state(self):
        return self.y[:7]

    def time_to_next_crossing(self):
        psi = self.y[6]        # a phase within 1e-9 rad past a crossing counts as on it
        return ((math.floor(psi / math.pi + 1e-9) + 1) * math.pi - psi) / (2 * math.pi * self.f0)

    def _segment(self, s):
        n = 4
        M = np.zeros((2 * n + 2, 2 * n + 2))          # [[A, b, I, 0], [0, 0, 0, 1], 0...]
        M[:n, :n] = self.A
        M[:n, n] = self.B @ (self.controls - self.c0)
        M[:n + 1, n + 1:] = np.eye(n + 1)
        E = expm(M * s)
        d = np.append(self.y[:4] - self.x0, 1.0)
        x_end = self.x0 + (E[:n + 1, :n + 1] @ d)[:n]
        integral_d = (E[:n + 1, n + 1:] @ d)[:n]
        self.y[7:13] += self.G0 * s + self.G @ integral_d
        self.y[:4] = x_end
        self.y[6] += 2 * math.pi * self.f0 * s
        self.time += s

    def advance(self, t_end):
        while self.time < t_end:
            to_cross = self.time_to_next_crossing()
            if self.time + to_cross <= t_end:
                self._segment(to_cross)
                self.y[6] = round(self.y[6] / math.pi) * math.pi
                self.history = (self.history + [np.concatenate([[self.time, self.y[6]], self.y[7:13]])])[-3:]
                if len(self.history) >= 3:
                    old, new = self.history[-3], self.history[-1]
                    self.means = (new[2:] - old[2:]) / (new[0] - old[0])
                else:
                    self.means = self.history[-1][2:] / (self.time - self.start_time)
            else:
                self._segment(t_end - self.time)

    def get_state(self):
        return (self.y.copy(), self.time, self.start_time, [h.copy() for h in self.history],
                self.means.copy(), self.controls.copy())

    def set_state(self, state):
        y, self.time, self.start_time, history, means, controls = state
        self.y, self.history, self.means = y.copy(), [h.copy() for h in history], means.copy()
        self.controls = controls.copy()


@pytest.mark.parametrize("delay_in_half_beats", [0.0, 0.3, 1.6])
def test_linear_plant_sampled_map_is_the_analytic_discrete_loop(model, small_design, delay_in_half_beats):
    point = small_design.points[0]
    trim = point.trim
    x0 = trim.mean_state
    linear_trim = dataclasses.replace(trim, u=x0[0], w=x0[1], q=x0[2], chi=x0[3])
    C = output_matrix(trim.chi_ref, trim.speed)
    delay = delay_in_half_beats * 0.5 / trim.f
    plant = LinearPlant(point.A, point.B, x0, trim.controls, trim.f, trim.speed, C)
    loop = fq.SampledDataLoop(None, linear_trim, point.K, point.K_I, delay=delay, plant=plant)
    J = loop.jacobian()
    expected = fq.averaged_plant_sampled_map(point.A, point.B, C, point.K, point.K_I, trim.f,
                                    plant.G0, delay)
    assert J.shape == expected.shape
    np.testing.assert_allclose(J, expected, atol=1e-7 * np.max(np.abs(expected)))
    np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(J))),
                               np.sort(np.abs(np.linalg.eigvals(expected))), atol=1e-7)


# ---------------------------------------------------------------- the vehicle's closed loop
@pytest.fixture(params=[0.0, 1.0], ids=["hover", "1 m/s"])
def sampled(request, small_design):
    """A design point and its sampled-data analysis (run by design_schedule)."""
    point = next(p for p in small_design.points if p.trim.speed == request.param)
    return point, point.sampled_data


def test_sampled_data_result(sampled):
    point, result = sampled
    assert result.spectral_radius == pytest.approx(np.max(np.abs(result.multipliers)))
    assert result.step_study < 1e-6
    assert result.spectral_radius < 1                           # the designed loop is stable
    assert 1 < result.gain_margin < fq.MARGIN_CAP_GAIN
    assert 0 < result.gain_margin_lower < 1
    assert 0 < result.delay_margin_s < math.inf
    np.testing.assert_allclose(np.sort_complex(result.continuous_mapped),
                               np.sort_complex(np.exp(point.closed_loop / point.trim.f)))


def test_margins_bracket_the_stability_boundary(model, sampled):
    point, result = sampled

    def radius(gain=1.0, delay=0.0):
        return fq.spectral_radius(fq.SampledDataLoop(model, point.trim, point.K, point.K_I,
                                                     gain=gain, delay=delay).jacobian())
    assert radius(gain=0.99 * result.gain_margin) < 1 < radius(gain=1.01 * result.gain_margin)
    assert radius(gain=1.01 * result.gain_margin_lower) < 1 < radius(gain=0.99 * result.gain_margin_lower)
    assert radius(delay=0.99 * result.delay_margin_s) < 1 < radius(delay=1.01 * result.delay_margin_s)


def test_simulation_decays_at_the_dominant_multiplier(model, sampled):
    """The nonlinear closed loop (closed_loop.run_closed_loop, event stepping) from the trim
    orbit with u + 0.01 m/s: log |e_k| of the wingbeat-mean output error falls per wingbeat by
    log |mu_1| of the dominant sampled-data multiplier.

    Tolerance: a second mode of relative amplitude eps at the start of the fit biases the slope
    by at most about eps rho^k0 |log rho| (rho = |mu_2 / mu_1|). The fit starts at k0 with
    rho^k0 = 1e-3, so the bias is below 1.1 % of log |mu_1| per unit eps here; we allow 2 %,
    and check the slope on the two halves of the window agree (the other modes have died) and
    that a 5x smaller perturbation gives the same rate (the perturbation is small enough to be
    linear)."""
    point, result = sampled
    mu1, mu2 = sorted(np.abs(result.multipliers))[-1:-3:-1]
    rho = mu2 / mu1
    k0 = int(math.ceil(math.log(1e-3) / math.log(rho)))
    n = k0 + 200
    predicted = math.log(mu1)
    rates = {}
    for amplitude in (0.01, 0.002):
        errors = fq.wingbeat_errors(model, point.trim, point.K, point.K_I, n_beats=n + 2,
                                    perturbation=(amplitude, 0, 0, 0))
        window = errors[k0:n]
        rates[amplitude] = fq.decay_rate(window)
        halves = fq.decay_rate(window[:100]), fq.decay_rate(window[100:])
        assert halves[0] == pytest.approx(halves[1], rel=0.01)
    assert rates[0.01] == pytest.approx(predicted, rel=0.02)
    assert rates[0.002] == pytest.approx(rates[0.01], rel=0.005)
    assert predicted < 0


def test_simulation_grows_just_beyond_the_gain_margin(model, sampled):
    """[K K_I] x 1.05 gain margin: the dominant multiplier is an oscillatory pair outside the
    unit circle and the simulated error grows at log |mu| per wingbeat. The fit starts after
    60 wingbeats (the next mode, 0.99 per wingbeat, has fallen to 0.1 relative to the growing
    pair); a complex pair makes log |e_k| oscillate about the trend, so we allow 10 %."""
    point, result = sampled
    gain = 1.05 * result.gain_margin
    J = fq.SampledDataLoop(model, point.trim, point.K, point.K_I, gain=gain).jacobian()
    mu = np.linalg.eigvals(J)
    dominant = mu[np.argmax(np.abs(mu))]
    assert abs(dominant) > 1 and abs(dominant.imag) > 0.1
    errors = fq.wingbeat_errors(model, point.trim, point.K, point.K_I, gain=gain, n_beats=200,
                                perturbation=(1e-4, 0, 0, 0))
    norms = np.linalg.norm(errors, axis=1)
    assert norms[-1] > 10 * norms[60]
    assert fq.decay_rate(errors[60:190]) == pytest.approx(math.log(abs(dominant)), rel=0.10)


def test_delay_validation(model, small_design):
    point = small_design.points[0]
    with pytest.raises(ValueError, match="delay"):
        fq.SampledDataLoop(model, point.trim, point.K, point.K_I, delay=-1e-3)


def test_design_figures(small_design, tmp_path):
    from fwmav_fmu.design import plot_design
    names = {p.name for p in plot_design(small_design, tmp_path)}
    assert {"floquet_vs_averaged.png", "sampled_data_stability.png"} <= names
    assert (tmp_path / "sampled_data_stability.png").stat().st_size > 10000
