"""Dask clusters for the many-job commands (``thoraxmesh dataset``, ``thoraxmesh build-many``).

One place that starts a ``dask.distributed`` :class:`~distributed.LocalCluster` on this
machine, or connects to an existing scheduler (``--scheduler tcp://host:8786``, e.g. one
started by ``dask-scheduler`` and ``dask-worker`` or by dask-jobqueue on SLURM/PBS), plus
the progress line with items per second and a per-worker-process cache for the objects a
task needs again and again (a loaded model and its factorisation).

thoraxmesh starts no scheduler of its own on a cluster: with ``--scheduler`` the workers are
whatever the user started there.

>>> import io
>>> p = RateProgress(4, unit="samples", stream=io.StringIO())
>>> p.update(4)
>>> p.done
4
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import IO, Any

from distributed import Client, LocalCluster

from eidors_bridge.errors import BridgeError

__all__ = ["ClusterError", "RateProgress", "dask_client", "default_workers", "worker_cached"]

log = logging.getLogger(__name__)

_BAR = 24
#: Seconds between progress log lines when standard error is not a terminal.
_LOG_EVERY = 5.0
#: Seconds to wait for an external scheduler before giving up.
_CONNECT_TIMEOUT = 20.0


class ClusterError(BridgeError, RuntimeError):
    """The Dask cluster cannot be started or reached, or a worker died."""


def default_workers() -> int:
    """Worker processes of the default LocalCluster: one per core this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # pragma: no cover - not on Linux
        return max(os.cpu_count() or 1, 1)


@contextlib.contextmanager
def dask_client(
    workers: int | None = None,
    scheduler: str | None = None,
    *,
    processes: bool = True,
    threads_per_worker: int = 1,
) -> Iterator[Client]:
    """A connected :class:`distributed.Client`, closed (with its LocalCluster) on exit.

    Parameters
    ----------
    workers : int, optional
        Worker processes of the LocalCluster (default :func:`default_workers`). Refused
        together with ``scheduler``: an existing cluster has the workers it has.
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler (``tcp://host:8786``); no
        LocalCluster is started.
    processes : bool
        LocalCluster workers as processes (default; numerics hold the GIL in places) or
        threads of this process (cheap to start: tests).
    threads_per_worker : int
        Threads per LocalCluster worker; 1 because each task is a whole factorisation.

    Yields
    ------
    distributed.Client

    Raises
    ------
    ClusterError
        ``workers`` < 1, both ``workers`` and ``scheduler``, a scheduler that does not
        answer within 20 s, or a LocalCluster that does not start.
    """
    bad = isinstance(workers, bool) or not isinstance(workers, (int, type(None)))
    if bad or (workers is not None and workers < 1):
        raise ClusterError(f"workers {workers!r}: give a whole number >= 1")
    if scheduler is not None:
        if workers is not None:
            raise ClusterError(
                "--workers and --scheduler together: an existing cluster has the workers "
                "that were started for it (dask-worker / dask-jobqueue); give one of them"
            )
        try:
            client = Client(scheduler, timeout=_CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ClusterError(
                f"cannot reach the Dask scheduler at {scheduler!r} ({exc}); start one with "
                "dask-scheduler (and dask-worker processes) or give no --scheduler for a "
                "local cluster"
            ) from None
        with client:
            log.info("connected to %s: %d workers", scheduler, _n_workers(client))
            yield client
        return
    n = default_workers() if workers is None else int(workers)
    try:
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=threads_per_worker,
            processes=processes,
            dashboard_address=":0",  # a free port: many clusters may share the machine
            silence_logs=logging.WARNING,
        )
    except (OSError, TimeoutError, RuntimeError) as exc:
        raise ClusterError(f"cannot start a local Dask cluster of {n} workers: {exc}") from None
    with cluster, Client(cluster) as client:
        log.info("local Dask cluster: %d workers (%s)", n, "processes" if processes else "threads")
        yield client


def _n_workers(client: Client) -> int:
    return len(client.scheduler_info().get("workers", {}))


_CACHE: dict[Any, Any] = {}
_CACHE_LOCK = threading.Lock()


def worker_cached(key: Any, make: Callable[[], Any]) -> Any:
    """``make()`` once per worker process and ``key``, then the same object.

    Tasks of one model on one worker share its loaded files and symbolic factorisation
    this way instead of reading and analysing them per task. Thread-safe (a threaded
    worker builds each key once).
    """
    with _CACHE_LOCK:
        if key in _CACHE:
            return _CACHE[key]
        value = make()
        _CACHE[key] = value
        return value


class RateProgress:
    """A progress bar (terminal) or log lines (elsewhere) with items per second.

    Parameters
    ----------
    total : int
        Items planned.
    unit : str
        Name of the items ("samples", "models").
    done : int
        Items already done before this run (a resumed run); the rate counts only new ones.
    stream : file, optional
        Where the bar goes (default standard error); ``None`` for log lines only.
    """

    def __init__(
        self, total: int, *, unit: str = "items", done: int = 0, stream: IO[str] | None = sys.stderr
    ) -> None:
        self.total = int(total)
        self.unit = unit
        self.done = int(done)
        self._start_done = self.done
        self.stream = stream
        self._t0 = time.perf_counter()
        self._last_log = self._t0

    @property
    def elapsed(self) -> float:
        """Seconds since the progress started."""
        return time.perf_counter() - self._t0

    @property
    def rate(self) -> float:
        """Items per second done by this run (0 before the first)."""
        t = self.elapsed
        return (self.done - self._start_done) / t if t > 0 else 0.0

    def text(self) -> str:
        """The current line: bar, count, rate."""
        n = max(self.total, 1)
        filled = round(_BAR * min(self.done, n) / n)
        return (
            "[" + "#" * filled + "." * (_BAR - filled) + f"] {self.done}/{self.total} "
            f"{self.unit}, {self.rate:.1f} {self.unit}/s, {self.elapsed:.0f} s"
        )

    def update(self, n: int) -> None:
        """``n`` more items are done."""
        self.done += int(n)
        now = time.perf_counter()
        tty = self.stream is not None and getattr(self.stream, "isatty", lambda: False)()
        if tty:
            self.stream.write("\r\033[K" + self.text())
            self.stream.flush()
        elif now - self._last_log >= _LOG_EVERY or self.done >= self.total:
            self._last_log = now
            if self.stream is not None:
                self.stream.write(self.text() + "\n")
                self.stream.flush()
            log.debug("%s", self.text())

    def close(self) -> None:
        """End the bar's line on a terminal."""
        if self.stream is not None and getattr(self.stream, "isatty", lambda: False)():
            self.stream.write("\n")
            self.stream.flush()
