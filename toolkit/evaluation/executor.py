"""Where the independent work of ``toolkit compare`` and ``toolkit train`` runs: local
worker processes (joblib) or a Dask cluster (dask.distributed futures).

:func:`make_executor` reads ``[run]`` (``jobs``, ``scheduler``, ``cluster`` and the TLS
settings) and returns an :class:`Executor`:

* ``scheduler = ""`` and ``cluster = ""``: joblib on this machine, ``jobs`` processes (1: in
  this process), as before.
* ``cluster = "local:N"``: a :class:`distributed.LocalCluster` of ``N`` worker processes
  (one thread each) bound to 127.0.0.1, dashboard off, started here and closed with the
  executor.
* ``scheduler = "tcp://HOST:PORT"`` or ``"tls://HOST:PORT"``: the running scheduler of a
  cluster (``dask scheduler`` on one node, ``dask worker ADDRESS`` on the others). Dask
  sends pickled tasks, so whoever reaches a scheduler runs code on its workers: an
  unsecured (``tcp://``) scheduler must listen on a trusted network only. ``tls://``
  connects with distributed's TLS security: the certificate files come from
  ``[run] tls_ca_file``, ``tls_cert`` and ``tls_key`` (or ``--tls-*``), each unset one from
  dask's own configuration (``distributed.comm.tls.ca-file``, ``.client.cert``,
  ``.client.key``), and encryption is required.

:meth:`Executor.share` sends a large argument (the light database, a feature matrix) to
the workers once (``Client.scatter(broadcast=True)``); tasks then name it instead of
carrying it. :meth:`Executor.map` runs one function over argument tuples and returns the
results in the order of the tuples, with a progress bar over completed tasks. On a
cluster a task whose worker dies is run again on another worker by the scheduler (up to
``distributed.scheduler.allowed-failures`` times, default 3). The scheduler counts a
death against every task the worker held, so the tasks that ran out of tries run again,
each alone (:data:`ALONE_TRIES` times at most): a task that raises, or whose tries all
lost their worker even alone, gives ``failed(error)`` in its place and the others finish.
"""

from __future__ import annotations

import ipaddress
import re
import traceback
import uuid
import warnings
from pathlib import Path

from toolkit.errors import ConfigError, ToolkitError
from toolkit.progress import progress as bar

_LOCAL = re.compile(r"^local:(\d+)$")
_ADDRESS = re.compile(r"^(tcp|tls)://(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")

#: Runs of a task alone after its tries on the shared cluster all lost their worker.
ALONE_TRIES = 2

#: Seconds to wait for a scheduler (and for a LocalCluster's workers) before giving up.
CONNECT_TIMEOUT = 60


class Failed:
    """What a task that raised returns in the local executor (its error, one line)."""

    def __init__(self, error: str, tb: str = ""):
        self.error = error
        self.traceback = tb


def _guarded(fn, *args):
    try:
        return fn(*args)
    except Exception as e:  # noqa: BLE001 - one failed task must not stop the others
        return Failed(f"{type(e).__name__}: {e}", traceback.format_exc(limit=6))


def _error_text(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "KilledWorker":
        return (f"KilledWorker: every try of this task lost its worker ({exc}); see the "
                "workers' logs (memory limit, crash)")
    return f"{name}: {exc}"


class Executor:
    """Runs independent tasks here (joblib) or on a Dask cluster.

    Parameters
    ----------
    jobs : int
        Local worker processes (joblib's ``n_jobs``; -1: all cores). Ignored on a cluster.
    client : distributed.Client, optional
        Run on this client's cluster (not closed by :meth:`close`).
    scheduler : str, optional
        Connect to the scheduler at this address (``tcp://HOST:PORT`` or ``tls://...``).
    cluster : str, optional
        ``local:N``: start a LocalCluster of N worker processes on 127.0.0.1.
    security : distributed.Security, optional
        For ``tls://`` (and for a TLS LocalCluster); default from :func:`tls_security`.
    retries : int
        Further tries of a task that raised on the cluster (a lost worker is retried by
        the scheduler regardless).
    """

    def __init__(self, jobs: int = 1, *, client=None, scheduler: str = "",
                 cluster: str = "", security=None, retries: int = 0, log=print):
        self.jobs = int(jobs)
        self.retries = int(retries)
        self.client = client
        self._own_client = False
        self._cluster = None
        self._shared: dict[int, tuple] = {}
        self.where = "local" if client is None else "dask"
        if scheduler and cluster:
            raise ConfigError("run.scheduler and run.cluster are both set "
                              f"({scheduler!r}, {cluster!r}); give one of them")
        if client is None and (scheduler or cluster):
            self._connect(scheduler, cluster, security, log)

    # -- setting up -----------------------------------------------------------------
    def _connect(self, scheduler, cluster, security, log):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError("a Dask cluster needs dask.distributed: pip install "
                              "'toolkit[dask]' (or: pip install distributed)") from None
        if cluster:
            m = _LOCAL.match(cluster)
            if not m or int(m.group(1)) < 1:
                raise ConfigError(f"run.cluster must be 'local:N' with N >= 1 worker "
                                  f"processes, got {cluster!r}")
            n = int(m.group(1))
            self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                         host="127.0.0.1", dashboard_address=None,
                                         security=security,
                                         protocol="tls" if security is not None else None)
            self.client = Client(self._cluster, security=security,
                                 timeout=CONNECT_TIMEOUT)
            self.client.wait_for_workers(n, timeout=CONNECT_TIMEOUT)
            log(f"cluster: LocalCluster of {n} worker processes at "
                f"{self._cluster.scheduler_address}")
        else:
            check_address(scheduler)
            if scheduler.startswith("tls://"):
                security = tls_security() if security is None else security
            elif not _loopback(scheduler):
                warnings.warn(f"{scheduler}: an unencrypted scheduler; Dask runs whatever "
                              "pickled task reaches it, so it must listen on a trusted "
                              "network only (or use tls://, see the README)", UserWarning,
                              stacklevel=3)
            try:
                self.client = Client(scheduler, security=security, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as e:
                raise ToolkitError(f"cannot reach the Dask scheduler {scheduler} "
                                   f"({type(e).__name__}: {e}); is `dask scheduler` running "
                                   "there, and is the address right?") from None
            n = len(self.client.scheduler_info().get("workers", {}))
            log(f"cluster: scheduler {scheduler}, {n} workers")
        self._own_client = True
        self.where = "dask"

    # -- work -----------------------------------------------------------------------
    @property
    def distributed(self) -> bool:
        return self.client is not None

    def workers(self) -> int:
        """Worker processes tasks can run on (local: joblib's job count)."""
        if self.client is None:
            from joblib import effective_n_jobs

            return effective_n_jobs(self.jobs)
        return len(self.client.scheduler_info().get("workers", {}))

    def share(self, value):
        """``value`` as a task argument sent to the workers once (itself when local).

        The same object shared twice is scattered once.
        """
        if self.client is None:
            return value
        got = self._shared.get(id(value))
        if got is not None and got[0] is value:
            return got[1]
        fut = self.client.scatter(value, broadcast=True, hash=False)
        self._shared[id(value)] = (value, fut)
        return fut

    def map(self, fn, arglist, *, failed=None, desc: str | None = None, unit: str = "task",
            progress=None) -> list:
        """``[fn(*args) for args in arglist]``, run in parallel, in that order.

        Parameters
        ----------
        fn : callable
            A module-level function (it is pickled by reference).
        arglist : sequence of tuple
            Its arguments per task; values from :meth:`share` may stand in for large ones.
        failed : callable, optional
            ``failed(error)`` is returned in place of a task that raised (``error``: one
            line); without it the first such error is raised as a ToolkitError.
        desc, unit, progress
            The progress bar over completed tasks (:func:`toolkit.progress.progress`).
        """
        arglist = [tuple(a) for a in arglist]
        if not arglist:
            return []
        if self.client is None:
            out = self._map_local(fn, arglist, desc, unit, progress)
        else:
            out = self._map_dask(fn, arglist, desc, unit, progress)
        for i, r in enumerate(out):
            if isinstance(r, Failed):
                if failed is None:
                    raise ToolkitError(f"{desc or getattr(fn, '__name__', 'task')} "
                                       f"failed: {r.error}")
                out[i] = failed(r.error)
        return out

    def _map_local(self, fn, arglist, desc, unit, progress):
        if self.jobs == 1:
            it = (_guarded(fn, *a) for a in arglist)
        else:
            from joblib import Parallel, delayed

            it = Parallel(n_jobs=self.jobs, return_as="generator")(
                delayed(_guarded)(fn, *a) for a in arglist)
        return list(bar(it, total=len(arglist), desc=desc, unit=unit, show=progress))

    def _map_dask(self, fn, arglist, desc, unit, progress):
        name = re.sub(r"[^A-Za-z0-9_-]+", "-", desc or getattr(fn, "__name__", "task"))
        token = uuid.uuid4().hex[:12]
        out: list = [None] * len(arglist)
        with bar(total=len(arglist), desc=desc, unit=unit, show=progress) as pb:
            lost = self._run(fn, arglist, range(len(arglist)), f"{name}-{token}", out, pb)
            # Tasks that were on workers that died too often: the scheduler counts every
            # task a dying worker held, so one task that kills its worker takes others
            # with it. Each runs again alone; what fails alone is recorded as failed.
            for i in lost:
                for attempt in range(ALONE_TRIES):
                    # (a worker the scheduler is just replacing can take a lone task down
                    # with it: one lost try alone is not yet the task's fault)
                    if not self._run(fn, arglist, [i], f"{name}-{token}-alone{attempt}", out,
                                     None):
                        break
                pb.update(1)
        return out

    def _run(self, fn, arglist, indices, prefix, out, pb) -> list:
        """Run tasks ``indices``; put results (or Failed) into ``out``; return the indices
        whose tries all lost their worker (KilledWorker)."""
        from distributed import as_completed

        futures = {self.client.submit(fn, *arglist[i], key=f"{prefix}-{i}", pure=False,
                                      retries=self.retries): i for i in indices}
        killed = []
        try:
            for fut, res in as_completed(list(futures), with_results=True,
                                         raise_errors=False):
                i = futures[fut]
                if fut.status == "finished":
                    out[i] = res
                else:
                    exc = res if isinstance(res, BaseException) else fut.exception()
                    out[i] = Failed(_error_text(exc))
                    if type(exc).__name__ == "KilledWorker":
                        killed.append(i)
                if pb is not None and i not in killed:
                    pb.update(1)
        finally:
            for f in futures:
                f.release()
        return sorted(killed)

    # -- closing --------------------------------------------------------------------
    def close(self) -> None:
        """Release shared data; close the client and the LocalCluster this executor made."""
        if self.client is not None:
            for _, fut in self._shared.values():
                fut.release()
        self._shared.clear()
        if self._own_client and self.client is not None:
            self.client.close()
            self.client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def check_address(address: str) -> str:
    """``address`` if it is ``tcp://HOST:PORT`` or ``tls://HOST:PORT``, else a ConfigError."""
    m = _ADDRESS.match(address or "")
    if not m or not 0 < int(m.group(3)) < 65536:
        raise ConfigError(f"run.scheduler must be tcp://HOST:PORT or tls://HOST:PORT (the "
                          f"address `dask scheduler` prints), got {address!r}")
    return address


def _loopback(address: str) -> bool:
    host = _ADDRESS.match(address).group(2).strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def tls_security(ca_file: str = "", cert: str = "", key: str = ""):
    """A :class:`distributed.Security` for ``tls://`` with encryption required.

    Each unset file comes from dask's configuration (``distributed.comm.tls.ca-file``,
    ``distributed.comm.tls.client.cert``, ``distributed.comm.tls.client.key``, e.g. from
    ``~/.config/dask/distributed.yaml`` or ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``).

    Raises
    ------
    ConfigError
        When no CA file or no client certificate is set anywhere, or a named file is
        missing.
    """
    import dask.config

    try:
        from distributed import Security
    except ImportError:
        raise ConfigError("tls:// needs dask.distributed: pip install 'toolkit[dask]'") from None
    files = {
        "tls_ca_file": (ca_file or dask.config.get("distributed.comm.tls.ca-file", None),
                        "run.tls_ca_file (--tls-ca-file)", "distributed.comm.tls.ca-file"),
        "tls_client_cert": (cert or dask.config.get("distributed.comm.tls.client.cert", None),
                            "run.tls_cert (--tls-cert)", "distributed.comm.tls.client.cert"),
        "tls_client_key": (key or dask.config.get("distributed.comm.tls.client.key", None),
                           "run.tls_key (--tls-key)", "distributed.comm.tls.client.key"),
    }
    kw = {}
    for field, (value, ours, theirs) in files.items():
        if not value:
            if field == "tls_client_key":
                continue  # the key may be in the certificate file
            raise ConfigError(f"a tls:// scheduler needs {ours} or dask's {theirs}; none "
                              "is set")
        if "-----BEGIN" not in str(value) and not Path(value).is_file():
            raise ConfigError(f"{ours}: no such file {value!r}")
        kw[field] = str(value)
    return Security(require_encryption=True, **kw)


def make_executor(run: dict, jobs: int | None = None, *, scheduler: str | None = None,
                  cluster: str | None = None, log=print) -> Executor:
    """The executor the ``[run]`` table asks for (arguments given here take precedence)."""
    scheduler = run.get("scheduler", "") if scheduler is None else scheduler
    cluster = run.get("cluster", "") if cluster is None else cluster
    jobs = run.get("jobs", 1) if jobs is None else jobs
    security = None
    if scheduler:
        check_address(scheduler)
        if scheduler.startswith("tls://"):
            security = tls_security(run.get("tls_ca_file", ""), run.get("tls_cert", ""),
                                    run.get("tls_key", ""))
    return Executor(jobs, scheduler=scheduler or "", cluster=cluster or "", security=security,
                    log=log)
