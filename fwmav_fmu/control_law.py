"""The gain-scheduled controller's law (paper Eq. 17), shared by the FMU and in-process runs.

Every half wingbeat (when psi passes a multiple of pi) the controls are updated and held:

    u_k = u_trim(U_ref) - K(U_ref) (x_k - x_trim(U_ref)) - S_k
    S_k = S_(k-1) + K_I(U_ref) dt_k e_k

x_k is the state (u, w, q, chi) averaged over the last full wingbeat, x_trim the trim orbit's
wingbeat mean, e_k = (vx_mean - U_ref, vz_mean, chi_mean - chi_ref) the output error of the
wingbeat means (the nonlinear counterpart of y = C x, Eq. 13) and dt_k the time since the
previous half-wingbeat instant. S is accumulated with the gains of each update, so a
changing K_I stays bumpless (paper, text after Eq. 17).
"""
from __future__ import annotations

import bisect
import json
import math
from pathlib import Path

import numpy as np

from . import diagnostics
from .errors import ScheduleError
from .reference import chi_reference

__all__ = ["GainSchedule", "ScheduledController"]


def read_schedule_points(path, what):
    """The ``points`` of a schedule file (``what``: its name in messages), or ScheduleError."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ScheduleError(f"{path}: {what} not found (run `python build.py`)") from None
    except json.JSONDecodeError as exc:
        raise ScheduleError(f"{path}: not valid JSON: {exc}") from None
    if "points" not in data:
        raise ScheduleError(f"{path}: missing key 'points'")
    return data["points"]


class GainSchedule:
    """Trim and gain tables vs reference speed, linearly interpolated (clamped at the ends).

    Parameters
    ----------
    points : list of dicts as in ``gain_schedule.json``'s ``points``
    source : where they came from, for messages
    """

    def __init__(self, points, source="<schedule>"):
        if not points:
            raise ScheduleError(f"{source}: the schedule has no points")
        try:
            points = sorted(points, key=lambda p: p["speed"])
            self.speeds = np.array([p["speed"] for p in points], float)
            self.controls = np.array([[p["trim"]["f"], p["trim"]["phi0"], p["trim"]["alpha0"]]
                                      for p in points], float)
            self.mean_states = np.array([[p["trim"]["mean"][k] for k in ("u", "w", "q", "chi")]
                                         for p in points], float)
            self.K = np.array([p["K"] for p in points], float)
            self.K_I = np.array([p["K_I"] for p in points], float)
        except KeyError as exc:
            raise ScheduleError(f"{source}: a point lacks the key {exc}") from None
        if self.K.shape[1:] != (3, 4) or self.K_I.shape[1:] != (3, 3):
            raise ScheduleError(f"{source}: K must be 3x4 and K_I 3x3, got {self.K.shape[1:]}, "
                                f"{self.K_I.shape[1:]}")
        if np.any(np.diff(self.speeds) <= 0):
            raise ScheduleError(f"{source}: speeds must be distinct, got {self.speeds.tolist()}")
        self.source = source
        self._warned = False
        self._pack()

    def _pack(self):
        # one row per node: controls (3), mean state (4), K (12), K_I (9); interpolated at once
        n = len(self.speeds)
        self._table = np.hstack([self.controls, self.mean_states, self.K.reshape(n, 12),
                                 self.K_I.reshape(n, 9)])
        self._speeds = self.speeds.tolist()

    @classmethod
    def from_json(cls, path):
        return cls(read_schedule_points(path, "gain schedule"), source=str(path))

    def restricted_to(self, speed):
        """A schedule holding the gains of the node nearest ``speed`` at every speed (the
        trims stay scheduled): the 'fixed gain' controller."""
        new = object.__new__(GainSchedule)
        new.__dict__.update(self.__dict__)
        i = int(np.argmin(np.abs(self.speeds - speed)))
        new.K = np.repeat(self.K[i:i + 1], len(self.speeds), axis=0)
        new.K_I = np.repeat(self.K_I[i:i + 1], len(self.speeds), axis=0)
        new._pack()
        return new

    def _weights(self, speed):
        s = self._speeds
        if not s[0] <= speed <= s[-1]:
            if not self._warned:
                diagnostics.warn(f"reference speed vx_ref = {speed:g} m/s outside the "
                                 f"schedule [{s[0]:g}, {s[-1]:g}] m/s ({self.source}); trims "
                                 "and gains clamped to the nearest end", stacklevel=3)
                self._warned = True
            i = 0 if speed < s[0] else len(s) - 1
            return i, i, 0.0
        if len(s) == 1:
            return 0, 0, 0.0
        i = min(bisect.bisect_right(s, speed) - 1, len(s) - 2)
        return i, i + 1, (speed - s[i]) / (s[i + 1] - s[i])

    def at(self, speed):
        """(controls, mean_state, K, K_I) interpolated linearly at reference speed (m/s)."""
        i, j, t = self._weights(speed)
        row = self._table[i] if t == 0.0 else (1.0 - t) * self._table[i] + t * self._table[j]
        return row[:3], row[3:7], row[7:19].reshape(3, 4), row[19:28].reshape(3, 3)


class HalfWingbeatClock:
    """When a controller acts (Eq. 17, docs/interface.md): once each time the phase psi
    passes a multiple of pi, from the first full wingbeat mean on. ``psi_start``,
    ``last_half``, ``last_time`` and ``updates`` are part of the controller's state."""

    HALF_TOLERANCE = 1e-11
    """A psi this close below k pi (in units of pi: 3e-11 rad, within the plant's grid
    tolerance of 1e-9 grid steps) has passed it: a host that stops the plant at its crossing
    (FMI 3.0 early return) hands over psi = k pi, and psi / pi may round below k."""

    def _half(self, psi):
        return math.floor(psi / math.pi + self.HALF_TOLERANCE)

    def _start_clock(self, time, psi):
        self.psi_start = psi
        self.last_half = self._half(psi)
        self.last_time = time
        self.updates = 0

    def _due(self, time, psi):
        """The time since the last crossing if the controller acts at ``time``, else None."""
        half = self._half(psi)
        if half <= self.last_half:
            return None
        dt = time - self.last_time
        self.last_half, self.last_time = half, time
        if psi - self.psi_start < 2 * math.pi - 1e-9:
            return None     # no full wingbeat mean yet: hold the trim
        return dt


class ScheduledController(HalfWingbeatClock):
    """Paper Eq. 17 with half-wingbeat updates, driven by the plant's phase psi.

    Parameters
    ----------
    schedule : the trim and gain tables
    feedback : False holds the scheduled trim controls (the open-loop 'trim controller')
    """

    def __init__(self, schedule: GainSchedule, feedback: bool = True):
        self.schedule = schedule
        self.feedback = feedback
        self.reset(0.0, 0.0, 0.0)

    def reset(self, time, psi, vx_ref):
        """Start at ``time`` with phase ``psi``: controls = trim at ``vx_ref``, S = 0."""
        self.controls = self.schedule.at(vx_ref)[0].copy()
        self.integral_term = np.zeros(3)
        self._start_clock(time, psi)

    def step(self, time, psi, means, vx_ref):
        """Called at every communication point; updates once if psi passed a multiple of pi.

        means : (u, w, q, chi, vx, vz) over the last completed wingbeat
        Returns True if the controls were updated.
        """
        dt = self._due(time, psi)
        if dt is None:
            return False
        controls, x_trim, K, K_I = self.schedule.at(vx_ref)
        if not self.feedback:
            self.controls = controls
            return True
        u, w, q, chi, vx, vz = means
        error = np.array([vx - vx_ref, vz, chi - chi_reference(vx_ref)])
        self.integral_term = self.integral_term + K_I @ (dt * error)
        self.controls = controls - K @ (np.array([u, w, q, chi]) - x_trim) - self.integral_term
        self.updates += 1
        return True

    def get_state(self):
        return (self.controls.copy(), self.integral_term.copy(), self.psi_start,
                self.last_half, self.last_time, self.updates)

    def set_state(self, state):
        c, s, self.psi_start, self.last_half, self.last_time, self.updates = state
        self.controls, self.integral_term = c.copy(), s.copy()
