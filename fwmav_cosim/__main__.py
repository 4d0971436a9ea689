"""``python -m fwmav_cosim``: see :mod:`fwmav_cosim.cli`."""

from .cli import entry

if __name__ == "__main__":
    entry()
