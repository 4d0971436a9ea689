"""Typed exceptions of the orchestrator.

Every error the orchestrator raises on purpose derives from :class:`OrchestratorError`, so
the command line can turn it into a one-line message and an exit code instead of a traceback.
"""

__all__ = ["OrchestratorError", "ScenarioError", "ContractError", "FmuStepError", "SspError",
           "RunInterrupted"]


class OrchestratorError(Exception):
    """Base class of every error raised by the orchestrator."""


class ScenarioError(OrchestratorError):
    """A scenario file is malformed or inconsistent with the FMUs it names.

    The message names the file, the field and the allowed values.
    """


class ContractError(OrchestratorError):
    """An FMU does not honour the interface contract of its role (docs/interface.md).

    Parameters
    ----------
    message : str
        Summary with every problem listed, one per line.
    problems : list of str, optional
        The individual problems; None means none were itemised.
    """

    def __init__(self, message, problems=None):
        super().__init__(message)
        self.problems = list(problems or [])


class FmuStepError(OrchestratorError):
    """An FMU returned an FMI error (or raised) during initialisation or stepping.

    Parameters
    ----------
    role : str
        Role of the failing FMU in the scenario (``plant``, ``controller``, ...).
    path : str
        File of the failing FMU.
    time : float
        Simulation time (s) of the communication point where it failed.
    detail : str
        The FMI / fmpy message plus the FMU's own log messages (pythonfmu tracebacks).
    """

    def __init__(self, role, path, time, detail):
        self.role = role
        self.path = str(path)
        self.time = float(time)
        self.detail = detail
        super().__init__(f"FMU '{role}' ({self.path}) failed at t = {self.time:.6g} s: {detail}")


class SspError(OrchestratorError):
    """An SSP archive cannot be written for a scenario."""


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C (``KeyboardInterrupt``), with what it recorded up to there.

    A :class:`KeyboardInterrupt` still, so that whoever does not look for it stops as for
    any Ctrl-C (a campaign run in-process); ``run`` writes :attr:`result` and exits 130.

    Parameters
    ----------
    result : fwmav_cosim.master.RunResult
        Status ``interrupted``: the data up to the last communication point reached, the
        FMUs terminated and freed.
    """

    def __init__(self, result):
        super().__init__(result.message)
        self.result = result

    def __reduce__(self):           # pickled and copied with its result, not its message
        return type(self), (self.result,)
