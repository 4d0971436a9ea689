"""``python -m orchestrator``: see :mod:`orchestrator.cli`."""

import os
import sys

from .cli import main
from .master import release_process_resources

if __name__ == "__main__":
    code = main()
    # Leave without the interpreter's teardown: pythonfmu 0.7's binaries hold Python objects
    # and static state that can crash the process after the results were written (heap
    # corruption or a segfault at exit, seen intermittently). Everything is on disk by now.
    release_process_resources()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code if isinstance(code, int) else 0)
