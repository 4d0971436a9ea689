"""Build everything the simulations need, in two stages (``build.py`` at the top of a
clone and ``fwmav-cosim build`` run this).

  1. design: trim sweep, cycle-averaged linearisation and LQR at each speed, Floquet
     analysis of the trim orbits and of the sampled-data closed loop (skip: --no-floquet),
     the sampled-data LQR on the periodic model (fwmav_fmu/sampled_lqr.py)
     -> DEST/design/gain_schedule.json, sampled_lqr_schedule.json and the design figures (PNG).
  2. fmus:   package the FMUs (plant, controllers, speed reference, gust) into DEST as FMI 2.0
     Co-Simulation FMUs, and into DEST/fmi3 as FMI 3.0 ones; and their portable forms (C, no
     Python on the target, linux64 + win64) into DEST/portable and DEST/portable/fmi3.

    python build.py                      # both stages, into fmus/ of the clone
    fwmav-cosim build --dest my_fmus     # the same from an installed package
    python build.py design --speeds 0:1:0.1 --vehicle my_vehicle.toml
    python build.py fmus                 # FMUs from an existing design
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

__all__ = ["add_arguments", "build", "run_design", "run_sampled_design", "run_fmus", "build_stamp", "FMU_NAMES",
           "margins_text",
           "parse_speeds", "parse_floats"]


def parse_speeds(text: str):
    """'0:1:0.1' (start:stop:step, stop included) or '0,0.5,1'."""
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if step <= 0:
                raise ValueError
            n = int(math.floor((stop - start) / step + 1e-9)) + 1
            return [round(start + i * step, 10) for i in range(n)]
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--speeds {text!r}: expected start:stop:step (step > 0) or a comma list of m/s") from None


def parse_floats(text: str):
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated numbers") from None


def run_design(args) -> Path:
    from .design import design_schedule, plot_design, write_schedule
    from .errors import DataFileError
    from .params import load_model
    try:
        model = load_model(args.vehicle, args.coefficients, n_nodes=args.nodes)
    except DataFileError as exc:
        sys.exit(f"{args.prog} design: {exc}")
    print(f"design: vehicle {model.vehicle.source}\n        coefficients {model.table.source}"
          + ("  [STAND-IN]" if model.table.stand_in else ""))
    design = design_schedule(model, speeds=args.speeds, Q=args.Q, R=args.R,
                             steps_per_beat=args.steps_per_beat, progress=not args.quiet,
                             floquet=not args.no_floquet)
    for failure in design.failures:
        print(f"design: WARNING trim failed at U = {failure.speed:g} m/s "
              f"(residual {failure.residual:.3g}): {failure.reason}; left out of the schedule")
    if not design.points:
        sys.exit(f"{args.prog} design: no speed could be trimmed; nothing written")
    path = write_schedule(design, args.out / "gain_schedule.json")
    figures = plot_design(design, args.out)
    hover = design.points[0].trim
    print(f"design: {len(design.points)} speeds trimmed and designed in {design.seconds:.2f} s"
          + ("" if args.no_floquet else " (Floquet analysis included)") + "; "
          f"first point U = {hover.speed:g}: f = {hover.f:.4f} Hz, "
          f"phi0 = {math.degrees(hover.phi0):.3f} deg, alpha0 = {math.degrees(hover.alpha0):.3f} deg")
    for point in design.points if not args.no_floquet else ():
        sd = point.sampled_data
        unstable = [v for v in point.floquet.exponents if v.real > 0]
        print(f"design: U = {point.trim.speed:4.2f} m/s  Floquet unstable "
              + (", ".join(f"{v.real:.3f}{v.imag:+.3f}i" for v in unstable) or "none")
              + f"; sampled-data r = {sd.spectral_radius:.5f}, gain margin "
              + (f"{sd.gain_margin:.3f}" if sd.gain_margin is not None else "none (unstable)")
              + ", delay margin "
              + (f"{1e3 * sd.delay_margin_s:.2f} ms" if sd.delay_margin_s is not None else "none"))
    env = design.envelope.get("contiguous_from_hover")
    if env:
        print(f"design: trim envelope (probed {design.envelope['probed'][0]:g}.."
              f"{design.envelope['probed'][-1]:g} m/s): trims from {env[0]:g} to {env[1]:g} m/s")
    figures += run_sampled_design(design, args)
    print(f"design: wrote {path}")
    for fig in figures:
        print(f"        {fig}")
    return path


def run_sampled_design(design, args) -> list:
    """The sampled-data LQR on the periodic half-wingbeat maps (fwmav_fmu/sampled_lqr.py) at
    every scheduled speed, with the same Q, R; analysed (as gain_schedule.json's
    ``sampled_data``) unless --no-floquet. Writes sampled_lqr_schedule.json; returns figures."""
    from .sampled_lqr import (SCHEDULE_FILE, design_sampled_schedule,
                                       plot_margin_comparison, write_sampled_schedule)
    content = design_sampled_schedule(design, analysis=not args.no_floquet,
                                      steps_per_beat=args.steps_per_beat)
    path = write_sampled_schedule(content, args.out / SCHEDULE_FILE)
    print(f"design: sampled-data LQR at {len(content['points'])} speeds in "
          f"{content['design_seconds']:.2f} s" + ("" if args.no_floquet else " (analysis included)")
          + f"; wrote {path}")
    for entry in content["points"] if not args.no_floquet else ():
        print(f"design: U = {entry['speed']:4.2f} m/s  sampled-data LQR: "
              + margins_text(entry["sampled_data"]))
    return [] if args.no_floquet else [plot_margin_comparison(design, content, args.out)]


def margins_text(sd):
    """A ``sampled_data`` entry's spectral radius and margins, rounded as the other design
    lines are (gain margins to 3 decimals, the delay margin in ms to 2)."""
    def number(value, spec, scale=1.0, unit=""):
        return "none" if value is None else f"{scale * value:{spec}}{unit}"
    return (f"r = {sd['spectral_radius']:.5f}, gain margin {number(sd.get('gain_margin'), '.3f')} "
            f"(lower {number(sd.get('gain_margin_lower'), '.3f')}), delay margin "
            f"{number(sd.get('delay_margin_s'), '.2f', 1e3, ' ms')}")


def run_fmus(args):
    from .slaves.packaging import build_all_fmus
    schedule = args.out / "gain_schedule.json"
    if not schedule.exists():
        sys.exit(f"{args.prog} fmus: {schedule} not found: run `{args.prog} design` first")
    for version, dest, portable_dest in (
            (2, args.dest, args.dest / PORTABLE_FOLDER),
            (3, args.dest / FMI3_FOLDER, args.dest / PORTABLE_FOLDER / FMI3_FOLDER)):
        written = build_all_fmus(schedule, dest, vehicle=args.vehicle,
                                 coefficients=args.coefficients, quiet=args.quiet,
                                 fmi_version=version)
        for path in written:
            print(f"fmus: wrote {path}")
        if args.no_portable:
            _remove_portable(portable_dest)
        else:
            for path in _portable_fmus(args, written, portable_dest):
                print(f"fmus: wrote {path}")


def _remove_portable(dest):
    """--no-portable: the portable FMUs of an earlier build go (they are of other Python FMUs;
    the orchestrator would not fly them, docs/portable.md, but nobody should wonder)."""
    for name in FMU_NAMES:
        (dest / f"{name}.fmu").unlink(missing_ok=True)


def _portable_fmus(args, python_fmus, dest):
    """The portable FMUs (no Python on the target; linux64 and win64 binaries and their C
    sources) of the Python FMUs just written: DEST/portable, DEST/portable/fmi3."""
    from .slaves.native.portable import (PortableError, available_platforms,
                                                  build_portable_fmus)
    try:
        if not hasattr(args, "portable_platforms"):     # once a build (one warning)
            args.portable_platforms = available_platforms()
        return build_portable_fmus(python_fmus, dest, args.portable_platforms)
    except PortableError as exc:
        sys.exit(f"{args.prog} fmus: {exc}\n(--no-portable builds the Python FMUs only)")


def add_arguments(parser, default_dest):
    """The build options on ``parser`` (``build.py`` and ``fwmav-cosim build``); the FMUs go
    to ``--dest`` (default ``default_dest``), the design to DEST/design unless ``--out``."""
    parser.add_argument("stage", nargs="?", default="all", choices=["all", "design", "fmus"],
                        help="what to build (default: all)")
    parser.add_argument("--dest", type=Path, default=Path(default_dest),
                        help=f"folder of the FMUs (default {default_dest})")
    parser.add_argument("--vehicle", type=Path, default=None,
                        help="vehicle TOML file (default: fwmav_fmu/data/hawkmoth.toml, stand-in)")
    parser.add_argument("--coefficients", type=Path, default=None,
                        help="K(J) CSV table (default: fwmav_fmu/data/coefficients_standin.csv)")
    parser.add_argument("--speeds", type=parse_speeds, default=parse_speeds("0:1:0.1"),
                        help="schedule speeds in m/s, start:stop:step or a comma list (default 0:1:0.1)")
    parser.add_argument("--Q", type=parse_floats, default=None,
                        help="LQR state weights, 7 comma-separated diagonal entries "
                             "(default 1,1,1e-4,0.01,10,10,20)")
    parser.add_argument("--R", type=parse_floats, default=None,
                        help="LQR input weights, 3 entries (default 100,100,100)")
    parser.add_argument("--steps-per-beat", type=int, default=100,
                        help="RK4 steps per wingbeat in the trim search (even, default 100)")
    parser.add_argument("--nodes", type=int, default=16, help="spanwise quadrature nodes (default 16)")
    parser.add_argument("--out", type=Path, default=None,
                        help="design output folder (default DEST/design)")
    parser.add_argument("--no-floquet", action="store_true",
                        help="skip the Floquet analysis of the trim orbits and of the sampled-data "
                             "closed loop (keys 'floquet', 'sampled_data' and their figures)")
    parser.add_argument("--no-portable", action="store_true",
                        help="build the Python FMUs only, not their portable forms (DEST/portable: "
                             "no Python needed where they run; linux64 and win64 binaries, cross-"
                             "compiled with mingw-w64, and the C sources)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--if-needed", action="store_true",
                        help="do nothing if DEST was built from these very sources and options")
    parser.set_defaults(build_parser=parser)


def build(args, prog="build.py"):
    """Run the stages ``args`` asks for (parsed with :func:`add_arguments`)."""
    from .design import DEFAULT_Q, DEFAULT_R
    parser = args.build_parser
    args.prog = prog
    args.Q = args.Q or list(DEFAULT_Q)
    args.R = args.R or list(DEFAULT_R)
    args.out = args.out if args.out is not None else args.dest / "design"
    if len(args.Q) != 7 or len(args.R) != 3:
        parser.error(f"--Q needs 7 entries (got {len(args.Q)}), --R needs 3 (got {len(args.R)})")
    if args.steps_per_beat < 2 or args.steps_per_beat % 2:
        parser.error(f"--steps-per-beat {args.steps_per_beat}: must be an even integer >= 2")
    stamp = build_stamp(args)
    stamp_file = args.dest / ".build_stamp"
    if args.if_needed and stamp_file.exists() and stamp_file.read_text() == stamp \
            and all((folder / f"{n}.fmu").exists() for folder in _fmu_folders(args)
                    for n in FMU_NAMES):
        print(f"{prog}: {args.dest} is up to date with the sources (delete it or drop --if-needed to rebuild)")
        return
    if args.stage in ("all", "design"):
        run_design(args)
    if args.stage in ("all", "fmus"):
        run_fmus(args)
        if args.stage == "all":
            stamp_file.write_text(stamp)


FMI3_FOLDER = "fmi3"
"""The FMI 3.0 FMUs (same names and variables) go to DEST/fmi3; the FMI 2.0 ones to DEST."""

PORTABLE_FOLDER = "portable"
"""The portable FMUs go to DEST/portable (FMI 2.0) and DEST/portable/fmi3 (FMI 3.0): the same
names as the Python FMUs, so that ``--fmu-dir DEST/portable`` swaps every one of them."""

FMU_NAMES = ("FwmavPlant", "FwmavController", "TrimController", "FixedGainController", "SpeedReference",
             "GustWind", "FwmavSampledLQR")


def _fmu_folders(args):
    """The folders a build of ``args`` fills with every one of FMU_NAMES."""
    folders = [args.dest, args.dest / FMI3_FOLDER]
    if not args.no_portable:
        folders += [args.dest / PORTABLE_FOLDER, args.dest / PORTABLE_FOLDER / FMI3_FOLDER]
    return folders


def build_stamp(args) -> str:
    """What the build depends on: package sources and data, the data files named, options."""
    import hashlib
    from .slaves.packaging import package_stamp
    digest = hashlib.sha256(package_stamp().encode())
    for path in (args.vehicle, args.coefficients):
        if path is not None and Path(path).exists():
            digest.update(Path(path).read_bytes())
    from .slaves.native.portable import compilers_missing
    # the compilers at hand too: once mingw-w64 is installed, FMUs built without win64 are stale
    digest.update(repr((args.speeds, args.Q, args.R, args.steps_per_beat, args.nodes,
                        args.no_floquet, args.no_portable, compilers_missing())).encode())
    return digest.hexdigest()
