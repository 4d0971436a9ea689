"""Running a campaign's samples on the cluster, each finished batch on disk as it comes.

The caller (Monte Carlo or sensitivity) gives a :class:`.plans.CampaignDesign`: the sampled
parameters' names and every run's values (drawn up front), the seed and what else names
the campaign. :func:`run_campaign` sends the FMUs' bytes to the workers
(:class:`cluster.CampaignBundle`), submits the runs not on disk yet in batches
(:func:`cluster.run_batch`), writes each batch of finished runs
(:class:`store.RunStore`), survives lost workers (a task dask gives up on is split into
one task per run; a run that still kills its worker is recorded as ``lost``), and on
Ctrl-C cancels what is queued, keeps what finished and raises :class:`CampaignInterrupted`.
"""

import dataclasses
import hashlib
import math
import sys
import time as _time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import OrchestratorError
from .cluster import BundlePlugin, CampaignBundle, cluster_threads, open_client, run_batch
from .runs import column_units, lost_row, table_columns
from .store import RunStore, campaign_folder, table_schema

__all__ = ["CampaignResult", "CampaignInterrupted", "run_campaign", "request_stop",
           "default_batch_size", "check_cluster_options"]


class CampaignInterrupted(OrchestratorError):
    """The campaign was stopped (Ctrl-C); what finished is on disk.

    Attributes: ``target`` (the campaign's folder), ``done`` and ``runs`` (runs finished of
    the campaign's total)."""

    def __init__(self, target, done, runs):
        self.target, self.done, self.runs = target, done, runs
        super().__init__(f"interrupted: {done} of {runs} runs are on disk in {target}")


@dataclass
class CampaignResult:
    """A campaign.

    Attributes
    ----------
    scenario : Scenario
    names : list of str
        Sampled parameters.
    samples : numpy.ndarray
        Runs x parameters.
    seed : int
    rows : list of dict
        One per run, sorted by index (read back from the campaign's folder).
    wall_time : float
        Seconds of this session from the first submission to the last result.
    workers : int
        Workers when the session started.
    target : pathlib.Path or None
        The campaign's folder (None: run without ``out_dir``, in a temporary folder).
    schema : pyarrow.Schema
        Of the runs table, with the units.
    sessions : list of dict
        Every session of the campaign (``campaign.json``), this one last.
    resumed : int
        Runs found done on disk when this session started.
    duplicates : int
        Results of a run that arrived more than once and were dropped.
    time_to_first_run : float or None
        Seconds from the start of the campaign's call to the first finished run.
    task_failures : int
        Tasks of this session whose workers kept dying (dask's ``KilledWorker``); their
        runs were run again one per task.
    design : CampaignDesign or None
    """

    scenario: object
    names: list
    samples: np.ndarray
    seed: int
    rows: list
    wall_time: float
    workers: int
    target: Path | None = None
    schema: object = None
    sessions: list = dataclasses.field(default_factory=list)
    resumed: int = 0
    duplicates: int = 0
    time_to_first_run: float | None = None
    task_failures: int = 0
    design: object = None

    @property
    def statuses(self):
        return [r["status"] for r in self.rows]


def default_batch_size(runs, threads):
    """Runs per dask task: enough to make the per-task overhead small (up to 8), few enough
    that every worker thread gets about 16 tasks (so a small campaign still spreads)."""
    return max(1, min(8, runs // max(1, 16 * threads)))


def check_cluster_options(workers, scheduler, client, batch_size):
    """OrchestratorError for a bad number of workers or batch size."""
    if client is None and scheduler is None and (
            isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise OrchestratorError(f"workers = {workers!r}: must be an integer >= 1")
    if batch_size is not None and (isinstance(batch_size, bool) or
                                   not isinstance(batch_size, int) or batch_size < 1):
        raise OrchestratorError(f"batch_size = {batch_size!r}: must be an integer >= 1")


_TASK_PREFIX = {"montecarlo": "fwmav-mc", "sensitivity": "fwmav-sa"}
"""How a campaign's dask task keys start (as the dashboard and ``client.processing()`` show
them)."""


class _Dispatcher:
    """Submits the batches, collects the rows into the store, keeps the progress bar."""

    def __init__(self, client, bundle, samples, store, progress, label, on_first, stop):
        self.client, self.bundle, self.samples, self.store = client, bundle, samples, store
        self.on_first, self.stop = on_first, stop
        self.inflight, self.lost, self.counts = {}, {}, {}
        self.task_failures, self.serial = 0, 0
        self.session = f"{bundle.token[:12]}-{_time.time_ns():x}"
        self.key_prefix = _TASK_PREFIX.get(bundle.table, "fwmav-campaign")
        self.bar = None
        if progress is not False:
            from tqdm import tqdm
            self.bar = tqdm(total=store.runs, initial=store.n_done, unit="run", file=sys.stderr,
                            desc=label, disable=None if progress is None else False)

    def submit(self, batch):
        self.serial += 1
        items = [(int(i), self.samples[i].tolist()) for i in batch]
        fut = self.client.submit(run_batch, self.bundle.plugin_name, items, pure=False,
                                 key=f"{self.key_prefix}-{self.session}-{self.serial}-{batch[0]}")
        self.inflight[fut] = batch

    def _count(self, status):
        self.counts[status] = self.counts.get(status, 0) + 1
        if self.bar is not None:
            self.bar.update(1)

    def collect(self, fut, queue):
        """Take a finished task's rows (or split / record as lost a task that failed)."""
        batch = self.inflight.pop(fut)
        try:
            rows = fut.result()
        except Exception as exc:        # its worker died (KilledWorker) or similar
            self.task_failures += 1
            if len(batch) > 1:          # again one run per task: lose only the culprit
                queue.extendleft([i] for i in reversed(batch))
            else:
                self.lost[batch[0]] = lost_row(batch[0], self.bundle.names,
                                               self.samples[batch[0]], exc)
                self._count("lost")
            return
        finally:
            fut.release()
        for row in rows:
            if self.store.add(row):
                self._count(row["status"])
        self.on_first()

    def run(self, todo, batch_size, flush_seconds):
        from dask.distributed import wait
        queue = deque(todo[i:i + batch_size] for i in range(0, len(todo), batch_size))
        slots, slots_at = 0, -math.inf
        # at least 10 ms: with a zero timeout dask's wait() gives up before the results it
        # waits for are delivered, and a campaign with flush_seconds = 0 never progressed
        poll = max(0.01, min(flush_seconds, _POLL_SECONDS))
        try:
            while queue or self.inflight:
                self.stop.check()
                if _time.monotonic() - slots_at > 5.0:  # workers may join or leave
                    slots, slots_at = 2 * cluster_threads(self.client)[1] + 2, _time.monotonic()
                while queue and len(self.inflight) < slots:
                    self.submit(queue.popleft())
                try:
                    done = wait(list(self.inflight), timeout=poll,
                                return_when="FIRST_COMPLETED").done
                except TimeoutError:
                    done = ()
                for fut in done:
                    self.collect(fut, queue)
                self.store.flush()
                if self.bar is not None and done:
                    self.bar.set_postfix_str(", ".join(f"{k} {v}" for k, v in
                                                       sorted(self.counts.items())))
        except KeyboardInterrupt:
            if self.inflight:
                try:
                    self.client.cancel(list(self.inflight), force=True)
                except Exception:
                    pass
            raise
        finally:
            if self.bar is not None:
                self.bar.close()


_POLL_SECONDS = 0.2     # how long Ctrl-C may wait for the dispatcher to see it


class _CtrlC:
    """Ctrl-C (SIGINT) as a flag the dispatcher checks, not an exception wherever it lands.

    A KeyboardInterrupt raised inside distributed's ``sync`` (every blocking client call)
    before its coroutine started makes the event loop thread log a NameError traceback
    (distributed 2026.11: ``utils.sync.cancel`` reads ``future`` unassigned). So while a
    campaign runs, the first Ctrl-C only sets the flag; :meth:`check`, called between the
    client's calls, raises the KeyboardInterrupt there. A second Ctrl-C raises at once (a
    way out of a hung cluster). :func:`request_stop` (the CLI's SIGTERM) presses the same
    flag, also where SIGINT is ignored (a background job of a script). Main thread only
    (signals go there); an ignored SIGINT, or one handled outside Python, is left as it is.
    A Ctrl-C after the last check (the last runs finishing) lets the campaign complete."""

    active = None
    """The flag of the campaign running in the main thread, if any."""

    def __init__(self):
        self.pressed = False
        self.previous = None
        self.main = False

    def __enter__(self):
        import signal
        import threading
        self.main = threading.current_thread() is threading.main_thread()
        if self.main:
            _CtrlC.active = self
            if signal.getsignal(signal.SIGINT) not in (signal.SIG_IGN, None):
                self.previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum=None, frame=None):
        self.press()

    def press(self):
        """The first press sets the flag; the second raises KeyboardInterrupt."""
        if self.pressed:
            raise KeyboardInterrupt
        self.pressed = True

    def check(self):
        if self.pressed:
            raise KeyboardInterrupt

    def __exit__(self, *exc):
        import signal
        if self.main:
            _CtrlC.active = None
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
        return False


def request_stop():
    """Stop the campaign running in the main thread as Ctrl-C does (its first press sets the
    flag, a second raises KeyboardInterrupt); with none running, raise KeyboardInterrupt."""
    stop = _CtrlC.active
    if stop is None:
        raise KeyboardInterrupt
    stop.press()


def _hold_interrupts():
    """Ignore SIGINT and SIGTERM (main thread only) until the returned function is called."""
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}

    def restore():
        for s, handler in previous.items():
            signal.signal(s, handler)
    return restore


def _schema_and_identity(scenario, design, bundle, mds, gust):
    columns = table_columns(design.names, gust, design.outputs)
    units = column_units(design.names, design.outputs, mds)
    identity = dict(scenario=scenario.name, fingerprint=bundle.token, runs=design.runs,
                    seed=design.seed, parameters=list(design.names), columns=columns,
                    **design.identity)
    schema = table_schema(columns, units, metadata=dict(
        scenario=scenario.name, seed=design.seed, runs=design.runs, fingerprint=bundle.token,
        **design.identity, **design.metadata))
    return identity, schema


class _Session:
    """One command's part of a campaign: the cluster (own or given), the runs, the clean-up."""

    def __init__(self, store, bundle, design, client, options):
        self.store, self.bundle, self.design, self.client = store, bundle, design, client
        self.options = options
        self.own = client is None
        self.cluster = None
        self.lost, self.n_workers, self.task_failures = {}, 0, 0
        self.t0 = None
        self.first = None

    def _on_first(self):
        if self.first is None:
            self.first = _time.perf_counter() - self.options["t_start"]

    def run(self, todo, label, stop):
        o = self.options
        if todo and self.own:
            self.client, self.cluster = open_client(o["workers"], o["scheduler"], **o["tls"],
                                                    connect_timeout=o["connect_timeout"])
        stop.check()
        self.store.begin()                  # nothing is written before the cluster is there
        if not todo:
            return
        self.n_workers, threads, _ = cluster_threads(self.client)
        self.client.register_plugin(BundlePlugin(self.bundle), name=self.bundle.plugin_name)
        try:
            self.t0 = _time.perf_counter()
            dispatcher = _Dispatcher(self.client, self.bundle, self.design.samples, self.store,
                                     o["progress"], label, self._on_first, stop)
            try:
                dispatcher.run(todo, o["batch_size"] or default_batch_size(len(todo), threads),
                               o["flush_seconds"])
            finally:
                self.lost, self.task_failures = dispatcher.lost, dispatcher.task_failures
        finally:
            try:
                self.client.unregister_worker_plugin(self.bundle.plugin_name)
            except Exception:
                pass

    def close(self, interrupted):
        """Record the session and close an own cluster; Ctrl-C is held meanwhile."""
        wall = _time.perf_counter() - self.t0 if self.t0 is not None else 0.0
        restore = _hold_interrupts()        # a second Ctrl-C does not cut the clean-up short
        try:
            if self.store.begun:
                complete = not interrupted and not self.lost and \
                    self.store.n_done == self.design.runs
                self.store.finish_session(wall, self.n_workers, interrupted, complete)
            if self.own and self.client is not None:
                try:
                    self.client.close()
                    if self.cluster is not None:
                        self.cluster.close()
                except Exception:
                    pass
        finally:
            restore()
        return wall


def run_campaign(scenario, design, mds, target, workers=2, scheduler=None, client=None,
                 progress=None, resume=False, resume_command=None, batch_size=None, tls=None,
                 flush_seconds=1.0, connect_timeout=None, t_start=None):
    """Run a campaign's samples, writing each batch of finished runs into ``target``.

    Parameters
    ----------
    scenario : Scenario
    design : CampaignDesign
        (:class:`.plans.CampaignDesign`)
    mds : dict of str to ModelDescription
        By role (:func:`fwmav_cosim.master.prepare`).
    target : pathlib.Path
        The campaign's folder (:func:`store.campaign_folder`).
    workers, scheduler, client, progress, resume, resume_command
        As for :func:`fwmav_cosim.campaign.montecarlo.run_montecarlo`.
    batch_size, tls, flush_seconds, connect_timeout
        As for :func:`fwmav_cosim.campaign.montecarlo.run_montecarlo`.
    t_start : float, optional
        ``time.perf_counter()`` when the command started (for ``time_to_first_run``).

    Returns
    -------
    CampaignResult

    Raises
    ------
    OrchestratorError
        A bad cluster option, an unreachable scheduler, or a folder that does not fit.
    CampaignInterrupted
        On Ctrl-C (KeyboardInterrupt): the finished runs are on disk.
    """
    from ..metrics import has_disturbance
    t_start = _time.perf_counter() if t_start is None else t_start
    check_cluster_options(workers, scheduler, client, batch_size)
    bundle = CampaignBundle.from_scenario(
        scenario, design.names, hashlib.sha256(design.samples.tobytes()).hexdigest(),
        design.outputs, design.table)
    identity, schema = _schema_and_identity(scenario, design, bundle, mds,
                                            has_disturbance(scenario))
    store = RunStore(target, identity, schema, resume, resume_command, flush_seconds)
    resumed = store.n_done
    session = _Session(store, bundle, design, client, dict(
        workers=workers, scheduler=scheduler, tls=tls or {}, connect_timeout=connect_timeout,
        progress=progress, batch_size=batch_size, flush_seconds=flush_seconds, t_start=t_start))
    interrupted = False
    with _CtrlC() as stop:
        try:
            session.run([i for i in range(design.runs) if not store.done[i]], scenario.name,
                        stop)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            wall = session.close(interrupted)
    if interrupted:
        raise CampaignInterrupted(target, store.n_done, design.runs)
    rows = {r["index"]: r for r in store.read_rows()}
    rows.update({i: r for i, r in session.lost.items() if i not in rows})
    return CampaignResult(
        scenario=scenario, names=list(design.names), samples=design.samples, seed=design.seed,
        rows=[rows[i] for i in sorted(rows)], wall_time=wall, workers=session.n_workers,
        target=target, schema=schema, sessions=store.sessions, resumed=resumed,
        duplicates=store.duplicates, time_to_first_run=session.first,
        task_failures=session.task_failures, design=design)


def scratch_or_folder(out_dir, name, kind):
    """(target, scratch): the campaign folder under ``out_dir``, or under a new temporary
    folder ``scratch`` (to remove afterwards) when ``out_dir`` is None."""
    import tempfile
    if out_dir is None:
        scratch = Path(tempfile.mkdtemp(prefix=f"fwmav-{kind}-"))
        return campaign_folder(scratch, name, kind), scratch
    return campaign_folder(out_dir, name, kind), None
