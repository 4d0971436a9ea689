"""A campaign's results on disk, written as the runs finish.

``<out>/<name>_<kind>/`` (kind ``montecarlo`` or ``sensitivity``):

- ``campaign.json``: what the campaign is (scenario, ``fingerprint`` of the scenario, FMUs
  and samples, runs, seed, parameters, columns), whether it is ``complete``, and one entry
  per session (a command that ran part of it: start, runs finished, wall time, workers,
  interrupted or not).
- ``parts/part-SSS-NNNNNN.parquet``: the finished runs, one file per batch (session SSS,
  batch NNNNNN), each written to a temporary name, fsynced, renamed and its folder fsynced
  before ``campaign.json`` (written the same way) counts its runs: a run counts as done only
  once it is on the disk, not only in the page cache, so a power cut or a crash of the machine
  leaves whole parts. A batch is written at most ``flush_seconds`` (1 s) after its first run
  finished; the first finished run of a session is written at once.
- ``parts/part-SSS-NNNNNN.parquet.corrupt``: a part that did not read back on ``--resume``
  (truncated, empty, not Parquet, other columns), set aside with a warning line naming it and
  the reason (and listed under the session's ``set_aside`` in ``campaign.json``); its runs
  are flown again, so the final table is the one of an uninterrupted campaign.
- ``runs.parquet`` and ``runs.csv``: the final table, one row per run sorted by index, with
  the units in the Parquet schema's metadata (per field ``unit``, and ``fwmav.units`` for the
  whole table as JSON).

Runs ``lost`` with their worker (after dask's retries) are not written to the parts: they
are not results, and ``--resume`` runs them again. They appear in the final table.
"""

import csv
import io
import json
import math
import os
import sys
import time as _time
from pathlib import Path

import numpy as np

from ..errors import OrchestratorError

__all__ = ["FORMAT", "RunStore", "table_schema", "write_table_files", "read_parquet_rows",
           "stored_campaign", "campaign_folder"]

FORMAT = 1
"""Version of the campaign folder's layout (``campaign.json`` ``format``)."""

_STRING_COLUMNS = ("status", "message", "failed_fmu")
_IDENTITY_KEYS = ("scenario", "runs", "seed", "parameters", "columns", "fingerprint")


def campaign_folder(out_dir, name, kind):
    """``<out_dir>/<name>_<kind>``: a campaign's folder (kind ``montecarlo`` or
    ``sensitivity``)."""
    return Path(out_dir) / f"{name}_{kind}"


def stored_campaign(target):
    """The ``campaign.json`` of the campaign folder ``target`` as a dict, None if there is
    none (or it cannot be read)."""
    try:
        return json.loads((Path(target) / "campaign.json").read_text())
    except (OSError, ValueError):
        return None


def table_schema(columns, units, metadata=None):
    """The Parquet schema of the runs table.

    Parameters
    ----------
    columns : list of str
        ``index``, the parameters, ``status``, ``message``, ``end_time``, ``failed_fmu``,
        the metrics, ``wall_time_s``.
    units : dict of str to str
        Unit by column ("" or absent: none).
    metadata : dict, optional
        Extra schema metadata (str to JSON-able), stored as JSON under ``fwmav.<key>``.

    Returns
    -------
    pyarrow.Schema
        ``index`` int64, ``status``/``message``/``failed_fmu`` strings, the rest float64
        (nullable: null where a value is not available); per-field metadata ``unit``.
    """
    import pyarrow as pa
    fields = []
    for c in columns:
        kind = pa.int64() if c == "index" else pa.string() if c in _STRING_COLUMNS else \
            pa.float64()
        unit = units.get(c, "")
        fields.append(pa.field(c, kind, nullable=c != "index",
                               metadata={"unit": unit} if unit else None))
    meta = {"fwmav.units": json.dumps({c: units.get(c, "") for c in columns})}
    for key, value in (metadata or {}).items():
        meta[f"fwmav.{key}"] = json.dumps(value)
    return pa.schema(fields, metadata=meta)


def _fsync_file(fh):
    """Flush the open file ``fh`` to the disk."""
    fh.flush()
    os.fsync(fh.fileno())


def _fsync_folder(folder):
    """Make the names in ``folder`` (a rename into it) durable: fsync the folder itself.
    Where a folder cannot be opened or fsynced (Windows, some file systems refuse it with
    EINVAL) there is nothing more to do."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        import errno
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def _write_durably(path, write):
    """Write ``path`` through ``write(fh)`` into ``<path>.tmp``, fsync it, rename it over
    ``path`` and fsync the folder: afterwards the whole file is on the disk under its
    name."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        write(fh)
        _fsync_file(fh)
    os.replace(tmp, path)
    _fsync_folder(path.parent)


def _clean(row, columns):
    out = {}
    for c in columns:
        v = row.get(c)
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[c] = v
    return out


class RunStore:
    """The campaign folder: parts written in batches as runs finish, read back on resume.

    Parameters
    ----------
    target : pathlib.Path
        ``<out>/<name>_<kind>`` (:func:`campaign_folder`).
    identity : dict
        What the campaign is (JSON-able): ``scenario``, ``fingerprint``, ``runs``, ``seed``,
        ``parameters``, ``columns``. Resuming needs the same ``fingerprint``.
    schema : pyarrow.Schema
        :func:`table_schema`.
    resume : bool
        Continue the campaign already in ``target``. Without it, a folder holding an
        unfinished campaign is refused; a finished one is replaced (when :meth:`begin` is
        called: nothing is written or removed before).
    resume_command : str, optional
        Shown in the messages that suggest resuming.
    flush_seconds : float, optional
        A batch of finished runs is written at most this long after its first run finished.

    Raises
    ------
    OrchestratorError
        ``resume`` and ``target`` holds another campaign (named difference) or none; not
        ``resume`` and ``target`` holds an unfinished one.
    """

    def __init__(self, target, identity, schema, resume, resume_command=None,
                 flush_seconds=1.0):
        self.target = Path(target)
        self.parts = self.target / "parts"
        self.identity = dict(identity)
        self.schema = schema
        self.columns = list(identity["columns"])
        self.flush_seconds = flush_seconds
        self.runs = int(identity["runs"])
        self.done = np.zeros(self.runs, bool)
        self.pending = []
        self.first_pending = None
        self.written = 0
        self.batches = 0
        self.duplicates = 0
        self.set_aside = []
        """Parts set aside on resume: dicts ``part`` (the file's new name), ``reason``."""
        state_file = self.target / "campaign.json"
        old = None
        if state_file.is_file():
            try:
                old = json.loads(state_file.read_text())
            except (OSError, ValueError) as exc:
                raise OrchestratorError(f"{state_file}: unreadable ({exc}); remove the folder "
                                        "to start the campaign again") from exc
        hint = f" ({resume_command})" if resume_command else ""
        if resume:
            if old is None:
                raise OrchestratorError(f"--resume: {self.target} holds no campaign to resume "
                                        "(no campaign.json); run without --resume to start it")
            for key in self.identity:
                if key not in _IDENTITY_KEYS and key not in old:
                    continue                # a key older campaign folders did not record
                if old.get(key) != self.identity.get(key):
                    what = "the scenario, its FMU files or the sampled values differ" \
                        if key == "fingerprint" else \
                        f"{key} is {old.get(key)!r} there, {self.identity.get(key)!r} now"
                    raise OrchestratorError(
                        f"--resume: {self.target} holds another campaign: {what}. Resume "
                        "with the same scenario, FMUs, options (--runs, --samples, --seed, "
                        "--plan, --method, --stop-time), or "
                        "choose another --out")
            self.sessions = list(old.get("sessions", []))
            for index in self._stored_indices(set_aside=True):
                self.done[index] = True
        else:
            if old is not None and not old.get("complete", False):
                n = len(self._stored_indices())
                raise OrchestratorError(
                    f"{self.target} holds an unfinished campaign ({n} of {old.get('runs')} "
                    f"runs done): add --resume to continue it{hint}, or remove the folder "
                    "to start again")
            self.sessions = []
        self.resume = resume
        self.begun = False

    def begin(self):
        """Start this session on disk: without resume, remove a finished earlier campaign's
        files; record the session (``complete`` false until :meth:`finish_session`)."""
        if not self.resume:
            self._remove_old()
        self.session = len(self.sessions)
        self.sessions.append(dict(started=_time.strftime("%Y-%m-%dT%H:%M:%S%z"), runs=0,
                                  wall_time_s=None, workers=None, interrupted=False))
        if self.set_aside:
            self.sessions[-1]["set_aside"] = list(self.set_aside)
        self.target.mkdir(parents=True, exist_ok=True)
        if not self.parts.is_dir():
            self.parts.mkdir()
            _fsync_folder(self.target)
        self._save_state(complete=False)
        self.begun = True

    # -- reading --------------------------------------------------------------------------
    def _part_files(self):
        if not self.parts.is_dir():
            return []
        return sorted(p for p in self.parts.iterdir()
                      if p.name.startswith("part-") and p.suffix == ".parquet")

    def _stored_indices(self, set_aside=False):
        """The run indices in the parts. A part that does not read back whole (with this
        campaign's schema) counts for nothing; with ``set_aside`` it is renamed to
        ``<part>.corrupt``, with a warning line on stderr, so its runs are flown again."""
        import pyarrow.parquet as pq
        indices = []
        moved = False
        for path in self._part_files():
            try:
                indices += pq.read_table(path, schema=self.schema).column("index").to_pylist()
                continue
            except Exception as exc:        # pyarrow's ArrowInvalid, OSError, ...
                if not set_aside:
                    continue
                reason = f"{type(exc).__name__}: {exc}".strip()
            aside = path.with_name(path.name + ".corrupt")
            n = 1
            while aside.exists():
                n += 1
                aside = path.with_name(f"{path.name}.corrupt{n}")
            os.replace(path, aside)
            moved = True
            reason = " ".join(reason.split())
            if len(reason) > 300:
                reason = reason[:297] + "..."
            self.set_aside.append(dict(part=aside.name, reason=reason))
            print(f"warning: {path} does not read back ({reason}): set aside as "
                  f"{aside.name}; its runs are flown again", file=sys.stderr)
        if moved:
            _fsync_folder(self.parts)
        return [i for i in indices if 0 <= i < self.runs]

    def read_rows(self):
        """The stored runs (parts of every session), one dict per index, sorted by index.
        An index stored twice (not expected) is kept once, the first stored, and counted in
        ``duplicates``."""
        import pyarrow.parquet as pq
        rows = {}
        self.duplicates = 0
        for path in self._part_files():
            for row in pq.read_table(path, schema=self.schema).to_pylist():
                if row["index"] in rows:
                    self.duplicates += 1
                    continue
                rows[row["index"]] = row
        return [rows[i] for i in sorted(rows)]

    # -- writing --------------------------------------------------------------------------
    def _remove_old(self):
        if self.parts.is_dir():             # parts, and parts set aside or half written
            for path in self.parts.iterdir():
                if path.name.startswith("part-") and path.is_file():
                    path.unlink()
        for name in ("runs.parquet", "runs.csv", "summary.json", "sensitivity.json"):
            (self.target / name).unlink(missing_ok=True)

    def add(self, row):
        """Queue a finished run (written by :meth:`flush`); a run already stored or queued
        is ignored (returns False)."""
        index = row["index"]
        if self.done[index]:
            self.duplicates += 1
            return False
        self.done[index] = True
        if not self.pending:
            self.first_pending = _time.monotonic()
        self.pending.append(_clean(row, self.columns))
        return True

    def flush(self, force=False):
        """Write the queued runs as one part if ``force``, if this session has written
        nothing yet, or if the oldest queued run waited ``flush_seconds``."""
        if not self.pending:
            return
        if not (force or self.written == 0 or
                _time.monotonic() - self.first_pending >= self.flush_seconds):
            return
        import pyarrow as pa
        import pyarrow.parquet as pq
        table = pa.Table.from_pylist(self.pending, schema=self.schema)
        path = self.parts / f"part-{self.session:03d}-{self.batches:06d}.parquet"
        self.batches += 1
        _write_durably(path, lambda fh: pq.write_table(table, fh))
        self.written += len(self.pending)
        self.sessions[-1]["runs"] = self.written
        self.pending = []
        self._save_state(complete=False)    # the session's count, right even after a kill

    def finish_session(self, wall_time, workers, interrupted, complete):
        """Write what is queued and record the session in ``campaign.json``."""
        self.flush(force=True)
        self.sessions[-1].update(wall_time_s=wall_time, workers=workers,
                                 interrupted=bool(interrupted))
        self._save_state(complete=complete)

    def _save_state(self, complete):
        state = dict(format=FORMAT, **self.identity, complete=bool(complete),
                     sessions=self.sessions)
        self.target.mkdir(parents=True, exist_ok=True)
        text = (json.dumps(state, indent=2) + "\n").encode()
        _write_durably(self.target / "campaign.json", lambda fh: fh.write(text))

    @property
    def n_done(self):
        return int(self.done.sum())


def _cell(value):
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if not math.isfinite(value) else repr(value)
    return str(value)


def write_table_files(rows, target, schema):
    """Write ``runs.parquet`` (the schema with its units) and ``runs.csv`` (floats as
    ``repr``, so they read back exactly; empty cells: not available) into ``target``."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    columns = schema.names
    table = pa.Table.from_pylist([_clean(r, columns) for r in rows], schema=schema)
    _write_durably(Path(target) / "runs.parquet", lambda fh: pq.write_table(table, fh))
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    writer.writerow(columns)
    for r in rows:
        writer.writerow([_cell(r.get(c)) for c in columns])
    _write_durably(Path(target) / "runs.csv", lambda fh: fh.write(text.getvalue().encode()))


def read_parquet_rows(path):
    """``runs.parquet`` as (rows: list of dicts, units: dict of column to unit)."""
    import pyarrow.parquet as pq
    table = pq.read_table(path)
    meta = table.schema.metadata or {}
    units = json.loads(meta.get(b"fwmav.units", b"{}"))
    return table.to_pylist(), units
