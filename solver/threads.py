"""One helper thread for a one-shot job (the cold forward solve's overlapping stages)."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

__all__ = ["start_thread"]


def start_thread(fn: Callable[..., Any], *args: Any) -> Future:
    """Run ``fn(*args)`` in a new thread; its result (or exception) is ``.result()``.

    Worth it only for work that releases the GIL (ctypes calls such as PARDISO's, large
    numpy loops), beside other work of the calling thread; the thread ends with ``fn``.

    Examples
    --------
    >>> start_thread(sum, [1, 2, 3]).result()
    6
    """
    ex = ThreadPoolExecutor(max_workers=1)
    try:
        return ex.submit(fn, *args)
    finally:
        ex.shutdown(wait=False)
