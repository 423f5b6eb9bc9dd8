"""A time series of images as tiled axial slices, and as an animated GIF.

Every frame is sampled on the same grid (the point location is done once) and drawn on
one colour scale, so frames compare directly.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eidors_bridge.figures._meshdata import mesh_data
from eidors_bridge.figures._output import FigureError, new_figure, save_figure
from eidors_bridge.figures._style import DIVERGING_CMAP
from eidors_bridge.figures.sampling import AxialSlice, TetLocator, axial_slice
from meshgen.io.atomic import atomic_path
from meshgen.types import TetMesh
from solver.model import ForwardModel

__all__ = ["animate_time_series", "plot_time_series", "sample_frames"]

log = logging.getLogger(__name__)


def _frames_matrix(frames, n_elems: int) -> np.ndarray:
    arr = np.asarray(frames, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != n_elems:
        raise FigureError(f"frames must be (n_frames, n_elems) with n_elems = {n_elems}, got "
                          f"{arr.shape}")  # fmt: skip
    return arr


def sample_frames(mesh: TetMesh | ForwardModel, frames, z: Sequence[float], n_pixels: int = 96,
                  ) -> list[AxialSlice]:  # fmt: skip
    """Axial slices of every frame at each height: ``data`` is ``(ny, nx, n_frames)``."""
    md = mesh_data(mesh)
    f = _frames_matrix(frames, md.elems.shape[0])
    loc = TetLocator.from_mesh(md.nodes, md.elems)
    return [axial_slice(md.nodes, md.elems, f.T, zz, n_pixels=n_pixels, locator=loc) for zz in z]


def _setup(mesh, frames, z, labels, clim):
    md = mesh_data(mesh)
    f = _frames_matrix(frames, md.elems.shape[0])
    if z is None:
        z = [0.5 * float(md.nodes[:, 2].min() + md.nodes[:, 2].max())]
    z = [float(v) for v in np.atleast_1d(z)]
    labels = list(labels) if labels is not None else [f"frame {i + 1}" for i in range(len(f))]
    if len(labels) != len(f):
        raise FigureError(f"{len(labels)} labels for {len(f)} frames")
    if clim is None:
        vmax = float(np.nanmax(np.abs(f))) or 1.0
        clim = (-vmax, vmax)
    return md, f, z, labels, clim


def _draw_slice(ax, sl: AxialSlice, k: int, cmap: str, clim):
    ext = tuple(1000.0 * np.asarray(sl.extent))
    im = ax.imshow(np.ma.masked_invalid(sl.data[:, :, k]), origin="lower", extent=ext, cmap=cmap,
                   vmin=clim[0], vmax=clim[1], interpolation="nearest")  # fmt: skip
    ax.invert_xaxis()  # radiological: the patient's right on the image left
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    return im


def plot_time_series(
    mesh: TetMesh | ForwardModel,
    frames: Sequence[np.ndarray] | np.ndarray,
    path: str | os.PathLike,
    *,
    z: float | Sequence[float] | None = None,
    labels: Sequence[str] | None = None,
    unit: str = "Δσ [S/m]",
    cmap: str = DIVERGING_CMAP,
    clim: tuple[float, float] | None = None,
    max_frames: int = 24,
    n_pixels: int = 96,
    tile_px: int = 240,
) -> Path:
    """Tiles of axial slices, one per frame (and per height), on one colour scale.

    Parameters
    ----------
    mesh : TetMesh or ForwardModel
        The mesh the frames live on (metres).
    frames : sequence of ndarray of shape (n_elems,), or ndarray (n_frames, n_elems)
    path : path-like
        Output PNG, written atomically.
    z : float or sequence of float, optional
        Slice heights, metres; default the mesh's mid-height. One height tiles the frames
        in a near-square grid; several give one row per height.
    labels : sequence of str, optional
        Frame labels (default ``frame 1`` ...).
    unit : str
        Colour bar label.
    cmap : str
    clim : (float, float), optional
        Default symmetric ``±max|value|`` over all frames.
    max_frames : int
        More frames than this are thinned evenly.
    n_pixels : int
        Slice resolution along the longer side.
    tile_px : int
        Approximate tile size in pixels.

    Returns
    -------
    Path
    """
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    md, f, z, labels, clim = _setup(mesh, frames, z, labels, clim)
    keep = np.unique(np.round(np.linspace(0, len(f) - 1, min(len(f), max_frames))).astype(int))
    slices = sample_frames(md, f[keep], z, n_pixels)
    n = keep.size
    if len(z) == 1:
        cols = math.ceil(math.sqrt(n))
        rows = math.ceil(n / cols)
        cells = [(0, k) for k in range(n)]
    else:
        cols, rows = n, len(z)
        cells = [(r, k) for r in range(rows) for k in range(n)]
    fig = new_figure((int(cols * tile_px + 120), int(rows * tile_px * 0.8 + 60)))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for i, (r, k) in enumerate(cells):
        ax = axes.ravel()[i] if len(z) == 1 else axes[r, k]
        ax.set_axis_on()
        _draw_slice(ax, slices[r], k, cmap, clim)
        title = labels[keep[k]] if len(z) == 1 or r == 0 else ""
        ax.set_title(title, fontsize=8)
        if len(z) > 1 and k == 0:
            ax.set_ylabel(f"z = {z[r] * 1000:.0f} mm", fontsize=8)
    sm = ScalarMappable(norm=Normalize(*clim), cmap=colormaps[cmap])
    bar = fig.colorbar(sm, ax=axes.ravel().tolist(), fraction=0.03, pad=0.02)
    bar.set_label(unit, fontsize=8)
    where = f"z = {z[0] * 1000:.0f} mm" if len(z) == 1 else f"{len(z)} heights"
    fig.suptitle(f"{len(f)} frames ({n} shown), axial slices at {where}, patient's right on "
                 "the left", fontsize=10)  # fmt: skip
    return save_figure(fig, path)


def animate_time_series(
    mesh: TetMesh | ForwardModel,
    frames: Sequence[np.ndarray] | np.ndarray,
    path: str | os.PathLike,
    *,
    z: float | Sequence[float] | None = None,
    labels: Sequence[str] | None = None,
    unit: str = "Δσ [S/m]",
    cmap: str = DIVERGING_CMAP,
    clim: tuple[float, float] | None = None,
    fps: float = 5.0,
    n_pixels: int = 96,
    tile_px: int = 260,
) -> Path | None:
    """An animated GIF of the frames (slices at each height side by side).

    Same parameters as :func:`plot_time_series`, plus ``fps`` (frames per second).

    Returns
    -------
    Path or None
        ``path``, or ``None`` (with a logged warning) when Pillow is not installed.
    """
    try:
        import PIL  # noqa: F401
        from matplotlib.animation import PillowWriter
    except ImportError:
        log.warning("Pillow is not installed: no animated GIF (the tiled PNG has the frames)")
        return None
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    md, f, z, labels, clim = _setup(mesh, frames, z, labels, clim)
    slices = sample_frames(md, f, z, n_pixels)
    fig = new_figure((int(len(z) * tile_px + 110), int(tile_px * 0.85 + 40)))
    axes = fig.subplots(1, len(z), squeeze=False)[0]
    sm = ScalarMappable(norm=Normalize(*clim), cmap=colormaps[cmap])
    fig.colorbar(sm, ax=list(axes), fraction=0.04, pad=0.02).set_label(unit, fontsize=8)
    writer = PillowWriter(fps=fps)
    with atomic_path(path, suffix=".gif") as tmp:
        with writer.saving(fig, str(tmp), dpi=fig.dpi):
            for k in range(len(f)):
                for ax, sl, zz in zip(axes, slices, z, strict=True):
                    ax.clear()
                    _draw_slice(ax, sl, k, cmap, clim)
                    ax.set_title(f"{labels[k]}, z = {zz * 1000:.0f} mm", fontsize=8)
                writer.grab_frame()
    return Path(path)
