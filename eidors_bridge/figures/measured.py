"""Figures of a measured-data reconstruction: the global signal with the chosen frames,
and images at the ring plane with the model's lung outlines drawn over them (for a 3D-2D
slab model: the one image of the slab, :func:`plane_slice`).

Slices are in the radiological view of :mod:`eidors_bridge.figures` (patient's right on
the image left, anterior up).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.tri import Triangulation

from eidors_bridge.figures._output import FigureError, new_figure, save_figure
from eidors_bridge.figures._style import DIVERGING_CMAP
from eidors_bridge.figures.sampling import AxialSlice, TetLocator, axial_slice, sample_elements
from solver.model import ForwardModel

__all__ = ["plane_slice", "plot_global_signal", "plot_ring_images"]


def plane_slice(
    model: ForwardModel, values: np.ndarray, *, z: float = 0.0, n_pixels: int = 120
) -> AxialSlice:
    """Cell values of a 2D triangle mesh on a regular grid (NaN outside the mesh).

    Parameters
    ----------
    model : ForwardModel
        2D model (a 3D-2D slab model's reconstruction mesh).
    values : ndarray of shape (n_cells,) or (n_cells, k)
    z : float
        Height the plane stands for (the slab's), recorded in the slice.
    n_pixels : int
        Pixels along the longer side.

    Returns
    -------
    AxialSlice

    Raises
    ------
    FigureError
        Not a 2D model, or values of the wrong length.
    """
    if model.dim != 2:
        raise FigureError(f"plane_slice needs a 2D model, got a {model.dim}D one")
    v = np.asarray(values, dtype=float)
    if v.shape[0] != model.n_elems:
        raise FigureError(f"{v.shape[0]} values for {model.n_elems} cells")
    lo, hi = model.nodes.min(axis=0), model.nodes.max(axis=0)
    step = float((hi - lo).max()) / n_pixels
    x = np.arange(lo[0] + step / 2, hi[0], step)
    y = np.arange(lo[1] + step / 2, hi[1], step)
    gx, gy = np.meshgrid(x, y)
    tri = Triangulation(model.nodes[:, 0], model.nodes[:, 1], model.elems)
    cell = np.asarray(tri.get_trifinder()(gx, gy))
    flat = v.reshape(v.shape[0], -1)
    data = np.where((cell >= 0)[..., None], flat[np.maximum(cell, 0)], np.nan)
    return AxialSlice(data if v.ndim > 1 else data[..., 0], x, y, float(z))


def plot_global_signal(
    g: np.ndarray,
    path: str | os.PathLike,
    *,
    frame_rate: float | None = None,
    ref: np.ndarray | None = None,
    data: np.ndarray | None = None,
    troughs: np.ndarray | None = None,
    peaks: np.ndarray | None = None,
    title: str = "global signal",
) -> Path:
    """The global signal over the recording, reference and data frames marked.

    Parameters
    ----------
    g : ndarray of shape (n_frames,)
        :func:`eidors_bridge.measured.breathing.global_signal` of the whole file.
    path : path-like
        Output PNG.
    frame_rate : float, optional
        Frames per second: the x axis in seconds instead of frame numbers.
    ref, data, troughs, peaks : ndarray of int, optional
        Frame numbers to mark.
    title : str

    Returns
    -------
    Path
    """
    g = np.asarray(g, dtype=float).ravel()
    t = np.arange(g.size) / frame_rate if frame_rate else np.arange(g.size, dtype=float)
    fig = new_figure((900, 320))
    ax = fig.add_subplot(111)
    ax.plot(t, 100 * g, color="0.3", lw=1.0, label="global signal")
    if data is not None and len(data):
        ax.plot(t[data], 100 * g[data], ".", color="tab:orange", ms=4, label="data frames")
    if ref is not None and len(ref):
        ax.plot(t[ref], 100 * g[ref], "o", mfc="none", color="tab:blue", ms=6, label="reference")
    for idx, mark, name in ((troughs, "v", "end-expiration"), (peaks, "^", "end-inspiration")):
        if idx is not None and len(idx):
            ax.plot(t[idx], 100 * g[idx], mark, color="k", ms=4, label=name)
    ax.set_xlabel("time [s]" if frame_rate else "frame")
    ax.set_ylabel("mean relative change [%]")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_ring_images(
    coarse: ForwardModel,
    images: Sequence[np.ndarray],
    path: str | os.PathLike,
    *,
    z: Sequence[float],
    labels: Sequence[str],
    fine: ForwardModel | None = None,
    unit: str = "Δσ",
    n_pixels: int = 120,
    tile_px: int = 260,
) -> Path:
    """Axial slices of several images (columns) at several heights (rows).

    Each column has its own symmetric colour scale (99th percentile of ``|value|`` over
    its slices). With ``fine`` holding ``right_lung`` / ``left_lung`` regions their
    outlines are drawn in black.

    Parameters
    ----------
    coarse : ForwardModel
        The mesh the images live on; a 2D (3D-2D slab) mesh gives one row, its slab.
    images : sequence of ndarray of shape (n_coarse,)
    path : path-like
    z : sequence of float
        Slice heights, metres (a 2D mesh: only the first, the slab height, is used).
    labels : sequence of str
        Column titles.
    fine : ForwardModel, optional
    unit : str
    n_pixels, tile_px : int

    Returns
    -------
    Path
    """
    imgs = [np.asarray(x, dtype=float).ravel() for x in images]
    if len(labels) != len(imgs) or not imgs:
        raise FigureError(f"{len(labels)} labels for {len(imgs)} images")
    if any(x.size != coarse.n_elems for x in imgs):
        raise FigureError(f"images must have {coarse.n_elems} values (the coarse elements)")
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    stack = np.column_stack(imgs)
    if coarse.dim == 2:
        slices = [plane_slice(coarse, stack, z=float(z[0]), n_pixels=n_pixels)]
    else:
        loc = TetLocator.from_mesh(coarse.nodes, coarse.elems)
        slices = [
            axial_slice(coarse.nodes, coarse.elems, stack, zz, n_pixels=n_pixels, locator=loc)
            for zz in z
        ]
    lung = None
    if fine is not None and all(k in fine.regions for k in ("right_lung", "left_lung")):
        lab = np.zeros(fine.n_elems)
        lab[fine.regions["right_lung"]] = 1.0
        lab[fine.regions["left_lung"]] = 2.0
        floc = TetLocator.from_mesh(fine.nodes, fine.elems)
        lung = []
        for sl in slices:
            gx, gy = np.meshgrid(sl.x, sl.y)
            pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, sl.z)])
            raw = sample_elements(fine.nodes, fine.elems, lab, pts, floc)
            lung.append(np.nan_to_num(raw).reshape(gx.shape))
    rows, cols = len(slices), len(imgs)
    fig = new_figure((int(cols * tile_px + 40), int(rows * tile_px * 0.8 + 120)))
    axes = fig.subplots(rows, cols, squeeze=False)
    for c in range(cols):
        vals = np.concatenate([s.data[:, :, c][np.isfinite(s.data[:, :, c])] for s in slices])
        vmax = float(np.percentile(np.abs(vals), 99)) if vals.size else 1.0
        vmax = vmax or 1.0
        for r, sl in enumerate(slices):
            ax = axes[r, c]
            ext = tuple(1000.0 * np.asarray(sl.extent))
            ax.imshow(
                np.ma.masked_invalid(sl.data[:, :, c]),
                origin="lower",
                extent=ext,
                cmap=DIVERGING_CMAP,
                vmin=-vmax,
                vmax=vmax,
                interpolation="nearest",
            )
            if lung is not None:
                xs, ys = 1000.0 * sl.x, 1000.0 * sl.y
                for level in (0.5, 1.5):
                    if (lung[r] > level).any() and (lung[r] < level).any():
                        ax.contour(xs, ys, lung[r], levels=[level], colors="k", linewidths=0.7)
            ax.invert_xaxis()
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(labels[c], fontsize=8)
            if c == 0:
                ax.set_ylabel(f"z = {sl.z * 1000:.0f} mm", fontsize=8)
            ax.text(0.02, 0.5, "R", transform=ax.transAxes, fontsize=7, va="center")
            ax.text(0.5, 0.97, "A", transform=ax.transAxes, fontsize=7, ha="center", va="top")
        sm = ScalarMappable(norm=Normalize(-vmax, vmax), cmap=colormaps[DIVERGING_CMAP])
        bar = fig.colorbar(
            sm, ax=list(axes[:, c]), location="bottom", fraction=0.04, pad=0.03, shrink=0.85
        )
        bar.ax.tick_params(labelsize=6)
        bar.set_label(unit, fontsize=7)
    fig.suptitle("patient's right on the left, anterior up; black: model lungs", fontsize=9)
    return save_figure(fig, path)
