"""Lay out panels (rendered 3D views or matplotlib plots) into one PNG."""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eidors_bridge.figures._output import new_figure, save_figure

__all__ = ["ColourBar", "Panel", "compose", "panel_pixels"]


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


def panel_pixels(size: tuple[int, int], n: int, ncols: int | None = None) -> tuple[int, int]:
    """Pixel size to render each of ``n`` panels at, for a figure of ``size``."""
    rows, cols = _grid(n, ncols)
    return max(int(size[0] / cols * 0.95), 64), max(int(size[1] / rows * 0.82), 64)


def compose(
    panels: Sequence[Panel],
    path: str | os.PathLike,
    size: tuple[int, int],
    title: str = "",
    ncols: int | None = None,
) -> Path:
    """Write the panels as one PNG of exactly ``size`` pixels, atomically."""
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Patch

    rows, cols = _grid(len(panels), ncols)
    fig = new_figure(size)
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
            cb = p.colourbar
            norm = LogNorm(*cb.clim) if cb.log_scale else Normalize(*cb.clim)
            sm = ScalarMappable(norm=norm, cmap=colormaps[cb.cmap])
            bar = fig.colorbar(sm, ax=ax, fraction=0.046, pad=0.02)
            bar.set_label(cb.label, fontsize=8)
            bar.ax.tick_params(labelsize=7)
        if p.legend:
            handles = [Patch(facecolor=c, edgecolor="k", linewidth=0.3, label=lab)
                       for lab, c in p.legend]  # fmt: skip
            ax.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.8)
    with warnings.catch_warnings():  # a crowded layout is still better than none
        warnings.simplefilter("ignore", UserWarning)
        fig.tight_layout(rect=(0, 0, 1, 0.95 if title else 1))
    return save_figure(fig, path)
