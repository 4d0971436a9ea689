#!/usr/bin/env python
"""Build everything the simulations need, in two stages (the code: fwmav_fmu/builder.py,
also run by ``fwmav-cosim build``).

  1. design: trim sweep, cycle-averaged linearisation and LQR at each speed, Floquet
     analysis of the trim orbits and of the sampled-data closed loop (skip: --no-floquet),
     the sampled-data LQR on the periodic model (fwmav_fmu/sampled_lqr.py)
     -> fmus/design/gain_schedule.json, sampled_lqr_schedule.json and the design figures (PNG).
  2. fmus:   package the FMUs (plant, controllers, speed reference, gust) into fmus/ (FMI 2.0)
     and fmus/fmi3/ (FMI 3.0).

    python build.py                      # both stages
    python build.py design --speeds 0:1:0.1 --vehicle my_vehicle.toml
    python build.py fmus                 # FMUs from an existing design
"""
from __future__ import annotations

import argparse
from pathlib import Path

from fwmav_fmu.builder import FMU_NAMES, add_arguments, build, build_stamp  # noqa: F401

ROOT = Path(__file__).resolve().parent
FMU_DIR = ROOT / "fmus"
DESIGN_DIR = FMU_DIR / "design"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser, default_dest=FMU_DIR)
    build(parser.parse_args(argv))


if __name__ == "__main__":
    main()
