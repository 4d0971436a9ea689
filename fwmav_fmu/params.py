"""Loading and validating the data files: vehicle parameters and the K(J) table.

Data lives in files with their provenance (``fwmav_fmu/data``); this module turns them
into the flat arrays the numerical core uses and checks every value on the way, so that
a bad file fails here with a message naming the file and the field.
"""
from __future__ import annotations

import csv
import functools
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import DataFileError

__all__ = [
    "DATA_DIR", "DEFAULT_VEHICLE", "DEFAULT_COEFFICIENTS", "VEHICLE_FIELDS",
    "Vehicle", "CoefficientTable", "Model", "load_vehicle", "load_coefficients",
    "load_model", "quadrature_nodes",
]

DATA_DIR = Path(__file__).with_name("data")
DEFAULT_VEHICLE = DATA_DIR / "hawkmoth.toml"
DEFAULT_COEFFICIENTS = DATA_DIR / "coefficients_standin.csv"

# field name -> (must be > 0, must be finite); all are required.
VEHICLE_FIELDS = {
    "mass": True, "span": True, "mean_chord": True, "Iyy": True,
    "x_hinge": False, "z_hinge": False, "rho": True, "g": False,
    "stroke_plane_angle": False, "phi_amp": True, "alpha_amp": False, "C_alpha": True,
}
COEFFICIENT_COLUMNS = ("K_PL", "K_VL", "K_PD", "K_VD", "K_PM", "K_VM")

# Layout of the parameter vector handed to the numerical core (aero.py, dynamics.py).
P_MASS, P_IYY, P_SPAN, P_XH, P_ZH, P_RHO, P_G, P_BETA, P_PHIAMP, P_ALPHAAMP, P_CALPHA, \
    P_AEROSCALE = range(12)
N_PARAMS = 12


@dataclass(frozen=True)
class Vehicle:
    """Vehicle and fixed-kinematics parameters, SI units (angles in rad)."""
    mass: float
    span: float
    mean_chord: float
    Iyy: float
    x_hinge: float
    z_hinge: float
    rho: float
    g: float
    stroke_plane_angle: float
    phi_amp: float
    alpha_amp: float
    C_alpha: float
    name: str = ""
    source: str = ""
    stand_in: tuple[str, ...] = ()
    provenance: dict = field(default_factory=dict, compare=False, repr=False)


@dataclass(frozen=True)
class CoefficientTable:
    """K(J) table of paper Eq. 2: ``J`` (n,) strictly increasing, ``K`` (n, 6) in the
    column order K_PL, K_VL, K_PD, K_VD, K_PM, K_VM."""
    J: np.ndarray
    K: np.ndarray
    source: str = ""
    stand_in: bool = True


@dataclass(frozen=True)
class Model:
    """Everything the numerical core needs: vehicle, coefficient table, quadrature."""
    vehicle: Vehicle
    table: CoefficientTable
    n_nodes: int = 16
    aero_scale: float = 1.0

    def with_(self, **changes) -> "Model":
        """Copy with vehicle fields (``mass=...``) or model fields (``n_nodes=...``) changed."""
        vehicle_changes = {k: v for k, v in changes.items() if k in VEHICLE_FIELDS}
        model_changes = {k: v for k, v in changes.items() if k not in VEHICLE_FIELDS}
        vehicle = replace(self.vehicle, **vehicle_changes) if vehicle_changes else self.vehicle
        # a changed value is named as a parameter, not as a field of a file the user never saw
        _check_vehicle_values(vehicle, "parameters" if vehicle_changes
                              else vehicle.source or "<modified vehicle>")
        return replace(self, vehicle=vehicle, **model_changes)

    def arrays(self):
        """The core's inputs: (params, r_nodes, chord_weights, chord2_weights, J, K)."""
        v = self.vehicle
        p = np.zeros(N_PARAMS)
        p[P_MASS], p[P_IYY], p[P_SPAN] = v.mass, v.Iyy, v.span
        p[P_XH], p[P_ZH], p[P_RHO], p[P_G] = v.x_hinge, v.z_hinge, v.rho, v.g
        p[P_BETA], p[P_PHIAMP], p[P_ALPHAAMP] = v.stroke_plane_angle, v.phi_amp, v.alpha_amp
        p[P_CALPHA], p[P_AEROSCALE] = v.C_alpha, self.aero_scale
        r, cw, c2w = quadrature_nodes(v.span, v.mean_chord, self.n_nodes)
        return p, r, cw, c2w, self.table.J, self.table.K


def gauss_jacobi(n: int, alpha: float, beta: float):
    """Gauss-Jacobi nodes and weights on [-1, 1] for the weight (1-x)^alpha (1+x)^beta.

    Golub-Welsch: the nodes are the eigenvalues of the symmetric tridiagonal Jacobi matrix of
    the Jacobi polynomials' three-term recurrence, the weights mu0 times the squared first
    components of its eigenvectors (mu0 = the weight's integral). numpy only: the FMUs that
    compute nodes at start-up do not import scipy (0.2 s of every fresh process).
    """
    k = np.arange(n, dtype=float)
    ab = alpha + beta
    s = 2.0 * k + ab
    with np.errstate(invalid="ignore", divide="ignore"):
        diagonal = np.where(s * (s + 2.0) != 0.0, (beta ** 2 - alpha ** 2) / (s * (s + 2.0)),
                            (beta - alpha) / (ab + 2.0))
    m = k[1:]
    sm = 2.0 * m + ab
    off = np.sqrt(4.0 * m * (m + alpha) * (m + beta) * (m + ab)
                  / (sm ** 2 * (sm + 1.0) * (sm - 1.0)))
    nodes, vectors = np.linalg.eigh(np.diag(diagonal) + np.diag(off, 1) + np.diag(off, -1))
    mu0 = 2.0 ** (ab + 1.0) * math.gamma(alpha + 1.0) * math.gamma(beta + 1.0) \
        / math.gamma(ab + 2.0)
    return nodes, mu0 * vectors[0] ** 2


@functools.lru_cache(maxsize=16)
def _unit_nodes_kept(n):
    x, wx = gauss_jacobi(n, 0.5, 0.0)
    x.setflags(write=False)
    wx.setflags(write=False)
    return x, wx


def _unit_nodes(n):
    """Gauss-Jacobi nodes and weights of (1-x)^(1/2) on [-1, 1], computed once per ``n``
    (an eigendecomposition: 0.12 ms of every plant a Monte Carlo worker makes), as copies."""
    x, wx = _unit_nodes_kept(n)
    return x.copy(), wx.copy()


def quadrature_nodes(span: float, mean_chord: float, n: int):
    """Spanwise Gauss-Jacobi nodes for the elliptic chord c(r) = 4 c_bar/pi sqrt(1-(r/R)^2).

    With t = r/R, sqrt(1 - t^2) = (1 - t)^(1/2) (1 + t)^(1/2): Gauss-Jacobi quadrature with
    weight (1 - t)^(1/2) absorbs the square-root tip singularity, so smooth integrands
    converge spectrally instead of algebraically as Gauss-Legendre would.

    Returns
    -------
    r : (n,) radii, m
    chord_weights : (n,) weights w_i such that sum w_i g(r_i) = int_0^R c(r) g(r) dr
    chord2_weights : (n,) weights for int_0^R c(r)^2 g(r) dr (algebraic convergence only:
        c^2 is not of the weight's form; it serves only the K_PM, K_VM feathering moment)
    """
    if int(n) != n or n < 1:
        raise DataFileError(f"n_nodes = {n!r}: must be a positive integer")
    x, wx = _unit_nodes(int(n))                     # weight (1-x)^(1/2) on [-1, 1]
    t = 0.5 * (x + 1.0)                             # t in [0, 1], (1-t) = (1-x)/2
    w_t = wx * 0.5 ** 1.5                           # weight (1-t)^(1/2) dt
    c0 = 4.0 * mean_chord / math.pi
    rest = np.sqrt(1.0 + t)                          # smooth remainder of sqrt(1-t^2)
    r = span * t
    chord_weights = span * w_t * c0 * rest
    chord = c0 * np.sqrt(1.0 - t * t)
    chord2_weights = chord_weights * chord
    return r, chord_weights, chord2_weights


def _field(data: dict, name: str, path: str):
    if name not in data:
        raise DataFileError(f"{path}: missing field '{name}' (required: {', '.join(VEHICLE_FIELDS)})")
    entry = data[name]
    value = entry.get("value") if isinstance(entry, dict) else entry
    if isinstance(entry, dict) and "value" not in entry:
        raise DataFileError(f"{path}: field '{name}' has no 'value'")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DataFileError(f"{path}: field '{name}' = {value!r}: must be a number")
    return float(value)


def _check_vehicle_values(vehicle: Vehicle, path: str) -> None:
    for name, positive in VEHICLE_FIELDS.items():
        value = getattr(vehicle, name)
        if not math.isfinite(value):
            raise DataFileError(f"{path}: field '{name}' = {value!r}: must be finite")
        if positive and value <= 0:
            raise DataFileError(f"{path}: field '{name}' = {value!r}: must be > 0")
    if not 0 < vehicle.phi_amp < math.pi / 2:
        raise DataFileError(f"{path}: field 'phi_amp' = {vehicle.phi_amp!r}: must be in (0, pi/2) rad")


def load_vehicle(path: str | Path = DEFAULT_VEHICLE) -> Vehicle:
    """Read and validate a vehicle TOML file (see ``data/hawkmoth.toml`` for the format).

    Raises
    ------
    DataFileError
        naming the file and the field: missing file, missing field, non-numeric,
        non-finite or non-positive value where a positive one is needed.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise DataFileError(f"{path}: vehicle file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise DataFileError(f"{path}: not valid TOML: {exc}") from None
    values = {name: _field(data, name, str(path)) for name in VEHICLE_FIELDS}
    stand_in = tuple(n for n in VEHICLE_FIELDS
                     if isinstance(data[n], dict) and data[n].get("stand_in", False))
    provenance = {n: data[n].get("provenance", "") for n in VEHICLE_FIELDS if isinstance(data[n], dict)}
    vehicle = Vehicle(**values, name=str(data.get("name", path.stem)), source=str(path),
                      stand_in=stand_in, provenance=provenance)
    _check_vehicle_values(vehicle, str(path))
    return vehicle


def load_coefficients(path: str | Path = DEFAULT_COEFFICIENTS) -> CoefficientTable:
    """Read and validate a K(J) CSV table.

    Format: ``#`` comment lines and optional ``key = value`` metadata lines (``stand_in =
    true``), then a header with columns ``J, K_PL, K_VL, K_PD, K_VD, K_PM, K_VM`` (any
    order), then rows. J must be finite, >= 0 and strictly increasing.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise DataFileError(f"{path}: coefficient table not found") from None
    meta, body = {}, []
    for line in lines:
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if not body and "=" in s and "," not in s:
            key, _, value = s.partition("=")
            meta[key.strip()] = value.strip().lower()
            continue
        body.append(s)
    if not body:
        raise DataFileError(f"{path}: no header row (expected J,{','.join(COEFFICIENT_COLUMNS)})")
    reader = list(csv.reader(body))
    header = [h.strip() for h in reader[0]]
    for column in ("J",) + COEFFICIENT_COLUMNS:
        if column not in header:
            raise DataFileError(f"{path}: missing column '{column}' (header: {','.join(header)})")
    rows = reader[1:]
    if not rows:
        raise DataFileError(f"{path}: no data rows")
    table = np.empty((len(rows), 7))
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise DataFileError(f"{path}: data row {i + 1} has {len(row)} values, header has {len(header)}")
        for j, column in enumerate(("J",) + COEFFICIENT_COLUMNS):
            text = row[header.index(column)].strip()
            try:
                value = float(text)
            except ValueError:
                raise DataFileError(f"{path}: row {i + 1}, column '{column}' = {text!r}: not a number") from None
            if not math.isfinite(value):
                raise DataFileError(f"{path}: row {i + 1}, column '{column}' = {text!r}: must be finite")
            table[i, j] = value
    J = table[:, 0].copy()
    if np.any(J < 0):
        raise DataFileError(f"{path}: column 'J' has a negative value ({J.min()!r}); J >= 0")
    if np.any(np.diff(J) <= 0):
        k = int(np.argmax(np.diff(J) <= 0))
        raise DataFileError(f"{path}: column 'J' is not strictly increasing "
                            f"(row {k + 2}: {J[k + 1]!r} after {J[k]!r})")
    return CoefficientTable(J=J, K=np.ascontiguousarray(table[:, 1:]), source=str(path),
                            stand_in=meta.get("stand_in", "false") == "true")


def load_model(vehicle: str | Path | None = None, coefficients: str | Path | None = None,
               n_nodes: int = 16, aero_scale: float = 1.0) -> Model:
    """Vehicle + coefficient table + quadrature; ``None`` means the packaged stand-in file."""
    if not (math.isfinite(aero_scale) and aero_scale > 0):
        raise DataFileError(f"aero_scale = {aero_scale!r}: must be a finite number > 0")
    quadrature_nodes(1.0, 1.0, n_nodes)   # validates n_nodes
    return Model(vehicle=load_vehicle(vehicle or DEFAULT_VEHICLE),
                 table=load_coefficients(coefficients or DEFAULT_COEFFICIENTS),
                 n_nodes=int(n_nodes), aero_scale=float(aero_scale))
