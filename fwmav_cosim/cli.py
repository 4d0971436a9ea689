"""Command line: ``python -m fwmav_cosim`` (or ``fwmav-cosim``)
``{run,montecarlo,sensitivity,check-fmu,package-controller,export-ssp,cross-check,list,info,
metrics,evaluate,plot,build}``.

Exit codes: 0 the run completed (or ended as ``diverged``, a run status, not an error) /
the FMU honours the contract; 1 an FMU failed during the run (results up to the failure are
still written) / the FMU breaks the contract / a file could not be written after the work
(a full disk); 2 a bad scenario, option or FMU file; 130
interrupted (Ctrl-C): a run writes what it flew up to there, a Monte Carlo or sensitivity
campaign keeps what finished on disk (``--resume`` continues), any other command stops.
The code is the command's own also when the reader of its output has gone (``| head``).
``package-controller`` and ``build`` are build tools: they use the project's packaging
(``fwmav_fmu.slaves.packaging``, ``fwmav_fmu.builder``); the master itself knows only the
contract.
"""

import argparse
import sys
from pathlib import Path

from . import metrics as _metrics
from . import results as _results
from .contract import ROLES, check_fmu, contract_problems, unit_fix
from .errors import ContractError, OrchestratorError, RunInterrupted
from .master import prepare, run_scenario
from .outputs import output_file, output_folder
from .campaign.plans import PLANS
from .campaign.sensitivity import METHODS
from .scenario import (ALGORITHMS, FMU_KINDS, STEPPINGS, SCENARIO_DIR, last_build_record,
                       list_scenarios, load_scenario, with_overrides)

__all__ = ["main", "entry", "build_parser"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130

_FMU_DIR_HELP = ("look every FMU up by the file name of its path in DIR first; repeat it for "
                 "more folders (the first that has the file wins), e.g. --fmu-dir my_fmus "
                 "--fmu-dir fmus. Then: the scenario's path, ./fmus, $FWMAV_FMU_DIR, where "
                 "'build' wrote last. To swap one role's FMU whatever its file name: --fmu")


OPTION_NAMES = {"algorithm": "--algorithm", "step": "--step", "stop_time": "--stop-time",
                "stepping": "--stepping", "event_margin": "--event-margin",
                "event_slack": "--event-slack", "record_step": "--record-step",
                "fmi_version": "--fmi-version"}
"""How scenario overrides are named in messages: they are checked by the scenario's own
checker (:func:`fwmav_cosim.scenario.with_overrides`), so ``--stop-time nan`` reads
``--stop-time = nan: must be finite``."""


def _number(text):
    """A number; its range (nan, inf, <= 0, ...) is checked with the scenario's rules."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def _overrides(scenario, **overrides):
    return with_overrides(scenario, names=OPTION_NAMES, **overrides)


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 1")
    return value


def _tolerance(text):
    value = _number(text)
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: must be finite and >= 0")
    return value


def _positive_number(text):
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0")
    return value


def _byte_count(text):
    """A number of bytes: finite, at least 1 (2e9 is read as 2000000000)."""
    value = _number(text)
    if not 1 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number of bytes >= 1, "
                                         "e.g. 2e9")
    return int(value)


def _nonnegative_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 0")
    return value


def _prog():
    """``fwmav-cosim`` when run by that console script, else ``python -m fwmav_cosim``."""
    name = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    return "fwmav-cosim" if name == "fwmav-cosim" else "python -m fwmav_cosim"


def _version():
    """The installed distribution's version (the source tree's pyproject if not installed)."""
    from importlib import metadata
    try:
        return metadata.version("fwmav-cosim")
    except metadata.PackageNotFoundError:
        import tomllib
        pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
        try:
            return tomllib.loads(pyproject.read_text())["project"]["version"] + " (not installed)"
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            return "unknown (not installed)"


def build_parser():
    """The argparse parser of the command line: one small function per subcommand."""
    parser = argparse.ArgumentParser(
        prog=_prog(),
        description="Co-simulation master for the FWMAV FMUs (FMI 2.0 Co-Simulation, fmpy). "
                    "It knows the FMUs only by the interface contract (docs/interface.md).",
        epilog=f"Run '{_prog()} <command> --help' for a command's options. Docs: "
               "docs/orchestrator.md, docs/interface.md (the contract).")
    parser.add_argument("--version", action="version", version=f"fwmav-cosim {_version()}",
                        help="print the installed fwmav-cosim's version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="command")
    for add in (_add_run, _add_montecarlo, _add_sensitivity, _add_check, _add_package,
                _add_export, _add_cross, _add_list, _add_info, _add_metrics, _add_evaluate,
                _add_plot, _add_build):
        add(sub)
    return parser


def _add_fmu_options(parser, overrides=True):
    """--fmu-dir (every subcommand that reads a scenario); --fmu and --set (run, montecarlo,
    sensitivity)."""
    parser.add_argument("--fmu-dir", type=Path, default=None, action="append", metavar="DIR",
                        help=_FMU_DIR_HELP)
    parser.add_argument("--fmu-kind", choices=FMU_KINDS, default="auto",
                        help="which form of the shipped FMUs to fly: 'portable' (C, no Python "
                             "needed; DIR/portable/ beside each FMU found, as 'build' writes "
                             "them), 'python' (the Python FMUs), or 'auto' (default: portable "
                             "where built, else the FMU as found; docs/portable.md)")
    parser.add_argument("--max-unpacked-bytes", type=_byte_count, default=None,
                        metavar="N",
                        help="refuse an FMU whose zip entries would unpack to more than N "
                             "bytes, before extracting it (default 1 GiB = 1073741824; the "
                             "workers of the local cluster inherit it)")
    if not overrides:
        return
    parser.add_argument("--fmu", action="append", default=None, metavar="ROLE=PATH",
                        help="fly this FMU file in ROLE instead of the scenario's, e.g. "
                             "--fmu controller=my_fmus/MyController.fmu (repeatable; "
                             "summary.json lists it)")
    parser.add_argument("--set", dest="set_values", action="append", default=None,
                        metavar="ROLE.VARIABLE=VALUE",
                        help="a start value or parameter, over the scenario's, e.g. "
                             "--set plant.mass=1.7e-3 or --set \"reference.profile=0:0, 5:1\" "
                             "(repeatable; checked like the scenario file: variable, type, "
                             "range)")


def _add_run(sub):
    run = sub.add_parser(
        "run", help="run a scenario and write results.csv, summary.json and plots",
        description="Run a TOML scenario. Results go to OUT/<scenario name>/: results.csv "
                    "(time and recorded variables, units in the header), summary.json "
                    "(status, timing, tracking metrics), controls.png and tracking.png; "
                    "the files of an earlier run there are removed first. "
                    "Exit code 0 if the run completed or diverged (a run status), 1 if an "
                    "FMU failed (results up to the failure are written), 2 for a bad "
                    "scenario or FMU (nothing is written), 130 on Ctrl-C (what was flown "
                    "up to there is written, status 'interrupted').")
    run.add_argument("scenario", help="scenario file, or the name of a shipped scenario "
                                      f"({SCENARIO_DIR}/<name>.toml; see 'list')")
    run.add_argument("--out", default="results", type=Path,
                     help="parent directory of the results (default: %(default)s)")
    _add_fmu_options(run)
    run.add_argument("--algorithm", choices=ALGORITHMS, default=None,
                     help="override the scenario's master algorithm")
    run.add_argument("--step", type=_number, default=None,
                     help="override the communication step, s (> 0 and at most the run's "
                          "length; the maximum step with --stepping events)")
    run.add_argument("--stop-time", type=_number, default=None,
                     help="override the stop time, s (> the start time)")
    run.add_argument("--stepping", choices=STEPPINGS, default=None,
                     help="fixed: every STEP; events: to just past each psi crossing of a "
                          "multiple of pi (capped by STEP)")
    run.add_argument("--event-margin", type=_number, default=None, metavar="SECONDS",
                     help="override how far past each psi crossing an event step goes "
                          "(> 0 and < STEP; scenario default 1e-9)")
    run.add_argument("--event-slack", type=_number, default=None, metavar="FRACTION",
                     help="override the relative lengthening of Gauss-Seidel event steps "
                          "(in [0, 0.1); scenario default 1e-3)")
    run.add_argument("--record-step", type=_number, default=None, metavar="SECONDS",
                     help="with event stepping, also record on a fixed grid of SECONDS (e.g. "
                          "1e-3): tracking.png then shows vx, vz and chi within each wingbeat "
                          "under their wingbeat means, as the paper's Fig. 6; the controller "
                          "still acts at its half-wingbeat events, and the metrics are "
                          "computed on those events only (the same as without)")
    run.add_argument("--fmi-version", type=int, choices=(2, 3), default=None,
                     help="fly the FMI 2.0 or the FMI 3.0 builds of the FMUs (fmus/ and "
                          "fmus/fmi3/; scenario default 2). With 3 and --stepping events the "
                          "plant returns early from fmi3DoStep at each crossing and the "
                          "controller acts there in Event Mode (nothing is predicted)")
    run.add_argument("--no-plots", action="store_true", help="do not write the PNG figures")
    run.add_argument("--quiet", action="store_true",
                     help="no progress bar and no warnings; only the results path")
    run.set_defaults(func=_cmd_run)


def _add_montecarlo(sub):
    mc = sub.add_parser(
        "montecarlo", help="run a Monte Carlo campaign of a scenario on dask.distributed",
        description="Sample the uncertain start values declared in the scenario's "
                    "[montecarlo.parameters] table (docs/montecarlo.md; a scenario without "
                    "that table is refused) up front from "
                    "numpy's Generator(PCG64(seed)), one row per run, and run the samples "
                    "in dask tasks on a local cluster or an existing one (--scheduler; the "
                    "FMU files travel with the work). Finished runs are written to "
                    "OUT/<scenario name>_montecarlo/parts/ as they come: after Ctrl-C or a "
                    "lost client, --resume runs only the missing runs. At the end: "
                    "runs.parquet (units in the schema metadata) and runs.csv (index, "
                    "sampled parameters, status, message, tracking metrics, wall time; "
                    "failed and diverged runs included), summary.json (success rate, "
                    "statistics of the tracking errors), histograms.png and scatter.png. "
                    "Exit code 0 if every run completed or diverged, 1 if some run failed "
                    "(an FMU error) or was lost, 2 for a bad scenario, [montecarlo] table, "
                    "option, output folder or cluster, 130 if interrupted.",
        epilog="Examples: python -m fwmav_cosim montecarlo montecarlo_hover --runs 64 "
               "--workers 2 --seed 7;  python -m fwmav_cosim montecarlo my.toml --runs 5000 "
               "--scheduler tcp://10.0.0.1:8786 --out /data/mc (and the same with --resume "
               "after an interruption)")
    mc.add_argument("scenario", help="scenario file or shipped scenario name, with a "
                                     "[montecarlo] table")
    mc.add_argument("--runs", type=_positive_int, default=None,
                    help="number of runs (default: [montecarlo] runs; on --resume the "
                         "stored campaign's)")
    mc.add_argument("--seed", type=_nonnegative_int, default=None,
                    help="seed of the sampling plan (default: [montecarlo] seed, else 0; "
                         "on --resume the stored campaign's)")
    mc.add_argument("--plan", choices=PLANS, default=None,
                    help="sampling plan: random (PCG64, the default), lhs (Latin hypercube) "
                         "or sobol (scrambled Sobol' sequence), scipy.stats.qmc (default: "
                         "[montecarlo] plan; on --resume the stored campaign's)")
    _add_campaign_options(mc, "montecarlo")
    mc.set_defaults(func=_cmd_montecarlo)


def _add_campaign_options(parser, kind):
    """The options Monte Carlo and sensitivity share: cluster, resume, output, overrides."""
    _add_cluster_options(parser)
    parser.add_argument("--resume", action="store_true",
                        help=f"continue the campaign in OUT/<name>_{kind}: run only the runs "
                             "not on disk yet (same scenario, FMUs, runs, seed and stop time)")
    parser.add_argument("--batch-size", type=_positive_int, default=None, metavar="N",
                        help="runs per dask task (default: up to 8, fewer for small campaigns)")
    parser.add_argument("--out", default="results", type=Path,
                        help="parent directory of the results (default: %(default)s)")
    _add_fmu_options(parser)
    parser.add_argument("--stop-time", type=_number, default=None,
                        help="override the stop time of every run, s")
    parser.add_argument("--fmi-version", type=int, choices=(2, 3), default=None,
                        help="fly the FMI 2.0 or the FMI 3.0 builds of the FMUs (fmus/ and "
                             "fmus/fmi3/; scenario default 2), as run --fmi-version")
    parser.add_argument("--no-plots", action="store_true", help="do not write the PNG figures")
    parser.add_argument("--quiet", action="store_true", help="no progress bar; only the path")


def _add_sensitivity(sub):
    sens = sub.add_parser(
        "sensitivity", help="global sensitivity analysis of a scenario (Sobol', Morris) on "
                            "dask.distributed",
        description="Which uncertain parameter drives each metric: run the SALib design of "
                    "the scenario's [sensitivity] table (parameters as in [montecarlo]: "
                    "docs/sensitivity.md) on a local cluster or an existing one, as "
                    "Monte Carlo does (the runs written as they finish to "
                    "OUT/<scenario name>_sensitivity/parts/; after Ctrl-C --resume runs "
                    "only the missing runs), then estimate for every metric (tracking, "
                    "disturbance, the table's outputs) either the variance-based Sobol' "
                    "indices, first order S1 and total ST with bootstrap confidence intervals "
                    "(method sobol: N (d + 2) runs for d parameters), or the Morris "
                    "elementary effects mu* and sigma (method morris, cheap screening of many "
                    "parameters: r (d + 1) runs). Writes runs.parquet, runs.csv, "
                    "summary.json, sensitivity.json (indices, intervals, sample size, method, "
                    "seed, units) and a figure per metric. Exit codes as montecarlo's: 0, 1 "
                    "(a run failed or was lost: the indices need every run), 2 (a bad "
                    "scenario, [sensitivity] table, option, folder or cluster), 130 "
                    "(interrupted).",
        epilog="Examples: python -m fwmav_cosim sensitivity sensitivity_hover_gust;  "
               "python -m fwmav_cosim sensitivity sensitivity_hover_gust --method morris "
               "--samples 20;  python -m fwmav_cosim sensitivity my.toml --scheduler "
               "tcp://10.0.0.1:8786 --out /data/gsa (and the same with --resume)")
    sens.add_argument("scenario", help="scenario file or shipped scenario name, with a "
                                       "[sensitivity] table")
    sens.add_argument("--method", choices=METHODS, default=None,
                      help="sobol (first-order and total indices) or morris (mu*, sigma) "
                           "(default: [sensitivity] method, else sobol)")
    sens.add_argument("--samples", type=_positive_int, default=None, metavar="N",
                      help="Sobol': base samples N, a power of 2 (N (d + 2) runs); Morris: "
                           "trajectories (r (d + 1) runs) (default: [sensitivity] samples, "
                           "else 256 / 20; on --resume the stored campaign's)")
    sens.add_argument("--seed", type=_nonnegative_int, default=None,
                      help="seed of the design and of the bootstrap (default: [sensitivity] "
                           "seed, else 0; on --resume the stored campaign's)")
    _add_campaign_options(sens, "sensitivity")
    sens.set_defaults(func=_cmd_sensitivity)


def _add_cluster_options(mc):
    where = mc.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive_int, default=2,
                       help="worker processes of the local dask cluster, one thread each "
                            "(default: %(default)s)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="use an existing dask cluster: tcp://HOST:PORT, or tls://HOST:PORT "
                            "for a TLS-secured one (see --tls-*); its workers need this "
                            "package installed, not the FMU files (docs/montecarlo.md)")
    mc.add_argument("--scheduler-timeout", type=_positive_number, default=None,
                    metavar="SECONDS",
                    help="with --scheduler: give up reaching it after SECONDS (default: "
                         "dask's distributed.comm.timeouts.connect, 30 s)")
    for option, what in (("--tls-ca-file", "the certificate authority (else dask's "
                                            "distributed.comm.tls configuration applies)"),
                         ("--tls-cert", "this client's certificate"),
                         ("--tls-key", "this client's private key")):
        mc.add_argument(option, default=None, metavar="PEM",
                        help=f"with a tls:// scheduler: {what}")


def _add_check(sub):
    chk = sub.add_parser(
        "check-fmu", help="check an FMU against a role's interface contract",
        description="Read an FMU's modelDescription.xml and list every departure from the "
                    "contract of a role (docs/interface.md): a missing variable (with close "
                    "matches among the FMU's names), wrong causality or type, a missing or "
                    "different unit are errors for the required variables, warnings for the "
                    "optional ones. Exit code 0 if it honours the contract, 1 if not, 2 if "
                    "the file is no readable FMU.")
    chk.add_argument("fmu", type=Path, help="the .fmu file")
    chk.add_argument("--role", required=True, choices=ROLES, help="the role it should play")
    chk.set_defaults(func=_cmd_check)


def _add_package(sub):
    pkg = sub.add_parser(
        "package-controller", help="package a pythonfmu (or pythonfmu3) script as an FMU with "
                                   "the contract's units, and check it",
        description="Build an FMI 2.0 Co-Simulation FMU from a pythonfmu slave script (as "
                    "'pythonfmu build' does), or an FMI 3.0 one from a pythonfmu3 Fmi3Slave "
                    "script (Event Mode if it defines update_discrete_states, where it acts at "
                    "the plant's crossing events), then complete its modelDescription.xml the way "
                    "the project's own FMUs are completed: the contract's units on every "
                    "contract variable (pythonfmu's Real() takes none), unit definitions, "
                    "ModelStructure, a default experiment. Then check it against the role's "
                    "contract; the FMU is written to --dest only if it honours it. Files the "
                    "script opens at run time go in with --project-file and are opened from "
                    "the FMU's resources folder (self.resources; docs/interface.md, 'Your "
                    "own controller'). Template: examples/my_controller/. Exit "
                    "code 0 if it honours the contract, 1 if not, 2 if it cannot be built.",
        epilog="Example: fwmav-cosim package-controller examples/my_controller/MyController.py "
               "--project-file fmus/design/gain_schedule.json --dest examples/my_controller/build")
    pkg.add_argument("script", type=Path, help="the pythonfmu slave script (.py); its file "
                                                "name must differ from every other FMU's script")
    pkg.add_argument("--dest", type=Path, default=Path("."),
                     help="folder the .fmu is written to (default: the current folder)")
    pkg.add_argument("--project-file", type=Path, action="append", default=[], metavar="FILE",
                     help="a file or folder the script needs at run time, put in the FMU's "
                          "resources folder (repeat for more); the slave opens it as "
                          "Path(self.resources) / NAME")
    pkg.add_argument("--role", choices=ROLES, default="controller",
                     help="the role the FMU plays (default: %(default)s)")
    pkg.set_defaults(func=_cmd_package)


def _add_export(sub):
    ssp = sub.add_parser(
        "export-ssp", help="write a scenario as an SSP 1.0 archive (e.g. for libcosim)",
        description="Write SystemStructure.ssd and resources/<role>.fmu into an SSP archive: "
                    "components, connectors with their units, connections, every parameter "
                    "value (the FMUs' own, with the scenario's start values over them) as a "
                    "parameter set, and the default experiment with the step as an OSP "
                    "fixed-step annotation. The master algorithm, event stepping, outputs "
                    "and bounds have no SSP equivalent and are not carried (docs/ssp.md).")
    ssp.add_argument("scenario", help="scenario file or shipped scenario name")
    ssp.add_argument("out", type=Path, help="the .ssp file to write")
    _add_fmu_options(ssp)
    ssp.add_argument("--step", type=_number, default=None,
                     help="the fixed communication step written to the SSP, s (default: the "
                          "scenario's step; 1e-3 if the scenario uses event stepping, whose "
                          "step is only a cap)")
    ssp.add_argument("--fmi-version", type=int, choices=(2, 3), default=None,
                     help="put the FMI 2.0 or the FMI 3.0 builds of the FMUs into the SSP "
                          "(fmus/ and fmus/fmi3/; scenario default 2)")
    ssp.set_defaults(func=_cmd_export)


def _add_cross(sub):
    from .cross_check import PLATFORMS, TOOL_NAME, package_version
    plant = f"fmus/cross-check/2.0/cs/{PLATFORMS[2]}/{TOOL_NAME}/{package_version()}/FwmavPlant"
    xc = sub.add_parser(
        "cross-check", help="write reference results in the FMI cross-check layout, or "
                            "compare a tool's result with one",
        description="Without --compare: write DEST/<fmi version>/cs/<platform>/fwmav-cosim/"
                    "<version>/<Model>/ (platform linux64 for FMI 2.0, x86_64-linux for 3.0) "
                    "for the plant, the controllers and the reference found in --fmu-dir "
                    "(FMI 2.0) and its fmi3/ (FMI 3.0): <Model>.fmu, <Model>_in.csv (the "
                    "inputs, piecewise constant: a step in f and in wind_x for the plant, a "
                    "closed-loop trajectory recorded by our master for the controllers), "
                    "<Model>_ref.csv (the outputs, from our master stepping the FMU alone at "
                    "the fixed StepSize), <Model>_ref.opt and a ReadMe.md. With --compare: "
                    "compare a result CSV (first column time, then columns named as the "
                    "FMU's outputs; quotes and a trailing ' [unit]' are ignored, and "
                    "'plant.vx' matches 'vx') with the folder's _ref.csv, column by column. "
                    "Exit code 0 if the layout was written / every column is within "
                    "tolerance, 1 if some column is not (the worst is named, with its time), "
                    "2 for a missing column or file, or an FMU that is missing or fails.",
        epilog=f"Examples: python -m fwmav_cosim cross-check;  fmpy simulate "
               f"{plant}/FwmavPlant.fmu --stop-time 1 --output-interval 0.001 --input-file "
               f"{plant}/FwmavPlant_in.csv --output-file out.csv;  python -m fwmav_cosim "
               f"cross-check --compare out.csv --model-dir {plant}")
    xc.add_argument("--dest", type=Path, default=Path("fmus/cross-check"),
                    help="root of the layout to write (default: %(default)s); each model "
                         "folder written replaces an earlier one")
    xc.add_argument("--fmu-dir", type=Path, default=Path("fmus"), metavar="DIR",
                    help="the FMUs: FMI 2.0 in DIR, FMI 3.0 in DIR/fmi3, as 'build' writes "
                         "them (default: %(default)s)")
    xc.add_argument("--fmi-version", type=int, choices=(2, 3), action="append", default=None,
                    help="write only this FMI version (repeatable; default: 2 and 3)")
    xc.add_argument("--model", action="append", default=None, metavar="NAME",
                    help="write only this model, e.g. FwmavPlant (repeatable; default: every "
                         "model whose FMU is found)")
    xc.add_argument("--compare", type=Path, default=None, metavar="RESULT.csv",
                    help="compare this result with --model-dir's reference instead of writing")
    xc.add_argument("--model-dir", type=Path, default=None, metavar="DIR",
                    help="with --compare: a model folder of the layout (.../<Model>/)")
    xc.add_argument("--rtol", type=_tolerance, default=1e-5,
                    help="with --compare: a column passes if its largest error is at most "
                         "ATOL + RTOL x its largest |reference| (default: %(default)g)")
    xc.add_argument("--atol", type=_tolerance, default=1e-8,
                    help="with --compare: see --rtol (default: %(default)g)")
    xc.add_argument("--column", action="append", default=None, metavar="NAME",
                    help="with --compare: compare only this column (repeatable; default: "
                         "every column of the reference)")
    xc.set_defaults(func=_cmd_cross_check)


def _add_list(sub):
    lst = sub.add_parser("list", help="list the shipped scenarios",
                         description=f"List the scenarios in {SCENARIO_DIR}.")
    lst.set_defaults(func=_cmd_list)


def _add_info(sub):
    info = sub.add_parser(
        "info", help="what an FMU holds: version, platforms, flags, needs, every variable",
        description="Print what an FMU holds (any FMU, FMI 2.0 or 3.0): its FMI version and "
                    "interfaces with their capability flags, the platforms it has binaries "
                    "for (and C sources), what it needs where it runs (a Python FMU: the "
                    "packages of its resources/requirements.txt; a portable one: nothing "
                    "but the C runtime), and every variable with causality, variability, "
                    "type, unit, start, min, max and description.")
    info.add_argument("fmu", type=Path, help="an .fmu file")
    info.add_argument("--json", action="store_true", help="the same as JSON on stdout")
    info.set_defaults(func=_cmd_info)


def _add_metrics(sub):
    met = sub.add_parser(
        "metrics", help="score a result CSV of any host (fmpy, libcosim, ecos, OMSimulator, "
                        "fmusim, ours) with a scenario's metrics",
        description="The scenario's tracking metrics (and its gust figures, for a scenario "
                    "with a disturbance) from a result CSV written by any co-simulation "
                    "host, computed as 'run' computes them for its own results. Column "
                    "names of every host are read (plant.vx_mean, plant::vx_mean[REAL], "
                    "model.root.plant.vx_mean, bare names of a one-FMU or one-component "
                    "file), units in headers are checked against the FMUs' (deg is "
                    "converted to rad), of the rows at a repeated time (before and after an "
                    "event) the last is kept, and a vx_ref that is not recorded is computed "
                    "from the scenario's reference profile. What was done is printed. See "
                    "docs/orchestrator.md, 'Scoring another host's result'.",
        epilog="Examples: metrics results/speed_profile/results.csv --scenario speed_profile; "
               "metrics speed_profile.csv --scenario speed_profile (ecos); metrics "
               "out/plant_*.csv out/reference_*.csv --scenario speed_profile (libcosim's "
               "file observer); metrics reference=ref.csv plant=res.csv --scenario "
               "speed_profile (files whose columns name no role).")
    met.add_argument("results", nargs="+", metavar="[ROLE=]RESULT.csv",
                     help="one or more result files, joined on their times; ROLE= names the "
                          "role of a file whose columns carry none")
    met.add_argument("--scenario", required=True, metavar="NAME|FILE.toml",
                     help="the scenario that was flown (a shipped name or a file): its roles, "
                          "FMUs, start time and disturbance")
    met.add_argument("--out", type=Path, default=None, metavar="FILE.json",
                     help="also write the figures as JSON (the keys of summary.json's "
                          "'metrics' and 'disturbance')")
    _add_fmu_options(met, overrides=False)
    met.set_defaults(func=_cmd_metrics)


def _add_evaluate(sub):
    ev = sub.add_parser(
        "evaluate", help="score a controller FMU beside the shipped ones: tracking, gusts, "
                         "a Monte Carlo, stability margins measured by flight",
        description="Fly a controller FMU (FMI 2.0 or 3.0, any that honours the controller "
                    "contract) in the suite: speed_profile (event stepping and a fixed 1 ms "
                    "step), the four gust scenarios and the hover Monte Carlo (the same "
                    "samples for every controller); then measure its stability margins at "
                    "0, 0.5 and 1 m/s by flight, the FMU a black box: the gain margins "
                    "(the plant receives u0 + g (u - u0)) and the delay margin (every "
                    "command reaches the plant d later), each by bisection on the growth "
                    "rate of a small perturbation. By default it is set beside the shipped "
                    "controllers (the paper's LQR and the sampled-data LQR). Writes "
                    "OUT/<name>_evaluation/: evaluation.json, report.md (one table, "
                    "the controllers side by side) and figures. Exit 0: every test "
                    "completed; 1: the controller diverged, failed or broke the contract "
                    "somewhere (the report says where and why); 2: bad options or files.",
        epilog="Example: evaluate examples/my_controller/build/MyController.fmu --quick. "
               "docs/evaluate.md explains the method and its checks.")
    ev.add_argument("controller", type=Path, help="the controller FMU to evaluate")
    ev.add_argument("--against", type=Path, action="append", default=None, metavar="FMU",
                    help="a controller FMU to set beside it (repeatable; default: the "
                         "shipped FwmavController and FwmavSampledLQR of the same FMI "
                         "version)")
    ev.add_argument("--alone", action="store_true",
                    help="evaluate this FMU alone, beside no other controller")
    ev.add_argument("--out", type=Path, default=Path("results"), metavar="DIR",
                    help="parent folder of <name>_evaluation/ (default: %(default)s)")
    ev.add_argument("--quick", action="store_true",
                    help="a shorter suite (speed_profile, one gust, 16 Monte Carlo runs, "
                         "margins at hover to 1 %%): about 30 s")
    ev.add_argument("--resolution", type=_positive_number, default=None, metavar="REL",
                    help="relative resolution of each margin (default 0.002; --quick 0.01)")
    ev.add_argument("--quiet", action="store_true", help="no progress bar, only the result")
    _add_fmu_options(ev, overrides=False)
    _add_cluster_options(ev)
    ev.set_defaults(func=_cmd_evaluate)


def _add_plot(sub):
    plot = sub.add_parser(
        "plot", help="plot variables of a results.csv against time",
        description="A quick look at a results file (results.csv of 'run'): one panel per "
                    "VARIABLE against time, labelled with the unit of the file's header.")
    plot.add_argument("results", type=Path, help="a results.csv")
    plot.add_argument("variables", nargs="+", metavar="VARIABLE",
                      help="column names as in the header without the unit, e.g. plant.vx")
    plot.add_argument("--out", type=Path, default=None,
                      help="the PNG to write (default: RESULTS_plot.png beside the file)")
    plot.set_defaults(func=_cmd_plot)


def _add_build(sub):
    # a build tool, like package-controller: the project's design and FMU packaging
    from fwmav_fmu.builder import add_arguments
    build = sub.add_parser(
        "build", help="design the controller and build the FMUs (what build.py does)",
        description="Stage 1 (design): trim, linearisation, LQR, Floquet analysis -> "
                    "DEST/design/gain_schedule.json and figures; stage 2 (fmus): the FMUs "
                    "into DEST. The shipped scenarios then find them (docs/orchestrator.md, "
                    "'Where the FMUs are found').")
    add_arguments(build, default_dest=Path("fmus"))
    build.set_defaults(func=_cmd_build)


def _load(args):
    """The scenario of ``args`` with its --fmu-dir, --fmu and --set (when the command has them)."""
    return load_scenario(args.scenario, fmu_dir=args.fmu_dir, fmu=getattr(args, "fmu", None),
                         set_values=getattr(args, "set_values", None),
                         fmu_kind=getattr(args, "fmu_kind", "auto"))


def _cmd_run(args):
    scenario = _load(args)
    scenario = _overrides(scenario, algorithm=args.algorithm, step=args.step,
                          stop_time=args.stop_time, stepping=args.stepping,
                          event_margin=args.event_margin, event_slack=args.event_slack,
                          record_step=args.record_step, fmi_version=args.fmi_version)
    prepared = prepare(scenario)
    output_folder(args.out, "--out")
    output_folder(args.out / scenario.name, "--out")    # where write_results writes
    if not args.quiet:
        for w in prepared[2]:
            print(f"warning: {w}", file=sys.stderr)
    from .figures import FigureProcess
    figures = None if args.no_plots else FigureProcess()   # imports matplotlib meanwhile
    try:
        try:
            result = run_scenario(scenario, progress=False if args.quiet else None,
                                  prepared=prepared)
        except RunInterrupted as stop:      # Ctrl-C: what was flown is written all the same
            result = stop.result
        target = _results.write_results(result, args.out, plots=not args.no_plots,
                                        figures=figures)
    finally:
        if figures is not None:
            figures.close()
    if result.status == "interrupted":
        print(f"{scenario.name}: {result.message} after {result.n_steps} steps; what was "
              "flown up to there is written", file=sys.stderr)
        print(f"results written to {target}")
        return EXIT_INTERRUPTED
    if not args.quiet:
        print(f"{scenario.name}: {result.status} at t = {result.end_time:.6g} s, "
              f"{result.n_steps} steps, {result.wall_time:.3g} s wall; "
              f"{_results.fmu_kinds_line(result)}")
        _print_metrics(result)
    if result.status != "completed":
        print(f"{result.status}: {result.message}", file=sys.stderr)
    print(f"results written to {target}")
    return EXIT_FAILED if result.status == "failed" else EXIT_OK


def _print_metrics(result):
    """The run's tracking (and gust) figures, two lines; returns them as a dict."""
    scenario = result.scenario
    m = _metrics.tracking_metrics(result)
    out = dict(metrics=m)
    if m.get("warning"):
        print(f"warning: {m['warning']}", file=sys.stderr)
    if m.get("max_abs_vx_error") is not None:
        print(f"  max |vx - vx_ref| = {m['max_abs_vx_error']:.3g} m/s, max |vz| = "
              f"{m['max_abs_vz']:.3g} m/s, max |chi - chi_ref| = "
              f"{m['max_abs_chi_error_deg']:.3g} deg (wingbeat means, t >= "
              f"{m['from_time']:g} s)")
    if _metrics.has_disturbance(scenario):
        d = _metrics.disturbance_metrics(result)
        if d["gust_start"] is not None:
            fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
            print(f"  gust from t = {d['gust_start']:.4g} s: peak vx - vx_ref = "
                  f"{fmt(d['peak_vx_error'], '.3g')} m/s, peak vz = "
                  f"{fmt(d['peak_vz'], '.3g')} m/s, peak chi - chi_ref = "
                  f"{fmt(d['peak_chi_error_deg'], '.3g')} deg; recovery (|vx - vx_ref| "
                  f"<= {d['vx_tolerance']:g} m/s) after start "
                  f"{fmt(d['recovery_time_after_start'], '.3g')} s, after end "
                  f"{fmt(d['recovery_time_after_end'], '.3g')} s")
        out["disturbance"] = d
    return out


def _cmd_metrics(args):
    import json
    from .host_results import read_host_results
    scenario = load_scenario(args.scenario, fmu_dir=args.fmu_dir,
                             fmu_kind=getattr(args, "fmu_kind", "auto"))
    if args.out is not None:
        output_file(args.out, "--out", "metrics.json")
    result, notes = read_host_results(args.results, scenario)
    for note in notes:
        print(f"note: {note}")
    roles = list(dict.fromkeys(c.split(".")[0] for c in result.columns))
    print(f"{scenario.name}: {len(result.time)} rows, t = {result.time[0]:.6g} to "
          f"{result.end_time:.6g} s, {len(result.columns)} columns of {', '.join(roles)}")
    figures = _print_metrics(result)
    if figures["metrics"].get("max_abs_vx_error") is None and not figures["metrics"]["warning"]:
        print(f"no tracking metrics: {figures['metrics']['source']}", file=sys.stderr)
    if args.out is not None:
        doc = dict(scenario=scenario.name, files=[str(f) for f in args.results],
                   rows=int(len(result.time)), columns=result.columns, notes=notes, **figures)
        try:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(_results.json_safe(doc), indent=2) + "\n")
        except OSError as exc:
            raise OrchestratorError(f"--out {args.out}: cannot write it ({exc.strerror})") \
                from None
        print(f"metrics written to {args.out}")
    return EXIT_OK


def _resume_command(args):
    import shlex
    words = ["python", "-m", "fwmav_cosim", args.command, str(args.scenario),
             "--out", str(args.out)]
    for option, values in (("--fmu-dir", args.fmu_dir), ("--fmu", args.fmu),
                           ("--set", args.set_values)):
        for value in values or ():
            words += [option, str(value)]
    for option, value in (("--stop-time", args.stop_time),
                          ("--fmi-version", args.fmi_version),
                          ("--batch-size", args.batch_size),
                          ("--scheduler-timeout", args.scheduler_timeout),
                          ("--scheduler", args.scheduler), ("--tls-ca-file", args.tls_ca_file),
                          ("--tls-cert", args.tls_cert), ("--tls-key", args.tls_key)):
        if value is not None:
            words += [option, str(value)]
    if args.fmu_kind != "auto":
        words += ["--fmu-kind", args.fmu_kind]
    if args.scheduler is None:
        words += ["--workers", str(args.workers)]
    words += [flag for flag, on in (("--no-plots", args.no_plots), ("--quiet", args.quiet))
              if on]
    return shlex.join(words + ["--resume"])


def _campaign_scenario(args, table, hint):
    """The scenario of a campaign command, with --stop-time and --fmi-version, refused
    without its table; its contract warnings printed."""
    scenario = _overrides(_load(args), stop_time=args.stop_time,
                          fmi_version=args.fmi_version)
    if getattr(scenario, table) is None:
        raise OrchestratorError(
            f"{scenario.label}: no [{table}] table, so every run would fly the same "
            f"flight; declare the uncertain parameters in [{table}.parameters] ({hint})")
    prepared = prepare(scenario)
    output_folder(args.out, "--out")
    if not args.quiet:
        for w in prepared[2]:
            print(f"warning: {w}", file=sys.stderr)
    return scenario, prepared


def _campaign_options(args, prepared):
    """The keyword arguments of ``run_montecarlo`` / ``run_sensitivity`` from the options."""
    return dict(workers=args.workers, scheduler=args.scheduler,
                progress=False if args.quiet else None, prepared=prepared, out_dir=args.out,
                resume=args.resume, resume_command=_resume_command(args),
                batch_size=args.batch_size, connect_timeout=args.scheduler_timeout,
                tls=dict(tls_ca_file=args.tls_ca_file, tls_cert=args.tls_cert,
                         tls_key=args.tls_key))


def _interruptible(run, resume):
    """``run()`` with SIGTERM stopping it like Ctrl-C; None if it was interrupted (the
    message with the command that resumes is printed)."""
    import signal
    import threading

    from .campaign.execute import CampaignInterrupted, request_stop

    def terminate(signum, frame):       # a polite kill stops the campaign as Ctrl-C does
        request_stop()

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, terminate) if main_thread else None
    try:
        return run()
    except CampaignInterrupted as exc:
        print(f"{exc}; resume with:\n  {resume}", file=sys.stderr)
        return None
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def _campaign_exit(mc, args, target):
    """Warnings on single-sample metrics and lost runs; the results path; the exit code."""
    for words, what in (("single wingbeat-mean sample", "come from a single wingbeat-mean "
                                                        "sample"),
                        ("no wingbeat-mean sample", "are missing: no wingbeat-mean sample")):
        short = [r["index"] for r in mc.rows if words in (r.get("message") or "")]
        if short and not args.quiet:
            print(f"warning: the tracking metrics of {len(short)} run(s) {what} (they count "
                  f"from {_metrics.METRICS_FROM_TIME:g} s after the start): a longer "
                  "--stop-time gives meaningful figures", file=sys.stderr)
    lost = [r for r in mc.rows if r["status"] == "lost"]
    if lost:
        print(f"{len(lost)} run(s) lost with their workers (not written as done); run them "
              f"again with:\n  {_resume_command(args)}", file=sys.stderr)
    print(f"results written to {target}")
    bad = [r for r in mc.rows if r["status"] in ("failed", "error", "lost")]
    return EXIT_FAILED if bad else EXIT_OK


def _campaign_line(mc, s):
    ran = sum(x["runs"] for x in mc.sessions[-1:])
    done_before = f", {mc.resumed} found done on disk" if mc.resumed else ""
    return (f"{mc.scenario.name}: {s['runs']} runs ({ran} of them run now on {mc.workers} "
            f"worker(s) in {mc.wall_time:.3g} s{done_before}), seed {mc.seed}; success rate "
            f"{s['success_rate']:.3g} ({s['status_counts']})")


def _cmd_montecarlo(args):
    from .campaign.montecarlo import run_montecarlo, write_montecarlo
    from .campaign.summary import summarize
    from .master import stand_in_notes
    scenario, prepared = _campaign_scenario(
        args, "montecarlo", "docs/montecarlo.md; e.g. the shipped montecarlo_hover")
    mc = _interruptible(lambda: run_montecarlo(scenario, runs=args.runs, seed=args.seed,
                                               plan=args.plan,
                                               **_campaign_options(args, prepared)),
                        _resume_command(args))
    if mc is None:
        return EXIT_INTERRUPTED
    target = write_montecarlo(mc, args.out, plots=not args.no_plots,
                              notes=stand_in_notes(scenario, prepared[0]))
    s = summarize(mc)
    if not args.quiet:
        print(_campaign_line(mc, s) + f", plan {s['plan']}")
        for key in ("rms_vx_error", "max_abs_vx_error", "max_abs_vz", "max_abs_chi_error_deg"):
            st = s["statistics"].get(key, {"n": 0})
            if st["n"]:
                print(f"  {key}: mean {st['mean']:.3g}, std {st['std']:.3g}, p5 {st['p5']:.3g}, "
                      f"p50 {st['p50']:.3g}, p95 {st['p95']:.3g}")
    return _campaign_exit(mc, args, target)


def _figure(value, spec=".3g"):
    """A sensitivity figure, ``-`` where the analysis gives none."""
    return "-" if value is None else format(value, spec)


def _print_indices(analysis):
    """Per metric, the parameters ranked by ST (Sobol') or mu* (Morris)."""
    key = "ST" if analysis["method"] == "sobol" else "mu_star"
    absent = [m for m, e in analysis["metrics"].items() if e["note"].startswith("no run has")]
    if absent:
        print(f"  no run gave {', '.join(absent)}: runs too short for them (the tracking "
              f"metrics count from {_metrics.METRICS_FROM_TIME:g} s after the start), or for "
              "a recovery time no run recovered before its end")
    for metric, entry in analysis["metrics"].items():
        ix = entry["indices"]
        if metric in absent:
            continue
        if ix is None:
            print(f"  {metric}: no indices ({entry['note']})")
            continue
        ranked = sorted(ix, key=lambda n: -(ix[n][key] or 0.0))
        if analysis["method"] == "sobol":
            cells = [f"{n} S1 {_figure(ix[n]['S1'], '.2f')} ST {_figure(ix[n]['ST'], '.2f')}"
                     for n in ranked[:3]]
        else:
            cells = [f"{n} mu* {_figure(ix[n]['mu_star'])} sigma {_figure(ix[n]['sigma'])}"
                     for n in ranked[:3]]
        unit = f" [{entry['unit']}]" if entry["unit"] else ""
        print(f"  {metric}{unit}: " + "; ".join(cells))


def _cmd_sensitivity(args):
    from .campaign.sensitivity_campaign import run_sensitivity, write_sensitivity
    from .campaign.summary import summarize
    from .master import stand_in_notes
    scenario, prepared = _campaign_scenario(
        args, "sensitivity", "docs/sensitivity.md; e.g. the shipped sensitivity_hover_gust")
    done = _interruptible(lambda: run_sensitivity(
        scenario, method=args.method, samples=args.samples, seed=args.seed,
        **_campaign_options(args, prepared)), _resume_command(args))
    if done is None:
        return EXIT_INTERRUPTED
    plan, mc = done
    target, analysis = write_sensitivity(plan, mc, args.out, plots=not args.no_plots,
                                         notes=stand_in_notes(scenario, prepared[0]))
    if not args.quiet:
        print(_campaign_line(mc, summarize(mc)) + f"; {plan.method}, "
              f"{'N' if plan.method == 'sobol' else 'r'} = {plan.samples}")
        _print_indices(analysis)
    return _campaign_exit(mc, args, target)


def _cmd_check(args):
    from .description import read_description
    try:
        if Path(args.fmu).is_dir():
            raise OrchestratorError("a folder, not an FMU file (give the .fmu archive)")
        md = read_description(args.fmu)
    except Exception as exc:
        print(f"error: cannot read {args.fmu}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    problems = contract_problems(md, args.role)
    for p in problems:
        print(f"  {p}")
    if any(p.kind == "no_unit" for p in problems):
        print(f"  fix for the missing units: {unit_fix(args.role)}")
    try:
        check_fmu(args.fmu, args.role, md)
    except ContractError:
        print(f"{args.fmu.name}: does NOT honour the '{args.role}' contract")
        return EXIT_FAILED
    print(f"{args.fmu.name}: honours the '{args.role}' contract"
          + (f" ({len(problems)} warning(s))" if problems else ""))
    return EXIT_OK


def _cmd_package(args):
    # a build tool, not part of the master: it uses the project's FMU packaging. The FMU is
    # built and checked in a scratch folder and reaches --dest only if it honours the role
    import shutil
    import tempfile

    from fwmav_fmu.slaves.packaging import PackagingError, package_script
    output_folder(args.dest, "--dest")
    with tempfile.TemporaryDirectory(prefix="fwmav-package-") as scratch:
        try:
            built = package_script(args.script, scratch, role=args.role,
                                   project_files=args.project_file)
        except PackagingError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        args.fmu = built
        code = _cmd_check(args)
        if code != EXIT_OK:
            print(f"nothing written to {args.dest}", file=sys.stderr)
            return code
        args.dest.mkdir(parents=True, exist_ok=True)
        fmu = args.dest / built.name
        shutil.move(str(built), fmu)
    print(f"FMU written to {fmu}")
    return code


def _cmd_export(args):
    from .ssp import export_ssp
    scenario = _load(args)
    step = args.step
    if step is None and scenario.stepping == "events":
        step = 1e-3
        print(f"note: {scenario.label} uses event stepping, which SSP cannot express; "
              "writing a fixed step of 1e-3 s (change it with --step)", file=sys.stderr)
    if step is not None:
        names = {"step": "--step"} if args.step is not None else None   # not the 1e-3 default
        scenario = with_overrides(scenario, step=step, stepping="fixed", names=names)
    if args.fmi_version is not None:
        scenario = _overrides(scenario, fmi_version=args.fmi_version)
    prepare(scenario)
    output_file(args.out, "OUT", f"{scenario.name}.ssp")
    path = export_ssp(scenario, args.out)
    print(f"SSP written to {path} (fixed step {scenario.step:g} s)")
    return EXIT_OK


def _cmd_cross_check(args):
    from . import cross_check
    if args.compare is None:
        if args.model_dir is not None:
            raise OrchestratorError("--model-dir goes with --compare RESULT.csv")
        versions = tuple(sorted(set(args.fmi_version))) if args.fmi_version else (2, 3)
        output_folder(args.dest, "--dest")
        folders = cross_check.write_cross_check(
            args.dest, args.fmu_dir, fmi_versions=versions, models=args.model,
            progress=lambda folder: print(f"wrote {folder}"))
        print(f"{len(folders)} model folder(s) written under {args.dest}")
        return EXIT_OK
    if args.model_dir is None:
        raise OrchestratorError("--compare needs --model-dir DIR, the model folder of the "
                                "layout whose _ref.csv to compare with")
    comparison = cross_check.compare_result(args.compare, args.model_dir, rtol=args.rtol,
                                            atol=args.atol, columns=args.column)
    for line in cross_check.comparison_report(comparison, args.compare, args.model_dir):
        print(line)
    return EXIT_OK if comparison.ok else EXIT_FAILED


def _cmd_list(args):
    import tomllib
    names = list_scenarios()
    width = max(map(len, names), default=0)
    for name in names:
        try:
            with open(SCENARIO_DIR / f"{name}.toml", "rb") as fh:
                desc = tomllib.load(fh).get("description", "")
        except Exception as exc:
            desc = f"(unreadable: {exc})"
        print(f"{name:{width}s}  {desc}")
    return EXIT_OK


def _cmd_info(args):
    import json
    from .info import describe_fmu, format_info
    info = describe_fmu(args.fmu)          # OrchestratorError: exit 2 with the message
    print(json.dumps(info, indent=1) if args.json else format_info(info))
    return EXIT_OK


def _cmd_evaluate(args):
    from .evaluate import _problems, evaluate
    if args.alone and args.against:
        raise OrchestratorError("evaluate: --alone and --against exclude each other")
    output_folder(args.out, "--out")
    try:
        evaluation, target, code = evaluate(
            args.controller, against=[] if args.alone else args.against, out_dir=args.out,
            quick=args.quick, workers=args.workers, scheduler=args.scheduler,
            fmu_dir=args.fmu_dir, fmu_kind=args.fmu_kind, resolution=args.resolution,
            progress=False if args.quiet else None, connect_timeout=args.scheduler_timeout,
            tls=dict(tls_ca_file=args.tls_ca_file, tls_cert=args.tls_cert,
                     tls_key=args.tls_key))
    except KeyboardInterrupt:
        print("evaluate: interrupted; nothing written (run it again)", file=sys.stderr)
        return EXIT_INTERRUPTED
    from .evaluate_report import report_table
    if not args.quiet:
        print("\n".join(report_table(evaluation)))
    for label in evaluation["controllers"]:
        for problem in _problems(evaluation, label):
            print(f"{label}: {problem}", file=sys.stderr)
    print(f"evaluation written to {target} ({evaluation['wall_time_s']:.1f} s)")
    return code


def _cmd_plot(args):
    from .plot import plot_results
    out = plot_results(args.results, args.variables, args.out)
    print(f"plot written to {out}")
    return EXIT_OK


def _cmd_build(args):
    from fwmav_fmu.builder import build
    build(args, prog=f"{_prog()} build")
    if args.stage in ("all", "fmus"):
        record = last_build_record()
        try:
            record.parent.mkdir(parents=True, exist_ok=True)
            record.write_text(f"{args.dest.resolve()}\n")
        except OSError as exc:
            print(f"warning: could not note the FMU folder in {record}: {exc}", file=sys.stderr)
    return EXIT_OK


def main(argv=None):
    """Run the command line.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; None means ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit code.
    """
    args = build_parser().parse_args(argv)
    if getattr(args, "max_unpacked_bytes", None) is not None:
        import os
        from .fmu import MAX_UNPACKED_ENV
        os.environ[MAX_UNPACKED_ENV] = str(args.max_unpacked_bytes)
    try:
        return args.func(args)
    except OrchestratorError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:      # a file or folder that failed the work (where it writes is
        where = f"{exc.filename}: " if exc.filename else ""     # checked before: outputs.py)
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILED


def entry():
    """The ``fwmav-cosim`` / ``python -m fwmav_cosim`` entry point: :func:`main`, then exit.

    Once the command is done, ``gc.freeze()`` moves every object out of the cyclic
    collector's reach: the interpreter's own teardown then does not traverse numba's and
    matplotlib's object graphs once more (0.2 s of each command). Nothing is skipped
    otherwise: the FMUs were freed by the run, and exit handlers and module teardown run.
    """
    import gc
    if sys.stdout is not None:          # None: started with stdout closed, print drops it
        sys.stdout = _Stdout(sys.stdout)
    try:
        code = main()
    except KeyboardInterrupt:   # a run and the campaigns say more themselves (above)
        print("interrupted", file=sys.stderr)
        code = EXIT_INTERRUPTED
    if sys.stdout is not None:
        sys.stdout.flush()
    if getattr(sys.stdout, "failure", None) is not None:
        print(f"error: cannot write to the standard output: {sys.stdout.failure}",
              file=sys.stderr)
        code = max(code, EXIT_FAILED)
    gc.freeze()
    # a KeyboardInterrupt that went through an exec() of a string (scipy's imports do one)
    # leaves CPython's "unhandled interrupt" flag set, caught or not, and at exit under -m the
    # interpreter then kills itself with SIGINT instead of exiting with our code: the next
    # exec() that completes clears the flag
    exec("")
    sys.exit(code)


class _Stdout:
    """The standard output of a command, which does not end the command when it cannot be
    written: a reader that has gone (``| head``: the rest is dropped, the exit code stays
    the command's) or another error (a full disk: the rest is dropped, and :func:`entry`
    says so at the end and exits 1 or worse)."""

    def __init__(self, stream):
        self._stream = stream
        self.failure = None             # the OSError, other than a closed pipe, if any

    def _failed(self, exc):
        import os
        if not isinstance(exc, BrokenPipeError) and self.failure is None:
            self.failure = exc
        try:            # what is still buffered, and any later write, goes nowhere
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self._stream.fileno())
            os.close(null)
        except (OSError, ValueError):
            pass

    def write(self, text):
        try:
            return self._stream.write(text)
        except OSError as exc:
            self._failed(exc)
            return len(text)

    def flush(self):
        try:
            self._stream.flush()
        except OSError as exc:
            self._failed(exc)

    def __getattr__(self, name):
        return getattr(self._stream, name)
