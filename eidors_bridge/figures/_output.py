"""Figure canvases, atomic PNG output and the error type of :mod:`eidors_bridge.figures`."""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eidors_bridge.errors import BridgeError
from meshgen.io.atomic import atomic_path

__all__ = ["PNG_LEVEL", "FigureError", "new_figure", "png_bytes", "save_figure"]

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
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(png_bytes(rgb))
    return Path(path)


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))


def png_bytes(rgb: np.ndarray, level: int = PNG_LEVEL) -> bytes:
    """An RGB picture ``(h, w, 3)`` uint8 as the bytes of a PNG file.

    Every row with the PNG "Up" filter (its difference from the row above, one vectorised
    subtraction), then zlib at ``level``: figures are mostly flat areas, which the filter
    turns into runs of zeros. Files about as small as Pillow's at the same level, at less
    than half its encoding time (its adaptive filters try every filter on every row).
    Level 1 is a quarter of the encoding time of the default 6 for files about a third
    larger (the build writes eight figures).

    Raises
    ------
    FigureError
        Not an ``(h, w, 3)`` uint8 array.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or 0 in rgb.shape[:2]:
        raise FigureError(f"expected an RGB picture (h, w, 3) of uint8, got {rgb.dtype} "
                          f"{rgb.shape}")  # fmt: skip
    h, w, _ = rgb.shape
    rows = rgb.reshape(h, 3 * w)
    raw = np.empty((h, 3 * w + 1), dtype=np.uint8)
    raw[:, 0] = 2  # filter type "Up"; the first row's "above" is zeros
    raw[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])  # modulo 256, as PNG wants
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)  # 8 bits, RGB, no interlace
    return b"".join((
        b"\x89PNG\r\n\x1a\n", _chunk(b"IHDR", header),
        _chunk(b"IDAT", zlib.compress(raw, level)), _chunk(b"IEND", b""),
    ))  # fmt: skip
