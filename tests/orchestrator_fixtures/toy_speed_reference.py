"""Toy reference honouring the SpeedReference contract: vx_ref from a `profile` string."""
import bisect

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String


def _parse(profile):
    pts = []
    for item in profile.split(","):
        t, v = item.split(":")
        pts.append((float(t), float(v)))
    if not pts or any(b[0] < a[0] for a, b in zip(pts, pts[1:])):
        raise ValueError(f"bad profile {profile!r}")
    return pts


def _interp(pts, t):
    ts = [p[0] for p in pts]
    if t <= ts[0]:
        return pts[0][1]
    if t >= ts[-1]:
        return pts[-1][1]
    i = bisect.bisect_right(ts, t)
    (t0, v0), (t1, v1) = pts[i - 1], pts[i]
    return v0 + (v1 - v0) * (t - t0) / (t1 - t0) if t1 > t0 else v1


class ToySpeedReference(Fmi2Slave):
    author = "orchestrator tests"
    description = "toy reference with the SpeedReference interface"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.profile = "0:0"
        self.register_variable(String("profile", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.tunable))
        self.vx_ref = 0.0
        self.register_variable(Real("vx_ref", causality=Fmi2Causality.output))
        self._pts = [(0.0, 0.0)]
        self._t0 = 0.0

    def setup_experiment(self, start_time, stop_time, tolerance):
        self._t0 = start_time

    def exit_initialization_mode(self):
        self._pts = _parse(self.profile)
        self.vx_ref = _interp(self._pts, self._t0)

    def do_step(self, current_time, step_size):
        self.vx_ref = _interp(self._pts, current_time + step_size)
        return True
