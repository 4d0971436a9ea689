"""The sampled-data LQR on the periodic model (fwmav_fmu.sampled_lqr), against independent
computations: for a linear time-invariant plant the design is python-control's dlqr of the
exact discretisation (expm, weights by quadrature); the closed-loop multipliers the design
predicts are the decay measured in the nonlinear simulation; the FMU's first command is the
design formula (S5-S7) evaluated here from the schedule file."""
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

from fwmav_fmu import floquet as fq
from fwmav_fmu import sampled_lqr as sl
from fwmav_fmu.linearize import output_matrix
from fwmav_fmu.plant import Plant
from test_floquet import LinearPlant

ROOT = Path(__file__).resolve().parent.parent
FMU = ROOT / "fmus" / "FwmavSampledLQR.fmu"
SCHEDULE = ROOT / "fmus" / "design" / sl.SCHEDULE_FILE


@pytest.fixture(scope="module")
def hover_entry(model, small_design):
    point = small_design.points[0]
    entry = sl.design_point(point.trim, point.A, point.B, point.C, small_design.Q,
                            small_design.R, lambda: Plant(model, 100))
    return point, entry


def test_lti_design_is_dlqr_of_the_exact_discretisation(small_design):
    """A linear plant dx/dt = A dx + B dc (Eq. 8, exactly integrated) at a fixed wingbeat
    frequency: both half wingbeats are the same map, so both periodic gains must equal
    dlqr of the exact zero-order-hold discretisation of (A~, B~) of Eq. 11 over 1/(2 f), with
    the continuous cost integrated over the half wingbeat (here by adaptive quadrature, not
    by Van Loan's exponential)."""
    import control
    point = small_design.points[1]                 # 0.5 m/s
    trim, A, B = point.trim, point.A, point.B
    C = output_matrix(trim.chi_ref, trim.speed)
    x0 = trim.mean_state
    linear_trim = dataclasses.replace(trim, u=x0[0], w=x0[1], q=x0[2], chi=x0[3])

    def factory():
        return LinearPlant(A, B, x0, trim.controls, trim.f, trim.speed, C)
    entry = sl.design_point(linear_trim, A, B, C, small_design.Q, small_design.R, factory,
                            means0=factory().G0)
    h = 0.5 / trim.f
    n, m = 7, 3
    F = np.zeros((n + m, n + m))
    F[:4, :4] = A
    F[4:7, :4] = C
    F[:4, 7:] = B
    E = expm(F * h)
    Phi, Gamma = E[:n, :n], E[:n, n:]
    W = np.zeros((n + m, n + m))
    W[:n, :n] = small_design.Q
    W[n:, n:] = small_design.R
    total, _ = quad_vec(lambda t: expm(F.T * t) @ W @ expm(F * t), 0.0, h, epsabs=1e-13, epsrel=1e-11)
    K_expected, _, _ = control.dlqr(Phi, Gamma, total[:n, :n], total[n:, n:], total[:n, n:])
    K_expected = np.asarray(K_expected)
    for p in (0, 1):
        np.testing.assert_allclose(entry["Phi"][p], Phi, atol=1e-7)
        np.testing.assert_allclose(entry["Gamma"][p], Gamma, atol=1e-7 * np.max(np.abs(Gamma)))
        np.testing.assert_allclose(entry["K"][p], K_expected, rtol=1e-5,
                                   atol=1e-6 * np.max(np.abs(K_expected)))
    # the discretised weights themselves: Van Loan's against the quadrature
    np.testing.assert_allclose(entry["Qd"], total[:n, :n], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(entry["Nd"], total[:n, n:], rtol=1e-8, atol=1e-12)


def test_periodic_gains_satisfy_both_riccati_steps(hover_entry):
    """P_0 from the lifted dlqr and P_1 from one Riccati step: one more step from P_1 over
    the first half must give P_0 back (the periodic Riccati equation), and the lifted K_0 the
    one-step K_0."""
    _, e = hover_entry
    F, G = [np.array(a) for a in e["Phi"]], [np.array(a) for a in e["Gamma"]]
    Qd, Rd, Nd = (np.array(e[k]) for k in ("Qd", "Rd", "Nd"))
    P0, P1 = (np.array(p) for p in e["P"])
    K0 = np.linalg.solve(Rd + G[0].T @ P1 @ G[0], G[0].T @ P1 @ F[0] + Nd.T)
    P0_again = Qd + F[0].T @ P1 @ F[0] - (F[0].T @ P1 @ G[0] + Nd) @ K0
    np.testing.assert_allclose(P0_again, P0, rtol=1e-7, atol=1e-9 * np.max(np.abs(P0)))
    assert e["lifted_gain_check"] < 1e-9 * np.max(np.abs(e["K"][0]))


def test_predicted_multipliers_equal_the_simulated_decay(model, hover_entry):
    """The design's closed-loop multipliers (dlqr of the lifted system) are the loop's as the
    analysis linearises it (SampledDataLoop, the nonlinear plant and the controller object the
    FMU wraps) and the decay of the nonlinear simulation (closed_loop.run_closed_loop): the
    wingbeat-mean error falls at log |mu_1| per wingbeat. Fit window as in test_floquet: from
    the wingbeat where the second mode is 1e-3 of the first, 200 wingbeats."""
    point, entry = hover_entry
    lifted = sorted(abs(complex(*v)) for v in entry["lifted_closed_loop_multipliers"])
    make = sl.point_factory(entry)
    J = fq.SampledDataLoop(model, point.trim, None, None, controller_factory=make).jacobian()
    loop = sorted(np.abs(np.linalg.eigvals(J)))
    # the 7 modes of the design are the loop's largest; the rest (filter, reconstruction) die
    np.testing.assert_allclose(loop[-7:], lifted, rtol=1e-6)
    mu1, mu2 = lifted[-1], lifted[-2]
    assert mu1 < 1
    k0 = int(math.ceil(math.log(1e-3) / math.log(mu2 / mu1)))
    n = k0 + 200
    rates = {}
    for amplitude in (0.01, 0.002):
        errors = fq.wingbeat_errors(model, point.trim, None, None, n_beats=n + 2,
                                    perturbation=(amplitude, 0, 0, 0), controller_factory=make)
        rates[amplitude] = fq.decay_rate(errors[k0:n])
    assert rates[0.01] == pytest.approx(math.log(mu1), rel=0.02)
    assert rates[0.002] == pytest.approx(rates[0.01], rel=0.005)


def test_schedule_file_and_its_analysis():
    if not SCHEDULE.is_file():
        pytest.skip(f"{SCHEDULE} not built (run build.py)")
    data = json.loads(SCHEDULE.read_text())
    if "sampled_data" not in data["points"][0]:
        pytest.skip(f"{SCHEDULE} built with --no-floquet (no analysis)")
    assert [p["speed"] for p in data["points"]] == pytest.approx([0.1 * i for i in range(11)])
    assert data["model"]["coefficients_stand_in"] is True       # stand-in stays labelled
    for p in data["points"]:
        sd = p["sampled_data"]
        assert sd["spectral_radius"] < 1
        assert sd["spectral_radius"] == pytest.approx(max(abs(complex(*v)) for v in
                                                          p["lifted_closed_loop_multipliers"]), rel=1e-6)
        assert 1 < sd["gain_margin"] and 0 < sd["gain_margin_lower"] < 1 and sd["delay_margin_s"] > 0


def _interp(points, speed, getter):
    speeds = [p["speed"] for p in points]
    i = max(j for j, s in enumerate(speeds) if s <= speed)
    t = (speed - speeds[i]) / (speeds[i + 1] - speeds[i])
    return (1 - t) * np.array(getter(points[i]), float) + t * np.array(getter(points[i + 1]), float)


def test_fmu_first_command_is_the_design_formula():
    """FwmavSampledLQR.fmu, reference 0.35 m/s (between two scheduled speeds), given means,
    psi stepped past 2 pi: its first feedback command is S5-S7 evaluated here from the
    schedule file (interpolated here), with the remembered commands at the trim (no
    earlier update) and s = dt e."""
    if not FMU.is_file():
        pytest.skip(f"{FMU} not built (run build.py)")
    from fmu_harness import open_fmu
    points = json.loads(SCHEDULE.read_text())["points"]
    U = 0.35
    mean0 = _interp(points, U, lambda p: [p["trim"]["mean"][k] for k in ("u", "w", "q", "chi", "vx", "vz")])
    means = mean0 + np.array([0.02, -0.01, 0.05, math.radians(1.0), 0.015, -0.008])
    names = ("u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean", "vz_mean")
    inst = open_fmu(FMU)
    try:
        inst.set("vx_ref", U)
        for name, value in zip(names, means):
            inst.set(name, float(value))
        inst.set("psi", 0.0)
        inst.call("exitInitializationMode")
        inst.do_step(0.0, 0.01)                 # starts the controller at psi = 0
        t1 = 0.01
        inst.set("psi", 2 * math.pi + 0.01)     # one wingbeat later: half index 2
        t2 = 0.05
        inst.do_step(t1, t2 - t1)
        got = np.array([inst.get(n) for n in ("f", "phi0", "alpha0")])
    finally:
        inst.close()
    controls = _interp(points, U, lambda p: [p["trim"][k] for k in ("f", "phi0", "alpha0")])
    K0 = _interp(points, U, lambda p: p["K"][0])       # the half starting at psi = 2 pi
    Rm = _interp(points, U, lambda p: p["Rm"][1])      # the half that ended: parity 1
    Sm = _interp(points, U, lambda p: p["Sm"][1])
    chi_ref = math.radians(70.0 - 20.0 * U)            # Eq. 7
    error = np.array([means[4] - U, means[5], means[3] - chi_ref])
    dm = means - mean0
    # the controller acts at the start of each step: its reset at t = 0, the update at t1
    zeta = (t1 - 0.0) * error + 0.5 * Sm @ dm
    expected = controls - K0 @ np.concatenate([Rm @ dm, zeta])
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-14)
    assert np.max(np.abs(got - controls)) > 1e-4       # the feedback really acted


def test_fmu_honours_the_contract_and_the_scenario_flies(tmp_path):
    """check-fmu passes FwmavSampledLQR.fmu as a controller (no finding, not even a warning),
    and the shipped scenario sampled_lqr flies (its first 4 s: hover, then the ramp starts)."""
    if not FMU.is_file():
        pytest.skip(f"{FMU} not built (run build.py)")
    from fwmav_cosim.cli import main
    from fwmav_cosim.contract import check_fmu
    assert check_fmu(FMU, "controller") == []
    code = main(["run", "sampled_lqr", "--stop-time", "4", "--out", str(tmp_path), "--quiet",
                 "--no-plots"])
    assert code == 0
    summary = json.loads((tmp_path / "sampled_lqr" / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["fmus"]["controller"]["path"].endswith("FwmavSampledLQR.fmu")
    assert summary["metrics"]["max_abs_vx_error"] < 0.1
