"""The Dask glue: a local cluster on 127.0.0.1, or a connection to a scheduler, and tasks sent to it.

``--jobs N`` (N > 1) starts a :class:`distributed.LocalCluster` of N worker
processes with one thread each, listening on 127.0.0.1 only, with no
dashboard; ``--scheduler ADDRESS`` connects to a running ``dask scheduler``
(``tcp://`` or ``tls://``). A Dask scheduler runs whatever it is sent, so it
belongs on a private network or behind TLS: a ``tls://`` address uses Dask's
security settings, from the flags (``--tls-ca-file``, ``--tls-cert``,
``--tls-key``) or else from Dask's configuration (``distributed.comm.tls.*``).

Each task is submitted with ``retries`` (an exception other than an input
error is retried that often); a task whose worker dies is rerun on another
worker by the scheduler, up to ``distributed.scheduler.allowed-failures``
worker deaths (Dask's default 3) before it is reported as failed.
"""

from __future__ import annotations

import asyncio
import logging
import queue
import signal
import threading
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from ..errors import HandtrackError
from .execution import TaskResult, run_task
from .planning import Task

log = logging.getLogger("handtrack")

CONNECT_TIMEOUT_S = 5.0
TASK_RETRIES = 1
POLL_S = 0.5
STOP_TIMEOUT_S = 10.0  # how long an interrupted batch waits for running tasks to stop at a row


class SchedulerError(HandtrackError):
    """A Dask scheduler that cannot be reached or refuses the connection."""


@dataclass(frozen=True)
class TlsFiles:
    """Certificates for a ``tls://`` scheduler (PEM files); all None: from Dask's configuration."""

    ca_file: str | None = None
    cert: str | None = None
    key: str | None = None

    def security(self):
        from distributed.security import Security

        if not (self.ca_file or self.cert or self.key):
            security = Security()  # distributed.comm.tls.* from Dask's configuration
            if not (security.tls_ca_file and security.tls_client_cert):
                raise SchedulerError("a tls:// scheduler needs certificates: --tls-ca-file, --tls-cert and "
                                     "--tls-key, or distributed.comm.tls.{ca-file,client.cert,client.key} in "
                                     "Dask's configuration")
            return security
        if not (self.ca_file and self.cert):
            raise SchedulerError("--tls-ca-file and --tls-cert are needed together (--tls-key when the key is "
                                 "not in the certificate file)")
        return Security(tls_ca_file=self.ca_file, tls_client_cert=self.cert, tls_client_key=self.key,
                        require_encryption=True)


def _quiet_dask(verbose: bool) -> None:
    level = logging.INFO if verbose else logging.CRITICAL
    for name in ("distributed", "tornado", "bokeh"):
        logging.getLogger(name).setLevel(level)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{e.__class__.__name__}: {text[0]}" if text else e.__class__.__name__


def _loop_running() -> bool:
    try:
        asyncio.get_running_loop()
        return True
    except RuntimeError:
        return False


async def _probe(address: str, security, timeout_s: float) -> None:
    """Connect to ``address`` (Dask's handshake included) and close again, within ``timeout_s`` in all (a
    server that answers but is no Dask scheduler, a dashboard port, never finishes the handshake); raises what
    connecting raises, or TimeoutError."""
    from distributed.comm import connect

    async def handshake():
        comm = await connect(address, timeout=timeout_s,
                             **(security.get_connection_args("client") if security else {}))
        await comm.close()

    try:
        await asyncio.wait_for(handshake(), timeout_s)
    except asyncio.TimeoutError:
        raise TimeoutError("no Dask handshake (is it a Dask scheduler's address?)") from None


@contextmanager
def dask_client(jobs: int, scheduler: str | None = None, tls: TlsFiles = TlsFiles(), verbose: bool = False,
                render_workers: int = 1, timeout_s: float = CONNECT_TIMEOUT_S):
    """A ``distributed.Client`` on a local cluster of ``jobs`` processes, or on ``scheduler``;
    closed (and the local cluster stopped) on exit. Yields (client, description)."""
    import dask
    from distributed import Client, LocalCluster

    _quiet_dask(verbose)
    cluster = None
    if scheduler:
        if not (scheduler.startswith("tcp://") or scheduler.startswith("tls://")):
            raise SchedulerError(f"scheduler address {scheduler!r} must start with tcp:// or tls://")
        security = tls.security() if scheduler.startswith("tls://") else None
        try:
            # a bare connection first: a failed Client would print a traceback when collected
            if not _loop_running():
                asyncio.run(_probe(scheduler, security, timeout_s))
            client = Client(scheduler, security=security, timeout=f"{timeout_s}s", set_as_default=False)
        except Exception as e:  # OSError, TimeoutError, TLS errors: all one line
            raise SchedulerError(f"cannot connect to the Dask scheduler at {scheduler} within {timeout_s:g} s "
                                 f"({_first_line(e)})") from None
        workers = len(client.scheduler_info().get("workers", {}))
        if workers == 0:
            log.warning("the Dask scheduler at %s has no workers yet: the batch waits until `dask worker` "
                        "processes join it", scheduler)
        description = f"Dask scheduler {scheduler} ({workers} workers)"
    else:
        # render processes inside a task need non-daemonic worker processes
        # The worker processes ignore SIGINT (inherited while they start): Ctrl-C in the terminal reaches
        # the whole process group, and only this process should stop (cancelling the tasks, then the cluster).
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if _main_thread() else None
        try:
            with dask.config.set({"distributed.worker.daemon": render_workers <= 1}):
                    cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL if not verbose
                                       else logging.INFO)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
        client = Client(cluster, set_as_default=False)
        description = f"local Dask cluster of {jobs} processes on {cluster.scheduler_address}"
    try:
        yield client, description
    finally:
        try:
            client.close(timeout=10)
        finally:
            if cluster is not None:
                cluster.close(timeout=10)


class DaskExecutor:
    """Runs tasks on a Dask client; :meth:`run` yields (task, result) as they finish and None every
    ``POLL_S`` seconds in between (for progress)."""

    def __init__(self, client, description: str):
        self.client, self.description = client, description
        self._by_key: dict = {}

    def run(self, tasks: list[Task], on_row=None):
        from distributed import Event

        token = uuid.uuid4().hex[:8]
        self._stop = Event(f"handtrack-stop-{token}", client=self.client)
        self._finished = finished = queue.Queue()
        futures = self._by_key = {}
        for t in tasks:
            f = self.client.submit(run_task, t, stop_event=self._stop.name, key=f"{t.key}-{token}", pure=False,
                                   retries=TASK_RETRIES)
            futures[f.key] = (f, t)
            f.add_done_callback(lambda f: finished.put(f.key))  # called in the client's event loop thread
        left = len(futures)
        while left:
            try:
                key = finished.get(timeout=POLL_S)
            except queue.Empty:
                yield None
                continue
            left -= 1
            # a finished task's future is let go once read: the scheduler forgets its result, so a worker lost
            # later does not take the result with it and have the task run again
            f, task = futures.pop(key)
            if f.status == "finished":
                result = f.result()
                f.release()
                yield task, result
            else:
                exc = f.exception() if f.status == "error" else None
                why = _first_line(exc) if exc is not None else f"the task was {f.status}"
                if exc is not None and exc.__class__.__name__ == "KilledWorker":
                    why = f"its worker died too often while running it ({why})"
                yield task, TaskResult(error=why)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S):
        """Interrupted: running tasks stop at their next row; yields (task, result) of those that report
        within ``timeout_s``, then cancels everything."""
        left = [f for f, _ in self._by_key.values()]  # those not read yet
        if not left:
            return
        try:
            self._stop.set()
            deadline = time.monotonic() + timeout_s
            running = [f for f in left if f.status == "pending"]
            reported = 0
            while reported < len(running) and time.monotonic() < deadline:
                try:
                    key = self._finished.get(timeout=max(0.01, deadline - time.monotonic()))
                except queue.Empty:
                    break
                f, task = self._by_key[key]
                reported += 1
                if f.status == "finished":
                    yield task, f.result()
        finally:
            self.client.cancel(left, force=True)


class SerialExecutor:
    """Runs tasks one after another in this process (``--jobs 1``: no Dask at all)."""

    description = "serial (this process)"

    def run(self, tasks: list[Task], on_row=None):
        for t in tasks:
            yield t, run_task(t, on_row=(lambda rows, t=t: on_row(t, rows)) if on_row else None)

    def stop(self, timeout_s: float = 0.0):
        return iter(())  # Ctrl-C already stopped the task in this process at a row boundary


class DaskProcesses:
    """A ``dask scheduler`` and ``workers`` ``dask worker`` processes on 127.0.0.1, as a cluster's
    machines would run them (one thread and no nanny per worker); for tests and benchmarks.

    ``address`` is the scheduler's; :meth:`close` kills every process. Logs go
    to ``folder/dask.log``.
    """

    def __init__(self, folder: str | Path, workers: int, timeout_s: float = 120.0, tls: TlsFiles | None = None):
        import os
        import socket
        import subprocess
        import sys

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        dask = str(Path(sys.executable).with_name("dask"))
        env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.address = f"{'tls' if tls else 'tcp'}://127.0.0.1:{port}"
        certs = [x for flag, f in (("--tls-ca-file", tls.ca_file), ("--tls-cert", tls.cert), ("--tls-key", tls.key))
                 if f for x in (flag, str(Path(f).resolve()))] if tls else []
        self._log = open(folder / "dask.log", "w")
        out = dict(stdout=self._log, stderr=self._log, env=env, cwd=folder)
        self.scheduler = subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                           "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                                           *(["--protocol", "tls"] if tls else []), *certs], **out)
        self.workers = [subprocess.Popen([dask, "worker", self.address, "--nthreads", "1", "--no-nanny",
                                          "--no-dashboard", "--dashboard-address", "127.0.0.1:0", "--host", "127.0.0.1",
                                          "--name", f"w{i}",
                                          "--death-timeout", "60", *certs], **out) for i in range(workers)]
        try:
            from distributed import Client

            security = tls.security() if tls else None
            with Client(self.address, timeout=f"{timeout_s}s", set_as_default=False, security=security) as c:
                c.wait_for_workers(workers, timeout=timeout_s)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for p in [*self.workers, self.scheduler]:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=30)
        self._log.close()

    def __enter__(self) -> "DaskProcesses":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
