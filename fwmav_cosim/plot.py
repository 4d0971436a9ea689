"""``fwmav-cosim plot RESULTS.csv VARIABLE...``: a quick look at a results file.

The header of ``results.csv`` names each column ``role.variable [unit]`` (``time [s]``
first); each VARIABLE gets a panel against time, its unit on the axis.

An event-stepped run (``summary.json`` beside the file says ``stepping = "events"`` and no
``record_step``) has one row a half wingbeat, just past each crossing psi = k pi, so an
instantaneous signal is sampled at two alternating wing phases, and a line through the rows
would draw a band that is not there. Its rows are drawn as points, with the wingbeat mean
(``<variable>_mean``) as a line where there is one; the last row (the stop time, not a
crossing) is marked; the figure says how to record the signals within each wingbeat.
"""

import json
import re
from pathlib import Path

import numpy as np

from .contract import closest
from .errors import OrchestratorError
from .outputs import output_file

__all__ = ["read_header", "plot_results"]

_COLUMN = re.compile(r"^(?P<name>[^\[]+?)(?: \[(?P<unit>[^\]]*)\])?$")


def read_header(path):
    """The columns of a results file: list of (name, unit or "")."""
    try:
        with open(path, encoding="utf-8") as fh:
            first = fh.readline().strip()
    except OSError as exc:
        raise OrchestratorError(f"{path}: cannot read it ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise OrchestratorError(f"{path}: not UTF-8 text (byte {exc.start}): a results.csv "
                                "of 'run' is expected") from None
    columns = []
    for text in first.split(","):
        m = _COLUMN.match(text.strip())
        if m is None:
            raise OrchestratorError(f"{path}: header column {text!r} is not 'name [unit]' "
                                    "(a results.csv of 'run')")
        columns.append((m["name"], m["unit"] or ""))
    if not columns or columns[0][0] != "time":
        raise OrchestratorError(f"{path}: the first column is not 'time [s]' (a results.csv "
                                "of 'run')")
    return columns


EVENT_NOTE = ("event-stepped run: one row a half wingbeat (at psi = k pi, two alternating wing "
              "phases), drawn as points; lines: the wingbeat means. For the signals within "
              "each wingbeat: fwmav-cosim run ... --record-step 1e-3")


def event_rows(path):
    """True if the results file at ``path`` holds an event-stepped run's rows (its
    summary.json says so); False if it does not or there is no summary to say."""
    try:
        summary = json.loads(Path(path).with_name("summary.json").read_text())
    except (OSError, ValueError):
        return False
    return summary.get("stepping") == "events" and not summary.get("record_step")


def _draw(ax, t, y, names, data, var, events):
    if not events or var.endswith("_mean"):
        ax.plot(t, y, lw=1.0)
        return
    ax.plot(t[:-1], y[:-1], ".", ms=2.5, label=f"{var}: the rows")
    ax.plot(t[-1:], y[-1:], "x", color="C3", ms=6, label="last row: the stop time, not a crossing")
    if f"{var}_mean" in names:
        ax.plot(t, data[:, names.index(f"{var}_mean")], "-", color="C1", lw=1.2,
                label=f"{var}_mean (wingbeat mean)")
    ax.legend(fontsize=6, loc="best")


def plot_results(path, variables, out=None):
    """Plot ``variables`` of the results file ``path`` against time into ``out`` (PNG;
    default ``<path stem>_plot.png`` beside it). Returns the PNG's path."""
    path = Path(path)
    columns = read_header(path)
    names = [n for n, _ in columns]
    for var in variables:
        if var not in names:
            matches = closest(var, names[1:])
            hint = f" (did you mean {', '.join(repr(m) for m in matches)}?)" if matches else ""
            raise OrchestratorError(f"{path}: no column {var!r}{hint}; columns: "
                                    f"{', '.join(names[1:])}")
    data = _read_rows(path, len(names))
    out = Path(out) if out is not None else path.with_name(f"{path.stem}_plot.png")
    events = event_rows(path)
    from matplotlib.figure import Figure
    fig = Figure(figsize=(6.4, 1.2 + 1.8 * len(variables) + (0.3 if events else 0)))
    _require_output(out, fig)
    axes = fig.subplots(len(variables), 1, sharex=True, squeeze=False)[:, 0]
    for ax, var in zip(axes, variables):
        i = names.index(var)
        _draw(ax, data[:, 0], data[:, i], names, data, var, events)
        unit = columns[i][1]
        ax.set_ylabel(f"{var} [{unit}]" if unit else var, fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(str(path), fontsize=8)
    if events:
        fig.text(0.5, 0.005, EVENT_NOTE, ha="center", va="bottom", fontsize=6, wrap=True)
        fig.tight_layout(rect=(0, 0.04, 1, 1))
    else:
        fig.tight_layout()
    try:
        fig.savefig(out, dpi=110)
    except OSError as exc:
        raise OrchestratorError(f"--out {out}: cannot write it ({exc.strerror})") from None
    return out


def _read_rows(path, width):
    """The rows of a results file as floats, (n, width); a file with no rows, a row of
    another width or a cell that is not a number is refused, naming its line."""
    import warnings
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")         # "input contained no data": below
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, encoding="utf-8")
        if data.shape[0] and data.shape[1] == width:
            return data
    except ValueError:
        pass
    # what is wrong, by line (only for a file loadtxt refused: it is the fast path)
    with open(path, encoding="utf-8") as fh:
        lines = list(enumerate(fh.read().splitlines(), start=1))[1:]
    rows = [(number, text.split(",")) for number, text in lines if text.strip()]
    if not rows:
        raise OrchestratorError(f"{path}: a header and no rows: nothing to plot (a run that "
                                "failed at its start writes no row)")
    for number, row in rows:
        if len(row) != width:
            raise OrchestratorError(f"{path}: line {number} has {len(row)} fields where the "
                                    f"header has {width}")
        for j, cell in enumerate(row):
            try:
                float(cell)
            except ValueError:
                raise OrchestratorError(f"{path}: line {number}, column {j + 1}: {cell!r} is "
                                        "not a number") from None
    raise OrchestratorError(f"{path}: not a results table numpy reads")


def _require_output(out, fig):
    """``out`` can take the figure: a file (its folder made) in a format matplotlib writes."""
    formats = fig.canvas.get_supported_filetypes()
    suffix = out.suffix.lower().lstrip(".")
    if not out.is_dir() and suffix not in formats:
        raise OrchestratorError(f"--out {out}: format {suffix or '(none)'!r} is not one "
                                "matplotlib writes; give a file name ending in one of "
                                f"{', '.join('.' + f for f in sorted(formats))}, e.g. plot.png")
    output_file(out, "--out", "plot.png")
