"""Figure canvases, atomic PNG output and the error type of :mod:`eidors_bridge.figures`."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from eidors_bridge.errors import BridgeError
from meshgen.io.atomic import atomic_path

__all__ = ["PNG_LEVEL", "FigureError", "new_figure", "save_figure"]

#: zlib level of the PNGs :func:`save_figure` writes.
PNG_LEVEL = 1


class FigureError(BridgeError, RuntimeError):
    """A figure could not be made: bad input arrays, or no off-screen OpenGL context."""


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


def save_figure(
    fig,
    path: str | os.PathLike,
    *,
    pictures: Sequence[tuple[np.ndarray, int, int]] = (),
) -> Path:
    """Save a matplotlib figure as PNG atomically (exactly its pixel size); returns ``path``.

    A failed save leaves no truncated PNG (:func:`meshgen.io.atomic.atomic_path`).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        From :func:`new_figure`.
    path : path-like
    pictures : sequence of (ndarray, int, int)
        RGB pictures ``(h, w, 3)`` uint8 copied into the figure's pixels beneath all its
        artists (texts, legends, labels), their top left corner at pixel ``(left, top)``:
        a picture shown one to one costs a copy instead of matplotlib's image path
        (conversion, resampling, blending: most of a figure's draw).
    """
    if pictures:
        renderer = fig.canvas.get_renderer()
        renderer.clear()
        buf = np.asarray(renderer.buffer_rgba())
        face = np.asarray(fig.get_facecolor())
        buf[...] = np.round(255 * face).astype(np.uint8)
        for img, left, top in pictures:
            h, w = img.shape[:2]
            buf[top : top + h, left : left + w, :3] = img[..., :3]
        # the figure over the pictures, without its background patch (painted above)
        fig.patch.set_visible(False)
        try:
            fig.draw(renderer)
        finally:
            fig.patch.set_visible(True)
    else:
        fig.canvas.draw()
    # written as RGB: the figures are opaque, and an alpha channel is a quarter more to
    # filter and compress
    rgb = np.ascontiguousarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])
    with atomic_path(path) as tmp:
        # zlib level 1: a quarter of the encoding time of the default 6 for files about
        # a third larger (the build writes eight figures)
        Image.fromarray(rgb).save(tmp, format="png", compress_level=PNG_LEVEL)
    return Path(path)
