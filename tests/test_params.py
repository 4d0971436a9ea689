"""Data files: validation names the file and the field; K(J) interpolation and clamping."""
import re
from pathlib import Path

import numpy as np
import pytest

from fwmav_fmu.aero import advance_ratio, interpolate_k
from fwmav_fmu.errors import DataFileError
from fwmav_fmu.params import DEFAULT_COEFFICIENTS, DEFAULT_VEHICLE, load_coefficients, load_vehicle


def test_packaged_files_load_and_are_labelled_stand_in():
    vehicle = load_vehicle()
    table = load_coefficients()
    assert vehicle.mass == pytest.approx(1.648e-3)
    assert "Iyy" in vehicle.stand_in and "x_hinge" in vehicle.stand_in
    assert "rho" not in vehicle.stand_in
    assert table.stand_in
    assert "STAND-IN" in DEFAULT_COEFFICIENTS.read_text()


def _edit_vehicle(tmp_path, pattern, replacement):
    text = DEFAULT_VEHICLE.read_text()
    new = re.sub(pattern, replacement, text, count=1, flags=re.S)
    assert new != text
    path = tmp_path / "vehicle.toml"
    path.write_text(new)
    return path


def test_missing_field_names_file_and_field(tmp_path):
    path = _edit_vehicle(tmp_path, r"\[Iyy\].*?stand_in = true\n", "")
    with pytest.raises(DataFileError, match=r"vehicle\.toml: missing field 'Iyy'"):
        load_vehicle(path)


def test_negative_mass_names_file_and_field(tmp_path):
    path = _edit_vehicle(tmp_path, r"value = 1.648e-3", "value = -1.648e-3")
    with pytest.raises(DataFileError, match=r"vehicle\.toml: field 'mass' = -0\.001648: must be > 0"):
        load_vehicle(path)


def test_non_numeric_value(tmp_path):
    path = _edit_vehicle(tmp_path, r"value = 51.9e-3", 'value = "long"')
    with pytest.raises(DataFileError, match=r"field 'span' = 'long': must be a number"):
        load_vehicle(path)


def test_missing_file():
    with pytest.raises(DataFileError, match="nope.toml: vehicle file not found"):
        load_vehicle(Path("nope.toml"))


def _table(tmp_path, rows, header="J,K_PL,K_VL,K_PD,K_VD,K_PM,K_VM"):
    path = tmp_path / "table.csv"
    path.write_text("# test table\n" + header + "\n" + "\n".join(rows) + "\n")
    return path


def test_non_monotonic_J_column(tmp_path):
    path = _table(tmp_path, ["0,1,1,1,1,0,0", "0.5,1,1,1,1,0,0", "0.4,1,1,1,1,0,0"])
    with pytest.raises(DataFileError, match=r"table\.csv: column 'J' is not strictly increasing"):
        load_coefficients(path)


def test_missing_column(tmp_path):
    path = _table(tmp_path, ["0,1,1,1,1,0"], header="J,K_PL,K_VL,K_PD,K_VD,K_PM")
    with pytest.raises(DataFileError, match=r"table\.csv: missing column 'K_VM'"):
        load_coefficients(path)


def test_bad_number_in_table(tmp_path):
    path = _table(tmp_path, ["0,1,1,x,1,0,0"])
    with pytest.raises(DataFileError, match=r"row 1, column 'K_PD' = 'x'"):
        load_coefficients(path)


def test_interpolation_linear_and_clamped(tmp_path):
    path = _table(tmp_path, ["0.0,1,2,3,4,5,6", "0.5,3,2,1,0,-1,-2", "1.0,3,3,3,3,3,3"])
    table = load_coefficients(path)
    out, clamped = interpolate_k(0.25, table.J, table.K)
    assert not clamped
    np.testing.assert_allclose(out, [2, 2, 2, 2, 2, 2])
    out, clamped = interpolate_k(0.5, table.J, table.K)
    assert not clamped
    np.testing.assert_allclose(out, table.K[1])
    out, clamped = interpolate_k(3.0, table.J, table.K)          # clamped above
    assert clamped
    np.testing.assert_allclose(out, table.K[-1])
    out, clamped = interpolate_k(-0.1, table.J, table.K)         # clamped below
    assert clamped
    np.testing.assert_allclose(out, table.K[0])
    single = load_coefficients(_table(tmp_path, ["0.2,1,2,3,4,5,6"]))
    np.testing.assert_allclose(interpolate_k(0.7, single.J, single.K)[0], single.K[0])


def test_advance_ratio_formula():
    # J = |vx - wind_x| / (4 phi_amp R f): mean tip speed of a sinusoidal stroke of
    # peak-to-peak 2 phi_amp at frequency f is 2 * (2 phi_amp R) f.
    J = advance_ratio(1.0, 0.0, 25.0, np.radians(60), 0.05)
    assert J == pytest.approx(1.0 / (4 * np.radians(60) * 0.05 * 25.0))
    assert advance_ratio(-1.0, 0.0, 25.0, 1.0, 0.05) == advance_ratio(1.0, 0.0, 25.0, 1.0, 0.05)
    assert advance_ratio(1.0, 1.0, 25.0, 1.0, 0.05) == 0.0      # moving with the wind


def test_gauss_jacobi_nodes_match_scipy_and_integrate_polynomials_exactly():
    """The numpy Golub-Welsch nodes (so the plant FMU needs no scipy) against scipy's
    roots_jacobi, and against the defining property: exact for polynomials of degree < 2n."""
    import numpy as np
    from scipy.integrate import quad
    from scipy.special import roots_jacobi
    from fwmav_fmu.params import gauss_jacobi
    for n in (1, 2, 3, 4, 8, 16, 33, 64):
        for alpha, beta in ((0.5, 0.0), (0.0, 0.0), (1.5, 0.5)):
            x, w = gauss_jacobi(n, alpha, beta)
            xs, ws = roots_jacobi(n, alpha, beta)
            np.testing.assert_allclose(x, xs, rtol=0, atol=1e-12)
            np.testing.assert_allclose(w, ws, rtol=0, atol=1e-12 * ws.max())
    x, w = gauss_jacobi(6, 0.5, 0.0)
    for k in range(12):
        exact = quad(lambda t: (1 - t) ** 0.5 * t ** k, -1, 1, epsabs=1e-14, epsrel=1e-13)[0]
        assert abs(np.sum(w * x ** k) - exact) < 1e-12, k
