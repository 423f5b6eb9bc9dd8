"""The figure server of ``thoraxmesh build``: one child process that renders every figure.

:func:`start_figure_server` forks it at the very start of a build, before the CT is read:
while the parent reads and segments (the second core idles then) the server imports
pyvista, opens its off-screen OpenGL context and draws a small scene of every kind
(:func:`~eidors_bridge.figures._scene.warm_up`, which also takes the place of the OpenGL
probe). It then renders each job as soon as the parent sends it:
:meth:`FigureServer.segmentation` once the labels exist (the CT and the labels; the
server keeps the CT for the slice under the streamlines) and :meth:`FigureServer.models`
once the forward model exists (the forward mesh, the model and the quality reports, a few
MB, and the sensitivity and current fields the parent solved,
:func:`~eidors_bridge.figures.build.model_fields`: CHOLMOD's numeric factorisation hangs
in a process forked after its parent factorised, as in a second build of one process).
:meth:`FigureServer.result` collects the ``(title, file, caption)`` rows.

A job's arrays go through an anonymous memory file (``memfd``) whose descriptor is passed
over the socket: the parent copies them once and never waits for the server, however
busy it is; only a short header goes through the socket itself.

The server never outlives the build (:func:`meshgen.childproc.die_with_parent`, and
:meth:`FigureServer.close` kills it when the build fails). Figures stay optional: a server
that dies before it answered (a broken OpenGL set-up can abort a process) is started once
more when the next job is sent, drawing its 3D views with matplotlib, and the jobs sent so
far are sent again; one that dies later costs the pictures not yet rendered, with a
warning, not the models. Where forking is not possible (not Linux, or a daemonic process
such as a default Dask worker) :func:`start_figure_server` returns ``None`` and the caller
renders in its own process.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import mmap
import multiprocessing as mp
import os
import pickle
import signal
import sys
import time
from dataclasses import replace
from multiprocessing.reduction import recv_handle, send_handle
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_limits

from eidors_bridge.figures._scene import plotter_session, warm_up
from eidors_bridge.figures.build import FigureFields, FigureInputs, render_figures
from meshgen.childproc import die_with_parent

__all__ = ["FigureServer", "start_figure_server"]

log = logging.getLogger(__name__)

#: The jobs a server renders, in the order a build sends them.
JOBS = ("segmentation", "models")


def _write_all(fd: int, data: memoryview) -> None:
    while data.nbytes:
        data = data[os.write(fd, data) :]


def _job_file(inputs: object) -> tuple[bytes, list[int], int | None]:
    """Pickle ``inputs`` with its arrays out of band, written to a new memory file.

    Returns the pickle, the arrays' byte counts and the file's descriptor (``None`` when
    nothing is out of band); the caller closes it.
    """
    buffers: list[pickle.PickleBuffer] = []
    head = pickle.dumps(inputs, protocol=5, buffer_callback=buffers.append)
    if not buffers:
        return head, [], None
    fd = os.memfd_create("thoraxmesh-figures", os.MFD_CLOEXEC)
    sizes = []
    try:
        for buf in buffers:
            raw = buf.raw()
            _write_all(fd, raw)
            sizes.append(raw.nbytes)
    except BaseException:
        os.close(fd)
        raise
    return head, sizes, fd


def _read_job(conn, head: bytes, sizes: list[int]) -> Any:
    """The inputs :func:`_job_file` sent: arrays mapped from the memory file (private
    copy-on-write pages: writable, nothing copied until written)."""
    if not sizes:
        return pickle.loads(head)
    fd = recv_handle(conn)
    try:
        mm = mmap.mmap(fd, sum(sizes), flags=mmap.MAP_PRIVATE)
    finally:
        os.close(fd)
    view = memoryview(mm)
    offsets = [0]
    for n in sizes:
        offsets.append(offsets[-1] + n)
    buffers = [view[a:b] for a, b in itertools.pairwise(offsets)]
    return pickle.loads(head, buffers=buffers)


def _serve(conn, parent_pid: int, work: Path, failed: str) -> None:  # pragma: no cover
    # runs in the forked server (coverage does not follow it)
    die_with_parent(parent_pid)
    # Ctrl-C goes to the whole process group: the parent decides and kills us
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    c0 = time.process_time()
    busy = 0.0  # wall seconds of work, not of waiting for jobs
    try:
        # one core is ours: threaded BLAS would only contend with the parent, and threads
        # the fork left behind in a pool are not ours to use
        threadpool_limits(limits=1)
        with plotter_session():
            t0, c1 = time.perf_counter(), time.process_time()
            backend = warm_up(failed)
            busy += time.perf_counter() - t0
            conn.send(("ready", backend, time.process_time() - c1))
            ct = None
            while True:
                msg = conn.recv()
                if msg[0] == "done":
                    break
                t0, c1 = time.perf_counter(), time.process_time()
                cpu: dict[str, float] = {}
                _, kind, head, sizes = msg
                warnings: list[str] = []
                try:
                    inputs, fields = _read_job(conn, head, sizes)
                    if kind == "segmentation":
                        ct = inputs.ct  # kept for the slice under the streamlines
                    elif inputs.ct is None:
                        inputs = replace(inputs, ct=ct)
                    # never solved here: CHOLMOD's numeric factorisation hangs in a process
                    # forked after its parent factorised (its thread pools' locks)
                    without = inputs.fwd_model is not None and fields is None
                    only = ("forward_mesh", "electrodes", "quality") if without else None
                    rows = render_figures(inputs, work, fields=fields, only=only)
                except Exception as exc:
                    rows = []
                    warnings.append(f"{kind} figures skipped: {type(exc).__name__}: {exc}")
                busy += time.perf_counter() - t0
                cpu[kind] = time.process_time() - c1
                conn.send(("rows", kind, rows, warnings, cpu))
        conn.send(("done", busy, time.process_time() - c0))
    finally:
        conn.close()
        # no atexit handlers, no flushing of the parent's inherited buffers twice
        os._exit(0)


class FigureServer:
    """The running figure server of a build (see :func:`start_figure_server`).

    Attributes
    ----------
    backend : str or None
        The server's 3D renderer, once it said (``"pyvista"`` or ``"matplotlib"``).
    seconds : float or None
        How long the server worked (after :meth:`result`): its warm-up and its jobs, not
        its waiting for them.
    cpu_seconds : float or None
        The CPU time it took, all its threads (OpenGL software rendering runs several):
        warm-up and every figure.
    job_cpu : dict of str to float
        CPU seconds of its ``"warm-up"`` and of each job done (``"segmentation"``,
        ``"models"``).
    """

    def __init__(self, work: str | os.PathLike, failed: str = "") -> None:
        self._work = Path(work)
        self._owner = os.getpid()  # a later fork's copy of this object must not close it
        self._sent: list[tuple[str, tuple[FigureInputs, FigureFields | None]]] = []
        self._rows: dict[str, list[tuple[str, str, str]]] = {}
        self._restarted = bool(failed)
        self.backend: str | None = None
        self.job_cpu: dict[str, float] = {}
        self.seconds: float | None = None
        self.cpu_seconds: float | None = None
        self._start(failed)

    def _start(self, failed: str) -> None:
        # unflushed output would be written twice, once by the child when it exits
        sys.stdout.flush()
        sys.stderr.flush()
        ctx = mp.get_context("fork")
        # a socket pair (duplex): the jobs' memory files are passed over it
        self._conn, child = ctx.Pipe(duplex=True)
        args = (child, os.getpid(), self._work, failed)
        self._proc = ctx.Process(target=_serve, args=args)
        self._proc.start()
        child.close()

    def segmentation(self, ct, labels) -> None:
        """Send the segmentation figure's job: the CT and label :class:`~meshgen.types.Volume`
        (copied now: later changes in this process do not reach the picture)."""
        self._send("segmentation", (FigureInputs(ct=ct, labels=labels), None))

    def models(self, inputs: FigureInputs, fields: FigureFields | None) -> None:
        """Send the model figures' job (``inputs`` without labels; its ``ct`` may be
        ``None``: the server uses the segmentation job's) with the fields of
        :func:`~eidors_bridge.figures.build.model_fields` solved here (``None``: the
        sensitivity and current figures are left out)."""
        self._send("models", (inputs, fields))

    def _send(self, kind: str, inputs: tuple[FigureInputs, FigureFields | None]) -> None:
        self._sent.append((kind, inputs))
        if not self._post(kind, inputs):
            self._restart()

    def _post(self, kind: str, inputs: tuple[FigureInputs, FigureFields | None]) -> bool:
        """Send one job; ``False`` when the server is gone."""
        head, sizes, fd = _job_file(inputs)
        try:
            self._conn.send(("job", kind, head, sizes))
            if fd is not None:
                send_handle(self._conn, fd, self._proc.pid)
        except OSError:  # BrokenPipeError, ConnectionResetError: the server died
            return False
        finally:
            if fd is not None:
                os.close(fd)
        return True

    def _restart(self) -> None:
        """Start the server once more, with matplotlib, if it died before it answered."""
        self._drain()
        if self._restarted or self._proc.is_alive() or self._rows:
            return
        self._close_proc()
        why = f"the figure process died before its first picture (exit code {self._proc.exitcode})"
        log.warning("%s; drawing 3D views with matplotlib instead", why)
        self._restarted = True
        self._start(why)
        for kind, inputs in self._sent:
            if not self._post(kind, inputs):
                return

    def _drain(self) -> None:
        """Read what the server said so far (without waiting)."""
        with contextlib.suppress(OSError, EOFError):
            while self._conn.poll():
                self._take(self._conn.recv())

    def _take(self, msg: tuple[Any, ...]) -> bool:
        """Record one answer of the server; ``True`` for its last."""
        if msg[0] == "ready":
            self.backend = msg[1]
            self.job_cpu["warm-up"] = msg[2]
        elif msg[0] == "rows":
            _, kind, rows, warnings, cpu = msg
            self._rows[kind] = rows
            self.job_cpu.update(cpu)
            for w in warnings:
                log.warning("%s", w)
        elif msg[0] == "done":
            self.seconds, self.cpu_seconds = msg[1], msg[2]
            return True
        return False

    def result(self) -> list[tuple[str, str, str]]:
        """Wait for the jobs sent; the rows of every figure rendered, in job order.

        A server that died costs the figures it had not rendered yet (with a warning).
        """
        try:
            while not self._collect():
                if self._rows or self._restarted:
                    log.warning(
                        "figures skipped: the rendering process died (exit code %s)",
                        self._proc.exitcode,
                    )
                    break
                self._restart()
        finally:
            self.close()
        return [row for kind in JOBS for row in self._rows.get(kind, [])]

    def _collect(self) -> bool:
        """Ask the server to finish and read its answers; ``False`` if it died first."""
        with contextlib.suppress(OSError):
            self._conn.send(("done",))
        while True:
            try:
                if self._take(self._conn.recv()):
                    return True
            except (EOFError, OSError):
                self._proc.join()
                return False

    def _close_proc(self) -> None:
        self._conn.close()
        if self._proc.is_alive():
            self._proc.kill()
        self._proc.join()

    def close(self) -> None:
        """Stop the server if it still runs and reap it (safe to call twice)."""
        if os.getpid() == self._owner:
            self._close_proc()


def start_figure_server(work: str | os.PathLike) -> FigureServer | None:
    """Fork the figure server of a build that renders into ``work`` (see the module).

    Parameters
    ----------
    work : path-like
        Folder the PNGs go to.

    Returns
    -------
    FigureServer or None
        ``None`` where a child cannot be forked here (render in-process instead).
    """
    if "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return None
    return FigureServer(work)
