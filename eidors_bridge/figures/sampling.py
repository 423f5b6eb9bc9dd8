"""Sample element or node values of a tet mesh at arbitrary points (slices of images).

A point is located by exact barycentric tests against candidate tets. Candidates come
from a uniform grid of cells in which every tet is registered in each cell its bounding
box overlaps, so the search is exact for slivers and for non-convex meshes (a point in a
concavity of the thorax finds no tet and samples NaN), unlike a Delaunay triangulation
of the nodes or a nearest-centroid guess. Everything is vectorised over points and
(point, candidate) pairs, in chunks.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from eidors_bridge.figures._output import FigureError

__all__ = ["AxialSlice", "TetLocator", "axial_slice", "interpolate_nodes", "sample_elements"]

_MAX_CELLS = 2_000_000
_MAX_PAIRS = 2_000_000
_N_NEAREST = 6


@dataclass(frozen=True, eq=False)
class TetLocator:
    """A point-location index of a tet mesh; build it once with :meth:`from_mesh`.

    Examples
    --------
    >>> nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> loc = TetLocator.from_mesh(nodes, np.array([[0, 1, 2, 3]]))
    >>> elem, bary = loc.locate(np.array([[0.1, 0.1, 0.1], [1.0, 1.0, 1.0]]))
    >>> elem.tolist(), np.round(bary[0], 2).tolist()
    ([0, -1], [0.7, 0.1, 0.1, 0.1])
    """

    origin: np.ndarray  # (3,) grid corner, metres
    cell: float  # grid cell edge, metres
    dims: np.ndarray  # (3,) cells per axis
    start: np.ndarray  # (n_cells + 1,) offsets into ``tets``
    tets: np.ndarray  # tet ids ordered by cell
    x0: np.ndarray  # (m, 3) first vertex of each tet
    inv: np.ndarray  # (m, 3, 3) maps p - x0 to barycentric coordinates 1..3
    n_elems: int
    tree: cKDTree  # of the tet centroids, for a cheap first guess

    @classmethod
    def from_mesh(cls, nodes: np.ndarray, elems: np.ndarray) -> TetLocator:
        """Index ``elems`` (``(m, 4)``) over ``nodes`` (``(n, 3)``)."""
        nodes = np.asarray(nodes, dtype=np.float64)
        elems = np.asarray(elems, dtype=np.int64)
        if nodes.ndim != 2 or nodes.shape[1] != 3 or elems.ndim != 2 or elems.shape[1] != 4:
            raise FigureError(
                f"need nodes (n, 3) and tets (m, 4), got {nodes.shape} and {elems.shape}"
            )
        p = nodes[elems]
        lo, hi = p.min(axis=1), p.max(axis=1)
        e = p[:, 1:] - p[:, :1]  # (m, 3, 3) edge vectors as rows
        # Rows of the inverse of the edge matrix: cross products over the determinant.
        c = np.stack([np.cross(e[:, 1], e[:, 2]), np.cross(e[:, 2], e[:, 0]),
                      np.cross(e[:, 0], e[:, 1])], axis=1)  # fmt: skip
        det = np.einsum("ij,ij->i", e[:, 0], c[:, 0])
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(det[:, None, None] != 0, c / det[:, None, None], np.inf)
        origin = lo.min(axis=0)
        span = np.maximum(hi.max(axis=0) - origin, 1e-12)
        cell = max(float(np.median((hi - lo).max(axis=1))), 1e-12)
        cell = max(cell, float(np.prod(span) / _MAX_CELLS) ** (1 / 3))
        dims = np.maximum(np.ceil(span / cell).astype(np.int64), 1)
        ilo = np.clip(((lo - origin) / cell).astype(np.int64), 0, dims - 1)
        ihi = np.clip(((hi - origin) / cell).astype(np.int64), 0, dims - 1)
        ext = ihi - ilo + 1
        counts = ext.prod(axis=1)
        tet = np.repeat(np.arange(elems.shape[0]), counts)
        k = np.arange(tet.size) - np.repeat(np.cumsum(counts) - counts, counts)
        ex = ext[tet]
        d = np.stack([k % ex[:, 0], (k // ex[:, 0]) % ex[:, 1], k // (ex[:, 0] * ex[:, 1])], 1)
        ijk = ilo[tet] + d
        cid = (ijk[:, 2] * dims[1] + ijk[:, 1]) * dims[0] + ijk[:, 0]
        order = np.argsort(cid, kind="stable")
        start = np.searchsorted(cid[order], np.arange(int(dims.prod()) + 1))
        return cls(
            origin,
            cell,
            dims,
            start,
            tet[order],
            p[:, 0].copy(),
            inv,
            elems.shape[0],
            cKDTree(p.mean(axis=1)),
        )

    def locate(self, points: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
        """Tet holding each point and the barycentric coordinates there.

        Parameters
        ----------
        points : ndarray of shape (p, 3)
            Metres.
        tol : float
            Slack on the barycentric coordinates, so points on faces are found.

        Returns
        -------
        elem : ndarray of shape (p,)
            Tet index, ``-1`` outside the mesh. A point on a face shared by several tets
            gets one of them.
        bary : ndarray of shape (p, 4)
            Barycentric coordinates (NaN outside).
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        elem = np.full(pts.shape[0], -1, dtype=np.int64)
        bary = np.full((pts.shape[0], 4), np.nan)
        # First guess: the tets of the nearest few centroids hold most inside points.
        k = min(_N_NEAREST, self.n_elems)
        _, near = self.tree.query(pts, k=k)
        near = near.reshape(pts.shape[0], k)
        self._test(pts, np.repeat(np.arange(pts.shape[0]), k), near.ravel(), tol, elem, bary)
        # Exact search over the grid cell's tets for the rest (and every outside point).
        rest = np.flatnonzero(elem < 0)
        ijk = np.floor((pts[rest] - self.origin) / self.cell).astype(np.int64)
        # Points exactly on the far grid face belong to the last cell.
        ok = np.all((ijk >= 0) & (ijk <= self.dims), axis=1)
        ijk = np.minimum(ijk, self.dims - 1)
        ids = rest[ok]
        ijk = ijk[ok]
        cid = (ijk[:, 2] * self.dims[1] + ijk[:, 1]) * self.dims[0] + ijk[:, 0]
        n_cand = self.start[cid + 1] - self.start[cid]
        # Chunks of points whose candidate pairs fit the memory budget.
        cum = np.cumsum(n_cand)
        cuts = np.arange(_MAX_PAIRS, int(cum[-1]), _MAX_PAIRS) if cum.size else []
        edges = np.unique(np.r_[0, np.searchsorted(cum, cuts, side="right"), ids.size])
        for lo, hi in itertools.pairwise(edges):
            self._locate_chunk(pts, ids[lo:hi], cid[lo:hi], n_cand[lo:hi], tol, elem, bary)
        return elem, bary

    def _locate_chunk(self, pts, ids, cid, n_cand, tol, elem, bary) -> None:
        pair_pt = np.repeat(np.arange(ids.size), n_cand)
        offs = np.arange(pair_pt.size) - np.repeat(np.cumsum(n_cand) - n_cand, n_cand)
        self._test(pts, ids[pair_pt], self.tets[self.start[cid][pair_pt] + offs], tol, elem,
                   bary)  # fmt: skip

    def _test(self, pts, pt, tet, tol, elem, bary) -> None:
        """Barycentric test of (point, tet) pairs; keep each point's deepest hit."""
        if pt.size == 0:
            return
        b = np.einsum("pij,pj->pi", self.inv[tet], pts[pt] - self.x0[tet])
        b = np.column_stack([1.0 - b.sum(axis=1), b])
        score = b.min(axis=1)
        hit = np.flatnonzero(score >= -tol)
        if hit.size == 0:
            return
        h = hit[np.lexsort((tet[hit], -score[hit], pt[hit]))]
        best = h[np.unique(pt[h], return_index=True)[1]]
        elem[pt[best]] = tet[best]
        bary[pt[best]] = b[best]


def _locator(nodes, elems, locator) -> TetLocator:
    if locator is not None:
        return locator
    return TetLocator.from_mesh(nodes, elems)


def sample_elements(
    nodes: np.ndarray,
    elems: np.ndarray,
    values: np.ndarray,
    points: np.ndarray,
    locator: TetLocator | None = None,
) -> np.ndarray:
    """Element values at points (piecewise constant), NaN outside the mesh.

    Parameters
    ----------
    nodes : ndarray of shape (n_nodes, 3)
    elems : ndarray of shape (n_elems, 4)
    values : ndarray of shape (n_elems,) or (n_elems, k)
        E.g. an image, or ``k`` frames of one.
    points : ndarray of shape (p, 3)
        Same units as ``nodes``.
    locator : TetLocator, optional
        Reuse an index built before.

    Returns
    -------
    ndarray of shape (p,) or (p, k)
    """
    values = np.asarray(values, dtype=np.float64)
    if values.shape[0] != np.asarray(elems).shape[0]:
        raise FigureError(f"{values.shape[0]} element values for {np.asarray(elems).shape[0]} tets")
    elem, _ = _locator(nodes, elems, locator).locate(points)
    out = values[np.maximum(elem, 0)]
    out[elem < 0] = np.nan
    return out


def interpolate_nodes(
    nodes: np.ndarray,
    elems: np.ndarray,
    values: np.ndarray,
    points: np.ndarray,
    locator: TetLocator | None = None,
) -> np.ndarray:
    """Node values interpolated linearly at points (P1), NaN outside the mesh.

    Parameters
    ----------
    values : ndarray of shape (n_nodes,) or (n_nodes, k)

    Returns
    -------
    ndarray of shape (p,) or (p, k)
    """
    values = np.asarray(values, dtype=np.float64)
    if values.shape[0] != np.asarray(nodes).shape[0]:
        raise FigureError(f"{values.shape[0]} node values for {np.asarray(nodes).shape[0]} nodes")
    elems = np.asarray(elems, dtype=np.int64)
    elem, bary = _locator(nodes, elems, locator).locate(points)
    v = values[elems[np.maximum(elem, 0)]]  # (p, 4, ...)
    out = np.einsum("pk,pk...->p...", np.nan_to_num(bary), v)
    out[elem < 0] = np.nan
    return out


@dataclass(frozen=True, eq=False)
class AxialSlice:
    """Values sampled on a regular grid in the plane ``z``.

    ``data[j, i]`` (or ``data[j, i, k]`` for frames) is at ``(x[i], y[j], z)``; NaN
    outside the mesh. Units as the mesh (metres).
    """

    data: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: float

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x0, x1, y0, y1)`` of the pixel edges, for ``imshow(..., extent=)``."""
        dx = self.x[1] - self.x[0] if self.x.size > 1 else 1.0
        dy = self.y[1] - self.y[0] if self.y.size > 1 else 1.0
        return (self.x[0] - dx / 2, self.x[-1] + dx / 2, self.y[0] - dy / 2, self.y[-1] + dy / 2)


def axial_slice(
    nodes: np.ndarray,
    elems: np.ndarray,
    values: np.ndarray,
    z: float,
    *,
    n_pixels: int = 160,
    locator: TetLocator | None = None,
) -> AxialSlice:
    """Element values on a regular grid over the mesh's x-y extent at height ``z``.

    Parameters
    ----------
    nodes : ndarray of shape (n_nodes, 3)
    elems : ndarray of shape (n_elems, 4)
    values : ndarray of shape (n_elems,) or (n_elems, k)
    z : float
        Height of the plane (same units as ``nodes``).
    n_pixels : int
        Pixels along the longer in-plane side; square pixels.
    locator : TetLocator, optional

    Examples
    --------
    >>> from solver.examples import grid_mesh
    >>> nodes, elems = grid_mesh(np.linspace(0, 1, 3), np.linspace(0, 2, 3), [0, 1])
    >>> s = axial_slice(nodes, elems, np.arange(len(elems)), 0.5, n_pixels=8)
    >>> s.data.shape, bool(np.isfinite(s.data).all())
    ((8, 4), True)
    """
    nodes = np.asarray(nodes, dtype=np.float64)
    lo, hi = nodes[:, :2].min(axis=0), nodes[:, :2].max(axis=0)
    h = float(np.max(hi - lo)) / max(int(n_pixels), 1)
    nx, ny = (np.maximum(np.round((hi - lo) / h), 1)).astype(int)
    x = lo[0] + (np.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx
    y = lo[1] + (np.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny
    gx, gy = np.meshgrid(x, y)
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, float(z))])
    v = sample_elements(nodes, elems, values, pts, locator)
    return AxialSlice(v.reshape(ny, nx, *v.shape[1:]), x, y, float(z))
