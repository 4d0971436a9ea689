"""The FMU variables of docs/interface.md as data: name, causality, unit, description.

The single source on the FMU side: the slaves register their ports from these tables and
take their name lists from :func:`names` (or the lists below); the packaging completes each
modelDescription (units, ModelStructure) from them. SI units; angles in rad. The
orchestrator's own copy of the contract (``orchestrator/contract.py``) is checked against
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
    ("chi_ref", "output", "rad", "reference pitch 70 deg - 20 deg/(m/s) vx_ref"),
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
