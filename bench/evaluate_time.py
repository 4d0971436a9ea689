#!/usr/bin/env python
"""How long ``fwmav-cosim evaluate`` takes (issue 24's targets: the default suite within
2 minutes on a 2-core machine, ``--quick`` within 30 s), printed as a table.

    python bench/evaluate_time.py                 # the shipped controller and the example
    python bench/evaluate_time.py --repeat 3      # medians of 3

Each row is one ``python -m fwmav_cosim evaluate ... --quiet`` in a subprocess, timed from
the command to its exit (cluster start, FMU loading, every flight, the report and figures):

- the paper's controller (portable FMU) beside the sampled-data LQR;
- the example controller (``examples/my_controller``, a Python FMU, packaged first) beside
  both shipped controllers: the case of a user's FMU.

The 1-minute load average is printed with every figure: the machine may be shared.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGETS = {"default": 120.0, "quick": 30.0}


def _timed(argv, out):
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "fwmav_cosim", "evaluate", *argv, "--quiet",
                           "--out", str(out)], capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - start
    if done.returncode not in (0, 1):
        sys.exit(f"evaluate {' '.join(argv)} failed (exit {done.returncode}):\n{done.stderr}")
    return wall


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=1, help="runs of each row (median)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        subprocess.run([sys.executable, "-m", "fwmav_cosim", "package-controller",
                        str(ROOT / "examples" / "my_controller" / "MyController.py"),
                        "--project-file", str(ROOT / "fmus" / "design" / "gain_schedule.json"),
                        "--dest", str(tmp / "build")], check=True, capture_output=True,
                       cwd=ROOT)
        rows = [("paper LQR (portable) + sampled-data LQR", ["fmus/portable/FwmavController.fmu"]),
                ("example (Python FMU) + both shipped",
                 [str(tmp / "build" / "MyController.fmu")])]
        print(f"{'controller under test':42s} {'suite':8s} {'wall [s]':>9s} {'target':>7s} "
              f"{'load':>5s}")
        for label, argv in rows:
            for suite in ("quick", "default"):
                extra = ["--quick"] if suite == "quick" else []
                walls = [_timed(argv + extra, tmp / "out") for _ in range(args.repeat)]
                print(f"{label:42s} {suite:8s} {statistics.median(walls):9.1f} "
                      f"{TARGETS[suite]:7.0f} {os.getloadavg()[0]:5.2f}", flush=True)


if __name__ == "__main__":
    main()
