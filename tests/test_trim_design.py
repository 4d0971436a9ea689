"""Trim, linearisation and LQR: residuals, failures reported, Riccati identity, stability,
the schedule file and its interpolation."""
import json
import math
import warnings

import numpy as np
import pytest

from fwmav_fmu.control_law import GainSchedule, ScheduledController
from fwmav_fmu.design import augment, schedule_dict, write_schedule
from fwmav_fmu.linearize import linearize, output_matrix
from fwmav_fmu.reference import chi_reference
from fwmav_fmu.trim import trim_sweep


def test_chi_reference_is_paper_eq7():
    assert math.degrees(chi_reference(0.0)) == pytest.approx(70.0)
    assert math.degrees(chi_reference(1.0)) == pytest.approx(50.0)


def test_trim_points_satisfy_the_conditions(small_design):
    for point in small_design.points:
        t = point.trim
        assert t.residual < 1e-9
        assert t.means["vx"] == pytest.approx(t.speed, abs=1e-9)
        assert abs(t.means["vz"]) < 1e-9
        assert t.means["chi"] == pytest.approx(chi_reference(t.speed), abs=1e-9)
        assert t.f > 0 and 0 < t.alpha0 < math.pi


def test_failed_trim_is_reported_not_raised(model):
    with pytest.warns(UserWarning, match="trim failed"):
        points, failures = trim_sweep(model, [0.0, 5.0, 0.2])
    assert [p.speed for p in points] == [0.0, 0.2]          # the sweep goes on after a failure
    assert failures[0].speed == 5.0 and "U = 5 m/s" in failures[0].reason


def test_trim_converging_on_its_last_allowed_iteration_is_a_success(model, hover_trim):
    """max_iter is the number of Newton steps allowed: a solve that needs exactly that many
    converges; one fewer is reported as no convergence."""
    from fwmav_fmu.errors import TrimError
    from fwmav_fmu.trim import trim_at
    needed = hover_trim.iterations
    assert needed >= 2
    exact = trim_at(model, 0.0, max_iter=needed)
    assert exact.iterations == needed and exact.residual < 1e-9
    with pytest.raises(TrimError, match=f"no convergence in {needed - 1} iterations"):
        trim_at(model, 0.0, max_iter=needed - 1)


def test_hover_linear_model_structure(model, hover_trim):
    A, B = linearize(model, hover_trim)
    g = model.vehicle.g
    chi = hover_trim.mean_state[3]
    assert A[0, 3] == pytest.approx(-g * math.cos(chi))   # gravity terms, analytic
    assert A[1, 3] == pytest.approx(-g * math.sin(chi))
    np.testing.assert_array_equal(A[3], [0, 0, 1, 0])
    np.testing.assert_array_equal(B[3], [0, 0, 0])
    eig = np.linalg.eigvals(A)
    assert np.max(eig.real) > 0                            # hovering vehicle: unstable
    assert np.any(np.abs(eig[eig.real > 0].imag) > 0)     # ... oscillatory mode


def test_no_floquet_leaves_the_keys_out(model, tmp_path):
    from fwmav_fmu.design import design_schedule, plot_design
    design = design_schedule(model, speeds=[0.0], envelope_speeds=None, progress=False, floquet=False)
    point = schedule_dict(design)["points"][0]
    assert "floquet" not in point and "sampled_data" not in point
    names = [p.name for p in plot_design(design, tmp_path)]
    assert "floquet_vs_averaged.png" not in names and "sampled_data_stability.png" not in names


def test_lqr_riccati_residual_and_stability(small_design):
    for p in small_design.points:
        A_aug, B_aug = augment(p.A, p.B, p.C)
        # residual computed in the design with the returned S: small relative to Q
        assert np.max(np.abs(p.riccati)) < 1e-8 * np.max(np.abs(small_design.Q))
        K_aug = np.hstack([p.K, p.K_I])
        closed = np.linalg.eigvals(A_aug - B_aug @ K_aug)
        assert np.all(closed.real < 0)
        np.testing.assert_allclose(np.sort_complex(closed), np.sort_complex(p.closed_loop),
                                   rtol=1e-8)


def test_output_matrix_is_the_linearised_velocity():
    """C's rows are d(vx, vz, chi)/d(u, w, q, chi) at (u, w) on the reference speed."""
    U, chi = 0.8, chi_reference(0.8)
    u, w = U * math.cos(chi), U * math.sin(chi)

    def outputs(x):
        uu, ww, _, cc = x
        return np.array([uu * math.cos(cc) + ww * math.sin(cc),
                         -uu * math.sin(cc) + ww * math.cos(cc), cc])
    x0 = np.array([u, w, 0, chi])
    J = np.column_stack([(outputs(x0 + e) - outputs(x0 - e)) / 2e-6 for e in np.eye(4) * 1e-6])
    np.testing.assert_allclose(output_matrix(chi, U), J, atol=1e-8)


def test_schedule_file_and_interpolation(small_design, tmp_path):
    path = write_schedule(small_design, tmp_path / "gain_schedule.json")
    data = json.loads(path.read_text())
    first = data["points"][0]
    for key in ("speed", "chi_ref", "trim", "A", "B", "C", "Q", "R", "K", "K_I",
                "open_loop_eigenvalues", "closed_loop_eigenvalues"):
        assert key in first
    for key in ("f", "phi0", "alpha0", "u", "w", "q", "chi"):
        assert key in first["trim"]
    for p in data["points"]:                         # Floquet keys (docs/floquet.md)
        exponents = np.array(p["floquet"]["exponents"])
        multipliers = np.array(p["floquet"]["multipliers"])
        assert exponents.shape == multipliers.shape == (4, 2)
        assert np.all(np.diff(exponents[:, 0]) >= 0)                  # sorted by real part
        np.testing.assert_allclose(np.hypot(*multipliers.T), np.exp(exponents[:, 0] / p["trim"]["f"]))
        sd = p["sampled_data"]
        assert sd["spectral_radius"] == pytest.approx(np.max(np.hypot(*np.array(sd["multipliers"]).T)))
        assert sd["gain_margin"] > 1 and 0 < sd["gain_margin_lower"] < 1 and sd["delay_margin_s"] > 0
        assert len(sd["continuous_lqr_exp_lambda_T"]) == 7
    schedule = GainSchedule.from_json(path)
    K = [np.array(p["K"]) for p in data["points"]]
    for node, k in zip((0.0, 0.5, 1.0), K):
        np.testing.assert_array_equal(schedule.at(node)[2], k)          # exact at the nodes
    np.testing.assert_allclose(schedule.at(0.25)[2], (K[0] + K[1]) / 2, rtol=1e-14)
    np.testing.assert_allclose(schedule.at(0.6)[2], 0.8 * K[1] + 0.2 * K[2], rtol=1e-14)
    with pytest.warns(UserWarning, match="outside the schedule"):
        np.testing.assert_array_equal(schedule.at(1.5)[2], K[2])       # clamped


def test_controller_holds_trim_until_a_full_wingbeat_then_updates_each_half(small_design, tmp_path):
    schedule = GainSchedule(schedule_dict(small_design)["points"])
    ctl = ScheduledController(schedule)
    ctl.reset(0.0, 0.0, 0.0)
    trim = schedule.at(0.0)
    means = [*trim[1], 0.0, 0.0]
    assert not ctl.step(0.01, 0.9 * math.pi, means, 0.0)
    assert not ctl.step(0.02, 1.1 * math.pi, means, 0.0)      # half a wingbeat: no mean yet
    assert ctl.step(0.04, 2.05 * math.pi, means, 0.0)          # full wingbeat: update
    np.testing.assert_allclose(ctl.controls, trim[0], atol=1e-15)   # on trim: no correction
    means_off = list(means)
    means_off[4] = 0.1                                          # vx 0.1 m/s too fast
    assert not ctl.step(0.05, 2.5 * math.pi, means_off, 0.0)
    assert ctl.step(0.06, 3.01 * math.pi, means_off, 0.0)
    # the integral term accumulated K_I * dt * e
    np.testing.assert_allclose(ctl.integral_term, trim[3] @ [0.02 * 0.1, 0, 0], rtol=1e-12)


def test_trim_controller_has_no_feedback(small_design):
    schedule = GainSchedule(schedule_dict(small_design)["points"])
    ctl = ScheduledController(schedule, feedback=False)
    ctl.reset(0.0, 0.0, 0.5)
    ctl.step(0.1, 4.1 * math.pi, [9, 9, 9, 9, 9, 9], 0.5)
    np.testing.assert_allclose(ctl.controls, schedule.at(0.5)[0])
