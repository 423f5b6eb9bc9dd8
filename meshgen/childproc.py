"""Child processes that never outlive thoraxmesh (TetGen's fork, Octave's ``octave-cli``).

A child whose parent was killed outright (``kill -9``, the OOM killer) keeps running: a
forked TetGen blocks forever writing its result into a pipe nobody reads, and an Octave
session runs its EIDORS call to the end. :func:`die_with_parent`, called in the child,
asks the Linux kernel to kill it the moment its parent dies.

:class:`ForkedCall` computes one function call in a forked child while the caller goes
on (the inverse skin and mesh of ``thoraxmesh build`` next to the forward ones); the
result is the same as calling the function in the process itself, which is what happens
where forking is not possible.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Callable
from typing import Any

from meshgen.errors import MeshgenError

__all__ = ["ForkedCall", "can_fork", "die_with_parent"]

#: ``prctl`` option: the signal the kernel sends this process when its parent dies.
_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Make the kernel kill this (child) process when its parent dies (Linux).

    Call it in the child, right after ``fork`` (or as ``preexec_fn`` of
    :class:`subprocess.Popen`; the setting survives ``exec``). The parent may have died
    before the call took effect, so the parent pid is checked afterwards too. Elsewhere
    than Linux only that check is made.

    Parameters
    ----------
    parent_pid : int
        ``os.getpid()`` of the parent, taken before the fork.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


def can_fork() -> bool:
    """Whether :class:`ForkedCall` runs in a child: POSIX fork, not a daemonic process
    (Python's multiprocessing refuses children there, e.g. in a daemonic Dask worker), and
    more than one core to run on (with one, a child only adds its start-up)."""
    if "fork" not in mp.get_all_start_methods() or mp.current_process().daemon:
        return False
    cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else range(2)
    return len(cores) > 1


def _forked_child(conn, parent_pid: int, fn, args, kwargs) -> None:  # pragma: no cover
    # runs in the forked process (coverage does not follow it)
    die_with_parent(parent_pid)
    # Ctrl-C reaches the whole process group: the parent decides (and kills us).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        out = ("ok", fn(*args, **kwargs))
    except BaseException as exc:
        out = ("error", exc)
    try:
        conn.send(out)
    except Exception as exc:  # an unpicklable result or exception: say what it was
        conn.send(("error", MeshgenError(f"{type(exc).__name__}: {exc} (from {out[1]!r})")))
    finally:
        conn.close()


class ForkedCall:
    """``fn(*args, **kwargs)`` computed in a forked child process while the caller goes on.

    The child sees the caller's memory as it was at the fork (copy on write) and sends the
    pickled result back, so :meth:`result` returns what calling ``fn`` here would have
    returned, bit for bit, and raises what it would have raised. Where forking is not
    possible (:func:`can_fork`) the call is made in this process by :meth:`result`. Use it
    as a context manager: leaving the block kills and reaps a child whose result was not
    collected (the caller failed first), as does dropping the object; the kernel kills it
    too if the caller dies outright (:func:`die_with_parent`).

    Parameters
    ----------
    fn : callable
        Must not rely on side effects in this process (they stay in the child).
    *args, **kwargs
        Its arguments.

    Examples
    --------
    >>> with ForkedCall(sum, [1, 2, 3]) as job:
    ...     job.result()
    6
    """

    def __init__(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        self._call = (fn, args, kwargs)
        self._proc = None
        self._conn = None
        self._owner = os.getpid()  # a later fork's copy of this object must not close it
        if not can_fork():
            return
        # unflushed output would be written twice, once by the child when it exits
        sys.stdout.flush()
        sys.stderr.flush()
        ctx = mp.get_context("fork")
        self._conn, child = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_forked_child, args=(child, os.getpid(), fn, args, kwargs))
        self._proc.start()
        child.close()

    def result(self) -> Any:
        """The call's return value (waits for the child); raises the call's exception.

        Raises
        ------
        MeshgenError
            The child died without an answer (killed, out of memory, a crash in C code).
        """
        fn, args, kwargs = self._call
        if self._proc is None:
            return fn(*args, **kwargs)
        if self._conn is None:
            raise MeshgenError("ForkedCall.result: the result was collected (or closed) already")
        try:
            status, payload = self._conn.recv()
            self._proc.join(timeout=10.0)  # it exits right after sending
        except EOFError:
            self._proc.join()
            name = getattr(fn, "__qualname__", repr(fn))
            raise MeshgenError(
                f"the child process computing {name} died (exit code {self._proc.exitcode})"
            ) from None
        finally:
            self.close()
        if status != "ok":
            raise payload
        return payload

    def close(self) -> None:
        """Kill (if still running) and reap the child; idempotent."""
        if os.getpid() != getattr(self, "_owner", None):
            return
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.kill()
            self._proc.join()

    def __del__(self) -> None:
        # a call dropped uncollected (the caller failed before asking) ends its child
        self.close()

    def __enter__(self) -> ForkedCall:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
