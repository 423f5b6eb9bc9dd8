"""The cells a set of TREND measures is computed over: each electrode plane, the whole
lungs, or the one image of a 2D model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eidors_bridge.measured.stats import CellWeights
from solver.model import ForwardModel

__all__ = ["Scope", "electrode_planes", "scopes"]


@dataclass(frozen=True, eq=False)
class Scope:
    """The cells one set of measures is computed over.

    Attributes
    ----------
    name : str
    weight : ndarray of shape (n_cells,)
        Volume (m^3, area m^2 in 2D) x the cell's membership (0..1) of the scope.
    lung : ndarray of shape (n_cells,) or None
        Volume x lung fraction within the scope (None without lung regions).
    lung_right, lung_left : ndarray of shape (n_cells,) or None
    extent : ndarray of shape (2, dim)
        Min and max node coordinates of the thorax over the scope, m.
    plane_z : float or None
        Height of the electrode plane (3D planes), m.
    lung_z : (float, float) or None
        Lung base and apex height (3D whole-lung scope), m.
    """

    name: str
    weight: np.ndarray
    lung: np.ndarray | None
    lung_right: np.ndarray | None
    lung_left: np.ndarray | None
    extent: np.ndarray
    plane_z: float | None = None
    lung_z: tuple[float, float] | None = None


def electrode_planes(model: ForwardModel, *, gap_mm: float = 60.0) -> list[float]:
    """Heights of the electrode planes of a 3D model.

    Electrodes whose centres lie within ``gap_mm`` in height of the next one belong to one
    plane (a zig-zag belt with its electrodes +-25 mm about a line is one plane); the plane
    height is the mean centre height of its electrodes.

    Parameters
    ----------
    model : ForwardModel
    gap_mm : float
        Smallest height difference between two planes, mm.

    Returns
    -------
    list of float
        Plane heights (m), bottom to top; empty without electrodes.

    Examples
    --------
    >>> from solver.examples import box_ring_model
    >>> len(electrode_planes(box_ring_model()))
    1
    """
    if model.dim != 3 or not model.electrodes:
        return []
    z = np.sort([float(model.nodes[e.nodes, 2].mean()) for e in model.electrodes])
    cut = np.flatnonzero(np.diff(z) > gap_mm / 1000.0) + 1
    return [float(g.mean()) for g in np.split(z, cut)]


def _extent(model: ForwardModel, cells: np.ndarray) -> np.ndarray:
    pts = model.nodes[np.unique(model.elems[cells])]
    return np.stack([pts.min(axis=0), pts.max(axis=0)])


def scopes(model: ForwardModel, w: CellWeights, *, slab_mm: float | None = None) -> list[Scope]:
    """The electrode planes and the whole lungs of a model (one scope for a 2D model).

    A 2D model's scope is ``plane`` when it is a 3D-2D slab model (its cells' centroids
    carry the slab height, :func:`eidors_bridge.measured.stats.cell_weights`), else
    ``image``.

    Parameters
    ----------
    model : ForwardModel
        The reconstruction (coarse) mesh the images live on.
    w : CellWeights
        Its volumes and lung fractions.
    slab_mm : float, optional
        Half thickness of each plane's slab (default ``w.slab_mm``).

    Returns
    -------
    list of Scope
    """
    v = np.asarray(w.volume, dtype=float)
    half = (w.slab_mm if slab_mm is None else float(slab_mm)) / 1000.0
    lr, ll = w.lung_right, w.lung_left
    has_lungs = lr is not None and ll is not None
    every = np.arange(model.n_elems)

    def make(name, member, cells, in_lungs, **kw) -> Scope:
        # ``in_lungs``: the cells' share of the scope before the lung fraction (the slab
        # of a plane; everything for the whole lungs, whose membership is the fraction)
        if not has_lungs:
            return Scope(name, v * member, None, None, None, _extent(model, cells), **kw)
        r, lt = v * in_lungs * lr, v * in_lungs * ll
        return Scope(name, v * member, r + lt, r, lt, _extent(model, cells), **kw)

    if model.dim != 3:
        if w.centroid.shape[1] == 3:
            # a 3D-2D slab model: its one scope is the belt plane the slab is centred on
            ones = np.ones_like(v)
            return [make("plane", ones, every, ones, plane_z=float(w.centroid[0, 2]))]
        return [make("image", np.ones_like(v), every, np.ones_like(v))]
    out = []
    planes = electrode_planes(model) or [float(w.ring_z)]
    zc = w.centroid[:, 2]
    for k, pz in enumerate(planes):
        sel = np.abs(zc - pz) <= half
        if not sel.any():
            continue
        name = f"plane {k + 1}" if len(planes) > 1 else "plane"
        m = sel.astype(float)
        out.append(make(name, m, np.flatnonzero(sel), m, plane_z=pz))
    if has_lungs:
        f = lr + ll
        inl = f > 0
        if inl.any():
            lo, hi = float(zc[inl].min()), float(zc[inl].max())
            band = np.flatnonzero((zc >= lo) & (zc <= hi))
            out.append(make("whole lungs", f, band, np.ones_like(v), lung_z=(lo, hi)))
    return out
