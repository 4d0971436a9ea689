"""The tests' one way to hold an FMU instance: the master's own :class:`fwmav_cosim.fmu.FmuInstance`.

:func:`open_fmu` gives an instance that is instantiated (logging on), set up, has its start
values and is in initialization mode, exactly as the master prepares its FMUs; every FMI
call goes through ``inst.call(...)`` (fmpy's binding, status checked, a failure raises
:class:`FmuCallError`) or the instance's ``do_step`` / ``get`` / ``set``. The helpers below
only read what the instance already keeps (its log, its variables).
"""
from functools import lru_cache
from itertools import count
from pathlib import Path

from fmpy import read_model_description

from fwmav_cosim.fmu import FmuCallError, FmuInstance, status_label
from fwmav_cosim.scenario import FmuSpec

__all__ = ["open_fmu", "FmuCallError", "messages", "errors", "warnings", "real_outputs"]

_SERIAL = count(1)
WARNING, ERROR = 1, 3          # fmi2Warning, fmi2Error


@lru_cache(maxsize=None)
def _model_description(path, mtime_ns):
    return read_model_description(path)


def open_fmu(path, name=None, start=None, unique=True):
    """An instance of the FMU at ``path``, in initialization mode.

    Parameters
    ----------
    path : str or pathlib.Path
    name : str, optional
        Instance name (default: the file's stem). The master's log router files messages by
        instance name, so by default a serial number is appended: instances alive at the
        same time keep their own logs.
    start : dict, optional
        Start values by variable name (any type), set before initialization mode.
    unique : bool, optional
        False uses ``name`` as it is (a master reuses its role names run after run).

    Returns
    -------
    fwmav_cosim.fmu.FmuInstance
    """
    path = Path(path)
    md = _model_description(str(path), path.stat().st_mtime_ns)
    name = name or path.stem
    if unique:
        name = f"{name}{next(_SERIAL)}"
    inst = FmuInstance(FmuSpec(name, path, dict(start or {})), md)
    inst.open(0.0, None)
    inst.call("enterInitializationMode")
    return inst


def messages(inst, status=None):
    """The texts of the instance's log messages, oldest first: all, or those whose
    fmi2Status is ``status`` (the master's ``[LABEL] `` prefix removed)."""
    return [text[len(status_label(s)) + 3:] for s, text in inst.log
            if status is None or s == status]


def errors(inst):
    """Log messages of status fmi2Error or worse."""
    return [text[len(status_label(s)) + 3:] for s, text in inst.log if s >= ERROR]


def warnings(inst):
    """Log messages of status fmi2Warning."""
    return messages(inst, WARNING)


def real_outputs(inst):
    """Every Real output by name, read with one ``fmi2GetReal``."""
    names = [v.name for v in inst.md.modelVariables
             if v.causality == "output" and v.type == "Real"]
    values = inst.call("getReal", [inst.vars[n].valueReference for n in names])
    return dict(zip(names, values))
