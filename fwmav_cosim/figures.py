"""Drawing a run's figures in a second process, started before the run.

matplotlib takes about 0.3 s to import, longer than drawing both figures. The CLI starts
this module as a process of its own (:class:`FigureProcess`) before it flies the FMUs: the
import then happens on the other core, and when the run is done the process only draws
(``python -m fwmav_cosim.figures`` reads one pickled (RunResult, folder) from stdin). If it
cannot (it died, or the machine has no second process to give), the caller draws in its own
process: the figures are the same either way (:func:`results.plot_controls`,
:func:`results.plot_tracking`).
"""

import dataclasses
import pickle
import subprocess
import sys

__all__ = ["FigureProcess"]


class FigureProcess:
    """A figure-drawing process, importing matplotlib from the moment it is made."""

    def __init__(self):
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "fwmav_cosim.figures"],
                                          stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.PIPE)
        except OSError:
            self._proc = None

    def draw(self, result, folder, timeout=120.0):
        """Draw ``result``'s figures into ``folder``; False if this process could not."""
        if self._proc is None:
            return False
        # what the figures use; the failure (an exception of its own) stays here
        payload = pickle.dumps((dataclasses.replace(result, error=None), str(folder)))
        try:
            self._proc.communicate(payload, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired, ValueError):
            self.close()
            return False
        return self._proc.returncode == 0

    def close(self):
        """Stop the process if it is still waiting (the run ended before any figure)."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()


def _main():
    import matplotlib.figure  # noqa: F401  (what this process is started early for)
    from pathlib import Path
    from .results import plot_controls, plot_tracking
    data = sys.stdin.buffer.read()
    if not data:                         # the caller gave up: nothing to draw
        return 1
    result, folder = pickle.loads(data)
    plot_controls(result, Path(folder) / "controls.png")
    plot_tracking(result, Path(folder) / "tracking.png")
    return 0


if __name__ == "__main__":
    sys.exit(_main())
