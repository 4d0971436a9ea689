"""Reading an FMU's model description, FMI 2.0 or 3.0, for the whole orchestrator: an FMI
3.0 one gets its variables' types named as in FMI 2.0 (Float64 -> Real, Int32 -> Integer),
so that the contract, the scenario checks, the exchange and the SSP export know one set of
names; the FMI calls of an FMI 3.0 instance (``fmu.py``) use the FMI 3.0 names again."""

__all__ = ["fmi_major", "read_description"]

_FMI3_TYPES = {"Float64": "Real", "Int32": "Integer"}
"""FMI 3.0 type -> the FMI 2.0 name the orchestrator uses: the types of the same width (a
Float32 or an Int64 keeps its own name, and the orchestrator reads and writes it with its own
FMI 3.0 call, ``fmu.FmuInstance.get`` / ``set``)."""


def fmi_major(model_description):
    """2 or 3: the FMI version of an fmpy model description."""
    return int(str(model_description.fmiVersion).split(".")[0])


_CACHE = {}
"""(real path, size, mtime) -> model description: a run reads each FMU's description once
per process while the file is unchanged (prepare() at every run read and parsed the three
XML files again: about 9 ms of a 0.15 s speed_profile run)."""


def read_description(path):
    """fmpy's model description of the FMU at ``path``; an FMI 3.0 one with its variables'
    types named as in FMI 2.0 (Float64 -> Real, Int32 -> Integer; the FMI calls of an FMI
    3.0 instance use the FMI 3.0 names again).

    Read once per process while the file is unchanged (its path, size and modification
    time): the object returned is shared by every caller, read-only."""
    from fmpy import read_model_description

    def read():
        md = read_model_description(str(path))
        if fmi_major(md) == 3:
            for var in md.modelVariables:
                var.type = _FMI3_TYPES.get(var.type, var.type)
        return md
    return by_file(_CACHE, path, read)


def by_file(cache, path, make, limit=256):
    """``make()``, kept in ``cache`` while the file ``path`` is unchanged (its real path,
    size and modification time); ``os.stat``'s error if there is no such file, and
    ``make``'s own (not kept)."""
    import os
    stat = os.stat(path)
    key = (os.path.realpath(path), stat.st_size, stat.st_mtime_ns)
    value = cache.get(key)
    if value is None:
        value = make()
        if len(cache) >= limit:
            cache.clear()
        cache[key] = value
    return value
