"""The C laws (fwmav_fmu/slaves/native/cmodel/laws.c) against the Python they port.

laws.c is compiled with pyformat.c (its messages' formats of numbers and strings) but without
plant_core.c (it needs nothing of it) into a shared library with the system C compiler and
driven with ctypes beside the Python classes, from a seeded RNG:

1. the half-wingbeat clock (HalfWingbeatClock): due / dt / state, exactly;
2. the schedules (GainSchedule.at, its restricted_to(0.0), SampledSchedule.at) inside and
   outside their speeds, with the one clamp warning;
3. the controllers (ScheduledController with and without feedback, the fixed-gain one,
   SampledLQRController): controls, integral_term, memory, clock state, return value and
   warnings after every call, with resets in the middle;
4. the profiles (parse_profile, Profile.at = np.interp), valid and refused strings;
5. the gusts (Gust), every shape, valid and refused parameters.

Numbers are compared to REL = 1e-13 relative: |c - py| <= REL * max(|c|, |py|, FLOOR), the
absolute floor FLOOR = 1e-12 only matters for values below 1e-12 (tolerance 1e-25 there).
The schedules, the profiles, the gusts and the clock are compared bit for bit (difference 0).
The controllers differ from numpy by a few ulps (numpy's K @ x goes to BLAS: FMA and another
order of summation; laws.c sums each row plainly): a few ulps of the terms summed, which is
1e-16 relative unless the sum cancels to near zero. So the random controllers are drawn
without such cancellations: trims away from zero (|phi0|, |alpha0| >= 0.5 rad, of one sign
over a schedule), gains small beside them, and an integral that moves the controls away from
zero (positive wingbeat-mean errors, K_I's dominant diagonal of the sign of -trim). Any
error of the port (a wrong index, sign, order, parity) still shows as a difference of 1e-3
or more. Messages are compared as strings. The largest relative difference of each check is
printed by the last test (``pytest -s``).
"""
import ctypes
import decimal
import math
import os
import shutil
import subprocess
from ctypes import POINTER, byref, c_char_p, c_double, c_int, c_longlong, c_size_t, c_void_p
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest

from fwmav_fmu import diagnostics
from fwmav_fmu.control_law import GainSchedule, HalfWingbeatClock, ScheduledController
from fwmav_fmu.gusts import SHAPES, Gust, GustError
from fwmav_fmu.reference import Profile, ProfileError, chi_reference, parse_profile
from fwmav_fmu.sampled_lqr import BLOCKS, MEAN_KEYS, SampledLQRController, SampledSchedule

CMODEL = Path(__file__).resolve().parent.parent / "fwmav_fmu" / "slaves" / "native" / "cmodel"
REL = 1e-13
FLOOR = 1e-12
MAX_POINTS, GAIN_ROW, SAMPLED_ROW, MAX_BREAKPOINTS = 256, 28, 219, 4096
MAXDIFF = {}   # check -> largest relative difference seen

LAYOUT_SHIM = r"""
#include <stddef.h>
#include "laws.h"
long long fwt_layout(int i)
{
    switch (i) {
    case 0: return (long long)sizeof(FwClock);
    case 1: return (long long)sizeof(FwSchedule);
    case 2: return (long long)offsetof(FwSchedule, rows);
    case 3: return (long long)offsetof(FwSchedule, source);
    case 4: return (long long)sizeof(FwScheduled);
    case 5: return (long long)offsetof(FwScheduled, integral_term);
    case 6: return (long long)sizeof(FwSampled);
    case 7: return (long long)offsetof(FwSampled, memory);
    case 8: return (long long)sizeof(FwProfile);
    case 9: return (long long)offsetof(FwProfile, values);
    case 10: return (long long)sizeof(FwGust);
    case 11: return (long long)offsetof(FwGust, duration);
    case 12: return (long long)sizeof(FwLog);
    default: return -1;
    }
}
"""


# ---------------------------------------------------------------- the C side (ctypes)
class FwLog(ctypes.Structure):
    EMIT = ctypes.CFUNCTYPE(None, c_void_p, c_int, c_char_p)
    _fields_ = [("emit", EMIT), ("context", c_void_p)]


class FwClock(ctypes.Structure):
    _fields_ = [("psi_start", c_double), ("last_half", c_longlong), ("last_time", c_double),
                ("updates", c_longlong)]


class FwSchedule(ctypes.Structure):
    _fields_ = [("n", c_int), ("row_size", c_int), ("speeds", c_double * MAX_POINTS),
                ("rows", (c_double * SAMPLED_ROW) * MAX_POINTS), ("source", ctypes.c_char * 512)]


class FwScheduled(ctypes.Structure):
    _fields_ = [("clock", FwClock), ("feedback", c_int), ("warned", c_int),
                ("controls", c_double * 3), ("integral_term", c_double * 3)]


class FwSampled(ctypes.Structure):
    _fields_ = [("clock", FwClock), ("warned", c_int), ("controls", c_double * 3),
                ("integral_term", c_double * 3), ("memory", (c_double * 3) * 2)]


class FwProfile(ctypes.Structure):
    _fields_ = [("n", c_int), ("times", c_double * MAX_BREAKPOINTS),
                ("values", c_double * MAX_BREAKPOINTS)]


class FwGust(ctypes.Structure):
    _fields_ = [("shape", c_int), ("amplitude", c_double * 2), ("start_time", c_double),
                ("duration", c_double)]


class Log:
    """An FwLog collecting what the C code emits, as (status, text)."""

    def __init__(self):
        self.messages = []
        self._emit = FwLog.EMIT(self._collect)
        self.struct = FwLog(self._emit, None)
        self.ref = byref(self.struct)

    def _collect(self, context, status, text):
        self.messages.append((status, text.decode("utf-8")))


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if not cc:
        pytest.skip("no C compiler (cc or gcc): the C laws' equivalence test compiles laws.c")
    tmp = tmp_path_factory.mktemp("c_laws")
    (tmp / "layout.c").write_text(LAYOUT_SHIM)
    out = tmp / "liblaws.so"
    build = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-std=c11", "-Wall", "-Wextra",
                            "-Werror", f"-I{CMODEL}", "-o", str(out), str(CMODEL / "laws.c"),
                            str(CMODEL / "pyformat.c"), str(tmp / "layout.c"), "-lm"], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    L = ctypes.CDLL(str(out))
    for name, res, args in [
            ("fwt_layout", c_longlong, [c_int]),
            ("fw_chi_reference", c_double, [c_double]),
            ("fw_clock_start", None, [POINTER(FwClock), c_double, c_double]),
            ("fw_clock_due", c_int, [POINTER(FwClock), c_double, c_double, POINTER(c_double)]),
            ("fw_schedule_at", None, [POINTER(FwSchedule), c_double, POINTER(c_double),
                                      POINTER(c_int), POINTER(FwLog)]),
            ("fw_scheduled_reset", None, [POINTER(FwScheduled), POINTER(FwSchedule), c_double,
                                          c_double, c_double, POINTER(FwLog)]),
            ("fw_scheduled_step", c_int, [POINTER(FwScheduled), POINTER(FwSchedule), c_double,
                                          c_double, POINTER(c_double), c_double, POINTER(FwLog)]),
            ("fw_sampled_reset", None, [POINTER(FwSampled), POINTER(FwSchedule), c_double,
                                        c_double, c_double, POINTER(FwLog)]),
            ("fw_sampled_step", c_int, [POINTER(FwSampled), POINTER(FwSchedule), c_double,
                                        c_double, POINTER(c_double), c_double, POINTER(FwLog)]),
            ("fw_parse_profile", c_int, [c_char_p, POINTER(FwProfile), c_char_p, c_size_t]),
            ("fw_profile_at", c_double, [POINTER(FwProfile), c_double]),
            ("fw_gust_make", c_int, [POINTER(FwGust), c_char_p, c_double, c_double, c_double,
                                     c_double, c_char_p, c_size_t]),
            ("fw_gust_factor", c_double, [POINTER(FwGust), c_double]),
            ("fw_gust_wind", None, [POINTER(FwGust), c_double, POINTER(c_double),
                                    POINTER(c_double)])]:
        fn = getattr(L, name)
        fn.restype, fn.argtypes = res, args
    # the ctypes mirrors above have laws.h's layout
    expected = [ctypes.sizeof(FwClock), ctypes.sizeof(FwSchedule), FwSchedule.rows.offset,
                FwSchedule.source.offset, ctypes.sizeof(FwScheduled),
                FwScheduled.integral_term.offset, ctypes.sizeof(FwSampled),
                FwSampled.memory.offset, ctypes.sizeof(FwProfile), FwProfile.values.offset,
                ctypes.sizeof(FwGust), FwGust.duration.offset, ctypes.sizeof(FwLog)]
    assert [L.fwt_layout(i) for i in range(len(expected))] == expected
    return L


# ---------------------------------------------------------------- comparisons
def rel_diff(c, py):
    """The largest |c - py| / max(|c|, |py|, FLOOR); NaN equals NaN (0), else inf."""
    c, py = np.atleast_1d(np.asarray(c, float)), np.atleast_1d(np.asarray(py, float))
    assert c.shape == py.shape
    both_nan = np.isnan(c) & np.isnan(py)
    same = (c == py) | both_nan
    with np.errstate(invalid="ignore", over="ignore"):
        d = np.abs(c - py) / np.maximum(np.maximum(np.abs(c), np.abs(py)), FLOOR)
    d = np.where(same, 0.0, np.where(np.isnan(d), np.inf, d))
    return float(d.max()) if d.size else 0.0


def check(name, c, py, what=""):
    d = rel_diff(c, py)
    MAXDIFF[name] = max(MAXDIFF.get(name, 0.0), d)
    assert d <= REL, \
        f"{name} {what}: C {np.asarray(c).tolist()} vs Python {np.asarray(py).tolist()}"


def check_exact(name, c, py, what=""):
    """Bit for bit (the sign of a zero too; any NaN equals any NaN)."""
    d = rel_diff(c, py)
    MAXDIFF[name] = max(MAXDIFF.get(name, 0.0), d)
    c, py = np.atleast_1d(np.asarray(c, float)), np.atleast_1d(np.asarray(py, float))
    same = (c.view(np.int64) == py.view(np.int64)) | (np.isnan(c) & np.isnan(py))
    assert d == 0.0 and same.all(), \
        f"{name} {what}: C {c.tolist()} vs Python {py.tolist()}"


def check_exact_scalars(name, c, py, what=""):
    """check_exact for a few Python floats, fast: float.hex tells -0.0 from 0.0, and any NaN
    is 'nan'."""
    if [float(x).hex() for x in c] != [float(x).hex() for x in py]:
        check_exact(name, c, py, what)      # fails, with the message
    MAXDIFF.setdefault(name, 0.0)


def clock_state(c):
    return (c.psi_start, c.last_half, c.last_time, c.updates)


def py_clock_state(p):
    return (p.psi_start, p.last_half, p.last_time, p.updates)


def same_clock(c, p, what):
    cs, ps = clock_state(c), py_clock_state(p)
    assert cs[1] == ps[1] and cs[3] == ps[3], f"{what}: C clock {cs} vs Python {ps}"
    check_exact_scalars("clock", [cs[0], cs[2]], [ps[0], ps[2]], what)


# ---------------------------------------------------------------- random inputs
def next_psi(rng, psi):
    """The next phase a host may hand over: small and large steps, exactly k pi, just below
    k pi within (and outside) HALF_TOLERANCE, no progress, backwards."""
    k = math.floor(psi / math.pi) + 1
    r = rng.random()
    if r < 0.3:
        return psi + rng.uniform(0.05, 1.2)
    if r < 0.45:
        return k * math.pi
    if r < 0.55:
        return (k - rng.uniform(0.0, 1.0) * HalfWingbeatClock.HALF_TOLERANCE) * math.pi
    if r < 0.6:
        return (k - 3 * HalfWingbeatClock.HALF_TOLERANCE) * math.pi
    if r < 0.7:
        return psi + rng.uniform(2.0, 7.0)
    if r < 0.75:
        return psi
    if r < 0.8:
        return psi - rng.uniform(0.0, 0.5)
    return psi + rng.uniform(0.5, 3.5)


def start_psi(rng):
    return float(rng.choice([0.0, rng.uniform(-30.0, 0.0), rng.uniform(0, 30.0),
                             1e6 * math.pi + rng.uniform(-1, 1), rng.uniform(1e11, 1e12),
                             -rng.uniform(1e7, 1e8), 5 * math.pi]))


def node_speeds(rng, n):
    return np.cumsum(rng.uniform(0.05, 1.0, n)) + rng.uniform(-1.0, 1.0)


def trim_signs(rng):
    """Signs of (f, phi0, alpha0): f > 0, phi0 and alpha0 of one sign over a schedule."""
    return np.array([1.0, rng.choice([-1.0, 1.0]), rng.choice([-1.0, 1.0])])


def random_trim(rng, signs, mean_keys):
    f, phi0, alpha0 = signs * [rng.uniform(15, 35), rng.uniform(0.5, 1.5), rng.uniform(0.5, 1.5)]
    return {"f": float(f), "phi0": float(phi0), "alpha0": float(alpha0),
            "mean": {k: float(rng.normal()) for k in mean_keys}}


def gain_points(rng, n):
    """Random nodes. The trims stay away from zero and the gains are small beside them, and
    K_I's diagonal (dominant) has the sign of -trim, so that with a positive error (means_for)
    no control and no integral term crosses zero (see the module docstring)."""
    signs = trim_signs(rng)
    points = []
    for U in node_speeds(rng, n):
        K_I = rng.uniform(-0.02, 0.02, (3, 3))
        K_I[np.diag_indices(3)] = -signs * rng.uniform(0.3, 1.0, 3)
        points.append({"speed": float(U), "trim": random_trim(rng, signs, ("u", "w", "q", "chi")),
                       "K": rng.normal(0, 0.05, (3, 4)).tolist(), "K_I": K_I.tolist()})
    rng.shuffle(points)     # the schedule sorts them
    return points


def sampled_points(rng, n):
    """Random nodes, the trims as gain_points'. The reconstruction blocks are small enough
    that the controller's own recursion through its memory contracts, K small beside the
    trims."""
    shapes = dict(BLOCKS)
    signs = trim_signs(rng)
    points = []
    for U in node_speeds(rng, n):
        p = {"speed": float(U), "trim": random_trim(rng, signs, MEAN_KEYS)}
        for name, _ in BLOCKS[2:]:
            p[name] = rng.normal(0, 0.02 if name == "K" else 0.15, shapes[name]).tolist()
        points.append(p)
    rng.shuffle(points)
    return points


def means_for(rng, vx_ref):
    """Wingbeat means (u, w, q, chi, vx, vz) with a positive error (vx - vx_ref, vz,
    chi - chi_ref) of 0.2 to 1.2."""
    e = rng.uniform(0.2, 1.2, 3)
    return [*rng.normal(0, 1, 3), chi_reference(vx_ref) + e[2], vx_ref + e[0], e[1]]


def c_schedule(py_schedule, row_size):
    """The FwSchedule of a Python schedule: its _speeds, _table and source."""
    s = FwSchedule()
    n = len(py_schedule._speeds)
    s.n, s.row_size = n, row_size
    np.ctypeslib.as_array(s.speeds)[:n] = py_schedule._speeds
    table = np.asarray(py_schedule._table, float)
    assert table.shape == (n, row_size)
    np.ctypeslib.as_array(s.rows)[:n, :row_size] = table
    s.source = py_schedule.source.encode()
    return s


def query_speed(rng, speeds):
    r = rng.random()
    if r < 0.75 or len(speeds) == 1 and r < 0.85:
        return float(rng.uniform(speeds[0], speeds[-1]))
    if r < 0.85:
        return float(rng.choice(speeds))
    return float(rng.choice([speeds[0] - rng.uniform(0, 2), speeds[-1] + rng.uniform(0, 2)]))


def warnings_of(log):
    assert all(status == 1 for status, _ in log.messages)
    return [text for _, text in log.messages]


# ---------------------------------------------------------------- 0. chi_reference
def test_chi_reference(lib):
    rng = np.random.default_rng(1)
    for U in [0.0, -0.0, 1.0, -3.5, 1e300, math.inf, math.nan, *rng.normal(0, 3, 200)]:
        check_exact("chi_reference", lib.fw_chi_reference(U), chi_reference(U), f"U = {U}")


# ---------------------------------------------------------------- 1. the clock
def test_clock(lib):
    rng = np.random.default_rng(2)
    due_count = 0
    for run in range(40):
        py, c = HalfWingbeatClock(), FwClock()
        time, psi = float(rng.uniform(-1, 1)), start_psi(rng)
        py._start_clock(time, psi)
        lib.fw_clock_start(byref(c), time, psi)
        same_clock(c, py, f"run {run} start")
        for call in range(150):
            time += float(rng.choice([0.0, rng.uniform(1e-4, 0.05)]))
            psi = next_psi(rng, psi)
            dt = c_double(-12345.0)
            got = lib.fw_clock_due(byref(c), time, psi, byref(dt))
            want = py._due(time, psi)
            assert got == (want is not None), f"run {run} call {call}: psi {psi!r}"
            if want is not None:
                due_count += 1
                check_exact_scalars("clock", [dt.value], [want], f"run {run} call {call}")
            same_clock(c, py, f"run {run} call {call}")
    assert due_count > 500     # the clock did act


def test_clock_non_finite_psi(lib):
    """Python raises (math.floor); C defines: a NaN psi is never due and changes nothing, an
    infinite or huge one saturates."""
    c = FwClock()
    lib.fw_clock_start(byref(c), 0.0, 0.0)
    before = clock_state(c)
    assert lib.fw_clock_due(byref(c), 1.0, math.nan, None) == 0
    assert clock_state(c) == before
    assert lib.fw_clock_due(byref(c), 1.0, math.inf, None) == 1
    assert c.last_half == 2**63 - 1
    lib.fw_clock_start(byref(c), 0.0, -math.inf)
    assert c.last_half == -2**63
    lib.fw_clock_start(byref(c), 0.0, math.nan)
    assert lib.fw_clock_due(byref(c), 1.0, 10.0, None) == 0


# ---------------------------------------------------------------- 2. the schedules
def c_row(lib, s, speed, warned, log, size):
    row = (c_double * SAMPLED_ROW)()
    lib.fw_schedule_at(byref(s), speed, row, byref(warned), log.ref)
    return np.array(row[:size])


def gain_row(py_schedule, speed):
    return np.concatenate([np.ravel(a) for a in py_schedule.at(speed)])


def sampled_row(py_schedule, speed):
    table = py_schedule.at(speed)
    return np.concatenate([np.ravel(table[name]) for name, _ in BLOCKS])


@pytest.mark.parametrize("kind", ["gain", "fixed_gain", "sampled"])
def test_schedules(lib, kind):
    rng = np.random.default_rng({"gain": 3, "fixed_gain": 4, "sampled": 5}[kind])
    for n in (1, 2, 3, 8, 40, MAX_POINTS):
        if kind == "sampled":
            py = SampledSchedule(sampled_points(rng, n), source=f"random sampled n={n}",
                                 gain=float(rng.uniform(0.5, 2)))
            size, row_of = SAMPLED_ROW, sampled_row
        else:
            py = GainSchedule(gain_points(rng, n), source=f"/tmp/schedule 'n={n}' é.json")
            if kind == "fixed_gain":
                py = py.restricted_to(0.0)
            size, row_of = GAIN_ROW, gain_row
        s, warned, log = c_schedule(py, size), c_int(0), Log()
        speeds = py._speeds
        queries = [query_speed(rng, speeds) for _ in range(300)]
        queries += list(speeds) + [math.nan, math.inf, -math.inf, speeds[0] - 1e-300]
        with diagnostics.collecting() as caught:
            for q in queries:
                check_exact(f"schedule ({kind})", c_row(lib, s, q, warned, log, size),
                            row_of(py, q), f"n = {n}, speed {q!r}")
        assert warnings_of(log) == caught and len(caught) == 1, (warnings_of(log), caught)
        assert warned.value == 1 and py._warned


@pytest.mark.parametrize("kind", ["gain", "sampled"])
def test_schedule_special_values(lib, kind):
    """Rows with -0.0, infinities and NaN: GainSchedule takes a node's row as it is where
    t == 0 (at a node), SampledSchedule interpolates there too ((1 - 0) a + 0 b: +0.0 for a
    -0.0, NaN beside an infinity), exactly as the C does."""
    rng = np.random.default_rng(15)
    if kind == "gain":
        py = GainSchedule(gain_points(rng, 3), source="special")
        size, row_of = GAIN_ROW, gain_row
    else:
        py = SampledSchedule(sampled_points(rng, 3), source="special")
        size, row_of = SAMPLED_ROW, sampled_row
    py._table[0, 3:7] = -0.0
    py._table[1, 3:5] = [math.inf, -math.inf]
    py._table[2, 5:7] = [math.nan, -0.0]
    s, warned, log = c_schedule(py, size), c_int(0), Log()
    speeds = py._speeds
    with diagnostics.collecting():
        for q in [*speeds, *np.linspace(speeds[0], speeds[-1], 9), speeds[-1] + 1]:
            check_exact(f"schedule ({kind})", c_row(lib, s, q, warned, log, size), row_of(py, q),
                        f"speed {q!r}")


def test_schedule_warning_text(lib):
    """The clamp warning, word for word, with Python's number formats."""
    assert_warning_text(lib)


def assert_warning_text(lib):
    for speed in (1e-7, 123456789.0, -2.5, math.nan, -math.inf, -0.0, 1e6 + 0.5):
        py = GainSchedule(gain_points(np.random.default_rng(6), 3), source="some.json")
        py._speeds = [0.25, 1.5, 1e6]
        s, warned, log = c_schedule(py, GAIN_ROW), c_int(0), Log()
        with diagnostics.collecting() as caught:
            py.at(speed)
        c_row(lib, s, speed, warned, log, GAIN_ROW)
        assert warnings_of(log) == caught and len(caught) == 1


# ---------------------------------------------------------------- 3. the controllers
class CScheduled:
    def __init__(self, lib, schedule, feedback):
        self.lib, self.s, self.c, self.log = lib, schedule, FwScheduled(), Log()
        self.c.feedback = int(feedback)
        self.reset(0.0, 0.0, 0.0)      # as the Python constructor

    def reset(self, time, psi, vx_ref):
        self.lib.fw_scheduled_reset(byref(self.c), byref(self.s), time, psi, vx_ref, self.log.ref)

    def step(self, time, psi, means, vx_ref):
        return bool(self.lib.fw_scheduled_step(byref(self.c), byref(self.s), time, psi,
                                               (c_double * 6)(*means), vx_ref, self.log.ref))


class CSampled(CScheduled):
    def __init__(self, lib, schedule):
        self.lib, self.s, self.c, self.log = lib, schedule, FwSampled(), Log()
        self.reset(0.0, 0.0, 0.0)

    def reset(self, time, psi, vx_ref):
        self.lib.fw_sampled_reset(byref(self.c), byref(self.s), time, psi, vx_ref, self.log.ref)

    def step(self, time, psi, means, vx_ref):
        return bool(self.lib.fw_sampled_step(byref(self.c), byref(self.s), time, psi,
                                             (c_double * 6)(*means), vx_ref, self.log.ref))


def make_pair(lib, kind, rng, n):
    if kind == "sampled":
        py_schedule = SampledSchedule(sampled_points(rng, n), source=f"sampled n={n}")
        with diagnostics.collecting() as caught:
            py = SampledLQRController(py_schedule)
        return py, CSampled(lib, c_schedule(py_schedule, SAMPLED_ROW)), caught
    py_schedule = GainSchedule(gain_points(rng, n), source=f"gains n={n}")
    if kind == "fixed_gain":
        py_schedule = py_schedule.restricted_to(0.0)
    feedback = kind != "trim"
    with diagnostics.collecting() as caught:
        py = ScheduledController(py_schedule, feedback=feedback)
    return py, CScheduled(lib, c_schedule(py_schedule, GAIN_ROW), feedback), caught


def compare_controller(kind, py, c, what):
    name = f"controller ({kind})"
    check(name, c.c.controls[:], py.controls, what + ": controls")
    check(name, c.c.integral_term[:], py.integral_term, what + ": integral_term")
    if kind == "sampled":
        check(name, [c.c.memory[0][:], c.c.memory[1][:]], np.array(py.memory), what + ": memory")
    same_clock(c.c.clock, py, what)


@pytest.mark.parametrize("kind", ["scheduled", "trim", "fixed_gain", "sampled"])
def test_controllers(lib, kind):
    rng = np.random.default_rng({"scheduled": 7, "trim": 8, "fixed_gain": 9, "sampled": 10}[kind])
    acted = updates = 0
    for run, n in enumerate((1, 2, 5, 12)):
        py, c, caught = make_pair(lib, kind, rng, n)
        speeds = py.schedule._speeds
        time, psi = float(rng.uniform(0, 1)), start_psi(rng)
        with diagnostics.collecting() as more:
            py.reset(time, psi, speeds[0])
            c.reset(time, psi, speeds[0])
            compare_controller(kind, py, c, f"run {run} reset")
            for call in range(250):
                if call == 120:     # a reset in the middle
                    time, psi = time + 0.01, start_psi(rng)
                    vx_ref = query_speed(rng, speeds)
                    py.reset(time, psi, vx_ref)
                    c.reset(time, psi, vx_ref)
                    compare_controller(kind, py, c, f"run {run} reset at {call}")
                time += float(rng.choice([0.0, rng.uniform(1e-3, 0.03)]))
                psi = next_psi(rng, psi)
                vx_ref = query_speed(rng, speeds)
                means = means_for(rng, vx_ref)
                want = py.step(time, psi, means, vx_ref)
                got = c.step(time, psi, means, vx_ref)
                what = f"run {run} call {call}"
                assert got == want, what
                acted += want
                compare_controller(kind, py, c, what)
            updates += py.updates
        assert warnings_of(c.log) == caught + more and len(caught + more) == 1
    assert acted > 300     # the controllers acted, and were compared after acting
    if kind == "trim":
        assert updates == 0    # the trim controller holds, and counts no update
    else:
        assert updates > 100


# ---------------------------------------------------------------- 4. the profiles
def c_parse(lib, text, nwhy=4096):
    out, why = FwProfile(), ctypes.create_string_buffer(nwhy)
    ok = lib.fw_parse_profile(None if text is None else text.encode("utf-8"), byref(out), why,
                              nwhy)
    return bool(ok), out, why.value.decode("utf-8")


def py_parse(text):
    try:
        return parse_profile(text), None
    except ProfileError as exc:
        return None, str(exc)


def random_profile_text(rng, n):
    times = np.cumsum(rng.uniform(0.01, 3.0, n)) + rng.uniform(-5, 5)
    values = rng.normal(0, 3, n)
    items = []
    for t, v in zip(times, values):
        form = rng.integers(4)
        fmt = [repr, repr, lambda x: f"{x:.17e}", lambda x: f"{x:.17g}"][form]
        pad = [" ", "", "\t", "  "]
        items.append(f"{rng.choice(pad)}{fmt(float(t))}{rng.choice(pad)}:"
                     f"{rng.choice(pad)}{fmt(float(v))}{rng.choice(pad)}")
    return ("," if rng.random() < 0.2 else ", ").join(items) + ("," if rng.random() < 0.2 else "")


def compare_profile_at(lib, name, c_profile, py_profile, rng):
    x = py_profile.times
    ts = list(x) + [x[0] - 1.0, x[-1] + 1.0, -1e300, 1e300, math.nan, math.inf, -math.inf]
    if len(x) > 1:
        u = rng.uniform(0, 1, len(x) - 1)
        with np.errstate(invalid="ignore"):     # infinite breakpoints: NaN, dropped
            between = np.clip((1 - u) * x[:-1] + u * x[1:], x[:-1], x[1:])
        ts += [t for t in between if not math.isnan(t)]
        ts += list(np.nextafter(x, math.inf)) + list(np.nextafter(x, -math.inf))
    for t in ts:
        got = lib.fw_profile_at(byref(c_profile), t)
        check_exact(name, got, py_profile.at(t), f"at {t!r}")


def test_profiles_random(lib):
    rng = np.random.default_rng(11)
    for run in range(60):
        n = int(rng.choice([1, 2, 3, 10, 100]))
        text = random_profile_text(rng, n)
        py, err = py_parse(text)
        ok, c, why = c_parse(lib, text)
        assert err is None and ok, (text, err, why)
        assert c.n == n
        check_exact("profile parse", [c.times[:n], c.values[:n]], [py.times, py.values], text)
        compare_profile_at(lib, "profile at", c, py, rng)


VALID_PROFILES = [
    "0:0", "1e3:2", " 2 : 3 ", "0:1_000", "1_0.0_1:2e1_0", "0:1., 1:.5", "0:-0", "-0:+0",
    ",,0:1,,, 1:2,", "\u2003 0:1\xa0", "0\x85:1", "0:1\u3000, 2\u2028:3", "١:٢", "0:٣_٤",
    "0:1e-400", "0:4.9e-324", "-1e308:1e308, 1e308:-1e308", "-1e308:3, 1.5e308:3",
    "0:1e308, 1e-300:-1e308", "0:" + "9" * 300, "0." + "0" * 3000 + "1e3001:7",
    "0:" + "1" * 900 + "e-900", "0:0e99999999999999999999", "0:1E+5, 1:1e-5",
    "0:" + "0" * 5000 + "1", "1:1,\n2:2\r\n,3:3\x0b,4:4\x0c", "-5:1, -4:2, 1e-320:3",
    "0:1\x1c", "\x1f0:1\x1d,\x1e", "0:1\u2029", "\u2000\u200a0\u1680:\u205f1\u202f",
]


def halfway_strings():
    """Decimal strings on and just beside a halfway point between two doubles (long digits:
    the sticky digit of laws.c's conversion)."""
    out = []
    with decimal.localcontext() as context:
        context.prec = 3000     # exact
        for a in (1.0, 0.1, 0.0, 123456.789, 2.0**-1022, 7.3e15):
            mid = (Decimal(a) + Decimal(float(np.nextafter(a, math.inf)))) / 2
            digits = format(mid, "f")
            assert digits.endswith("5")
            out += [digits, digits + "0" * 900 + "1", digits[:-1] + "4" + "9" * 900]
    return [f"0:{d}" for d in out]


INVALID_PROFILES = [
    None, "", "   ", ",", " , ,\t", "0", "0:1:2", "0:1, 1", ":", "0:", ":1", "a:1", "0:b",
    "0:1, 1:x", "0x10:1", "0:0x1p3", "0:1e", "0:1e+", "0:.", "0:.e5", "0:+-1", "0:- 1",
    "0:1__0", "0:_1", "0:1_", "0:1_e5", "0:1._5", "0:1 _0", "0:inf", "0:-infinity", "nan:0",
    "0:+nan", "0:infin", "0:nan(1)", "0:1e999", "inf:1", "0:" + "1" * 400, "0:1, 0:2",
    "1:1, 0.5:2", "0:1, 1e-7:2, 1e-8:3", "123456789:0, 1.5e9:1, 2e3:4", "0:1\x1c2", "0\x1c:1",
    "0:'x'", '0:"x"', "0:'\"", "0:\x7f", "0:\\", "0:é", "0:1\u200b", "0:\ufeffx", "0:\x85x",
    "0:\ue000", "0:\xad", "0:a\u00a0b", "0:\u0600", "0:1?", "0:1\x1b", "0:\t\n", "1\x01:2",
    "\u2003 : 1",
    "0:" + "9" * 400 + ", 0:1", "0:1,2:3,1:4,:", "0:1, 1:2, 0:3", "0:\U0001f600",
    "0:\U000e0001x",
]


@pytest.mark.parametrize("text", VALID_PROFILES + halfway_strings())
def test_profiles_valid(lib, text):
    assert_profile_valid(lib, text)


def assert_profile_valid(lib, text):
    py, err = py_parse(text)
    ok, c, why = c_parse(lib, text)
    assert err is None and ok and why == "", (err, why)
    n = len(py.times)
    assert c.n == n
    check_exact("profile parse", [c.times[:n], c.values[:n]], [py.times, py.values], repr(text))
    compare_profile_at(lib, "profile at", c, py, np.random.default_rng(12))


@pytest.mark.parametrize("text", INVALID_PROFILES)
def test_profiles_invalid(lib, text):
    assert_profile_invalid(lib, text)


def assert_profile_invalid(lib, text):
    py, err = py_parse(text)
    before = FwProfile()
    before.n = 7
    why = ctypes.create_string_buffer(4096)
    ok = lib.fw_parse_profile(None if text is None else text.encode("utf-8"), byref(before),
                              why, 4096)
    assert py is None and not ok
    assert why.value.decode("utf-8") == err
    assert before.n == 7       # unchanged on failure


def test_profile_limits(lib):
    """More than FW_MAX_BREAKPOINTS: refused by C with the limit in the message (Python has
    no limit); exactly that many: the same as Python. Huge strings: the message truncated,
    a prefix of Python's."""
    at_limit = ", ".join(f"{k}:{k % 7}" for k in range(MAX_BREAKPOINTS))
    ok, c, why = c_parse(lib, at_limit)
    py, err = py_parse(at_limit)
    assert ok and err is None and c.n == MAX_BREAKPOINTS
    check_exact("profile parse", [c.times[:], c.values[:]], [py.times, py.values])
    over = at_limit + f", {MAX_BREAKPOINTS}:1"
    ok, _, why = c_parse(lib, over)
    assert not ok and str(MAX_BREAKPOINTS) in why and str(MAX_BREAKPOINTS + 1) in why, why
    assert py_parse(over)[1] is None
    # beyond the limit, an invalid breakpoint is still reported as Python reports it
    bad = over + ", 5:1"
    assert c_parse(lib, bad)[2] == py_parse(bad)[1]
    huge = "1" * 2_000_000 + ":0"
    ok, _, why = c_parse(lib, huge, nwhy=300)
    err = py_parse(huge)[1]
    assert not ok and err.endswith("must be finite") and err.startswith(why) and len(why) > 100
    assert c_parse(lib, "0:" + "0" * 2_000_000 + "1")[0]
    for nwhy in (0, 1, 2, 12):
        ok, _, why = c_parse(lib, "0:x", nwhy=max(nwhy, 1))
        assert not ok and py_parse("0:x")[1].startswith(why)
    assert lib.fw_parse_profile(b"0:1", None, None, 0) == 1      # a check only
    assert lib.fw_parse_profile(b"0:x", None, None, 0) == 0
    assert math.isnan(lib.fw_profile_at(byref(FwProfile()), 1.0))
    assert math.isnan(lib.fw_profile_at(None, 1.0))


def test_profile_at_special(lib):
    """Profile.at (np.interp) over breakpoints parse_profile would refuse, filled directly:
    infinite and NaN breakpoints, the NaN fallbacks of numpy's formula."""
    cases = [([-math.inf, math.inf], [3.0, 3.0]), ([-math.inf, 0.0, math.inf], [3.0, 3.0, 5.0]),
             ([-1.7e308, 1.7e308], [-1e308, 1e308]), ([0.0, 1.0], [math.inf, 1.0]),
             ([0.0, 1.0], [math.inf, math.inf]), ([0.0, 1.0], [math.nan, 1.0]),
             ([0.0, 1.0, 2.0], [1.0, -math.inf, 1.0]), ([2.0], [math.nan]), ([-math.inf], [4.0])]
    rng = np.random.default_rng(14)
    for times, values in cases:
        c = FwProfile()
        c.n = len(times)
        c.times[:len(times)], c.values[:len(times)] = times, values
        compare_profile_at(lib, "profile at", c, Profile(times, values), rng)
        for t in (-1e308, -1.0, 0.0, 0.5, 1.0, 1.5, 1e308):
            check_exact("profile at", lib.fw_profile_at(byref(c), t), Profile(times, values).at(t))


# ---------------------------------------------------------------- 5. the gusts
def c_gust(lib, shape, ax, az, start, duration, nwhy=1024):
    g, why = FwGust(), ctypes.create_string_buffer(nwhy)
    ok = lib.fw_gust_make(byref(g), None if shape is None else shape.encode("utf-8"), ax, az,
                          start, duration, why, nwhy)
    return bool(ok), g, why.value.decode("utf-8")


def test_gusts(lib):
    rng = np.random.default_rng(13)
    evaluated = 0
    for run in range(90):
        shape = SHAPES[run % 3]
        ax, az = (float(v) for v in rng.normal(0, 2, 2))
        start = float(rng.uniform(-1, 3))
        duration = float(rng.choice([0.0, rng.uniform(1e-3, 2.0)])) if shape != "one_minus_cosine" \
            else float(rng.uniform(1e-3, 2.0))
        py = Gust(shape, ax, az, start, duration)
        ok, g, why = c_gust(lib, shape, ax, az, start, duration)
        assert ok and why == ""
        ts = [start, start + duration, np.nextafter(start, -1), np.nextafter(start + duration, 9),
              start - 1, start + duration + 1, math.nan, math.inf, -math.inf,
              *rng.uniform(start - 0.5, start + duration + 0.5, 30),
              *rng.uniform(start, start + duration, 10)]
        for t in ts:
            wx, wz = c_double(), c_double()
            lib.fw_gust_wind(byref(g), t, byref(wx), byref(wz))
            check_exact_scalars("gust", [lib.fw_gust_factor(byref(g), t), wx.value, wz.value],
                                [py.factor(t), *py.wind(t)], f"{shape} at {t!r}")
            evaluated += 1
    assert evaluated > 1000     # and every shape: run % 3


INVALID_GUSTS = [
    ("Step", 1.0, 0.0, 0.0, 1.0), ("", 1.0, 0.0, 0.0, 1.0), ("it's", 0, 0, 0, 0),
    ('say "x"', 0, 0, 0, 0), (None, 0, 0, 0, 0), ("step\n", 0, 0, 0, 0),
    ("ステップ", 0, 0, 0, 0),
    ("step", math.nan, 0, 0, 0), ("none", 0, math.inf, 0, 0), ("none", 0, 0, -math.inf, 0),
    ("one_minus_cosine", 0, 0, 0, math.nan), ("none", 0, 0, 0, math.inf),
    ("step", 1, 1, 0, -0.5), ("step", 1, 1, 0, -1e-5), ("step", 1, 1, 0, -1e20),
    ("step", 1, 1, 0, -123456.789), ("step", 1, 1, 0, -1e16), ("step", 1, 1, 0, -1e15),
    ("step", 1, 1, 0, -5e-324), ("step", 1, 1, 0, -0.0001), ("step", 1, 1, 0, -1.0),
    ("one_minus_cosine", 1, 1, 0, 0.0), ("one_minus_cosine", 1, 1, 0, -0.0),
    ("one_minus_cosine", 1, 1, 0, -3.0), ("one_minus_cosine", 1, 1, 0, -2.5e-7),
    ("one_minus_cosine", 1, 1, 0, -1.7976931348623157e308),
]


@pytest.mark.parametrize("args", INVALID_GUSTS)
def test_gusts_invalid(lib, args):
    assert_gust_invalid(lib, args)


def assert_gust_invalid(lib, args):
    shape, *values = args
    values = [float(v) for v in values]
    with pytest.raises(GustError) as exc:
        Gust(shape, *values)
    ok, g, why = c_gust(lib, shape, *values)
    assert not ok and why == str(exc.value)
    assert g.shape == 0 and g.duration == 0.0      # unchanged


def test_gust_edges(lib):
    """The valid limits (step held for ever, durations at their bounds), the truncated
    message, a NULL gust."""
    for args in [("step", 1.0, -2.0, 0.5, 0.0), ("step", 1.0, 0.0, 0.0, -0.0),
                 ("one_minus_cosine", 0.0, 1.0, 0.0, 5e-324), ("none", 0.0, 0.0, 0.0, -7.0)]:
        py = Gust(*args)
        ok, g, why = c_gust(lib, *args)
        assert ok
        for t in (0.0, 0.5, 1e9, np.nextafter(0.5, 0), 5e-324):
            check_exact("gust", lib.fw_gust_factor(byref(g), t), py.factor(t), f"{args} at {t!r}")
    ok, _, why = c_gust(lib, "x" * 5000, 0, 0, 0, 0, nwhy=64)
    assert not ok and why == "shape = '" + "x" * 54
    assert lib.fw_gust_factor(None, 1.0) == 0.0


def test_locale_independence(lib, decimal_comma_locale):
    """Under a C locale whose decimal point is ',' (conftest.py decimal_comma_locale), the C
    parses and writes numbers as Python does."""
    for text in VALID_PROFILES + ["0:1.5, 2.25:3e-1, 3:1_0.5"]:
        assert_profile_valid(lib, text)
    for text in INVALID_PROFILES + ["1.5:1, 0.5:2", "0:1,5"]:
        assert_profile_invalid(lib, text)
    for args in INVALID_GUSTS:
        assert_gust_invalid(lib, args)
    assert_warning_text(lib)


# ---------------------------------------------------------------- the report
def test_zz_report():
    """The largest relative difference of each check (shown with ``pytest -s``)."""
    width = max(map(len, MAXDIFF), default=0)
    print("\nlargest relative difference C vs Python, per check:")
    for name, d in sorted(MAXDIFF.items()):
        print(f"  {name:<{width}}  {d:.3g}")
    assert all(d <= REL for d in MAXDIFF.values())
