"""Stage progress for long commands: a bar per stage on a terminal, log lines elsewhere.

>>> import io
>>> s = Stages(["read", "mesh"], stream=io.StringIO())
>>> with s.stage("read"):
...     pass
>>> list(s.timings), list(s.cpu)
(['read'], ['read'])
"""

from __future__ import annotations

import logging
import resource
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import IO

__all__ = ["Stages", "cpu_seconds", "format_table"]

log = logging.getLogger(__name__)

_BAR = 24


class Stages:
    """Announce and time the stages of one job.

    Parameters
    ----------
    names : sequence of str
        The planned stages, in order (for the ``k/n`` count and the bar).
    stream : file, optional
        Where the bar goes (default ``sys.stderr``); ``None`` silences it.
    """

    def __init__(self, names: Sequence[str], stream: IO[str] | None = sys.stderr) -> None:
        self.names = list(names)
        self.stream = stream
        self.timings: dict[str, float] = {}
        #: CPU seconds per stage: this process and the children it reaped in the stage (a
        #: shared machine stretches the wall times; this is what the stage itself cost)
        self.cpu: dict[str, float] = {}
        self._t0 = time.perf_counter()

    def _bar(self, done: int) -> str:
        n = max(len(self.names), 1)
        filled = round(_BAR * done / n)
        return "[" + "#" * filled + "." * (_BAR - filled) + f"] {done}/{n}"

    def _show(self, text: str, final: bool) -> None:
        if self.stream is None:
            return
        tty = getattr(self.stream, "isatty", lambda: False)()
        if tty:
            self.stream.write("\r\033[K" + text + ("\n" if final else ""))
        elif final:
            self.stream.write(text + "\n")
        self.stream.flush()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time one stage; on failure the bar says which stage failed."""
        done = len(self.timings)
        self._show(f"{self._bar(done)} {name} ...", final=False)
        t0, c0 = time.perf_counter(), cpu_seconds()
        try:
            yield
        except BaseException:
            self._show(
                f"{self._bar(done)} {name} FAILED after {time.perf_counter() - t0:.1f} s",
                final=True,
            )
            raise
        dt = time.perf_counter() - t0
        self.timings[name] = dt
        self.cpu[name] = cpu_seconds() - c0
        log.info("stage %s done in %.2f s", name, dt)
        self._show(f"{self._bar(done + 1)} {name} {dt:.1f} s", final=True)

    @property
    def total(self) -> float:
        """Seconds since the job started."""
        return time.perf_counter() - self._t0


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and of its reaped children."""
    own, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def format_table(rows: Sequence[tuple[str, str]], title: str = "") -> str:
    """Two aligned columns, for the summary printed at the end of a job.

    >>> print(format_table([("tets", "55,000"), ("time", "12 s")]))
    tets  55,000
    time  12 s
    """
    width = max((len(k) for k, _ in rows), default=0)
    lines = [title] if title else []
    lines += [f"{k:<{width}}  {v}" for k, v in rows]
    return "\n".join(lines)
