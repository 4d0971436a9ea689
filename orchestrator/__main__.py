"""``python -m orchestrator``: see :mod:`orchestrator.cli`."""

from .cli import entry

if __name__ == "__main__":
    entry()
