"""Where a command writes: its output folder or file, checked before the work that fills it
(a run, a campaign, an export), so that a path that cannot take the results is refused at
once (exit 2, naming the option and why) instead of failing after the work, its results lost.
"""

import tempfile
from pathlib import Path

from .errors import OrchestratorError

__all__ = ["output_folder", "output_file"]


def output_folder(path, option):
    """The folder ``path``, made (with its parents) and checked writable.

    Parameters
    ----------
    path : str or pathlib.Path
    option : str
        How the user gave it (``--out``), for the message.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OrchestratorError
        ``path`` or a parent is a file, it cannot be made, or nothing can be written in it.
    """
    path = Path(path)
    for part in (path, *path.parents):
        if part.exists():
            if not part.is_dir():
                where = "it is" if part == path else f"{part} is"
                raise OrchestratorError(f"{option} {path}: {where} a file, not a folder")
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise OrchestratorError(f"{option} {path}: cannot write in it "
                                f"({exc.strerror or exc})") from None
    return path


def output_file(path, option, example="a file name"):
    """The file ``path`` to write: not a folder, its folder made and writable.

    Parameters
    ----------
    path : str or pathlib.Path
    option : str
        How the user gave it (``--out``, ``OUT``), for the message.
    example : str
        What a good value looks like (``speed_profile.ssp``), for the message.

    Returns
    -------
    pathlib.Path
    """
    path = Path(path)
    if str(path) in ("", ".") or path.is_dir():
        raise OrchestratorError(f"{option} {str(path)!r}: a folder; give a file name, "
                                f"e.g. {example}")
    output_folder(path.parent, f"{option} {path}: its folder")
    return path
