"""GREIT desired images of the training targets (EIDORS ``GREIT_desired_img_sigmoid``)."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from solver.greit.grids import PixelGrid, VoxelGrid

__all__ = ["desired_images"]

#: Sigmoid cut-off of the desired image: values below it count as 0 (EIDORS ``threshold``).
_THRESHOLD = 1e-4


def desired_images(grid: PixelGrid | VoxelGrid, xy: np.ndarray, radius: float) -> sp.csc_matrix:
    """Desired image of each target (EIDORS ``GREIT_desired_img_sigmoid``).

    On a :class:`PixelGrid` the sigmoid is of the distance in x, y; on a
    :class:`VoxelGrid` of the 3D distance.  Coordinates are scaled so that the grid's
    larger side in x, y spans [-1, 1] (z by the same factor).

    Parameters
    ----------
    grid : PixelGrid or VoxelGrid
    xy : ndarray of shape (dim, n) or more rows
        Target centres, model units.
    radius : float
        Blur radius in grid units.

    Returns
    -------
    csc_matrix of shape (n_pixels, n)
    """
    edges = grid.edges
    dim = len(edges)
    xy = np.asarray(xy, dtype=float)[:dim]
    mid = np.array([(e[0] + e[-1]) / 2 for e in edges])
    rng = max(edges[0][-1] - edges[0][0], edges[1][-1] - edges[1][0])
    t = 2 * (xy - mid[:, None]) / rng
    b = grid.bounds.copy()
    for k in range(dim):
        b[:, 2 * k : 2 * k + 2] = 2 * (b[:, 2 * k : 2 * k + 2] - mid[k]) / rng
    norm_edges = [2 * (e - m) / rng for e, m in zip(edges, mid, strict=True)]
    min_edge = min(np.diff(np.unique(e)).min() for e in norm_edges)
    s = 10.0 / radius
    th = math.log(1.0 / _THRESHOLD - 1.0) / s
    lo, hi = b[:, 0::2], b[:, 1::2]
    sep = hi - lo
    nsub = np.maximum(3, np.ceil(sep / (radius / 5)) + 1).astype(np.int64)
    n_pix, n_t = b.shape[0], t.shape[1]
    groups = []
    for key in np.unique(nsub, axis=0):
        pix = np.flatnonzero((nsub == key).all(axis=1))
        sub = []
        for k in key:
            v = np.arange(k - 1) / (k - 1)
            sub.append(v + 0.5 * (v[1] - v[0]))
        u = [g.ravel() for g in np.meshgrid(*sub, indexing="ij")]
        # sub-sample points of every pixel of the group, per dimension: (p, q)
        pts = [u[k][None, :] * sep[pix, k : k + 1] + lo[pix, k : k + 1] for k in range(dim)]
        groups.append((pix, pts, u[0].size))
    where = np.full(n_pix, -1)
    for g, (pix, _, _) in enumerate(groups):
        where[pix] = g
    rows, cols, vals = [], [], []
    step = max(1, 20_000_000 // max(1, n_pix * 8))
    for c0 in range(0, n_t, step):
        tc = t[:, c0 : c0 + step]
        far = np.zeros((n_pix, tc.shape[1]), dtype=bool)
        close = np.ones_like(far) if radius - th > min_edge else np.zeros_like(far)
        for k in range(dim):
            tk = tc[k][None, :]
            far |= (hi[:, k : k + 1] < tk - radius - th) | (lo[:, k : k + 1] > tk + radius + th)
            if radius - th > min_edge:
                close &= (hi[:, k : k + 1] < tk + radius - th) & (
                    lo[:, k : k + 1] > tk - radius + th
                )
        ip, it = np.nonzero(close)
        rows.append(ip)
        cols.append(it + c0)
        vals.append(np.ones(ip.size))
        ip, it = np.nonzero(~far & ~close)
        for g, (pix, pts, q) in enumerate(groups):
            sel = where[ip] == g
            gp, gt = ip[sel], it[sel]
            loc = np.searchsorted(pix, gp)
            chunk = max(1, 2_000_000 // q)
            for s0 in range(0, gp.size, chunk):
                a, c = loc[s0 : s0 + chunk], gt[s0 : s0 + chunk]
                d2 = sum((pts[k][a] - tc[k, c, None]) ** 2 for k in range(dim))
                val = 1.0 / (1.0 + np.exp(s * (np.sqrt(d2) - radius)))
                rows.append(gp[s0 : s0 + chunk])
                cols.append(c + c0)
                vals.append((val / q).sum(axis=1))
    return sp.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_pix, n_t)
    )
