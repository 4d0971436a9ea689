"""The C plant (fwmav_fmu/slaves/native/cmodel/plant_core.c) against the Python model it ports.

plant_core.c (with pyformat.c, its messages' number formats) is compiled into a shared
library with the system C compiler and driven through ctypes next to the Python model (the
numba kernels of aero.py and dynamics.py, and plant.Plant), over random states, inputs and
parameters across the whole envelope (slaves/interface.py PLANT_RANGES) and random
coefficient tables. Every value must agree to TOLERANCE = 1e-13 relative; the port does
the same floating-point operations in the same order, so in practice they agree to the last
bit (the measured maxima are printed: run with ``-s``). The messages equal Python's, also
under a C locale with a decimal comma.

Relative differences are |c - py| / max(|py|, floor). The floor is 1e-300 (a guard against
0/0 only, no absolute tolerance): every compared value is either bit-equal or must agree
relatively; NaN equals NaN and inf equals inf of the same sign.
"""
import ctypes
import math
import os
import re
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fwmav_fmu import aero, diagnostics, dynamics, kinematics
from fwmav_fmu import plant as plant_module
from fwmav_fmu.errors import FwmavError
from fwmav_fmu.params import (P_ALPHAAMP, P_CALPHA, P_PHIAMP, P_SPAN, CoefficientTable,
                               load_model)
from fwmav_fmu.plant import Plant
from fwmav_fmu.slaves.interface import parameter_range

CMODEL = Path(__file__).resolve().parent.parent / "fwmav_fmu" / "slaves" / "native" / "cmodel"
TOLERANCE = 1e-13
FLOOR = 1e-300
HEADER = (CMODEL / "plant_core.h").read_text()


def _define(name):
    return int(re.search(rf"#define {name} (\d+)", HEADER).group(1))


MAX_NODES, MAX_TABLE = _define("FW_MAX_NODES"), _define("FW_MAX_TABLE")
N_STATE, N_COLUMNS = _define("FW_N_STATE"), _define("FW_CROSSING_COLUMNS")
ADVANCE_BAD_PHASE, ADVANCE_STALLED = -1, -2
D = ctypes.c_double


class FwPlantModel(ctypes.Structure):
    _fields_ = [("p", D * 12), ("n_nodes", ctypes.c_int), ("r", D * MAX_NODES),
                ("chord_w", D * MAX_NODES), ("chord2_w", D * MAX_NODES),
                ("n_table", ctypes.c_int), ("J", D * MAX_TABLE), ("K", (D * 6) * MAX_TABLE)]


EMIT = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p)
CROSSING = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.POINTER(D))


class FwLog(ctypes.Structure):
    _fields_ = [("emit", EMIT), ("context", ctypes.c_void_p)]


class FwPlant(ctypes.Structure):
    _fields_ = [("steps_per_beat", ctypes.c_int), ("tip_speed_per_hz", D), ("J_low", D),
                ("J_high", D), ("controls", D * 3), ("wind", D * 2), ("y", D * N_STATE),
                ("time", D), ("start_time", D), ("history", (D * N_COLUMNS) * 3),
                ("n_history", ctypes.c_int), ("means", D * 6), ("loads", D * 4),
                ("loads_valid", ctypes.c_int), ("clamp_warned", ctypes.c_int),
                ("has_anchor", ctypes.c_int), ("anchor_y", D * N_STATE), ("anchor_t", D),
                ("anchor_inputs", D * 5), ("anchor_y_left", D * N_STATE),
                ("anchor_t_left", D), ("crossings_flown", ctypes.c_longlong)]


def _layout_probe():
    """C source giving sizeof and every field's offsetof, to check the ctypes mirrors."""
    lines = ['#include <stddef.h>', '#include "plant_core.h"',
             'size_t fwt_layout(int i) {', '    static const size_t v[] = {']
    for struct in (FwPlantModel, FwPlant):
        lines.append(f"        sizeof({struct.__name__}),")
        lines += [f"        offsetof({struct.__name__}, {name})," for name, _ in struct._fields_]
    lines += ["    };", "    return v[i];", "}"]
    return "\n".join(lines) + "\n"


def _compiler():
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    cc = _compiler()
    if cc is None:
        pytest.skip("no C compiler (cc, gcc, clang or $CC) to build plant_core.c")
    out = tmp_path_factory.mktemp("plant_core")
    (out / "probe.c").write_text(_layout_probe())
    so = out / "libplant_core.so"
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror",
                    f"-I{CMODEL}", str(CMODEL / "plant_core.c"), str(CMODEL / "pyformat.c"),
                    str(out / "probe.c"),
                    "-o", str(so), "-lm"], check=True, capture_output=True, text=True)
    lib = ctypes.CDLL(str(so))
    pm, pp, pl = ctypes.POINTER(FwPlantModel), ctypes.POINTER(FwPlant), ctypes.POINTER(FwLog)
    pd, ints = ctypes.POINTER(D), ctypes.c_int
    sig = {
        "fw_stroke_angle": (D, [D, D, D]), "fw_stroke_rate": (D, [D, D, D]),
        "fw_feathering_angle": (D, [D, D, D, D]), "fw_advance_ratio": (D, [D] * 5),
        "fw_interpolate_k": (ints, [D, pm, pd]),
        "fw_force_coefficients_sc": (None, [D, D, pd, pd]),
        "fw_wing_loads": (None, [D] * 10 + [pm, pd]),
        "fw_rhs": (None, [pd] + [D] * 5 + [pm, pd]),
        "fw_rk4_step": (None, [pd] + [D] * 6 + [pm]),
        "fw_advance": (ctypes.c_longlong, [pd] + [D] * 7 + [ints, pm, CROSSING,
                                                            ctypes.c_void_p, pd]),
        "fw_global_velocity": (None, [D, D, D, pd, pd]),
        "fw_plant_init": (ints, [pp, pm, ints, pl]),
        "fw_plant_reset": (None, [pp, pd, D]),
        "fw_plant_advance": (ints, [pp, pm, D, pl]),
        "fw_plant_advance_to_crossing": (ints, [pp, pm, D, pd, pl]),
        "fw_plant_half_wingbeats": (ctypes.c_longlong, [pp]),
        "fw_plant_velocity": (None, [pp, pd, pd]),
        "fw_plant_loads": (ints, [pp, pm, pd, pl]),
        "fwt_layout": (ctypes.c_size_t, [ints]),
    }
    for name, (restype, argtypes) in sig.items():
        getattr(lib, name).restype = restype
        getattr(lib, name).argtypes = argtypes
    i = 0
    for struct in (FwPlantModel, FwPlant):
        assert lib.fwt_layout(i) == ctypes.sizeof(struct), struct.__name__
        i += 1
        for name, _ in struct._fields_:
            assert lib.fwt_layout(i) == getattr(struct, name).offset, (struct.__name__, name)
            i += 1
    return lib


# ---- helpers ---------------------------------------------------------------------------------

def darr(values):
    values = np.ascontiguousarray(values, dtype=float)
    return (D * len(values))(*values)


def c_model(model):
    p, r, cw, c2w, J, K = model.arrays()
    m = FwPlantModel()
    np.ctypeslib.as_array(m.p)[:] = p
    m.n_nodes = len(r)
    for name, values in (("r", r), ("chord_w", cw), ("chord2_w", c2w)):
        np.ctypeslib.as_array(getattr(m, name))[:len(r)] = values
    m.n_table = len(J)
    np.ctypeslib.as_array(m.J)[:len(J)] = J
    np.ctypeslib.as_array(m.K)[:len(J)] = K
    return m


class Log:
    """An FwLog collecting (status, text)."""

    def __init__(self):
        self.messages = []
        self._emit = EMIT(lambda context, status, text:
                          self.messages.append((status, text.decode())))
        self.struct = FwLog(self._emit, None)
        self.ref = ctypes.byref(self.struct)

    def take(self):
        messages, self.messages = self.messages, []
        return messages


class MaxDiff:
    """The largest relative difference seen per quantity; checked against TOLERANCE."""

    def __init__(self, title):
        self.title, self.max = title, {}

    def __call__(self, name, c_value, py_value, where=""):
        c_value = np.asarray(c_value, dtype=float)
        py_value = np.asarray(py_value, dtype=float)
        assert c_value.shape == py_value.shape, (name, where)
        same = (c_value == py_value) | (np.isnan(c_value) & np.isnan(py_value))
        with np.errstate(invalid="ignore"):
            rel = np.where(same, 0.0,
                           np.abs(c_value - py_value) / np.maximum(np.abs(py_value), FLOOR))
        rel = np.where(np.isnan(rel), np.inf, rel)
        worst = float(rel.max()) if rel.size else 0.0
        self.max[name] = max(self.max.get(name, 0.0), worst)
        assert worst <= TOLERANCE, (f"{name} {where}: C {c_value.tolist()} "
                                    f"Python {py_value.tolist()} (relative {worst:.3g})")

    def report(self):
        text = ", ".join(f"{k} {v:.2g}" for k, v in self.max.items())
        print(f"\n[{self.title}] max relative difference: {text}")


BASE = load_model()


def random_table(rng, n=None):
    n = int(rng.choice([1, 2, 3, 7])) if n is None else n
    J = rng.uniform(0.0, 0.3) + np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 0.8, n - 1))])
    K = rng.uniform(0.0, 4.0, (n, 6))
    K[:, 4:] = rng.uniform(-0.5, 0.5, (n, 2))              # a feathering moment, both signs
    return CoefficientTable(J=np.ascontiguousarray(J), K=np.ascontiguousarray(K))


def _uniform(rng, name, nominal=None):
    low, high = parameter_range(name, nominal)
    if name in ("mass", "Iyy", "aero_scale", "C_alpha"):
        return float(math.exp(rng.uniform(math.log(low), math.log(high))))
    return float(rng.uniform(low, high))


def random_model(rng, tables=True):
    """A vehicle from the whole PLANT_RANGES envelope; half of them with a random table."""
    v = BASE.vehicle
    model = BASE.with_(mass=_uniform(rng, "mass", v.mass), Iyy=_uniform(rng, "Iyy", v.Iyy),
                       x_hinge=_uniform(rng, "x_hinge"), z_hinge=_uniform(rng, "z_hinge"),
                       phi_amp=_uniform(rng, "phi_amp"), alpha_amp=_uniform(rng, "alpha_amp"),
                       C_alpha=_uniform(rng, "C_alpha"),
                       aero_scale=_uniform(rng, "aero_scale"),
                       n_nodes=int(rng.choice([1, 5, 16, 16, 40])))
    if tables and rng.random() < 0.5:
        model = replace(model, table=random_table(rng))
    return model


def random_state(rng):
    u, w = rng.uniform(-10, 10, 2)
    q = rng.uniform(-100, 100)
    chi = rng.uniform(-math.pi, math.pi)
    x, z = rng.uniform(-1000, 1000, 2)
    psi = float(rng.choice([rng.uniform(0, 2 * math.pi), rng.uniform(-60, 60),
                            rng.uniform(-1e4, 1e4), 0.0, math.pi * int(rng.integers(-5, 6))]))
    return [u, w, q, chi, x, z, psi]


def random_inputs(rng):
    f = float(rng.uniform(5, 60))
    phi0 = float(rng.choice([rng.uniform(-0.3, 0.3), rng.uniform(-1.5, 1.5)]))
    alpha0 = float(math.pi / 2 + rng.choice([rng.uniform(-0.3, 0.3), rng.uniform(-1.5, 1.5)]))
    wind_x, wind_z = rng.uniform(-3, 3, 2)
    return f, phi0, alpha0, float(wind_x), float(wind_z)


# ---- 1. kinematics, interpolate_k, force coefficients, wing_loads, rhs ------------------------

def test_kernels_equal(lib):
    rng = np.random.default_rng(20240611)
    diff = MaxDiff("kernels")
    out4, out3, K6 = (D * 4)(), (D * 3)(), (D * 6)()
    dy = (D * N_STATE)()
    clamped_seen = 0
    for case in range(40):
        model = random_model(rng)
        arrays = model.arrays()
        p = arrays[0]
        cm = c_model(model)
        for _ in range(10):
            u, w, q, chi, _, _, psi = random_state(rng)
            f, phi0, alpha0, wind_x, wind_z = random_inputs(rng)
            if rng.random() < 0.1:     # J far outside any table: a fast flight through the air
                u, chi = 80.0 * rng.choice([-1, 1]), 0.0
            diff("stroke_angle", lib.fw_stroke_angle(psi, phi0, p[P_PHIAMP]),
                 kinematics.stroke_angle(psi, phi0, p[P_PHIAMP]))
            diff("stroke_rate", lib.fw_stroke_rate(psi, f, p[P_PHIAMP]),
                 kinematics.stroke_rate(psi, f, p[P_PHIAMP]))
            amp, c_alpha = p[P_ALPHAAMP], p[P_CALPHA]
            diff("feathering_angle", lib.fw_feathering_angle(psi, alpha0, amp, c_alpha),
                 kinematics.feathering_angle(psi, alpha0, amp, c_alpha))
            diff("advance_ratio", lib.fw_advance_ratio(u, wind_x, f, p[P_PHIAMP], p[P_SPAN]),
                 aero.advance_ratio(u, wind_x, f, p[P_PHIAMP], p[P_SPAN]))
            lib.fw_wing_loads(u, w, q, chi, psi, f, phi0, alpha0, wind_x, wind_z, cm, out4)
            py = aero.wing_loads(u, w, q, chi, psi, f, phi0, alpha0, wind_x, wind_z, *arrays)
            diff("wing_loads X,Z,M,J", list(out4), py)
            clamped_seen += not model.table.J[0] <= py[3] <= model.table.J[-1]
            y = np.array([u, w, q, chi, *rng.uniform(-5, 5, 2), psi, *rng.uniform(-5, 5, 6)])
            py_dy = np.zeros(N_STATE)
            dynamics.rhs(y, f, phi0, alpha0, wind_x, wind_z, *arrays, py_dy)
            lib.fw_rhs(darr(y), f, phi0, alpha0, wind_x, wind_z, cm, dy)
            diff("rhs", list(dy), py_dy)
            vx, vz = D(), D()
            lib.fw_global_velocity(u, w, chi, ctypes.byref(vx), ctypes.byref(vz))
            diff("global_velocity", [vx.value, vz.value], dynamics.global_velocity(u, w, chi))
            sa, ca = rng.uniform(0, 1, 2)
            K = rng.uniform(-4, 4, 6)
            lib.fw_force_coefficients_sc(sa, ca, darr(K), out3)
            diff("force_coefficients_sc", list(out3),
                 aero.force_coefficients_sc(sa, ca, tuple(K)))
    assert clamped_seen > 10                    # the clamped coefficients were exercised

    # interpolate_k: inside, on the nodes, outside both ends (clamped), nan; 1-, 2-, n-row tables
    flags = {True: 0, False: 0}
    for n in (1, 1, 2, 3, 7, 40):
        table = random_table(rng, n)
        cm = c_model(replace(BASE, table=table))
        Jt = table.J
        Js = list(rng.uniform(Jt[0] - 1.0, Jt[-1] + 1.0, 60)) + list(Jt) + [
            -1e300, 1e300, math.inf, math.nan, Jt[0], np.nextafter(Jt[0], -1), Jt[-1],
            np.nextafter(Jt[-1], 9)]
        for J in Js:
            clamped = lib.fw_interpolate_k(J, cm, K6)
            py_K, py_clamped = aero.interpolate_k(J, Jt, table.K)
            assert bool(clamped) == bool(py_clamped), (n, J)
            flags[bool(py_clamped)] += 1
            diff("interpolate_k", list(K6), py_K, f"n = {n}, J = {J!r}")
    assert flags[True] > 20 and flags[False] > 100
    diff.report()


# ---- 2. one RK4 step ---------------------------------------------------------------------------

def test_rk4_step_equal(lib):
    rng = np.random.default_rng(7)
    diff = MaxDiff("rk4 step")
    scratch = [np.empty(N_STATE) for _ in range(5)]
    for case in range(30):
        model = random_model(rng)
        arrays, cm = model.arrays(), c_model(model)
        for _ in range(8):
            u, w, q, chi, x, z, psi = random_state(rng)
            f, phi0, alpha0, wind_x, wind_z = random_inputs(rng)
            y = np.array([u, w, q, chi, x, z, psi, *rng.uniform(-5, 5, 6)])
            h = float(rng.choice([rng.uniform(1e-6, 2e-3), 2 * math.pi / 64 / (2 * math.pi * f),
                                  1e-12]))
            c_y = darr(y)
            dynamics._rk4_step(y, h, f, phi0, alpha0, wind_x, wind_z, *arrays, *scratch)
            lib.fw_rk4_step(c_y, h, f, phi0, alpha0, wind_x, wind_z, cm)
            diff("y after one step", list(c_y), y)
    diff.report()


# ---- 3. dynamics.advance ----------------------------------------------------------------------

def c_advance(lib, y, t, t_end, inputs, steps, cm):
    rows = []
    callback = CROSSING(lambda context, row: rows.append([row[i] for i in range(N_COLUMNS)]))
    c_y, loads = darr(y), (D * 4)()
    n = lib.fw_advance(c_y, t, t_end, *inputs, steps, cm, callback, None, loads)
    return n, np.array(c_y[:]), rows, list(loads)


def test_advance_equal(lib):
    rng = np.random.default_rng(11)
    diff = MaxDiff("dynamics.advance")
    crossings_seen = snapped = 0
    for case in range(40):
        model = random_model(rng)
        arrays, cm = model.arrays(), c_model(model)
        steps = int(rng.choice([2, 4, 16, 64, 100]))
        state = random_state(rng)
        inputs = random_inputs(rng)
        f = inputs[0]
        t = float(rng.choice([0.0, rng.uniform(-5, 5)]))
        h_grid_time = 1.0 / (f * steps)
        for beats in (1.0, 0.37, 3.0, 2.6, 1e-9, steps * 0.5 * h_grid_time * f):
            if rng.random() < 0.3:      # land on a grid point (within GRID_TOLERANCE)
                beats = round(beats * steps) / steps or 1.0 / steps
            y = np.array([*state, 0, 0, 0, 0, 0, 0], float)
            t_end = t + beats / f
            buffer = np.zeros((int(2 * f * (t_end - t)) + 8, N_COLUMNS))
            py_loads = np.zeros(4)
            py_n = dynamics.advance(y, t, t_end, *inputs, steps, *arrays, buffer, py_loads)
            n, c_y, rows, loads = c_advance(lib, [*state, 0, 0, 0, 0, 0, 0], t, t_end, inputs,
                                            steps, cm)
            where = f"case {case}, {beats} beats"
            assert n == py_n == len(rows), where
            diff("y", c_y, y, where)
            diff("loads", loads, py_loads, where)
            if n:
                diff("crossing rows", rows, buffer[:n], where)
            crossings_seen += n
            # an end within GRID_TOLERANCE of grid point k: psi set to k h_grid exactly
            snapped += y[6] != state[6] + 2.0 * math.pi * f * (t_end - t)
    assert crossings_seen > 100 and snapped > 10
    diff.report()


# ---- 4. the Plant ------------------------------------------------------------------------------

class Pair:
    """A Python Plant and a C FwPlant, driven alike and compared after every call."""

    def __init__(self, lib, model, steps, diff):
        self.lib, self.diff, self.log = lib, diff, Log()
        self.cm = c_model(model)
        self.py = Plant(model, steps)
        self.c = FwPlant()
        assert lib.fw_plant_init(ctypes.byref(self.c), self.cm, steps, self.log.ref) == 1
        self.rebased = self.not_rebased = 0
        # Plant.advance's branches, told by its _integrate calls and the anchor it leaves
        self.branches = {"ends on the grid": 0, "to the grid point, then off it": 0,
                         "off the grid from the grid point": 0}
        self._integrations = []
        integrate = self.py._integrate
        self.py._integrate = lambda *args: (self._integrations.append(args[0]),
                                            integrate(*args))[1]
        self.compare("init")

    def set_inputs(self, f, phi0, alpha0, wind_x, wind_z):
        self.py.controls[:] = (f, phi0, alpha0)
        self.py.wind[:] = (wind_x, wind_z)
        self.c.controls[:] = (f, phi0, alpha0)
        self.c.wind[:] = (wind_x, wind_z)

    def perturb(self, time):
        """Change the time or u from outside (as an FMU's set-state might), alike in both."""
        if time:
            self.py.time = self.c.time = float(np.nextafter(self.py.time, math.inf))
        else:
            self.py.y[0] = self.c.y[0] = self.py.y[0] * (1 + 2.0 ** -50) + 1e-300

    def reset(self, state7, time):
        self.py.reset(np.array(state7, float), time)
        self.lib.fw_plant_reset(ctypes.byref(self.c), darr(state7), time)
        self.compare("reset")

    def _count_rebase(self, t_end):
        """Predict Plant._rebase (before the call): the anchor is taken back or dropped."""
        py = self.py
        anchor = py._anchor
        if anchor is None or not t_end - py.time > 0:
            return
        inputs = (*py.controls.tolist(), *py.wind.tolist())
        if inputs == anchor[2] and py.time == anchor[4] and py.y.tobytes() == anchor[3]:
            self.rebased += 1
        else:
            self.not_rebased += 1

    def call(self, what, t_end):
        """advance / advance_to_crossing / loads on both: same result or the same error."""
        py_error = None
        if what != "loads":
            self._count_rebase(t_end)
        self._integrations.clear()
        with diagnostics.collecting() as caught:
            try:
                if what == "advance":
                    py_result = self.py.advance(t_end)
                elif what == "advance_to_crossing":
                    py_result = self.py.advance_to_crossing(t_end)
                else:
                    py_result = self.py.loads()
            except FwmavError as error:
                py_error = str(error)
        s = ctypes.byref(self.c)
        if what == "advance":
            ok = self.lib.fw_plant_advance(s, self.cm, t_end, self.log.ref)
        elif what == "advance_to_crossing":
            reached = D()
            ok = self.lib.fw_plant_advance_to_crossing(s, self.cm, t_end, ctypes.byref(reached),
                                                       self.log.ref)
        else:
            out = (D * 4)()
            ok = self.lib.fw_plant_loads(s, self.cm, out, self.log.ref)
        messages = self.log.take()
        errors = [text for status, text in messages if status == 3]
        warnings = [text for status, text in messages if status == 1]
        assert warnings == [m for m in caught if not m.startswith("floating-point")], what
        if py_error is not None:
            assert ok == 0 and errors == [py_error], (what, py_error, messages)
        else:
            assert ok == 1 and not errors, (what, messages)
            if self._integrations:
                n = len(self._integrations)
                self.branches["ends on the grid" if self.py._anchor is None else
                              "to the grid point, then off it" if n == 2 else
                              "off the grid from the grid point"] += 1
            if what == "advance_to_crossing":
                self.diff("advance_to_crossing time", reached.value, py_result)
            elif what == "loads":
                self.diff("loads()", list(out), py_result)
        self.compare(what)
        return py_error

    def compare(self, where):
        py, c, diff = self.py, self.c, self.diff
        diff("y", list(c.y), py.y, where)
        diff("time", [c.time, c.start_time], [py.time, py.start_time], where)
        diff("means", list(c.means), py.means, where)
        assert c.n_history == len(py.history), where
        if py.history:
            diff("history rows", [list(c.history[i]) for i in range(c.n_history)],
                 np.array(py.history), where)
        assert c.crossings_flown == py.half_wingbeats() == \
            self.lib.fw_plant_half_wingbeats(ctypes.byref(c)), where
        assert bool(c.loads_valid) == py._loads_valid, where
        if py._loads_valid:
            diff("loads", list(c.loads), py._loads, where)
        assert bool(c.clamp_warned) == py._clamp_warned, where
        diff("controls, wind", [*c.controls, *c.wind], [*py.controls, *py.wind], where)
        assert bool(c.has_anchor) == (py._anchor is not None), where
        if py._anchor is not None:
            y_grid, t_grid, inputs, y_left, t_left = py._anchor
            diff("anchor", [*c.anchor_y, c.anchor_t, *c.anchor_inputs, c.anchor_t_left],
                 [*y_grid, t_grid, *inputs, t_left], where)
            assert bytes(c.anchor_y_left) == y_left, where
        vx, vz = D(), D()
        self.lib.fw_plant_velocity(ctypes.byref(c), ctypes.byref(vx), ctypes.byref(vz))
        diff("velocity", [vx.value, vz.value], py.velocity(), where)
        diff("J range, tip speed", [c.J_low, c.J_high, c.tip_speed_per_hz],
             [*py._J_range, py._tip_speed_per_hz], where)


def random_step(rng, time, f, steps):
    """A t_end: tiny, off the grid, on the grid, several wingbeats, or none (<= time)."""
    period, h_grid_time = 1.0 / f, 1.0 / (f * steps)
    kind = rng.choice(["tiny", "off", "grid", "beats", "beats", "none", "off"])
    if kind == "tiny":
        return time + float(rng.choice([1e-12, 1e-9, 3e-7])) * rng.uniform(0.5, 1)
    if kind == "off":
        return time + rng.uniform(0.02, 0.9) * period
    if kind == "grid":
        return time + int(rng.integers(1, 2 * steps)) * h_grid_time
    if kind == "beats":
        return time + rng.uniform(1.0, 4.0) * period
    return time - float(rng.choice([0.0, 1e-3]))


def test_plant_equal(lib, monkeypatch):
    rng = np.random.default_rng(1234)
    diff = MaxDiff("Plant")
    rebased = not_rebased = flown = cases = 0
    branches, errors = {}, {}
    bumps = []                       # Plant.advance_to_crossing's math.nextafter steps

    class CountingMath:              # plant.py's `math`, counting the nextafter calls
        def __getattr__(self, name):
            return getattr(math, name)

        @staticmethod
        def nextafter(*args):
            bumps.append(args)
            return math.nextafter(*args)

    monkeypatch.setattr(plant_module, "math", CountingMath())
    for case in range(36):
        model = random_model(rng)
        steps = int(rng.choice([2, 4, 16, 64, 64, 100, 250]))
        pair = Pair(lib, model, steps, diff)
        if case % 3:
            pair.reset(random_state(rng), float(rng.choice([0.0, rng.uniform(-3, 3)])))
        inputs = random_inputs(rng)
        pair.set_inputs(*inputs)
        for op in range(30):
            r = rng.random()
            if r < 0.15:                         # new controls (and maybe wind): no rebase
                inputs = random_inputs(rng)
                pair.set_inputs(*inputs)
            elif r < 0.22:                        # the same values written again: rebase
                pair.set_inputs(*inputs)
            elif r < 0.25:
                pair.reset(random_state(rng), pair.py.time)
            elif r < 0.29:                        # changed from outside: no rebase
                pair.perturb(rng.random() < 0.5)
            t_end = random_step(rng, pair.py.time, inputs[0], steps)
            what = "advance_to_crossing" if rng.random() < 0.35 else "advance"
            error = pair.call(what, t_end)
            if error is not None:                     # an error (both): start afresh
                errors[error[:28]] = errors.get(error[:28], 0) + 1
                pair.reset(random_state(rng), 0.0)
            if rng.random() < 0.3:
                pair.call("loads", 0.0)
        rebased += pair.rebased
        not_rebased += pair.not_rebased
        flown += pair.py.half_wingbeats() > 0
        cases += 1
        for name, count in pair.branches.items():
            branches[name] = branches.get(name, 0) + count
    print(f"\n[Plant] {cases} cases, {rebased} rebases, {not_rebased} anchors dropped, "
          f"{flown} with crossings since the last reset, branches {branches}, "
          f"{len(bumps)} nextafter steps, errors (both) {errors}")
    assert rebased > 50 and not_rebased > 50
    assert flown > 0.7 * cases
    assert min(branches.values()) > 30 and bumps
    diff.report()


def test_recording_points_rebase_matters(lib):
    """Communication points off the grid at unchanged inputs: C equals Python with the anchor
    taken back; without it (the anchor dropped by hand) the C trajectory is another one, so
    the rebase branch is what the comparison checks here."""
    rng = np.random.default_rng(99)
    diff = MaxDiff("recording points")
    differs = 0
    for case in range(6):
        model = random_model(rng, tables=False)
        pair = Pair(lib, model, 64, diff)
        pair.set_inputs(*random_inputs(rng))
        other = FwPlant.from_buffer_copy(pair.c)
        f = pair.py.controls[0]
        for t in np.cumsum(rng.uniform(0.05, 0.45, 20)) / f:
            pair.call("advance", float(t))
            other.has_anchor = 0
            assert lib.fw_plant_advance(ctypes.byref(other), pair.cm, float(t), None) == 1
        assert pair.rebased >= 15
        differs += bytes(other.y) != bytes(pair.c.y)
    assert differs >= 4
    diff.report()


# ---- 5. errors ---------------------------------------------------------------------------------

def test_errors_equal(lib):
    diff = MaxDiff("error paths")
    log = Log()
    for steps in (0, 1, 3, -2, 7, 101):
        with pytest.raises(FwmavError) as error:
            Plant(BASE, steps)
        c = FwPlant()
        assert lib.fw_plant_init(ctypes.byref(c), c_model(BASE), steps, log.ref) == 0
        assert log.take() == [(3, str(error.value))]
        assert lib.fw_plant_init(ctypes.byref(c), c_model(BASE), steps, None) == 0  # no log

    bad_inputs = [(0.0, 0, 1.5, 0, 0), (-3.0, 0, 1.5, 0, 0), (math.nan, 0, 1.5, 0, 0),
                  (math.inf, 0, 1.5, 0, 0), (-math.inf, 0, 1.5, 0, 0),
                  (5e-324, 0, 1.5, 0, 0),                          # 4 phi_amp R f underflows
                  (25.0, math.nan, 1.5, 0, 0), (25.0, 0.1, math.inf, 0, 0),
                  (25.0, 0.1, 1.5, -math.inf, 0), (25.0, 0.1, 1.5, 0.5, math.nan),
                  (25.0, -math.inf, math.inf, 0, 0)]
    for inputs in bad_inputs:
        for what in ("advance", "advance_to_crossing", "loads"):
            pair = Pair(lib, BASE.with_(phi_amp=0.123456789), 64, diff)
            pair.set_inputs(*inputs)
            # Plant.loads checks f, phi0, alpha0 only: a bad wind gives non-finite loads
            wind_only = math.isfinite(sum(inputs[:3])) and inputs[0] > 1e-300
            assert (pair.call(what, 0.01) is None) == (what == "loads" and wind_only), \
                (inputs, what)
        assert lib.fw_plant_advance(ctypes.byref(pair.c), pair.cm, 0.02, None) == 0
    # the numbers in the messages are Python's repr: many magnitudes and digit counts
    rng = np.random.default_rng(3)
    pair = Pair(lib, BASE, 64, diff)
    values = [-0.0, -5e-324, -1e-320, -1e-5, -0.0001, -1e-4 * 0.99, -0.1, -1.0, -25.0, -1e15,
              -1e16, -9999999999999998.0, -123456789012345678.0, -1e22, -1.7976931348623157e308,
              -2.0 / 3.0, -0.1 - 0.2]
    values += list(-10.0 ** rng.uniform(-330, 308, 200)) + list(-rng.integers(1, 10**6, 50) / 8)
    for f in values:
        pair.set_inputs(float(f), 0.0, 1.5, 0.0, 0.0)
        assert pair.call("advance", 0.01).startswith(f"f = {float(f)!r} Hz")
    for wind_z in (math.nan, math.inf, -math.inf):
        pair.set_inputs(25.0, 0.0, 1.5, 0.0, wind_z)
        assert pair.call("advance", 0.01) == f"wind_z = {wind_z!r}: must be finite"
    # finite inputs whose sum overflows: Plant._explain_bad_inputs finds nothing, on it goes
    pair = Pair(lib, BASE, 64, diff)
    pair.set_inputs(25.0, 1e308, 1e308, 0.0, 0.0)
    assert pair.call("advance", 0.01) is None

    # the state becomes non-finite (the message lists u, w, q, chi as Python's repr)
    for state in ([math.nan, 0, 0, 1.2, 0, 0, 0], [0, math.inf, 0, 1.2, 0, 0, 0.3],
                  [1e200, -1e200, 1e200, 0.5, 0, 0, 1.0], [3, 0, 0, math.nan, 0, 0, 0]):
        for what, time in (("advance", 0.25), ("advance_to_crossing", 1234567.125),
                           ("advance", -3e-5)):
            pair = Pair(lib, BASE, 64, diff)
            pair.reset(state, time)
            message = pair.call(what, time + 0.013)
            assert message is not None and "became non-finite" in message, message

    # a phase or an end that is not finite: Python's math.floor raises ValueError or
    # OverflowError (not an FwmavError); C reports an error and returns 0
    for state, t_end in (([0, 0, 0, 1.2, 0, 0, math.nan], 0.01),
                         ([0, 0, 0, 1.2, 0, 0, math.inf], 0.01),
                         ([0, 0, 0, 1.2, 0, 0, 0.0], math.inf),
                         ([0, 0, 0, 1.2, 0, 0, 0.0], math.nan)):
        for what in ("advance", "advance_to_crossing"):
            pair = Pair(lib, BASE, 64, diff)
            pair.reset(state, 0.0)
            method = getattr(pair.py, what)
            if what == "advance_to_crossing" and not math.isfinite(t_end):
                # Python stops at the next crossing (t_cross < t_end is False for nan, true
                # for inf): no error; C the same
                assert pair.call(what, t_end) is None
                continue
            with pytest.raises((ValueError, OverflowError)):
                method(t_end)
            reached = D()
            function = getattr(lib, f"fw_plant_{what}")
            args = (ctypes.byref(reached),) if what == "advance_to_crossing" else ()
            c = FwPlant.from_buffer_copy(pair.c)
            assert function(ctypes.byref(c), pair.cm, t_end, *args, log.ref) == 0
            [(status, text)] = log.take()
            assert status == 3 and "wing phase cannot be integrated" in text, text

    # A stalled grid: beyond 2^24 grid steps the rounding of k h_grid can exceed
    # GRID_TOLERANCE, and at such a grid point k, floor(fl(k h_grid) / h_grid +
    # GRID_TOLERANCE) + 1 is k again: dynamics.advance repeated the same empty step forever
    # (psi = 16444.6 rad with 10000 steps a wingbeat: 2617 wingbeats, 44 s of flight at
    # 60 Hz); both now stop there with the same message. And (C only) a phase that is not
    # finite, where Python's math.floor raises.
    steps = 10000
    h_grid = 2 * math.pi / steps
    k = int(1.56 * 2 ** 24)
    while math.floor(k * h_grid / h_grid + 1e-9) + 1 > k:
        k += 1
    c = FwPlant()
    cm = c_model(BASE)
    assert lib.fw_plant_init(ctypes.byref(c), cm, steps, log.ref) == 1
    lib.fw_plant_reset(ctypes.byref(c), darr([0, 0, 0, 1.2, 0, 0, (k - 3) * h_grid]), 0.0)
    t_end = 10 * h_grid / (2 * math.pi * 25)                  # 10 grid steps at 25 Hz
    assert lib.fw_plant_advance(ctypes.byref(c), cm, t_end, log.ref) == 0
    [(status, text)] = log.take()
    assert status == 3 and "grid stalls" in text, text
    python = Plant(BASE, steps)
    python.reset([0, 0, 0, 1.2, 0, 0, (k - 3) * h_grid], 0.0)
    with pytest.raises(FwmavError) as raised:
        python.advance(t_end)
    assert str(raised.value) == text
    y = [0.0] * N_STATE
    for psi, steps, expected in ((math.nan, 64, ADVANCE_BAD_PHASE),
                                 (math.inf, 64, ADVANCE_BAD_PHASE),
                                 (0.0, 1, ADVANCE_BAD_PHASE), (0.0, 0, ADVANCE_BAD_PHASE),
                                 ((k - 3) * h_grid, 10000, ADVANCE_STALLED)):
        y[6] = psi
        n, *_ = c_advance(lib, y, 0.0, 0.01, (25.0, 0.0, 1.5, 0.0, 0.0), steps, cm)
        assert n == expected, (psi, steps)
    diff.report()


# ---- 6. the clamp warning -----------------------------------------------------------------------

def test_clamp_warning_once(lib):
    diff = MaxDiff("clamp warning")
    table = random_table(np.random.default_rng(5), 3)
    for model in (BASE, replace(BASE, table=replace(table, J=table.J - table.J[0]))):
        pair = Pair(lib, model, 64, diff)
        pair.reset([9.5, 0.0, 0.0, 0.0, 0, 0, 0], 0.0)           # J about 1.7: clamped
        pair.set_inputs(25.0, 0.0, 1.5, -2.0, 0.0)
        log = pair.log
        with diagnostics.collecting() as caught:
            pair.py.loads()
            pair.py.loads()
        out = (D * 4)()
        for _ in range(2):
            assert lib.fw_plant_loads(ctypes.byref(pair.c), pair.cm, out, log.ref) == 1
        messages = log.take()
        assert len(caught) == 1 and messages == [(1, caught[0])], (caught, messages)
        assert "coefficients clamped" in caught[0]
        pair.call("advance", 0.003)
        pair.call("loads", 0.0)                              # still clamped: no second warning
        pair.reset([9.5, 0.0, 0.0, 0.0, 0, 0, 0], 0.0)       # a reset re-arms it
        with diagnostics.collecting() as caught:
            pair.py.loads()
        assert lib.fw_plant_loads(ctypes.byref(pair.c), pair.cm, out, log.ref) == 1
        assert len(caught) == 1 and log.take() == [(1, caught[0])]
        pair.reset([0.5, 0.0, 0.0, 1.2, 0, 0, 0], 0.0)       # inside the table: none
        pair.set_inputs(25.0, 0.0, 1.5, 0.0, 0.0)
        pair.call("loads", 0.0)
        assert not pair.c.clamp_warned and not pair.log.messages
    diff.report()


def test_messages_do_not_depend_on_the_c_locale(lib, decimal_comma_locale):
    """Under a C locale whose decimal point is ',' (conftest.py decimal_comma_locale; printf's
    "%g" writes 1,5 there) the error and warning messages are still Python's, byte for byte:
    repr() and format(x, 'g') / '.3g' of pyformat.c ask printf only for digits."""
    test_errors_equal(lib)
    test_clamp_warning_once(lib)
    log = Log()
    pair = Pair(lib, BASE, 64, MaxDiff("locale"))
    for f in (-1.5, -0.1 - 0.2, -2.5e-7, -1.25e20):
        pair.set_inputs(f, 0.0, 1.5, 0.0, 0.0)
        assert pair.call("advance", 0.01) == \
            f"f = {f!r} Hz: the stroke frequency must be finite and > 0"
    c = FwPlant()
    assert lib.fw_plant_init(ctypes.byref(c), c_model(BASE), 64, log.ref) == 1
    lib.fw_plant_reset(ctypes.byref(c), darr([0, 0, 0, 1.2, 0, 0, 0.5]), 2.75)
    c.controls[:] = (25.0, 0.0, 1.5)
    assert lib.fw_plant_advance(ctypes.byref(c), c_model(BASE), math.inf, log.ref) == 0
    [(status, text)] = log.take()
    assert status == 3 and text == ("the wing phase cannot be integrated: psi = 0.5 rad at "
                                    "t = 2.75 s, to psi = inf rad (it must be finite)"), text


def test_compiles_for_windows():
    """plant_core.c and pyformat.c build with mingw-w64 too (compile only) where that compiler
    exists."""
    mingw = shutil.which("x86_64-w64-mingw32-gcc")
    if mingw is None:
        pytest.skip("x86_64-w64-mingw32-gcc not installed")
    for source in ("plant_core.c", "pyformat.c"):
        subprocess.run([mingw, "-c", "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror",
                        f"-I{CMODEL}", str(CMODEL / source), "-o", os.devnull],
                       check=True, capture_output=True, text=True)
