"""Lay out panels (rendered 3D views or matplotlib plots) into one PNG.

Two layouts: ``"fixed"`` places every panel, title and colour bar at pixel positions
computed here (no text measuring, one draw), so a picture rendered at
:func:`panel_pixels` is shown one to one; ``"tight"`` lets matplotlib's tight layout fit
panels with axis ticks and labels (it measures every text and costs a second draw).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LogNorm, Normalize
from matplotlib.patches import Patch

from eidors_bridge.figures._output import FigureError, new_figure, save_figure

__all__ = ["LAYOUTS", "ColourBar", "Panel", "compose", "panel_pixels"]

#: The layouts of :func:`compose`.
LAYOUTS = ("fixed", "tight")

# Fixed layout, pixels: the figure title band, a panel's title band, the margin around a
# panel's picture, and the strip right of a picture that holds its colour bar (bar, tick
# labels such as "-1000" and the rotated label).
_TITLE_PX = 36
_PANEL_TITLE_PX = 24
_MARGIN_PX = 4
_BAR_STRIP_PX = 96
_BAR_WIDTH_PX = 16


@dataclass(frozen=True)
class ColourBar:
    """A colour bar: map name, value limits, label with units, optional log scale."""

    cmap: str
    clim: tuple[float, float]
    label: str
    log_scale: bool = False


@dataclass(frozen=True, eq=False)
class Panel:
    """One panel: an RGB ``image`` or a ``draw(ax)`` callback, a title and its keys."""

    title: str
    image: np.ndarray | None = None
    draw: Callable | None = None
    colourbar: ColourBar | None = None
    legend: Sequence[tuple[str, tuple[float, float, float]]] = field(default_factory=tuple)


def _grid(n: int, ncols: int | None) -> tuple[int, int]:
    cols = ncols or min(n, 3)
    return math.ceil(n / cols), cols


def panel_pixels(
    size: tuple[int, int], n: int, ncols: int | None = None, bar_columns: int = 0
) -> tuple[int, int]:
    """Pixel size to render each of ``n`` panels at, for a figure of ``size``.

    The picture box of one panel of the ``"fixed"`` layout of :func:`compose` with a
    title, when ``bar_columns`` grid columns hold a panel with a colour bar (each such
    column is wider by the bar's strip); a picture of this size is drawn one to one.
    """
    rows, cols = _grid(n, ncols)
    cell_w = (size[0] - bar_columns * _BAR_STRIP_PX) / cols
    cell_h = (size[1] - _TITLE_PX) / rows
    return (max(int(cell_w) - 2 * _MARGIN_PX, 64),
            max(int(cell_h) - _PANEL_TITLE_PX - _MARGIN_PX, 64))  # fmt: skip


def _legend(ax, p: Panel) -> None:
    if p.legend:
        handles = [Patch(facecolor=c, edgecolor="k", linewidth=0.3, label=lab)
                   for lab, c in p.legend]  # fmt: skip
        ax.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.8)


def _bar(fig, cb: ColourBar, **where):
    norm = LogNorm(*cb.clim) if cb.log_scale else Normalize(*cb.clim)
    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=colormaps[cb.cmap]), **where)
    bar.set_label(cb.label, fontsize=8)
    bar.ax.tick_params(labelsize=7)
    return bar


def _fixed(
    fig, panels: Sequence[Panel], size: tuple[int, int], title: str, cols: int
) -> list[tuple[np.ndarray, int, int]]:
    """Place the panels at pixel positions (see :func:`panel_pixels`).

    Returns the pictures of exactly their box's size, ``(image, left, top)`` pixels, to
    be copied beneath the figure's artists (see
    :func:`~eidors_bridge.figures._output.save_figure`).
    """
    w_px, h_px = size
    barred = {i % cols for i, p in enumerate(panels) if p.colourbar is not None}
    box_w, box_h = panel_pixels(size, len(panels), cols, len(barred))
    top = _TITLE_PX if title else _MARGIN_PX
    rows = math.ceil(len(panels) / cols)
    cell_h = (h_px - top) / rows
    # left edge of each column: wider columns where a colour bar sits
    widths = [box_w + 2 * _MARGIN_PX + (_BAR_STRIP_PX if c in barred else 0) for c in range(cols)]
    spare = (w_px - sum(widths)) / cols  # the integer rounding of panel_pixels, spread
    lefts = np.concatenate([[0.0], np.cumsum(np.add(widths, spare))])

    def rect(x: float, y: float, w: float, h: float) -> tuple[float, float, float, float]:
        # pixels from the top left -> figure fraction from the bottom left
        return x / w_px, 1.0 - (y + h) / h_px, w / w_px, h / h_px

    if title:
        fig.text(0.5, 1.0 - 0.5 * _TITLE_PX / h_px, title, fontsize=12, ha="center", va="center")
    pictures: list[tuple[np.ndarray, int, int]] = []
    for i, p in enumerate(panels):
        r, c = divmod(i, cols)
        x = lefts[c] + _MARGIN_PX + 0.5 * spare
        y = top + r * cell_h + _PANEL_TITLE_PX
        bh = min(box_h, cell_h - _PANEL_TITLE_PX - _MARGIN_PX)
        ax = fig.add_axes(rect(x, y, box_w, bh))
        ax.set_anchor("N")  # a picture of another aspect sits right below its title
        fig.text((x + 0.5 * box_w) / w_px, 1.0 - (y - 0.5 * _PANEL_TITLE_PX) / h_px, p.title,
                 fontsize=9, ha="center", va="center")  # fmt: skip
        if p.image is not None:
            ax.set_axis_off()
            # a picture of its box's size is copied into the drawn figure (matplotlib's
            # image path converts, resamples and blends it: most of a figure's draw)
            copied = (
                p.image.dtype == np.uint8
                and p.image.shape[:2] == (int(bh), box_w)
                and round(x) + box_w <= w_px
                and round(y) + int(bh) <= h_px
            )
            if copied:
                pictures.append((np.asarray(p.image), round(x), round(y)))
            else:
                ax.imshow(p.image, interpolation="antialiased")
        if p.draw is not None:
            p.draw(ax)
        if p.colourbar is not None:
            cax = fig.add_axes(rect(x + box_w + 8, y + 0.05 * bh, _BAR_WIDTH_PX, 0.9 * bh))
            _bar(fig, p.colourbar, cax=cax)
        _legend(ax, p)
    return pictures


def _tight(fig, panels: Sequence[Panel], title: str, rows: int, cols: int) -> None:
    if title:
        fig.suptitle(title, fontsize=12)
    for i, p in enumerate(panels):
        ax = fig.add_subplot(rows, cols, i + 1)
        if p.image is not None:
            ax.imshow(p.image, interpolation="antialiased")
            ax.set_axis_off()
        if p.draw is not None:
            p.draw(ax)
        ax.set_title(p.title, fontsize=9)
        if p.colourbar is not None:
            _bar(fig, p.colourbar, ax=ax, fraction=0.046, pad=0.02)
        _legend(ax, p)
    with warnings.catch_warnings():  # a crowded layout is still better than none
        warnings.simplefilter("ignore", UserWarning)
        fig.tight_layout(rect=(0, 0, 1, 0.95 if title else 1))


def compose(
    panels: Sequence[Panel],
    path: str | os.PathLike,
    size: tuple[int, int],
    title: str = "",
    ncols: int | None = None,
    layout: str = "tight",
) -> Path:
    """Write the panels as one PNG of exactly ``size`` pixels, atomically.

    Parameters
    ----------
    panels : sequence of Panel
    path : path-like
    size : (int, int)
        Width and height in pixels.
    title : str
    ncols : int, optional
        Grid columns (default up to 3).
    layout : {"tight", "fixed"}
        ``"fixed"`` for panels without axis ticks or labels (rendered pictures, images
        with their axes off): pictures of :func:`panel_pixels` are shown one to one and the
        figure is drawn once; ``"tight"`` fits panels with ticks and labels.

    Raises
    ------
    FigureError
        An unknown layout.
    """
    if layout not in LAYOUTS:
        raise FigureError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    rows, cols = _grid(len(panels), ncols)
    fig = new_figure(size)
    if layout == "fixed":
        return save_figure(fig, path, pictures=_fixed(fig, panels, size, title, cols))
    _tight(fig, panels, title, rows, cols)
    return save_figure(fig, path)
