"""MyController: a controller FMU to start from (pythonfmu), honouring the controller
contract of docs/interface.md.

The law, once every half wingbeat (when the psi input passes a multiple of pi), from the
plant's wingbeat means; trim controls f_t, phi0_t, alpha0_t at vx_ref are read from the
design's gain_schedule.json (docs/design-outputs.md) and interpolated linearly:

    e_vx = vx_mean - vx_ref,  e_vz = vz_mean (positive down),  e_chi = chi_mean - chi_ref
    I_*  += dt * e_*                                    (dt: time since the last update)
    f      = f_t      + K_VZ * e_vz + KI_VZ * I_vz       sinking -> flap faster
    phi0   = phi0_t   + K_CHI * e_chi + K_Q * q_mean + KI_CHI * I_chi
                                                         nose too high -> stroke further back
    alpha0 = alpha0_t + K_VX * e_vx + KI_VX * I_vx       too fast -> more feathering (brakes)

The chi and q feedback is not optional: the open-loop vehicle has an unstable oscillatory
pitch pair (about 2 +- 9i 1/s at hover), and a law on vx and vz alone diverges within a few
seconds. These gains keep every trim point of the shipped design (0..1 m/s) stable; change
them, rebuild, fly (examples/my_controller/README.md).

Build: fwmav-cosim package-controller examples/my_controller/MyController.py \
           --project-file fmus/design/gain_schedule.json --dest examples/my_controller/build
"""
import json
import math
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

# gains (SI: rad, Hz, m/s, s)
K_VX, KI_VX = 0.02, 0.1       # alpha0 [rad] per m/s of vx error, per m of its integral
K_VZ, KI_VZ = 0.5, 2.5        # f [Hz] per m/s of vz (down), per m of its integral
K_CHI, K_Q, KI_CHI = 0.25, 0.01, 0.35   # phi0 [rad] per rad, per rad/s, per rad s

INPUTS = ("vx_ref", "u_mean", "w_mean", "q_mean", "chi_mean", "vx_mean", "vz_mean", "psi")
OUTPUTS = ("f", "phi0", "alpha0", "chi_ref")


def chi_reference(vx_ref):
    """The contract's reference pitch: 70 deg - 20 deg/(m/s) * vx_ref, in rad."""
    return math.radians(70.0 - 20.0 * vx_ref)


class Trims:
    """Trim controls (f, phi0, alpha0) against speed from gain_schedule.json."""

    def __init__(self, path):
        if not Path(path).is_file():
            raise FileNotFoundError(f"{path}: not found; package with --project-file "
                                    "fmus/design/gain_schedule.json (python build.py writes it)")
        points = sorted(json.loads(Path(path).read_text())["points"], key=lambda p: p["speed"])
        self.speeds = [p["speed"] for p in points]
        self.controls = [(p["trim"]["f"], p["trim"]["phi0"], p["trim"]["alpha0"])
                         for p in points]

    def at(self, speed):
        s, c = self.speeds, self.controls
        if speed <= s[0]:
            return c[0]
        for i in range(1, len(s)):
            if speed <= s[i]:
                t = (speed - s[i - 1]) / (s[i] - s[i - 1])
                return tuple(a + t * (b - a) for a, b in zip(c[i - 1], c[i]))
        return c[-1]


class MyController(Fmi2Slave):
    author = "you"
    description = "PI on vx (alpha0) and vz (f), PID on pitch (phi0), about the scheduled trim"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        here = Path(self.resources) if self.resources else Path(__file__).parent
        self.trims = Trims(here / "gain_schedule.json")
        self.vx_ref = self.u_mean = self.w_mean = self.q_mean = 0.0
        self.vx_mean = self.vz_mean = self.psi = 0.0
        self.chi_mean = chi_reference(0.0)
        self.f, self.phi0, self.alpha0 = self.trims.at(0.0)
        self.chi_ref = chi_reference(0.0)
        for name in INPUTS:
            self.register_variable(Real(name, causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous))
        for name in OUTPUTS:
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous))
        self.integrals = [0.0, 0.0, 0.0]      # I_vx, I_vz, I_chi
        self.half = self.psi_start = self.t_last = None

    def exit_initialization_mode(self):
        self.f, self.phi0, self.alpha0 = self.trims.at(self.vx_ref)
        self.chi_ref = chi_reference(self.vx_ref)

    def do_step(self, current_time, step_size):
        half = math.floor(self.psi / math.pi + 1e-9)
        if self.half is None:                   # first step: start counting half wingbeats
            self.half, self.psi_start, self.t_last = half, self.psi, current_time
        if half <= self.half:
            return True                         # hold the commands between updates
        dt, self.half, self.t_last = current_time - self.t_last, half, current_time
        self.chi_ref = chi_reference(self.vx_ref)
        f_t, phi0_t, alpha0_t = self.trims.at(self.vx_ref)
        if self.psi - self.psi_start < 2 * math.pi - 1e-9:
            self.f, self.phi0, self.alpha0 = f_t, phi0_t, alpha0_t
            return True                         # no full-wingbeat mean yet: hold the trim
        e_vx, e_vz = self.vx_mean - self.vx_ref, self.vz_mean
        e_chi = self.chi_mean - self.chi_ref
        for i, e in enumerate((e_vx, e_vz, e_chi)):
            self.integrals[i] += dt * e
        i_vx, i_vz, i_chi = self.integrals
        self.f = f_t + K_VZ * e_vz + KI_VZ * i_vz
        self.phi0 = phi0_t + K_CHI * e_chi + K_Q * self.q_mean + KI_CHI * i_chi
        self.alpha0 = alpha0_t + K_VX * e_vx + KI_VX * i_vx
        return True
