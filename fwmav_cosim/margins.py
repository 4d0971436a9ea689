"""Stability margins of a controller measured by flight, its FMU a black box
(``fwmav-cosim evaluate``; docs/evaluate.md).

At a reference speed U the loop is flown at a constant ``vx_ref = U`` from the plant's trim
orbit at U, 1e-4 m/s off it in u, for :data:`FLIGHT_BEATS` wingbeats (event stepping,
Gauss-Seidel: the controller acts at the half-wingbeat crossings, as the paper's does). Two
changes in the exchange path (:class:`exchange.Actuation`) probe it:

- **gain**: the plant receives ``u0 + g (u - u0)``, u0 the controller's own steady command at
  U, measured by a first flight (the command at its end), not read from any design file;
- **delay**: every command reaches the plant d later (the plant's step is cut where it
  arrives, so the delay is exact under event stepping).

**Growth rate.** The wingbeat-mean state (u, w, q, chi means) and the commands are sampled at
every second crossing (psi = 2 pi k), one sample a wingbeat, and differenced (which removes
the unknown steady values). The multipliers of the loop's wingbeat map are identified from
this free response by the eigensystem realization algorithm (Juang & Pappa, 1985: the SVD of a
block Hankel matrix of the samples, its shift-invariant part), and the growth rate is
log |mu|max per wingbeat: negative stable, positive unstable. A flight that leaves the
scenario's bounds counts as unstable. The multipliers are those of the design stage's Floquet
analysis (``fwmav_fmu.floquet.SampledDataLoop``, the loop linearised), measured instead of
computed: at hover the paper's controller flies 0.99720 against 0.99720.

**Margins.** Each margin is the value where the growth rate crosses 0: bracketed (gain
doubled from 1 up to :data:`GAIN_CAP`, halved down to 1 / GAIN_CAP; delay in steps of a
quarter wingbeat up to :data:`DELAY_CAP_BEATS` wingbeats), then the bracket narrowed by
Brent's method on the growth rate (a flight that left its bounds counts as growing fast)
until it is narrower than the resolution asked. The margin is the linear interpolation of the growth
rate between the bracket's ends, reported with the bracket's half-width as its resolution.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import OrchestratorError
from .exchange import Actuation

__all__ = ["MARGIN_SPEEDS", "FLIGHT_BEATS", "PERTURBATION", "SAMPLED", "GAIN_CAP",
           "DELAY_CAP_BEATS", "DEFAULT_RESOLUTION", "wingbeat_samples", "multipliers",
           "growth_rate", "Probe", "find_margin", "MarginSearch", "margins_at", "margin_actuation"]

MARGIN_SPEEDS = (0.0, 0.5, 1.0)
"""m/s: the reference speeds of the margins (hover, half and full speed of the schedule)."""
FLIGHT_BEATS = 100
"""Wingbeats of a margin flight; the multipliers come from wingbeats 3 to the end."""
PERTURBATION = 1e-4
"""m/s: the plant starts this far off its trim orbit in u (small: the response is linear)."""
SAMPLED = ("plant.u_mean", "plant.w_mean", "plant.q_mean", "plant.chi_mean",
           "controller.f", "controller.phi0", "controller.alpha0")
"""The columns sampled once a wingbeat for the multipliers (the commands as issued)."""
COMMANDS = ("f", "phi0", "alpha0")
GAIN_CAP = 64.0
DELAY_CAP_BEATS = 8.0
DEFAULT_RESOLUTION = 0.002
"""Relative width of the final bracket of each margin."""
_SKIP = 3                   # wingbeats left out at the start (the mean filter fills)
_BLOCK_ROWS = 15            # block rows of the Hankel matrix
_RANK_TOL = 1e-5            # singular values kept: above this fraction of the largest


def wingbeat_samples(result, columns=SAMPLED):
    """The rows of ``columns`` at every second crossing of the plant's psi (psi = 2 pi k,
    the first row of each wingbeat): an array (wingbeats, columns)."""
    psi = result.column("plant.psi")
    if psi is None:
        raise OrchestratorError("the run recorded no plant.psi: cannot sample it a wingbeat")
    missing = [c for c in columns if result.column(c) is None]
    if missing:
        raise OrchestratorError(f"the run recorded no {', '.join(missing)}")
    half = np.floor(psi / math.pi + 1e-9).astype(int)
    rows = [i for i in range(1, len(half)) if half[i] > half[i - 1] and half[i] % 2 == 0]
    return np.column_stack([result.column(c)[rows] for c in columns])


def multipliers(samples, skip=_SKIP, block_rows=_BLOCK_ROWS, rank_tol=_RANK_TOL):
    """The multipliers of a free response sampled once a period, largest first.

    Parameters
    ----------
    samples : array_like, (n, m)
        One row a period (here a wingbeat), m channels, about a steady value that need not
        be known (the rows are differenced first).

    Returns
    -------
    numpy.ndarray
        Complex multipliers mu (the eigenvalues of the identified one-period map), sorted by
        decreasing |mu|; empty if the response has no motion.

    Notes
    -----
    Eigensystem realization: with d_k = y_(k+1) - y_k (channels scaled to unit RMS) and
    the block Hankel matrix H = [d_(i+j)], H = U S V^T, the observability factor
    O = U_n S_n^(1/2) of the n singular values above ``rank_tol`` S_1 satisfies
    O[m:] = O[:-m] A; the multipliers are eig(A).
    """
    y = np.asarray(samples, float)[skip:]
    d = np.diff(y, axis=0)
    if len(d) < 6 or not np.all(np.isfinite(d)):
        return np.array([], complex)
    scale = np.sqrt(np.mean(d ** 2, axis=0))
    keep = scale > 1e-13 * max(scale.max(), 1e-300)
    if not np.any(keep):
        return np.array([], complex)
    d = d[:, keep] / scale[keep]
    m = d.shape[1]
    rows = max(2, min(block_rows, len(d) // 3))
    cols = len(d) - rows
    hankel = np.vstack([d[i:i + cols].T for i in range(rows)])
    u, s, _ = np.linalg.svd(hankel, full_matrices=False)
    n = max(1, int(np.sum(s > rank_tol * s[0])))
    obs = u[:, :n] * np.sqrt(s[:n])
    a = np.linalg.lstsq(obs[:-m], obs[m:], rcond=None)[0]
    mu = np.linalg.eigvals(a)
    return mu[np.argsort(-np.abs(mu))]


def growth_rate(samples):
    """log |mu|max per period of :func:`multipliers` (negative: the response decays);
    -inf if it has no motion."""
    mu = multipliers(samples)
    return float(math.log(abs(mu[0]))) if len(mu) and abs(mu[0]) > 0 else -math.inf


@dataclass
class Probe:
    """One flight of a margin search: the value tried, its growth rate per wingbeat (inf
    for a flight that diverged or failed), the largest multiplier and the run's status."""
    value: float
    growth: float
    radius: float | None
    status: str
    message: str = ""

    def to_dict(self):
        return dict(value=self.value, growth=None if not math.isfinite(self.growth)
                    else self.growth, radius=self.radius, status=self.status,
                    message=self.message)


def _crossing(a, b):
    """Where the growth rate is 0 between probes a (stable) and b (unstable): linear
    interpolation when both are finite, else the midpoint."""
    if math.isfinite(a.growth) and math.isfinite(b.growth) and b.growth != a.growth:
        return a.value + (b.value - a.value) * (-a.growth) / (b.growth - a.growth)
    return 0.5 * (a.value + b.value)


def find_margin(probe, start, steps, resolution, scale=None):
    """The first value along ``steps`` where ``probe(value).growth`` reaches 0.

    Parameters
    ----------
    probe : callable float -> Probe
    start : float
        A stable value (the nominal loop): probed first.
    steps : iterable of float
        Values tried in turn until one is unstable (the bracket's far end).
    resolution : float
        The final bracket's width, relative to ``scale`` (default: the bracket's values).

    Returns
    -------
    value : float or None
        The crossing; None if ``start`` itself is unstable; math.inf (or 0 for a search
        towards 0) if every step was stable.
    half_width : float or None
        Half the final bracket's width (the resolution reached).
    probes : list of Probe
    """
    probes = [probe(start)]
    if probes[0].growth >= 0:
        return None, None, probes
    stable = probes[0]
    unstable = None
    for value in steps:
        p = probe(value)
        probes.append(p)
        if p.growth >= 0:
            unstable = p
            break
        stable = p
    if unstable is None:
        return (0.0 if stable.value < start else math.inf), None, probes
    from scipy.optimize import brentq
    ends = {stable.value: stable, unstable.value: unstable}

    def growth(value):                  # Brent's method on the growth rate; a flight that
        p = ends.get(value)             # diverged counts as growing fast
        if p is None:
            p = probe(value)
            probes.append(p)
            ends[value] = p
        if math.isfinite(p.growth):
            return p.growth
        return math.copysign(_DIVERGED_GROWTH, p.growth)    # -inf: a flight with no motion
    width = resolution * (scale or max(abs(stable.value), abs(unstable.value)))
    root = brentq(growth, stable.value, unstable.value, xtol=width / 2, rtol=1e-12)

    def closest():                      # the final bracket: the closest probes either side
        below = [p for p in ends.values() if p.growth < 0]
        above = [p for p in ends.values() if p.growth >= 0]
        return (min(below, key=lambda p: abs(p.value - root)),
                min(above, key=lambda p: abs(p.value - root)))
    a, b = closest()
    if abs(b.value - a.value) > width:  # Brent stopped on the root itself: close the bracket
        toward = math.copysign(0.5 * width, stable.value - unstable.value)
        for value in (root + toward, root - toward):
            if min(abs(value - a.value), abs(value - b.value)) > 0:
                growth(value)
        a, b = closest()
    return _crossing(a, b), 0.5 * abs(b.value - a.value), probes


_DIVERGED_GROWTH = 1.0
"""Growth per wingbeat given to a flight that left its bounds (faster than any measured)."""


@dataclass
class MarginSearch:
    """The margins of one controller at one speed (the design files' key names)."""
    speed: float
    gain_margin: float | None = None
    gain_margin_lower: float | None = None
    delay_margin_s: float | None = None
    resolution: dict = field(default_factory=dict)
    radius: float | None = None
    u0: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    probes: dict = field(default_factory=dict)
    flights: int = 0
    verdict: str = "stable"
    """``stable`` (the margins found, or beyond the search's caps), ``unstable`` (at gain 1,
    no delay: no margins) or ``failed`` (the nominal flight failed)."""

    def to_dict(self):
        def finite(v):
            return None if v is None or not math.isfinite(v) else v
        return dict(speed=self.speed, gain_margin=finite(self.gain_margin),
                    gain_margin_lower=finite(self.gain_margin_lower),
                    delay_margin_s=finite(self.delay_margin_s), resolution=self.resolution,
                    spectral_radius=self.radius, u0=self.u0, notes=self.notes,
                    flights=self.flights, verdict=self.verdict,
                    beyond={k: v for k, v in (("gain_margin", self.gain_margin),
                                              ("gain_margin_lower", self.gain_margin_lower),
                                              ("delay_margin_s", self.delay_margin_s))
                            if v is not None and (v == 0.0 or not math.isfinite(v))},
                    probes={k: [p.to_dict() for p in v] for k, v in self.probes.items()})


def _probe_flight(fly, gain, delay, value):
    """One flight, as a :class:`Probe` of ``value`` (the gain or the delay tried)."""
    result = fly(gain, delay)
    if result.status != "completed":
        return Probe(value, math.inf, None, result.status, result.message)
    mu = multipliers(wingbeat_samples(result))
    radius = float(abs(mu[0])) if len(mu) else 0.0
    growth = math.log(radius) if radius > 0 else -math.inf
    return Probe(value, growth, radius, result.status)


def margins_at(speed, fly, wingbeat_period, resolution=DEFAULT_RESOLUTION,
               which=("gain", "gain_lower", "delay")):
    """The margins at one speed.

    Parameters
    ----------
    speed : float
        m/s.
    fly : callable (gain, delay, u0) -> RunResult
        One margin flight (from the trim orbit at ``speed``, perturbed); the first, the
        nominal loop (gain 1, no delay, u0 None), also gives u0: the controller's commands
        at its end.
    wingbeat_period : float
        s, at this speed (the delay's steps are a quarter of it).
    resolution : float
        Relative width of each margin's final bracket.
    which : tuple of str
        The margins to find: ``gain``, ``gain_lower``, ``delay``.

    Returns
    -------
    MarginSearch
    """
    out = MarginSearch(speed=speed)
    nominal = fly(1.0, 0.0, None)
    out.flights += 1
    if nominal.status == "failed":
        out.notes.append(f"the nominal flight at {speed:g} m/s failed: {nominal.message}")
        out.verdict = "failed"
        return out
    if nominal.status == "completed":
        out.u0 = {c: float(nominal.column(f"controller.{c}")[-1]) for c in COMMANDS}
    cache = {(1.0, 0.0): _probe_flight(lambda g, d: nominal, 1.0, 0.0, 1.0)}

    def probe(gain, delay, of="gain"):
        key = (gain, delay)
        if key not in cache:
            cache[key] = _probe_flight(lambda g, d: fly(g, d, out.u0), gain, delay, 0.0)
            out.flights += 1
        p = cache[key]
        return Probe(gain if of == "gain" else delay, p.growth, p.radius, p.status, p.message)

    base = probe(1.0, 0.0)
    out.radius = base.radius
    if base.growth >= 0:
        out.notes.append(f"the loop is unstable as flown at {speed:g} m/s (" + (
            f"{base.status} at its nominal gain: {base.message}" if base.status != "completed"
            else f"growth {base.growth:+.4g} per wingbeat, largest multiplier "
                 f"{base.radius:.5f}") + "): no margins")
        out.verdict = "unstable"
        return out
    doublings = int(round(math.log2(GAIN_CAP)))
    if "gain" in which:
        v, hw, probes = find_margin(lambda g: probe(g, 0.0), 1.0,
                                    [2.0 ** k for k in range(1, doublings + 1)], resolution)
        out.gain_margin, out.resolution["gain_margin"], out.probes["gain"] = v, hw, probes
        if v == math.inf:
            out.notes.append(f"stable up to a gain of {GAIN_CAP:g}")
    if "gain_lower" in which:
        v, hw, probes = find_margin(lambda g: probe(g, 0.0), 1.0,
                                    [2.0 ** -k for k in range(1, doublings + 1)], resolution)
        out.gain_margin_lower, out.resolution["gain_margin_lower"] = v, hw
        out.probes["gain_lower"] = probes
        if v == 0.0:
            out.notes.append(f"stable down to a gain of 1/{GAIN_CAP:g} (reported as 0)")
    if "delay" in which:
        quarter = 0.25 * wingbeat_period
        steps = [quarter * k for k in range(1, int(DELAY_CAP_BEATS * 4) + 1)]
        v, hw, probes = find_margin(lambda d: probe(1.0, d, of="delay"), 0.0, steps,
                                    resolution, scale=None)
        out.delay_margin_s, out.resolution["delay_margin_s"], out.probes["delay"] = v, hw, probes
        if v == math.inf:
            out.notes.append(f"stable with a delay of {DELAY_CAP_BEATS:g} wingbeats")
    return out


def margin_actuation(gain, delay, u0):
    """The :class:`exchange.Actuation` of a margin flight."""
    return Actuation(gain=gain, delay=delay, offset=u0 or {})
