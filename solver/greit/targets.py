"""GREIT training targets (``opt.distr = 3``) and their sphere-to-element mapping
(``mk_c2f_circ_mapping``)."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from solver.assembly import elem_volumes
from solver.errors import ModelError
from solver.greit.planes import check_3d, electrode_plane, half_widths
from solver.greit.section import in_triangles, plane_section
from solver.model import ForwardModel

__all__ = ["circle_mapping", "training_targets"]

#: First and last interpolation order of the sphere-to-element mapping (EIDORS defaults).
_INTERP_MIN, _INTERP_MAX = 4, 10


def training_targets(
    model: ForwardModel,
    n_sim: int = 1000,
    target_size: float = 0.05,
    level: float | None = None,
    region: str | None = None,
) -> np.ndarray:
    """Training spheres on a regular grid inside the section (``opt.distr = 3``).

    Parameters
    ----------
    model : ForwardModel
    n_sim : int
        Targets wanted on average: the grid spacing is such that the section would hold
        ``n_sim`` of them.
    target_size : float
        Sphere radius as a fraction of the mean half-width of the model in x and y.
    level : float, optional
        Plane height; default the mean electrode height.
    region : str, optional
        Keep only targets inside this region's elements.

    Returns
    -------
    ndarray of shape (4, n)
        ``x, y, z, r`` of each target (EIDORS ``xyzr``), grid order x fastest.
    """
    check_3d(model)
    z = electrode_plane(model) if level is None else float(level)
    ctr, maxx, maxy = half_widths(model)
    _, tris = plane_section(model.nodes, model.elems, z)
    e1, e2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    lim = max(maxx, maxy)
    if area <= 0:
        raise ModelError(f"the plane z = {z:g} misses the model")
    n = math.ceil(math.sqrt(n_sim / (area / (2 * lim) ** 2)))
    g = np.linspace(-lim, lim, n)
    x, y = np.meshgrid(g + ctr[0], g + ctr[1], indexing="xy")  # x fastest (ndgrid(:))
    p = np.column_stack([x.ravel(), y.ravel()])
    keep_tris = tris
    if region is not None:
        if region not in model.regions:
            raise ModelError(
                f"region {region!r} is not in the model; it has {', '.join(model.regions)}"
            )
        _, keep_tris = plane_section(model.nodes, model.elems[model.regions[region]], z)
    p = p[in_triangles(p, keep_tris)]
    if p.shape[0] == 0:
        raise ModelError(f"no training target falls inside the model at z = {z:g}")
    r = target_size * ((maxx + maxy) / 2)
    return np.vstack([p.T, np.full((2, p.shape[0]), [[z], [r]])])


def _interp_weights(n: int) -> np.ndarray:
    """Barycentric weights of EIDORS ``interp_mesh`` order ``n`` on a tetrahedron."""
    c = [
        (i, j, k, n - i - j - k)
        for i in range(n + 1)
        for j in range(n + 1 - i)
        for k in range(n + 1 - i - j)
    ]
    return (np.asarray(c, dtype=float) + 0.25) / (n + 1)


def circle_mapping(model: ForwardModel, xyzr: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """Fraction of each element inside each sphere (EIDORS ``mk_c2f_circ_mapping``, 3D).

    Elements near a sphere are sampled at ``interp_mesh`` points (order 4, raised up to 9
    while no point falls inside); a column is then scaled so that the volume it
    represents is exactly ``4/3 pi r^3``.

    Parameters
    ----------
    model : ForwardModel
    xyzr : ndarray of shape (4, n)

    Returns
    -------
    mapping : csc_matrix of shape (n_elems, n)
    failed : ndarray of bool, shape (n,)
        Spheres no interpolation point falls into (outside the mesh); their column is 0.
    """
    nodes, elems = model.nodes, model.elems
    xyzr = np.asarray(xyzr, dtype=float)
    edges = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    max_edge = np.max(
        [np.linalg.norm(nodes[elems[:, a]] - nodes[elems[:, b]], axis=1) for a, b in edges],
        axis=0,
    )
    vol = elem_volumes(nodes, elems)
    weights = {n: _interp_weights(n) for n in range(_INTERP_MIN, _INTERP_MAX)}
    n_t = xyzr.shape[1]
    # The centroid is never further than the furthest node, so centroids within
    # r + max_edge[e] hold every element that is not "too far"; elements are grouped by
    # their longest edge so that each group is searched with its own, tighter radius.
    centroids = nodes[elems].mean(axis=1)
    order = np.argsort(max_edge, kind="stable")
    ti_l, ei_l = [], []
    for grp in np.array_split(order, min(8, order.size)):
        tree = cKDTree(centroids[grp])
        cand = tree.query_ball_point(xyzr[:3].T, xyzr[3] + max_edge[grp].max())
        ti_l.append(np.repeat(np.arange(n_t), [len(c) for c in cand]))
        ei_l.append(grp[np.concatenate([np.asarray(c, dtype=np.int64) for c in cand])])
    ti, ei = np.concatenate(ti_l), np.concatenate(ei_l)
    far = np.sqrt(((nodes[elems[ei]] - xyzr[:3, ti].T[:, None, :]) ** 2).sum(axis=2)).max(axis=1)
    good = ~((far - max_edge[ei]) > xyzr[3, ti])
    ti, ei = ti[good], ei[good]
    # no point of a tetrahedron lies further from its centroid than its furthest node:
    # pairs beyond that reach of the sphere have no point inside (fraction exactly 0)
    reach = np.sqrt(((nodes[elems] - centroids[:, None]) ** 2).sum(axis=2)).max(axis=1)
    dc = np.sqrt(((centroids[ei] - xyzr[:3, ti].T) ** 2).sum(axis=1))
    may = dc - reach[ei] <= xyzr[3, ti] * (1 + 1e-12)
    frac = np.zeros(ti.size)
    todo = np.ones(n_t, dtype=bool)  # targets without a point inside yet
    for n in range(_INTERP_MIN, _INTERP_MAX):
        sel = np.flatnonzero(todo[ti] & may)
        if sel.size == 0:
            break
        w = weights[n]
        step = max(1, 4_000_000 // (w.shape[0] * 3))
        for s0 in range(0, sel.size, step):
            k = sel[s0 : s0 + step]
            pts = np.einsum("pk,gkd->gpd", w, nodes[elems[ei[k]]])
            d2 = ((pts - xyzr[:3, ti[k]].T[:, None, :]) ** 2).sum(axis=2)
            frac[k] = (d2 < (xyzr[3, ti[k]] ** 2)[:, None]).mean(axis=1)
        todo &= np.bincount(ti, weights=frac, minlength=n_t) == 0
    failed = todo
    nz = (frac != 0) & ~failed[ti]
    ti, ei, frac = ti[nz], ei[nz], frac[nz]
    # scale each sphere's column to represent exactly its volume
    rep = np.bincount(ti, weights=vol[ei] * frac, minlength=n_t)
    vals = frac * (4.0 / 3.0 * math.pi * xyzr[3, ti] ** 3) / rep[ti]
    return sp.csc_matrix((vals, (ei, ti)), shape=(model.n_elems, n_t)), failed
