#!/usr/bin/env python
"""Where a communication step through the Python FMUs spends its time, layer by layer
(bench.py section ``fmilayers``): for each FMU of ``montecarlo_hover`` (kept instances, as a
Monte Carlo worker has them), the cost of one step seen from each layer, outermost first,

- ``master``: the master's ``FmuInstance.do_step`` (ctypes, the C layer, everything below);
- ``bridge``: the bridge's ``Instance.step``, the Python the C layer calls (values set since
  the last call, the step, all Reals read and packed);
- ``slave``: the slave's ``do_step`` (the warnings collector, event flags, the time);
- ``advance``: the adapter's ``advance`` (ports to the physics and back, the physics);

and the master's own work per step: ``Exchange.transfer`` of each FMU (one fmi2GetReal, and
one fmi2SetReal per connected FMU), the recorded row, the bounds check. Prints one table (us,
best of ``--repeat`` blocks of ``--steps`` steps); the differences between rows are what
each layer adds. The ``advance`` row is the adapter and the physics of so short a step (the
controller acts only at a crossing), not what a step of the flight costs.

    python bench/fmi_layers.py --repeat 5
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

STEP = 1e-4
"""s: a step much shorter than a half wingbeat, so that the plant integrates a few RK4 steps
and its layers are not lost in the physics' own scatter (a layer's cost does not depend on
the step's length; at 0.02 s the plant's 130 us vary by more than its layers cost)"""


def _best(fn, steps, repeat):
    """Best of ``repeat`` blocks: seconds per call of ``fn(k)`` for k in range(steps)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for k in range(steps):
            fn(k)
        best = min(best, (time.perf_counter() - t0) / steps)
    return best


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--steps", type=int, default=400,
                        help="steps of 0.1 ms a block (the plant flies them open loop)")
    args = parser.parse_args(argv)
    import fwmav_cosim.master as master
    from fwmav_cosim.campaign import parse_montecarlo, run_one, sample
    from fwmav_cosim.exchange import Exchange
    from fwmav_cosim.scenario import load_scenario
    from fwmav_cosim.stepping import StepPolicy

    mc = load_scenario("montecarlo_hover", fmu_dir=ROOT / "fmus", fmu_kind="python")
    prepared = master.prepare(mc)
    plan = parse_montecarlo(mc, prepared[0])
    kept = {}
    run_one(0, mc, plan.names, sample(plan, 1, 1)[0], prepared=prepared, instances=kept)
    endless = dataclasses.replace(mc, stop_time=1e9)
    order = [kept[r] for r in master.gauss_seidel_order(kept)]
    # the bridge objects of the C layer (this process's interpreter runs them)
    bridges = {b.name: b for b in gc.get_objects()
               if type(b).__name__ == "Instance" and hasattr(b, "_make_slave")}

    def fresh_exchange():
        exchange = Exchange(kept, endless.connections, prepared[1],
                            also_read=StepPolicy(endless).also_read)
        master._initialise(endless, order, exchange)
        return exchange

    rows = {}
    for inst in order:
        role, bridge = inst.role, bridges[inst.role]
        costs = {}
        for layer in ("master", "bridge", "slave", "advance"):
            best = float("inf")
            for _ in range(args.repeat):
                fresh_exchange()            # reset and initialised: the flight starts again
                slave = bridge.slave
                # the master's block first: the layers below it do not move the C layer's
                # clock, so each block starts from a fresh initialisation
                call = {"master": lambda k: inst.do_step(k * STEP, STEP),
                        "bridge": lambda k: bridge.step(k * STEP, STEP, None, None),
                        "slave": lambda k: slave.do_step(k * STEP, STEP),
                        "advance": lambda k: slave.advance(k * STEP, STEP)}[layer]
                best = min(best, _best(call, args.steps, 1))
            costs[layer] = best * 1e6
        rows[role] = costs
    exchange = fresh_exchange()
    bounds = master._BoundsCheck(endless.bounds, prepared[1])
    transfers = {role: _best(lambda k, r=role: exchange.transfer(r), 2000, args.repeat) * 1e6
                 for role in kept}
    row_cost = _best(lambda k: exchange.row(), 2000, args.repeat) * 1e6
    sample_row = exchange.row()
    bounds_cost = _best(lambda k: bounds(0.0, sample_row), 2000, args.repeat) * 1e6
    for inst in kept.values():
        inst.close()

    print(f"fmi_layers: one step of {STEP:g} s, us (best of {args.repeat} blocks of "
          f"{args.steps} steps), montecarlo_hover's Python FMUs, kept instances")
    print(f"  {'FMU':<11} {'master':>8} {'bridge':>8} {'slave':>8} {'advance':>8}   "
          f"{'C+ctypes':>8} {'bridge':>7} {'slave':>7}   {'transfer':>8}")
    total = {"layers": 0.0, "transfer": 0.0}
    for role, c in rows.items():
        print(f"  {role:<11} {c['master']:8.2f} {c['bridge']:8.2f} {c['slave']:8.2f} "
              f"{c['advance']:8.2f}   {c['master'] - c['bridge']:8.2f} "
              f"{c['bridge'] - c['slave']:7.2f} {c['slave'] - c['advance']:7.2f}   "
              f"{transfers[role]:8.2f}")
        total["layers"] += c["master"] - c["advance"]
        total["transfer"] += transfers[role]
    print(f"  per communication step: the layers above the adapters {total['layers']:.1f} us, "
          f"the transfers {total['transfer']:.1f} us, the row {row_cost:.2f} us, the bounds "
          f"check {bounds_cost:.2f} us")


if __name__ == "__main__":
    main()
