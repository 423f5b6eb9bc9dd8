"""Segmentation overlay on CT slices (cf. the paper's Fig. 3).

Three orthogonal slices through one point, shown in the radiological convention: axial
and coronal slices with the patient's right on the image left, the sagittal slice seen
from the patient's left (anterior on the image left). Orientation letters sit on the
image edges.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import Normalize

from eidors_bridge.figures._compose import ColourBar, Panel, compose
from eidors_bridge.figures._output import FigureError
from eidors_bridge.figures._style import CT_CMAP, CT_WINDOW, region_colour, region_name
from meshgen import labels as L
from meshgen.types import Volume

__all__ = ["plot_segmentation"]

#: Overlay opacity per label; soft tissue faint so the CT stays readable.
_ALPHA = {L.SOFT_TISSUE: 0.12}
_MAX_LEGEND = 8


def _axis_coords(vol: Volume) -> list[np.ndarray]:
    """Voxel-centre RAS coordinates (mm) along each axis (axis-aligned part of the affine)."""
    return [vol.affine[a, 3] + vol.affine[a, a] * np.arange(n) for a, n in enumerate(vol.shape)]


def _overlay(lab: np.ndarray, alpha: float) -> np.ndarray:
    rgba = np.zeros((*lab.shape, 4))
    for v in np.unique(lab):
        if v == L.OUTSIDE:
            continue
        sel = lab == v
        rgba[sel, :3] = region_colour(int(v))
        rgba[sel, 3] = _ALPHA.get(int(v), alpha)
    return rgba


def _composite(
    hu: np.ndarray, lab: np.ndarray | None, window: tuple[float, float], alpha: float
) -> np.ndarray:
    """The CT slice in grey with the labels blended over it, RGB uint8 (one picture for
    matplotlib instead of a colour-mapped slice and a float RGBA overlay to blend)."""
    grey = colormaps[CT_CMAP](Normalize(*window, clip=True)(hu))[..., :3]
    if lab is None:
        return np.round(255 * grey).astype(np.uint8)
    over = _overlay(lab, alpha)
    a = over[..., 3:]
    return np.round(255 * (grey * (1 - a) + over[..., :3] * a)).astype(np.uint8)


def _labels_present(lab: np.ndarray, shown: list[np.ndarray]) -> list[int]:
    """The label values in ``lab`` other than outside, ascending.

    ``shown`` are slices of ``lab``: what they hold is present. A thoraxmesh label map holds
    a handful of small integers, mostly all in the slices, so only the others are looked
    for in the volume, one comparison each, instead of ``np.unique``'s sort of every voxel
    (a second on a 512 x 512 x 133 CT); wider ranges (foreign label maps) still take it.
    """
    seen = {int(v) for sl in shown for v in np.unique(sl)}
    if np.issubdtype(lab.dtype, np.integer) and lab.size:
        lo, hi = int(lab.min()), int(lab.max())
        if hi - lo <= 16:
            values = [v for v in range(lo, hi + 1) if v in seen or (lab == v).any()]
            return [v for v in values if v != L.OUTSIDE]
    return [int(v) for v in np.unique(lab) if v != L.OUTSIDE]


def _edges(c: np.ndarray) -> tuple[float, float]:
    h = (c[1] - c[0]) if c.size > 1 else 1.0
    return float(c[0] - h / 2), float(c[-1] + h / 2)


def plot_segmentation(
    ct: Volume,
    labels: Volume | None,
    path: str | os.PathLike,
    *,
    point_mm: tuple[float, float, float] | None = None,
    window: tuple[float, float] = CT_WINDOW,
    alpha: float = 0.45,
    size: tuple[int, int] = (1500, 600),
) -> Path:
    """Axial, coronal and sagittal CT slices with the label map overlaid.

    Parameters
    ----------
    ct : Volume
        CT in HU, closest-RAS axes (as every thoraxmesh reader returns).
    labels : Volume or None
        Labels of :mod:`meshgen.labels` on the same grid; ``None`` shows the CT only.
    path : path-like
        Output PNG, written atomically.
    point_mm : (float, float, float), optional
        RAS point (mm) the three slices pass through; default the centre of the lungs
        (labels 2 and 3) with the sagittal cut through the right lung, else the volume
        centre.
    window : (float, float)
        Display window, HU.
    alpha : float
        Overlay opacity of the labels other than soft tissue.
    size : (int, int)
        Image size in pixels.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    FigureError
        Labels on another grid, or a point outside the volume.
    """
    data = np.asarray(ct.data)
    if data.ndim != 3:
        raise FigureError(f"CT must be 3D, got shape {data.shape}")
    lab = None
    if labels is not None:
        lab = np.asarray(labels.data)
        if lab.shape != data.shape:
            raise FigureError(
                f"labels grid {lab.shape} differs from the CT grid {data.shape}; resample the "
                "labels onto the CT first"
            )
    coords = _axis_coords(ct)
    if point_mm is None:
        right_3d = lab == L.RIGHT_LUNG if lab is not None else None
        lungs = right_3d | (lab == L.LEFT_LUNG) if lab is not None else None
        if lungs is not None and lungs.any():
            # Lung centre of mass from the three marginal voxel counts: x and y from the
            # counts per (x, y) column, one pass over the volume for those and one for z.
            cols = np.count_nonzero(lungs, axis=2)
            marg = [cols.sum(axis=1), cols.sum(axis=0), np.count_nonzero(lungs, axis=(0, 1))]
            ijk = np.array([np.average(np.arange(m.size), weights=m) for m in marg])
            right = np.count_nonzero(right_3d, axis=2).sum(axis=1)
            if right.any():  # the sagittal cut through the right lung, not the mediastinum
                ijk[0] = np.average(np.arange(right.size), weights=right)
        else:
            ijk = (np.array(data.shape) - 1) / 2
        idx = np.round(ijk).astype(int)
    else:
        idx = np.array([int(np.argmin(np.abs(c - p))) for c, p in zip(coords, point_mm,
                                                                        strict=True)])  # fmt: skip
        p = np.asarray(point_mm, float)
        lo = np.array([min(_edges(c)) for c in coords])
        hi = np.array([max(_edges(c)) for c in coords])
        if np.any(p < lo) or np.any(p > hi):
            raise FigureError(f"point {tuple(p)} mm lies outside the CT ({lo} .. {hi} mm)")
    i, j, k = (int(v) for v in idx)
    x, y, z = coords
    # (slice of data, horizontal coords, vertical coords, flip horizontal, edge letters, title)
    rl = "patient's right on image left"
    cuts = [
        (np.s_[:, :, k], x, y, True, "RLAP", f"axial z = {z[k]:.0f} mm ({rl})"),
        (np.s_[:, j, :], x, z, True, "RLSI", f"coronal y = {y[j]:.0f} mm ({rl})"),
        (np.s_[i, :, :], y, z, True, "APSI",
         f"sagittal x = {x[i]:.0f} mm (seen from the left, anterior on image left)"),
    ]  # fmt: skip
    present = [] if lab is None else _labels_present(lab, [lab[c[0]] for c in cuts])
    # A thoraxmesh label map has at most 5 labels; a foreign one (e.g. 100+ organ labels)
    # gets the first few named.
    legend = tuple((region_name(v), region_colour(v)) for v in present[:_MAX_LEGEND])

    def drawer(sl, hc, vc, flip, letters):
        def draw(ax):
            ext = (*_edges(hc), *_edges(vc))
            pic = _composite(data[sl].T, None if lab is None else lab[sl].T, window, alpha)
            ax.imshow(pic, origin="lower", extent=ext, interpolation="nearest")
            if flip:
                ax.invert_xaxis()
            ax.set_xticks([])
            ax.set_yticks([])
            for txt, (px, py) in zip(letters, ((0.02, 0.5), (0.98, 0.5), (0.5, 0.97),
                                               (0.5, 0.03)), strict=True):  # fmt: skip
                ax.text(px, py, txt, transform=ax.transAxes, color="yellow", fontsize=10,
                        ha="center", va="center", fontweight="bold")  # fmt: skip

        return draw

    panels = [
        Panel(title, draw=drawer(sl, hc, vc, flip, letters),
              colourbar=ColourBar(CT_CMAP, window, "CT [HU]") if n == 2 else None,
              legend=legend if n == 0 else ())
        for n, (sl, hc, vc, flip, letters, title) in enumerate(cuts)
    ]  # fmt: skip
    return compose(panels, path, size, title="Segmentation on the CT", ncols=3, layout="fixed")
