"""``fwmav-cosim plot RESULTS.csv VARIABLE...``: a quick look at a results file.

The header of ``results.csv`` names each column ``role.variable [unit]`` (``time [s]``
first); each VARIABLE gets a panel against time, its unit on the axis.
"""

import re
from pathlib import Path

import numpy as np

from .contract import closest
from .errors import OrchestratorError

__all__ = ["read_header", "plot_results"]

_COLUMN = re.compile(r"^(?P<name>[^\[]+?)(?: \[(?P<unit>[^\]]*)\])?$")


def read_header(path):
    """The columns of a results file: list of (name, unit or "")."""
    try:
        with open(path) as fh:
            first = fh.readline().strip()
    except OSError as exc:
        raise OrchestratorError(f"{path}: cannot read it ({exc.strerror})") from None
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
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    from matplotlib.figure import Figure
    fig = Figure(figsize=(6.4, 1.2 + 1.8 * len(variables)))
    axes = fig.subplots(len(variables), 1, sharex=True, squeeze=False)[:, 0]
    for ax, var in zip(axes, variables):
        i = names.index(var)
        ax.plot(data[:, 0], data[:, i], lw=1.0)
        unit = columns[i][1]
        ax.set_ylabel(f"{var} [{unit}]" if unit else var, fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(str(path), fontsize=8)
    fig.tight_layout()
    out = Path(out) if out is not None else path.with_name(f"{path.stem}_plot.png")
    fig.savefig(out, dpi=110)
    return out
