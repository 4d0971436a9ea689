"""Describe this Python for the FMUs' export layer: ``key=value`` lines.

Run at build time to write each FMU's ``resources/fwmav_python.cfg`` (the Python the FMU
was built with), and by the export layer itself, as ``<python> -I fwmav_python_runtime.py``,
when ``$FWMAV_PYTHON`` names another Python. Keys:

- ``executable``: the interpreter; the embedded Python takes it as its program name, so it
  finds the same prefix and, for a venv, the same site-packages as that executable;
- ``libpython``: the shared library the export layer loads into a host that has no Python
  (empty if this Python was built without one: such an FMU runs only in Python hosts);
- ``stdlib``: its standard library (checked before starting it: an interpreter that cannot
  find its standard library ends the process inside ``Py_InitializeEx``);
- ``version``: major.minor (for people reading the file).
"""
import os
import sys
import sysconfig


def libpython():
    """Path of this Python's shared libpython, or '' if it has none."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return ""
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and os.path.exists(os.path.join(libdir, name)):
            return os.path.join(libdir, name)
    return ""


def describe():
    return (f"executable={sys.executable}\n"
            f"libpython={libpython()}\n"
            f"stdlib={sysconfig.get_path('stdlib')}\n"
            f"version={sys.version_info.major}.{sys.version_info.minor}\n")


if __name__ == "__main__":
    sys.stdout.write(describe())
