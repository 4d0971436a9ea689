"""The FMU variables of docs/interface.md as data: name, causality, unit, description.

The single source on the FMU side: the slaves register their ports from these tables and
take their name lists from :func:`names` (or the lists below); the packaging completes each
modelDescription (units, ModelStructure) from them. SI units; angles in rad. The
orchestrator's own copy of the contract (``fwmav_cosim/contract.py``) is checked against
these tables and against docs/interface.md by ``tests/test_orchestrator_contract.py``.
"""

# unit name -> SI base-unit exponents (kg, m, s, rad) for <UnitDefinitions>
UNITS = {
    "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1}, "rad": {"rad": 1},
    "m": {"m": 1}, "N": {"kg": 1, "m": 1, "s": -2}, "N.m": {"kg": 1, "m": 2, "s": -2},
    "Hz": {"s": -1}, "kg": {"kg": 1}, "kg.m2": {"kg": 1, "m": 2}, "s": {"s": 1}, "1": {},
}

MEAN_DOC = "mean over the last completed wingbeat (psi from (k-2) pi to k pi), renewed every half wingbeat"

# (name, causality, unit, description); causality: input / output / parameter
PLANT = [
    ("f", "input", "Hz", "stroke frequency"),
    ("phi0", "input", "rad", "mean stroke angle"),
    ("alpha0", "input", "rad", "mean feathering angle"),
    ("wind_x", "input", "m/s", "air velocity, global X (forward)"),
    ("wind_z", "input", "m/s", "air velocity, global Z (down)"),
    ("u", "output", "m/s", "body-frame velocity of the CoM, x_b (forward)"),
    ("w", "output", "m/s", "body-frame velocity of the CoM, z_b (down)"),
    ("q", "output", "rad/s", "pitch rate"),
    ("chi", "output", "rad", "body pitch angle, nose up"),
    ("vx", "output", "m/s", "global forward velocity"),
    ("vz", "output", "m/s", "global vertical velocity, positive down"),
    ("x", "output", "m", "global position, forward"),
    ("z", "output", "m", "global position, down"),
    ("psi", "output", "rad", "cumulative wing phase (2 pi per wingbeat)"),
    ("u_mean", "output", "m/s", "u " + MEAN_DOC),
    ("w_mean", "output", "m/s", "w " + MEAN_DOC),
    ("q_mean", "output", "rad/s", "q " + MEAN_DOC),
    ("chi_mean", "output", "rad", "chi " + MEAN_DOC),
    ("vx_mean", "output", "m/s", "vx " + MEAN_DOC),
    ("vz_mean", "output", "m/s", "vz " + MEAN_DOC),
    ("X", "output", "N", "instantaneous aerodynamic force about the CoM, body x"),
    ("Z", "output", "N", "instantaneous aerodynamic force about the CoM, body z"),
    ("M", "output", "N.m", "instantaneous aerodynamic pitching moment about the CoM"),
    ("J", "output", "1", "advance ratio used by the aerodynamic model"),
    ("u_start", "parameter", "m/s", "initial u (default: hover trim orbit at phase 0)"),
    ("w_start", "parameter", "m/s", "initial w"),
    ("q_start", "parameter", "rad/s", "initial q"),
    ("chi_start", "parameter", "rad", "initial chi"),
    ("x_start", "parameter", "m", "initial x"),
    ("z_start", "parameter", "m", "initial z"),
    ("psi_start", "parameter", "rad", "initial wing phase"),
    ("phi_amp", "parameter", "rad", "stroke amplitude (paper Eq. 1)"),
    ("alpha_amp", "parameter", "rad", "feathering amplitude (paper Eq. 1)"),
    ("C_alpha", "parameter", "1", "feathering waveform shape (paper Eq. 1)"),
    ("mass", "parameter", "kg", "vehicle mass"),
    ("Iyy", "parameter", "kg.m2", "body pitch inertia about the CoM"),
    ("x_hinge", "parameter", "m", "wing hinge, body x"),
    ("z_hinge", "parameter", "m", "wing hinge, body z (down)"),
    ("aero_scale", "parameter", "1", "factor on every aerodynamic coefficient"),
]
# The range of every plant parameter: (name, low, high, scale, reason). ``scale`` None: low
# and high are absolute (SI); "vehicle": they are factors on the vehicle file's value (the
# packaging multiplies them out). The packaging writes them as the modelDescription's min
# and max (the FMU's native layer refuses a value outside them, the orchestrator refuses
# one before anything runs); docs/interface.md, "Parameter ranges", gives the reasons and
# is checked against this table by tests/test_parameter_ranges.py.
PLANT_RANGES = [
    ("u_start", -10.0, 10.0, None, "initial speeds beyond 10 m/s are far outside the trimmed envelope (0..6 m/s)"),
    ("w_start", -10.0, 10.0, None, "as u_start"),
    ("q_start", -100.0, 100.0, None, "100 rad/s is about 16 turns a second, 2/3 of a turn a wingbeat: no flight state"),
    ("chi_start", -3.141592653589793, 3.141592653589793, None, "a pitch angle: one turn, -pi..pi"),
    ("x_start", -1000.0, 1000.0, None, "positions do not enter the dynamics; the bound keeps them finite"),
    ("z_start", -1000.0, 1000.0, None, "as x_start"),
    ("psi_start", 0.0, 6.283185307179586, None, "a phase within the first wingbeat; psi counts up from it"),
    ("phi_amp", 0.017453292519943295, 1.5533430342749532, None, "stroke amplitude 1..89 deg: at 0 the wing does not stroke; at 90 deg the wings of Eq. 1 meet (the vehicle file's rule is 0 < phi_amp < pi/2)"),
    ("alpha_amp", 0.0, 1.5707963267948966, None, "feathering amplitude up to 90 deg: further, the chord turns over and the folded angle of attack no longer describes it"),
    ("C_alpha", 0.01, 10.0, None, "Eq. 1 divides by tanh(C_alpha) (0 excluded); at 10 the waveform is a square wave to 4e-9, larger only stiffens the integration"),
    ("mass", 0.25, 4.0, "vehicle", "a factor 4 either way: the hover trim frequency goes as sqrt(mass), and the stand-in hovers (trims) at both ends, at 12.1 and 48.0 Hz (24.0 Hz nominal); beyond, the flapping leaves the hawkmoth-like regime the stand-in coefficients describe"),
    ("Iyy", 0.25, 4.0, "vehicle", "a factor 4 either way on the stand-in's ellipsoid estimate: the plausible mass distributions of a body of this size"),
    ("x_hinge", -0.025, 0.025, None, "the wing root lies on the body: the stand-in body is 48 mm long"),
    ("z_hinge", -0.01, 0.01, None, "the wing root lies on the body: the stand-in body is 12 mm thick (a margin included)"),
    ("aero_scale", 0.25, 4.0, None, "a factor 4 either way on every coefficient: like mass, it moves the hover frequency by a factor 2; the stand-in trims at both ends (48.5 Hz at 0.25, 11.8 Hz at 4)"),
    ("steps_per_beat", 2, 10000, None, "RK4 needs one step a half wingbeat at least (the count is even); 10000 is 6 times the 1600 steps that converge to 1e-9 m/s"),
]


def parameter_range(name, nominal=None):
    """(min, max) of a plant parameter from :data:`PLANT_RANGES`; ``nominal`` is the
    vehicle file's value, needed for the ranges given as factors on it. None if the
    parameter has no range."""
    for entry in PLANT_RANGES:
        if entry[0] == name:
            low, high, scale = entry[1:4]
            if scale == "vehicle":
                low, high = sorted((low * nominal, high * nominal))
            return low, high
    return None


# Integer parameter of the plant (not in the contract; an accuracy knob)
PLANT_STEPS_PER_BEAT = ("steps_per_beat", "parameter", "1",
                        "RK4 steps per wingbeat inside doStep (even); the default 64 keeps the "
                        "speed_profile flight within 5e-6 m/s of a converged run")

CONTROLLER = [
    ("vx_ref", "input", "m/s", "reference forward speed"),
    ("u_mean", "input", "m/s", "plant's wingbeat-mean u"),
    ("w_mean", "input", "m/s", "plant's wingbeat-mean w"),
    ("q_mean", "input", "rad/s", "plant's wingbeat-mean q"),
    ("chi_mean", "input", "rad", "plant's wingbeat-mean chi"),
    ("vx_mean", "input", "m/s", "plant's wingbeat-mean vx"),
    ("vz_mean", "input", "m/s", "plant's wingbeat-mean vz"),
    ("psi", "input", "rad", "plant's wing phase, times the half-wingbeat updates"),
    ("f", "output", "Hz", "stroke frequency command, held between updates"),
    ("phi0", "output", "rad", "mean stroke angle command, held between updates"),
    ("alpha0", "output", "rad", "mean feathering angle command, held between updates"),
    ("chi_ref", "output", "rad", "reference pitch 70 deg - 20 deg/(m/s) vx_ref, renewed at each half-wingbeat update, held between"),
]

REFERENCE = [
    ("vx_ref", "output", "m/s", "piecewise-linear reference speed profile"),
]
REFERENCE_PROFILE = ("profile", "parameter", None,
                     "breakpoints 'time:value, time:value, ...' (s:m/s), times increasing; "
                     "linear between, held outside")

WIND = [
    ("wind_x", "output", "m/s", "air velocity, global X (forward); the gust at the step's end time"),
    ("wind_z", "output", "m/s", "air velocity, global Z (down); the gust at the step's end time"),
    ("amplitude_x", "parameter", "m/s", "gust peak air velocity along global X (forward)"),
    ("amplitude_z", "parameter", "m/s", "gust peak air velocity along global Z (down)"),
    ("start_time", "parameter", "s", "time the gust starts"),
    ("duration", "parameter", "s",
     "step: how long it is held (0: for ever); one_minus_cosine: the full gust length (> 0)"),
]
WIND_SHAPE = ("shape", "parameter", None,
              "gust shape: 'none', 'step' or 'one_minus_cosine'")


def names(table, causality, suffix=None):
    """Names of ``table``'s variables of ``causality`` (optionally ending in ``suffix``)."""
    return tuple(n for n, c, *_ in table if c == causality and (suffix is None or n.endswith(suffix)))


PLANT_INPUTS = names(PLANT, "input")                    # f, phi0, alpha0, wind_x, wind_z
PLANT_START = names(PLANT, "parameter", "_start")       # the initial state (u .. psi)
PLANT_VEHICLE = tuple(n for n in names(PLANT, "parameter")
                      if n not in PLANT_START and n != "aero_scale")   # from the vehicle file
CONTROLLER_INPUTS = names(CONTROLLER, "input")
CONTROLLER_MEANS = names(CONTROLLER, "input", "_mean")  # the plant's wingbeat means
