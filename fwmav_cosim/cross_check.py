"""Reference results in the FMI cross-check layout, and a check of a tool's result against them.

:func:`write_cross_check` writes, for FMI 2.0 and FMI 3.0 (the builds in ``fmus/`` and
``fmus/fmi3/``)::

    DEST/<fmi version>/cs/<platform>/fwmav-cosim/<package version>/<Model>/
        <Model>.fmu  <Model>_in.csv  <Model>_ref.csv  <Model>_ref.opt  ReadMe.md

(platform ``linux64`` for 2.0, ``x86_64-linux`` for 3.0, as the cross-check rules name
them). The experiments:

- **plant** (``FwmavPlant``): open loop from its default start state (the hover trim orbit)
  with the hover trim controls, a step of ``f`` and then a step of the tailwind ``wind_x``;
- **controllers** (``FwmavController``, ``TrimController``, ``FixedGainController``,
  ``FwmavSampledLQR``): their contract inputs as recorded in a closed-loop run of our master
  (``hover_disturbed`` with a reference that ramps up to 0.5 m/s, fixed 1 ms step);
- **reference** (``SpeedReference``): no inputs, its default profile.

Every input is piecewise constant: held over each communication step [t_k, t_k + h) and
written with a row at every communication point, plus a repeated time stamp where a value
changes (the value before, then the value after). A tool that samples the table at its
communication points (fmpy's linear interpolation gives exactly the row there; at a
repeated stamp fmpy takes the value after it) applies exactly the inputs our master applied.

The references come from our own FMU-level code (:func:`simulate_single`: one
:class:`fmu.FmuInstance`, fixed steps ``t_k = start + k * StepSize`` as fmpy computes them,
the inputs set before each step), written with every digit (``repr``), so that a host that
drives the FMU the same way reproduces them exactly. :func:`compare_result` compares a
tool's result CSV with a ``_ref.csv`` (``python -m fwmav_cosim cross-check --compare``).

The orchestrator knows the FMUs only through the interface contract: the models are named
by their FMU files, their inputs and outputs read from the modelDescription.
"""

import csv
import importlib.metadata
import math
import shutil
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .contract import CLOSED_LOOP_CONNECTIONS, CONTRACT, contract_unit
from .errors import OrchestratorError
from .fmu import FmuCallError, FmuInstance, read_description
from .master import run_scenario
from .scenario import FMI3_FOLDER, FmuSpec, load_scenario, with_overrides

__all__ = ["Experiment", "InputTable", "ModelCase", "MODEL_CASES", "CrossCheckError",
           "CompareUsageError", "ColumnError", "Comparison", "write_cross_check",
           "write_model_folder", "simulate_single", "record_controller_inputs",
           "compare_result", "comparison_report", "read_table", "model_folder",
           "package_version", "PLATFORMS", "TOOL_NAME"]

TOOL_NAME = "fwmav-cosim"
PLATFORMS = {2: "linux64", 3: "x86_64-linux"}
"""Platform folder of each FMI version, as the cross-check rules name them."""

PLANT_STEPS = {"f": (0.25, 1.0), "wind_x": (0.5, 0.5)}
"""Plant experiment: input -> (time of the step, s; its size, in the input's unit) over the
FMU's start value (the hover trim for f; no wind)."""

CONTROLLER_SCENARIO = "hover_disturbed"
CONTROLLER_PROFILE = "0:0, 0.3:0, 0.7:0.5, 1:0.5"
"""The closed-loop run whose trajectory the controllers are fed: the plant 0.05 m/s off its
trim orbit, the reference speed ramping from 0 to 0.5 m/s between 0.3 s and 0.7 s."""

STAND_IN_NOTE = ("The plant runs on STAND-IN data (not the paper's values; docs/model.md "
                 "section 4), and the controllers' gains were designed on it: these are "
                 "references for checking a tool, not predictions of a real vehicle.")


class CrossCheckError(OrchestratorError):
    """The cross-check layout could not be written (an FMU missing or failing)."""


class CompareUsageError(OrchestratorError):
    """A comparison that cannot be made: a file missing or unreadable, a column missing."""


@dataclass(frozen=True)
class Experiment:
    """Fixed-step experiment of a cross-check model (the ``_ref.opt`` values).

    ``rel_tol`` is written because the rules ask for it; our FMUs integrate with their own
    fixed steps and ignore the tolerance.
    """

    start_time: float = 0.0
    stop_time: float = 1.0
    step: float = 1e-3
    rel_tol: float = 1e-6

    def communication_points(self):
        """``start + k * step`` for k = 0..n, as fmpy computes its output points."""
        n = int(round((self.stop_time - self.start_time) / self.step))
        return np.array([self.start_time + k * self.step for k in range(n + 1)])


@dataclass
class InputTable:
    """Piecewise-constant inputs: ``held[k]`` is applied over [t_k, t_k+1) (one row a step).

    Parameters
    ----------
    names : list of str
        FMU input names.
    points : numpy.ndarray
        Communication points t_0..t_n, shape (n + 1,).
    held : numpy.ndarray
        Shape (n, len(names)).
    """

    names: list
    points: np.ndarray
    held: np.ndarray

    def rows(self):
        """The ``_in.csv`` rows: a row at each communication point with the value held from
        it, and where a value changes the value before it first, at the same time stamp;
        the last point holds the last value."""
        out = []
        for k, values in enumerate(self.held):
            if k > 0 and not np.array_equal(values, self.held[k - 1]):
                out.append([self.points[k], *self.held[k - 1]])
            out.append([self.points[k], *values])
        out.append([self.points[-1], *self.held[-1]])
        return out


@dataclass(frozen=True)
class ModelCase:
    """One model of the layout: its FMU file name, contract role and experiment."""

    model: str
    role: str
    experiment: Experiment = Experiment()


MODEL_CASES = (
    ModelCase("FwmavPlant", "plant"),
    ModelCase("FwmavController", "controller"),
    ModelCase("TrimController", "controller"),
    ModelCase("FixedGainController", "controller"),
    ModelCase("FwmavSampledLQR", "controller"),
    ModelCase("SpeedReference", "reference", Experiment(stop_time=18.0, step=1e-2)),
)
"""The models written by default (each only if its FMU is found)."""


def package_version():
    """The installed version of this package (the ``<version>`` folder of the layout)."""
    try:
        return importlib.metadata.version("fwmav-cosim")
    except importlib.metadata.PackageNotFoundError:
        return "0.0.0+unknown"


def model_folder(dest, fmi_version, model, version=None):
    """``DEST/<v>.0/cs/<platform>/fwmav-cosim/<version>/<model>`` as a Path."""
    return (Path(dest) / f"{fmi_version}.0" / "cs" / PLATFORMS[fmi_version] / TOOL_NAME
            / (version or package_version()) / model)


def fmu_file(fmu_dir, fmi_version, model):
    """The build of ``model`` for ``fmi_version``: ``DIR/<model>.fmu`` or
    ``DIR/fmi3/<model>.fmu``."""
    folder = Path(fmu_dir) / FMI3_FOLDER if fmi_version == 3 else Path(fmu_dir)
    return folder / f"{model}.fmu"


# ---- the single-FMU driver (our master at the FMU level) -------------------------------------

def _variables(md, causality):
    return [v.name for v in md.modelVariables if v.causality == causality]


def simulate_single(fmu_path, role, experiment, inputs=None):
    """Step one FMU alone at a fixed step with its inputs from a table.

    The calls are those of fmpy's ``simulate_fmu`` (and of our master): instantiate, set up
    the experiment, enter initialisation, set the inputs held from t_0, exit initialisation;
    then at each point t_k set the inputs held from it and ``doStep(t_k, t_k+1 - t_k)``,
    with t_k = start + k * step. FMI 3.0 steps without Event Mode or early return.

    Parameters
    ----------
    fmu_path : str or pathlib.Path
    role : str
        Its contract role (the instance name).
    experiment : Experiment
    inputs : InputTable, optional
        On the points of ``experiment``; None for an FMU without inputs.

    Returns
    -------
    names : list of str
        The FMU's outputs, in modelDescription order.
    points : numpy.ndarray
        t_0..t_n.
    data : numpy.ndarray
        Outputs at each point, shape (n + 1, len(names)).
    """
    md = read_description(fmu_path)
    names = _variables(md, "output")
    points = experiment.communication_points()
    inst = FmuInstance(FmuSpec(role=role, path=Path(fmu_path)), md, events=False)
    rows = []
    try:
        inst.open(experiment.start_time, experiment.stop_time)
        inst.enter_initialization()
        _set_inputs(inst, inputs, 0)
        inst.exit_initialization()
        rows.append([inst.get(n) for n in names])
        for k in range(len(points) - 1):
            _set_inputs(inst, inputs, k)
            inst.do_step(points[k], points[k + 1] - points[k])
            rows.append([inst.get(n) for n in names])
    except FmuCallError as exc:
        failed_at = points[max(len(rows) - 1, 0)]
        raise CrossCheckError(str(inst.step_error(failed_at, exc))) from exc
    finally:
        inst.close()
    return names, points, np.array(rows)


def _set_inputs(inst, inputs, k):
    if inputs is not None:
        for name, value in zip(inputs.names, inputs.held[k]):
            inst.set(name, float(value))


# ---- the inputs of each experiment ------------------------------------------------------------

def plant_inputs(fmu_path, experiment, steps=None):
    """Every input of the plant at its start value, with the :data:`PLANT_STEPS` on top."""
    steps = PLANT_STEPS if steps is None else steps
    md = read_description(fmu_path)
    variables = {v.name: v for v in md.modelVariables}
    names = _variables(md, "input")
    points = experiment.communication_points()
    held = np.tile([float(variables[n].start or 0.0) for n in names], (len(points) - 1, 1))
    for name, (at, size) in steps.items():
        if name in names:
            held[points[:-1] >= at - 1e-9 * experiment.step, names.index(name)] += size
    return InputTable(names, points, held)


def record_controller_inputs(fmu_dir, fmi_version, experiment):
    """The controller's contract inputs as our master gave them in the closed-loop run of
    :data:`CONTROLLER_SCENARIO` (FMUs of ``fmi_version`` from ``fmu_dir``, fixed step,
    Gauss-Seidel): the values of row k are those the controller stepped with from t_k. The
    FMUs are those of ``fmu_dir`` as they are (``fmu_kind = "python"``: not swapped for the
    portable builds beside them), the ones the layout packs."""
    scenario = load_scenario(CONTROLLER_SCENARIO, fmu_dir=[Path(fmu_dir)],
                             set_values=[f"reference.profile={CONTROLLER_PROFILE}"],
                             fmu_kind="python")
    scenario = with_overrides(scenario, stepping="fixed", step=experiment.step,
                              stop_time=experiment.stop_time, fmi_version=fmi_version)
    result = run_scenario(scenario)
    points = experiment.communication_points()
    if result.status != "completed" or not np.array_equal(result.time, points):
        raise CrossCheckError(f"the closed-loop run for the controllers' inputs ended "
                              f"{result.status} at t = {result.end_time:g} s "
                              f"{result.message}".strip())
    sources = {dst: f"{src_role}.{src}" for src_role, src, dst_role, dst
               in CLOSED_LOOP_CONNECTIONS if dst_role == "controller"}
    names = [p.name for p in CONTRACT["controller"] if p.causality == "input"]
    held = np.column_stack([result.column(sources[n]) for n in names])[:-1]
    return InputTable(names, points, held)


# ---- writing the layout -----------------------------------------------------------------------

def write_cross_check(dest, fmu_dir, fmi_versions=(2, 3), models=None, progress=None):
    """Write the cross-check layout of every model found in ``fmu_dir`` into ``dest``.

    Parameters
    ----------
    dest : str or pathlib.Path
        The layout's root (``fmus/cross-check``).
    fmu_dir : str or pathlib.Path
        Where the FMUs are: FMI 2.0 in it, FMI 3.0 in its ``fmi3/``.
    fmi_versions : tuple of int
    models : list of str, optional
        Model names of :data:`MODEL_CASES` (default: all of them whose FMU exists; the
        plant and FwmavController are required).
    progress : callable, optional
        Called with each folder written.

    Returns
    -------
    list of pathlib.Path
        The model folders written.
    """
    cases = _selected_cases(models)
    written = []
    for version in fmi_versions:
        recorded = {}
        for case in cases:
            fmu = fmu_file(fmu_dir, version, case.model)
            if not fmu.is_file():
                if models is None and case.model not in ("FwmavPlant", "FwmavController"):
                    continue
                raise CrossCheckError(f"no FMI {version}.0 build of {case.model} at {fmu} "
                                      "(python build.py builds both versions)")
            inputs = _case_inputs(case, fmu, fmu_dir, version, recorded)
            folder = write_model_folder(dest, version, case, fmu, inputs)
            written.append(folder)
            if progress is not None:
                progress(folder)
    return written


def _selected_cases(models):
    if models is None:
        return list(MODEL_CASES)
    known = {c.model: c for c in MODEL_CASES}
    unknown = [m for m in models if m not in known]
    if unknown:
        raise CrossCheckError(f"unknown model(s) {', '.join(unknown)}; known: "
                              f"{', '.join(known)}")
    return [known[m] for m in models]


def _case_inputs(case, fmu, fmu_dir, version, recorded):
    """The case's input table (the controllers' recorded once per version and experiment)."""
    if case.role == "plant":
        return plant_inputs(fmu, case.experiment)
    if case.role == "controller":
        if case.experiment not in recorded:
            recorded[case.experiment] = record_controller_inputs(fmu_dir, version,
                                                                 case.experiment)
        return recorded[case.experiment]
    return None


def write_model_folder(dest, fmi_version, case, fmu, inputs):
    """One model folder: the FMU, ``_in.csv`` (if it has inputs), ``_ref.csv`` (from
    :func:`simulate_single`), ``_ref.opt`` and ``ReadMe.md``; an earlier one is replaced."""
    folder = model_folder(dest, fmi_version, case.model)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    shutil.copyfile(fmu, folder / f"{case.model}.fmu")
    names, points, data = simulate_single(fmu, case.role, case.experiment, inputs)
    if inputs is not None:
        _write_csv(folder / f"{case.model}_in.csv", ["time", *inputs.names], inputs.rows())
    _write_csv(folder / f"{case.model}_ref.csv", ["time", *names],
               np.column_stack([points, data]))
    _write_opt(folder / f"{case.model}_ref.opt", case.experiment)
    (folder / "ReadMe.md").write_text(readme_text(case, fmi_version, inputs, names))
    return folder


def _write_csv(path, header, rows):
    """A cross-check CSV: plain names, every digit of each value (``repr``)."""
    with open(path, "w") as fh:
        fh.write(",".join(header) + "\n")
        for row in rows:
            fh.write(",".join(repr(float(v)) for v in row) + "\n")


def _write_opt(path, experiment):
    path.write_text(f"StartTime, {experiment.start_time!r}\nStopTime, {experiment.stop_time!r}\n"
                    f"StepSize, {experiment.step!r}\nRelTol, {experiment.rel_tol!r}\n")


def _experiment_text(case, inputs):
    e = case.experiment
    if case.role == "plant":
        steps = "; ".join(f"`{n}` steps by {size:+g} {contract_unit('plant', n)} at "
                          f"t = {at:g} s" for n, (at, size) in PLANT_STEPS.items())
        return (f"Open loop from the FMU's default start state (the hover trim orbit), every "
                f"input at its start value (the hover trim controls, no wind), then: {steps} "
                "(held after). The plant is open-loop unstable (its pitch oscillation grows), "
                "so small differences grow too: its outputs depend on the communication step "
                "at about 1e-5 relative (0.5 ms instead of 1 ms fails the default tolerance "
                "in vz), so step at StepSize.")
    if case.role == "controller":
        return (f"The controller alone, fed its contract inputs ({', '.join(inputs.names)}) as "
                f"our master gave them to FwmavController in a closed-loop run: scenario "
                f"`{CONTROLLER_SCENARIO}` (plant started 0.05 m/s off its trim orbit in u), "
                f"reference profile `{CONTROLLER_PROFILE}` (s:m/s), fixed step {e.step:g} s, "
                f"Gauss-Seidel, from {e.start_time:g} s to {e.stop_time:g} s. It acts once "
                "every half wingbeat, when psi passes a multiple of pi.")
    return "No inputs: the FMU's default parameters (its default profile)."


def _inputs_text(case, inputs):
    m, e = case.model, case.experiment
    if inputs is None:
        return "The FMU has no inputs."
    return (f"`{m}_in.csv` holds the inputs, piecewise constant: each value is held over a "
            f"communication step [t_k, t_k + {e.step:g} s), with a row at every communication "
            "point and a repeated time stamp where a value changes (the value before, then the "
            "value after). Sample it at your communication points, taking the value after a "
            "repeated stamp, as fmpy does (between the rows fmpy interpolates linearly, which "
            "at a row gives that row's value exactly).")


def _fmi3_text(case):
    """What the FMI 3.0 ReadMe says about Event Mode and early return."""
    text = ("FMI 3.0: the reference steps without Event Mode or early return. A host that "
            "uses them (fmpy: `use_event_mode=True, early_return_allowed=True`) records two "
            "rows at each event, before and after Event Mode; the comparison below takes the "
            "first (the values before the event, as our master records them) and interpolates "
            "at the reference's times")
    if case.role == "plant":
        return text + (". The plant then returns early at each half-wingbeat crossing, and "
                       "fmpy interpolates its inputs linearly at those times: at a crossing f "
                       "comes out one rounding step off the table's value, which the plant "
                       "(it compares its inputs exactly) takes for a new input, so it "
                       "integrates on from there: its outputs agree to about 1e-6 relative, "
                       "within the default tolerance. A host that holds the inputs between "
                       "the table's rows (fmusim: 2.8e-14, as measured for issue 23) "
                       "reproduces the reference to rounding.")
    if case.role == "controller":
        return text + (". The controller then acts in Event Mode at each input step, with "
                       "the same result, exactly.")
    return text + "."


def _paragraphs(*texts):
    return "\n\n".join(textwrap.fill(t, width=90, break_on_hyphens=False) for t in texts if t)


def readme_text(case, fmi_version, inputs, outputs):
    """The ``ReadMe.md`` of a model folder: the experiment, the data note, how to compare."""
    e, m = case.experiment, case.model
    run = (f"fmpy simulate {m}.fmu --start-time {e.start_time:g} --stop-time {e.stop_time:g} "
           f"--output-interval {e.step:g}" + (f" --input-file {m}_in.csv" if inputs is not None
                                               else "") + " --output-file my_result.csv")
    setup = _paragraphs(
        _experiment_text(case, inputs),
        f"Fixed communication step {e.step:g} s (`StepSize` in `{m}_ref.opt`) from "
        f"{e.start_time:g} s to {e.stop_time:g} s: the points are t_k = StartTime + k StepSize. "
        "`RelTol` is written because the rules ask for it; the FMU does not use it.",
        _inputs_text(case, inputs),
        f"`{m}_ref.csv` holds every output ({', '.join(outputs)}) at every communication point "
        "with every digit, so a host that drives the FMU this way reproduces it exactly "
        "(fmpy 0.3.32's `simulate_fmu` does, bit for bit).",
        _fmi3_text(case) if fmi_version == 3 else "")
    check = _paragraphs(
        f"Simulate `{m}.fmu` with the settings above and write a CSV: first column time, one "
        "column per output, named as in the modelDescription (quotes and a trailing ` [unit]` "
        "are ignored; `plant.vx` matches `vx`). Then, in the fwmav-cosim project:")
    verdict = _paragraphs(
        "It prints each column's largest absolute error, its relative error (to the column's "
        "largest magnitude) and where it is. Exit 0 if every column is within `--atol` "
        "(default 1e-8) + `--rtol` (default 1e-5) x its largest magnitude, 1 if not (naming "
        "the worst column and the time), 2 if a column is missing or a file unreadable. A "
        "result on other times is interpolated at the reference's. With fmpy, for example:")
    return f"""# {m} (FMI {fmi_version}.0 Co-Simulation, {PLATFORMS[fmi_version]})

Exported by {TOOL_NAME} {package_version()}; the reference results are produced by its own
master (`fwmav_cosim/cross_check.py`: the FMU stepped alone at a fixed step).

## Experiment

{setup}

## Data

{textwrap.fill(STAND_IN_NOTE, width=90)}

## Check your tool

{check}

    python -m fwmav_cosim cross-check --compare my_result.csv --model-dir <this folder>

{verdict}

    {run}
"""

# ---- comparing a result with a reference -------------------------------------------------------

@dataclass(frozen=True)
class ColumnError:
    """How far one column of a result is from the reference."""

    name: str
    max_abs: float
    rel: float
    time: float
    tolerance: float

    @property
    def ok(self):
        """bool: within the tolerance everywhere."""
        return self.max_abs <= self.tolerance

    @property
    def excess(self):
        """float: max error over tolerance (>1 fails)."""
        return self.max_abs / self.tolerance if self.tolerance > 0 else \
            (math.inf if self.max_abs > 0 else 0.0)


@dataclass(frozen=True)
class Comparison:
    """Every compared column, and how the result's times were matched."""

    columns: list
    interpolated: bool
    coverage_problem: str | None = None

    @property
    def ok(self):
        """bool: the result covers the reference's times and every column is within."""
        return self.coverage_problem is None and all(c.ok for c in self.columns)

    def worst(self):
        """The column furthest beyond (or nearest to) its tolerance."""
        return max(self.columns, key=lambda c: c.excess)


def read_table(path):
    """(names, data) of a result or reference CSV: names without quotes or a trailing
    ``[unit]``, the first column is time whatever its name."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            header = next(csv.reader(fh), None)
            numbered = [(n, line) for n, line in enumerate(fh, start=2) if line.strip()]
        rows = [line for _, line in numbered]
        if header is None or not rows:
            what = "empty" if header is None else "a header and no rows"
            raise CompareUsageError(f"{path}: {what}: a CSV with a header and rows is expected")
        data = np.loadtxt(rows, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:    # UnicodeDecodeError is a ValueError
        raise CompareUsageError(f"cannot read {path}: {exc}") from None
    names = [_plain_name(n) for n in header]
    if data.shape[1] != len(names):
        raise CompareUsageError(f"{path}: {len(names)} names in the header but "
                                f"{data.shape[1]} values a row")
    back = np.flatnonzero(np.diff(data[:, 0]) < 0)
    if len(back) or not np.isfinite(data[:, 0]).all():
        where = (f"line {numbered[back[0] + 1][0]} goes back in time ({data[back[0] + 1, 0]:g} "
                 f"s after {data[back[0], 0]:g} s)") if len(back) else "a time is not finite"
        raise CompareUsageError(f"{path}: {where}: its rows must be in time order")
    return names, data


def _plain_name(text):
    name = text.strip().strip('"').strip()
    if name.endswith("]") and " [" in name:
        name = name[:name.rindex(" [")]
    return name


def _find_column(name, names, path):
    """Index of ``name`` in a result's ``names``: exact, else a unique ``<prefix>.name``
    (our master's results.csv names them ``plant.vx``)."""
    if name in names[1:]:
        return names.index(name, 1)
    suffixed = [i for i, n in enumerate(names) if i > 0 and n.endswith("." + name)]
    if len(suffixed) == 1:
        return suffixed[0]
    import difflib
    close = difflib.get_close_matches(name, names[1:], n=3)
    hint = f" (close: {', '.join(close)})" if close else ""
    raise CompareUsageError(f"{path}: no column '{name}' (the reference has it){hint}; its "
                            f"columns: {', '.join(names[1:])}")


def _on_reference_times(t_ref, t, values):
    """``values`` (on times ``t``) at ``t_ref``: as they are if the times are the same, else
    interpolated linearly. At a repeated time stamp (an event: fmpy records the values
    before and after Event Mode) the first row counts, the values before the event, as our
    master records them (the command computed at an event shows at the next point)."""
    if len(t) == len(t_ref) and np.allclose(t, t_ref, rtol=0, atol=1e-9 * max(1.0, abs(t_ref[-1]))):
        return values, False
    first = np.r_[True, np.diff(t) > 0]
    return np.column_stack([np.interp(t_ref, t[first], v[first]) for v in values.T]), True


def compare_result(result_csv, model_dir, rtol=1e-5, atol=1e-8, columns=None):
    """Compare a tool's result CSV with the ``_ref.csv`` of a model folder.

    Parameters
    ----------
    result_csv : str or pathlib.Path
    model_dir : str or pathlib.Path
        A model folder of the layout (``.../<Model>/`` with ``<Model>_ref.csv``).
    rtol, atol : float
        A column passes if its largest error <= atol + rtol * its largest magnitude.
    columns : list of str, optional
        Compare only these (default: every column of the reference).

    Returns
    -------
    Comparison

    Raises
    ------
    CompareUsageError
        A file is missing or unreadable, or a column is missing from the result.
    """
    model_dir = Path(model_dir)
    ref_path = model_dir / f"{model_dir.name}_ref.csv"
    if not ref_path.is_file():
        raise CompareUsageError(f"{model_dir} is not a model folder of the layout: no "
                                f"{ref_path.name} in it")
    ref_names, ref = read_table(ref_path)
    names, result = read_table(result_csv)
    wanted = ref_names[1:] if columns is None else list(columns)
    for name in wanted:
        if name not in ref_names[1:]:
            raise CompareUsageError(f"{ref_path.name} has no column '{name}'; its columns: "
                                    f"{', '.join(ref_names[1:])}")
    picked = result[:, [_find_column(n, names, result_csv) for n in wanted]]
    t_ref, t = ref[:, 0], result[:, 0]
    coverage = _coverage_problem(t_ref, t)
    values, interpolated = _on_reference_times(t_ref, t, picked)
    errors = [_column_error(n, t_ref, ref[:, ref_names.index(n)], values[:, i], rtol, atol)
              for i, n in enumerate(wanted)]
    return Comparison(errors, interpolated, coverage)


def _coverage_problem(t_ref, t):
    span = max(1.0, abs(t_ref[-1]))
    if len(t) == 0 or t[0] > t_ref[0] + 1e-9 * span or t[-1] < t_ref[-1] - 1e-9 * span:
        got = f"{t[0]:g} .. {t[-1]:g} s" if len(t) else "no rows"
        return (f"the result covers {got}, the reference {t_ref[0]:g} .. {t_ref[-1]:g} s "
                "(compared only where both are; held outside)")
    return None


def _column_error(name, t_ref, ref, values, rtol, atol):
    diff = np.abs(values - ref)
    diff[np.isnan(diff)] = np.inf
    i = int(np.argmax(diff))
    scale = float(np.max(np.abs(ref))) if len(ref) else 0.0
    return ColumnError(name=name, max_abs=float(diff[i]),
                       rel=float(diff[i] / scale) if scale > 0 else float(diff[i]),
                       time=float(t_ref[i]), tolerance=atol + rtol * scale)


def comparison_report(comparison, result_csv, model_dir):
    """The lines ``cross-check --compare`` prints (a table, then the verdict)."""
    lines = [f"{'column':<10} {'max abs error':>14} {'rel error':>10} {'at t [s]':>10}  "]
    for c in comparison.columns:
        lines.append(f"{c.name:<10} {c.max_abs:14.3g} {c.rel:10.3g} {c.time:10.6g}  "
                     f"{'ok' if c.ok else 'FAIL'}")
    if comparison.interpolated:
        lines.append("note: the result's times differ from the reference's; its values were "
                     "interpolated linearly at the reference's times")
    if comparison.coverage_problem:
        lines.append(f"FAIL: {comparison.coverage_problem}")
    worst = comparison.worst()
    ref = Path(model_dir).name
    if worst.ok:
        lines.append(f"PASS: {result_csv} matches {ref}_ref.csv: {len(comparison.columns)} "
                     f"column(s) within atol + rtol x max|ref| (largest: '{worst.name}', "
                     f"{worst.max_abs:.3g} at t = {worst.time:.6g} s, tolerance "
                     f"{worst.tolerance:.3g})")
    else:
        bad = [c.name for c in comparison.columns if not c.ok]
        lines.append(f"FAIL: {result_csv} differs from {ref}_ref.csv in {len(bad)} column(s) "
                     f"({', '.join(bad)}); worst: column '{worst.name}' at t = "
                     f"{worst.time:.6g} s, error {worst.max_abs:.3g} (relative {worst.rel:.3g})"
                     f" > tolerance {worst.tolerance:.3g}")
    return lines
