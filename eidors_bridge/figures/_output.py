"""Atomic PNG output and the error type of :mod:`eidors_bridge.figures`."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from eidors_bridge.errors import BridgeError

__all__ = ["FigureError", "atomic_output", "new_figure", "save_figure"]


class FigureError(BridgeError, RuntimeError):
    """A figure could not be made: bad input arrays, or no off-screen OpenGL context."""


@contextmanager
def atomic_output(path: str | os.PathLike, suffix: str = ".png") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; move it onto ``path`` when the block ends.

    The temporary file is removed if the block raises, so a failed figure never leaves a
    truncated PNG behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def new_figure(size: tuple[int, int], dpi: int = 100):
    """A matplotlib ``Figure`` of ``size`` pixels on the Agg canvas.

    Made without :mod:`matplotlib.pyplot`, so no global backend or figure registry is
    touched (safe in a CLI, in tests and next to a user's interactive session).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Save a matplotlib figure as PNG atomically (exactly its pixel size); returns ``path``."""
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", dpi=fig.dpi)
    return Path(path)
