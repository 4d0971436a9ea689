"""A campaign on dask.distributed: the cluster, the FMUs' bytes and the worker's side.

- :func:`open_client` starts a ``LocalCluster`` or connects to an existing scheduler
  (``tcp://`` or TLS-secured ``tls://``, with dask's own :class:`distributed.Security`).
- :class:`CampaignBundle` is what a worker needs to run the campaign's samples: the
  scenario with each FMU path replaced by its file name, the sampled parameters' names, and
  each FMU file's bytes keyed by their SHA-256. It travels in a :class:`BundlePlugin` (a
  dask ``WorkerPlugin``): the scheduler keeps it and hands it to every worker once, also to
  workers that join or are restarted later. So a worker needs the installed package but
  none of the client's paths.
- :func:`run_batch` is the task: it runs a batch of samples on one worker. Each worker
  writes each FMU once into its local directory (by SHA-256), prepares the scenario once
  per campaign, and keeps its FMU instances from run to run (``fmi2Reset`` between runs,
  :func:`fwmav_cosim.master.run_scenario`'s ``instances``), one set per worker thread.
"""

import dataclasses
import hashlib
import os
import re
import threading
from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin

from ..errors import OrchestratorError
from .runs import run_one

__all__ = ["CampaignBundle", "portable_scenario", "materialize_fmus", "BundlePlugin",
           "open_client", "run_batch", "cluster_threads", "check_address"]

_ADDRESS = re.compile(r"^(?:(tcp|tls)://)?(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):([0-9]{1,5})$")


@dataclasses.dataclass(frozen=True)
class CampaignBundle:
    """What the workers need to run a campaign's samples.

    Parameters
    ----------
    token : str
        Identifies the campaign (the fingerprint of the scenario, FMUs and samples).
    scenario : Scenario
        With every ``fmus.<role>.path`` replaced by the bare file name and ``source`` by
        its file name (labels only): no path of the client.
    names : list of str
        Sampled parameters, ``role.variable``.
    outputs : tuple of str
        FMU outputs recorded as metrics (their end values).
    table : str
        The campaign's scenario table (``montecarlo``, ``sensitivity``), for the messages.
    fmu_digests : dict of str to str
        SHA-256 of each role's FMU file.
    blobs : dict of str to bytes
        The FMU files' bytes by SHA-256.
    """

    token: str
    scenario: object
    names: list
    outputs: tuple
    table: str
    fmu_digests: dict
    blobs: dict

    @classmethod
    def from_scenario(cls, scenario, names, samples_digest, outputs=(), table="montecarlo"):
        """Read the scenario's FMU files; the token hashes the portable scenario, the FMUs'
        bytes, the parameter names and ``samples_digest``."""
        blobs = {}
        portable, digests = portable_scenario(scenario, blobs)
        h = hashlib.sha256()
        h.update(repr(dataclasses.replace(portable, source=None)).encode())
        h.update(repr(sorted(digests.items())).encode())
        h.update(repr(list(names)).encode())
        if outputs:
            h.update(repr(list(outputs)).encode())
        h.update(samples_digest.encode())
        return cls(h.hexdigest(), portable, list(names), tuple(outputs), table, digests, blobs)

    @property
    def plugin_name(self):
        return f"fwmav-campaign-{self.token[:24]}"


class BundlePlugin(WorkerPlugin):
    """Carries a :class:`CampaignBundle` to every worker (see the module's docstring)."""

    idempotent = True

    def __init__(self, bundle):
        self.bundle = bundle

    def teardown(self, worker):
        _CAMPAIGNS.pop(self.bundle.token, None)


class _IgnoreInterrupt(WorkerPlugin):
    """The workers of our own LocalCluster ignore SIGINT: Ctrl-C in a terminal reaches the
    whole process group, and the client stops the campaign and the cluster itself (without a
    traceback from every worker)."""

    idempotent = True

    def setup(self, worker):
        import signal
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def portable_scenario(scenario, blobs):
    """The scenario with every FMU path reduced to its file name and ``source`` to its file
    name (no path of the client), and each role's SHA-256; the FMUs' bytes go into ``blobs``
    by digest (:func:`materialize_fmus` undoes it on a worker)."""
    digests, fmus = {}, {}
    for role, spec in scenario.fmus.items():
        data = Path(spec.path).read_bytes()
        sha = hashlib.sha256(data).hexdigest()
        blobs.setdefault(sha, data)
        digests[role] = sha
        fmus[role] = dataclasses.replace(spec, path=Path(Path(spec.path).name))
    source = Path(scenario.source.name) if scenario.source is not None else None
    return dataclasses.replace(scenario, fmus=fmus, source=source), digests


def materialize_fmus(scenario, fmu_digests, blobs, local_directory):
    """The scenario of a bundle (FMU paths reduced to file names) at this worker's copies of
    the FMUs: ``<local_directory>/fwmav-fmus/<sha256>/<name>``, each written once (a
    temporary file renamed into place, so concurrent tasks never read half a file)."""
    cache = Path(local_directory) / "fwmav-fmus"
    fmus = {}
    for role, spec in scenario.fmus.items():
        sha = fmu_digests[role]
        path = cache / sha / spec.path.name
        data = blobs[sha]
        if not (path.is_file() and path.stat().st_size == len(data)):
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
            tmp.write_bytes(data)
            os.replace(tmp, path)
        fmus[role] = dataclasses.replace(spec, path=path)
    return dataclasses.replace(scenario, fmus=fmus)


class _WorkerCampaign:
    """A campaign on one worker: the scenario at the worker's FMU copies, prepared once."""

    def __init__(self, bundle, local_directory):
        from ..master import prepare
        self.scenario = materialize_fmus(bundle.scenario, bundle.fmu_digests, bundle.blobs,
                                         local_directory)
        self.names = bundle.names
        self.outputs = bundle.outputs
        self.table = bundle.table
        self.prepared = prepare(self.scenario)


_CAMPAIGNS = {}                 # token -> _WorkerCampaign, in this worker process
_CAMPAIGNS_LOCK = threading.Lock()
_KEPT = threading.local()       # .instances: this thread's FMU instances, kept between runs


def _worker_campaign(plugin_name):
    from distributed import get_worker
    worker = get_worker()
    plugin = worker.plugins.get(plugin_name)
    if plugin is None:
        raise RuntimeError(f"worker {worker.address} has no plugin {plugin_name!r} (the "
                           "campaign's FMUs): was it unregistered?")
    bundle = plugin.bundle
    with _CAMPAIGNS_LOCK:
        state = _CAMPAIGNS.get(bundle.token)
        if state is None:
            while len(_CAMPAIGNS) >= 4:             # older campaigns of a long-lived worker
                _CAMPAIGNS.pop(next(iter(_CAMPAIGNS)))
            state = _CAMPAIGNS[bundle.token] = _WorkerCampaign(bundle, worker.local_directory)
    return state


def run_batch(plugin_name, items):
    """The dask task: run ``items`` ((index, sampled values) pairs) on this worker.

    Returns
    -------
    list of dict
        :func:`fwmav_cosim.campaign.runs.run_one`'s row of each item, in order.
    """
    state = _worker_campaign(plugin_name)
    if not hasattr(_KEPT, "instances"):
        _KEPT.instances = {}
    return [run_one(index, state.scenario, state.names, values, prepared=state.prepared,
                    instances=_KEPT.instances, outputs=state.outputs, table=state.table)
            for index, values in items]


def _probe():
    import fwmav_cosim.campaign.runs  # noqa: F401  (the workers must import the package)
    return True


def check_address(address):
    """``address`` if it is ``tcp://HOST:PORT``, ``tls://HOST:PORT`` or ``HOST:PORT`` (tcp),
    else OrchestratorError naming it."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise OrchestratorError(f"--scheduler {address!r}: must be tcp://HOST:PORT or "
                                "tls://HOST:PORT (e.g. tcp://10.0.0.1:8786)")
    return address.strip()


def _security(address, tls_ca_file, tls_cert, tls_key):
    given = {"--tls-ca-file": tls_ca_file, "--tls-cert": tls_cert, "--tls-key": tls_key}
    if not any(given.values()):
        return None                     # tcp://, or tls:// with dask's configuration
    if not address.startswith("tls://"):
        raise OrchestratorError(f"{', '.join(k for k, v in given.items() if v)} need a "
                                f"tls:// scheduler address (got {address!r})")
    missing = [k for k, v in given.items() if not v]
    if missing:
        raise OrchestratorError(f"TLS needs --tls-ca-file, --tls-cert and --tls-key "
                                f"(missing {', '.join(missing)})")
    for option, path in given.items():
        if not Path(path).is_file():
            raise OrchestratorError(f"{option} {str(path)!r}: file not found")
    from distributed import Security
    return Security(tls_ca_file=str(tls_ca_file), tls_client_cert=str(tls_cert),
                    tls_client_key=str(tls_key), require_encryption=True)


def cluster_threads(client):
    """Worker threads of the cluster now: (number of workers, total threads, workers with
    more than one thread)."""
    try:
        workers = client.scheduler_info(n_workers=-1)["workers"]
    except TypeError:                           # older distributed
        workers = client.scheduler_info()["workers"]
    threads = [w.get("nthreads", 1) for w in workers.values()]
    return len(workers), sum(threads), [a for a, w in workers.items() if w.get("nthreads", 1) > 1]


def open_client(workers=2, scheduler=None, tls_ca_file=None, tls_cert=None, tls_key=None,
                connect_timeout=None, workers_timeout=60.0):
    """A dask client: a new ``LocalCluster`` of ``workers`` processes (one thread each), or
    the existing cluster at ``scheduler``.

    Parameters
    ----------
    workers : int
    scheduler : str, optional
        ``tcp://HOST:PORT`` or ``tls://HOST:PORT``. With ``tls://`` and no ``tls_*`` file,
        dask's configuration applies (``distributed.comm.tls.ca-file``,
        ``distributed.comm.tls.client.cert`` / ``.key``, e.g. from
        ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``).
    tls_ca_file, tls_cert, tls_key : str or pathlib.Path, optional
        PEM files: the certificate authority, and this client's certificate and key
        (:class:`distributed.Security`, encryption required).
    connect_timeout : float, optional
        Seconds to reach the scheduler; None means dask's
        ``distributed.comm.timeouts.connect`` (30 s by default).
    workers_timeout : float
        Seconds for a first worker to be there.

    Returns
    -------
    (client, cluster)
        ``cluster`` is None for an existing scheduler.

    Raises
    ------
    OrchestratorError
        A bad address or TLS file, the scheduler unreachable, no worker, or workers that
        cannot import this package.
    """
    if scheduler is None:
        return _local_client(workers, tls_ca_file, tls_cert, tls_key)
    address = check_address(scheduler)
    client = _connect(address, _security(address, tls_ca_file, tls_cert, tls_key),
                      connect_timeout)
    try:
        _check_workers(client, address, workers_timeout)
    except BaseException:
        client.close()
        raise
    return client, None


def _local_client(workers, tls_ca_file, tls_cert, tls_key):
    """A new LocalCluster of ``workers`` processes, one thread each, that ignore Ctrl-C."""
    import logging

    from distributed import Client, LocalCluster
    given = [o for o, v in (("--tls-ca-file", tls_ca_file), ("--tls-cert", tls_cert),
                            ("--tls-key", tls_key)) if v]
    if given:
        raise OrchestratorError(f"{', '.join(given)} {'needs' if len(given) == 1 else 'need'} "
                                "--scheduler tls://HOST:PORT (a local cluster does not use TLS)")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise OrchestratorError(f"workers = {workers!r}: must be an integer >= 1")
    # no dashboard; the scheduler's small HTTP server on a free port, not 8787
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR,
                           scheduler_kwargs={"dashboard_address": ":0"})
    client = Client(cluster)
    client.register_plugin(_IgnoreInterrupt(), name="fwmav-ignore-sigint")
    return client, cluster


def _connect(address, security, connect_timeout):
    """A client of the scheduler at ``address``, or OrchestratorError saying why not."""
    from distributed import Client
    option = "--scheduler-timeout"
    if connect_timeout is None:
        option = "dask's distributed.comm.timeouts.connect; change it with --scheduler-timeout"
        import dask
        from dask.utils import parse_timedelta
        connect_timeout = parse_timedelta(dask.config.get("distributed.comm.timeouts.connect"),
                                          default="seconds")
    try:
        return Client(address, security=security, timeout=connect_timeout)
    except Exception as exc:
        tls = " (tls://: give --tls-ca-file, --tls-cert and --tls-key, or dask's " \
              "distributed.comm.tls configuration)" if address.startswith("tls://") else ""
        raise OrchestratorError(f"cannot connect to the dask scheduler at {address} within "
                                f"{connect_timeout:g} s ({option}){tls}: "
                                f"{type(exc).__name__}: {exc}") from None


def _check_workers(client, address, workers_timeout):
    """A worker is there within ``workers_timeout`` s and can import this package."""
    try:
        client.wait_for_workers(1, timeout=workers_timeout)
    except Exception:
        raise OrchestratorError(
            f"no dask worker joined the scheduler at {address} within "
            f"{workers_timeout:g} s: start workers with 'dask worker {address} "
            "--nthreads 1' (docs/montecarlo.md)") from None
    try:
        client.run(_probe)
    except Exception as exc:
        raise OrchestratorError(
            f"the workers of {address} cannot run this package's code ({type(exc).__name__}: "
            f"{exc}); install fwmav-cosim (pip install) in every worker's Python "
            "environment (docs/montecarlo.md)") from None
