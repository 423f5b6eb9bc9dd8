"""Exact coarse-to-fine mapping between two tetrahedral meshes.

``c2f[i, j]`` is the fraction of fine tetrahedron ``i`` that lies inside coarse
tetrahedron ``j`` (EIDORS ``mk_coarse_fine_mapping``), computed exactly (up to rounding) by
clipping polytopes, not by sampling points.

Method, vectorised over tetrahedron pairs:

1. Candidate pairs by a breadth-first search over coarse face neighbours, started from
   the coarse tetrahedron that contains each fine centroid (a vectorised walk).  Fine
   tetrahedra that the search leaves less than fully covered (near the boundary of the
   coarse mesh) are re-examined against every coarse tetrahedron whose bounding box
   overlaps theirs.
2. Fine vertices are expressed in the barycentric coordinates ``lambda`` of the coarse
   tetrahedron: this affine map turns the coarse tetrahedron into the standard simplex
   ``lambda >= 0``.  Pairs separated by a coarse or a fine face plane are dropped, a fine
   tetrahedron inside a coarse one gets fraction 1.
3. Otherwise the fine tetrahedron is clipped by the coarse planes it crosses.  A
   tetrahedron cut by a plane leaves a tetrahedron or a wedge (three tetrahedra), so all
   pieces stay tetrahedra; the last plane needs no pieces at all: the part of a
   tetrahedron where an affine function is non-negative has a closed-form volume.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from solver.assembly import p1_gradients
from solver.clip import clipped_fractions
from solver.errors import ModelError
from solver.model import ForwardModel
from solver.sorting import sorted_unique
from solver.topology import face_adjacency

log = logging.getLogger(__name__)

__all__ = ["coarse2fine", "parameter_map", "tet_intersection_fractions"]

# Barycentric tolerance: absorbs rounding for points on shared faces.
_EPS = 1e-12
_CHUNK = 150_000  # fine elements per batch
# Fractions below this may belong to pairs a fine face plane separates (a slab of
# barycentric thickness _EPS holds at most a fraction 3 _EPS); above it none can.
_SLIVER = 1e-9


def _barycentric_maps(nodes: np.ndarray, elems: np.ndarray):
    """Affine maps ``lambda(x) = x @ g + h``: g (m, 3, 4), h (m, 4); and volumes."""
    g, vol = p1_gradients(nodes, elems)
    h = 1.0 - np.einsum("mid,mid->mi", g, nodes[elems])  # lambda_i(x_i) = 1
    return np.ascontiguousarray(np.swapaxes(g, 1, 2)), h, vol


def _locate(points: np.ndarray, centroids, g, h, nb, max_steps: int = 200) -> np.ndarray:
    """Coarse tetrahedron containing each point (walk from the nearest centroid), -1 if
    the walk leaves the mesh."""
    cur = cKDTree(centroids).query(points)[1].astype(np.int64)
    active = np.arange(points.shape[0])
    found = np.full(points.shape[0], -1, dtype=np.int64)
    for _ in range(max_steps):
        if active.size == 0:
            break
        c = cur[active]
        lam = np.einsum("pdi,pd->pi", g[c], points[active]) + h[c]
        worst = lam.argmin(axis=1)
        inside = lam[np.arange(active.size), worst] >= -_EPS
        found[active[inside]] = c[inside]
        step = nb[c, worst]
        go = ~inside & (step >= 0)
        cur[active[go]] = step[go]
        active = active[go]
    return found


def _lam(xf: np.ndarray, gc: np.ndarray, hc: np.ndarray) -> np.ndarray:
    """(p, 4 vertices, 4 planes) barycentric coordinates of fine vertices."""
    out = np.matmul(xf, gc)
    out += hc[:, None, :]
    return out


def _max4(lam: np.ndarray) -> np.ndarray:
    """Per plane, the largest coordinate of the four vertices: (p, 4) from (p, 4, 4).

    Three elementwise maxima of (p, 4) slices, about twice as fast as a reduction over the
    middle axis of the (p, 4, 4) array.
    """
    return np.maximum(np.maximum(lam[:, 0], lam[:, 1]), np.maximum(lam[:, 2], lam[:, 3]))


def _min4(lam: np.ndarray) -> np.ndarray:
    """Per plane, the smallest coordinate of the four vertices (see :func:`_max4`)."""
    return np.minimum(np.minimum(lam[:, 0], lam[:, 1]), np.minimum(lam[:, 2], lam[:, 3]))


def _separated(lam: np.ndarray) -> np.ndarray:
    """True where one plane has every vertex on or behind it (zero-volume overlap)."""
    out = _max4(lam) <= _EPS
    # column by column: np.any over the short axis is several times slower
    return (out[:, 0] | out[:, 1]) | (out[:, 2] | out[:, 3])


def _bfs_pairs(xf, gc, hc, nb, seeds) -> Iterator[tuple[np.ndarray, ...]]:
    """Yield (fine, coarse, lambda, its :func:`_min4`) for pairs not separated by a coarse
    plane, grown from seeds, one breadth-first level at a time.

    From an overlapping pair the search only steps across coarse faces whose plane the
    fine tetrahedron crosses: a neighbour behind a face plane the fine tetrahedron does
    not cross can only touch it in that plane (zero volume) or be reached another way.
    Each level is used as it comes (no concatenated copy of every pair's ``lambda``).
    """
    n_c = gc.shape[0]
    f = np.flatnonzero(seeds >= 0)
    c = seeds[f]
    visited = np.sort(f * n_c + c)
    while f.size:
        lam = _lam(xf[f], gc[c], hc[c])
        ok = ~_separated(lam)
        f, c, lam = f[ok], c[ok], lam[ok]
        low = _min4(lam)  # (p, 4) per plane, also for the pair fractions
        yield f, c, lam, low
        cross = (low < -_EPS) & (nb[c] >= 0)  # (p, 4) faces to step over
        pi, fj = np.nonzero(cross)
        key = sorted_unique(f[pi] * n_c + nb[c[pi], fj])
        pos = np.minimum(np.searchsorted(visited, key), visited.size - 1)
        new = key[visited[pos] != key]
        # two sorted runs: the stable sort (timsort) merges them in linear time
        visited = np.sort(np.concatenate([visited, new]), kind="stable")
        f, c = new // n_c, new % n_c


def _bbox_pairs(lo_f, hi_f, lo_c, hi_c, fine_ids) -> tuple[np.ndarray, np.ndarray]:
    """All (fine, coarse) pairs with overlapping bounding boxes, for ``fine_ids``.

    Coarse boxes are binned into a uniform grid of cells about the size of a typical
    coarse box; each fine box is tested against the coarse boxes sharing a cell with it
    (a sweep along x alone tested every coarse box in an x slab, most of the mesh for a
    skin of fine tetrahedra). Boxes that touch share a cell, so the test stays inclusive.
    Pairs come in the order of the cells (unsorted: the caller's map does not depend on
    it; sorting them as the old sweep gave them took a third of this function). Used only
    for the fine tetrahedra near the coarse boundary.
    """
    fine_ids = np.asarray(fine_ids, dtype=np.int64)
    if fine_ids.size == 0 or lo_c.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    qlo, qhi = lo_f[fine_ids], hi_f[fine_ids]
    origin = np.minimum(lo_c.min(axis=0), qlo.min(axis=0))
    top = np.maximum(hi_c.max(axis=0), qhi.max(axis=0))
    cell = float(np.median(np.max(hi_c - lo_c, axis=1)))
    if not np.isfinite(cell) or cell <= 0.0:
        cell = float(np.max(top - origin)) or 1.0
    dims = np.floor((top - origin) / cell).astype(np.int64) + 1

    def index(x):
        return np.floor((x - origin) / cell).astype(np.int64)

    def linear(ijk):
        return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]

    def expand(lo, hi):
        """Linear cell keys of every cell of each box, and the box of each key."""
        a = index(lo)
        n = index(hi) - a + 1
        cnt = n.prod(axis=1)
        box = np.repeat(np.arange(a.shape[0]), cnt)
        local = np.arange(box.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        nb = n[box]
        k = local % nb[:, 2]
        j = (local // nb[:, 2]) % nb[:, 1]
        i = local // (nb[:, 2] * nb[:, 1])
        return linear(a[box] + np.stack([i, j, k], axis=1)), box

    ckey, cbox = expand(lo_c, hi_c)
    by_key = np.argsort(ckey, kind="stable")
    ckey, cbox = ckey[by_key], cbox[by_key]
    fkey, fbox = expand(qlo, qhi)
    first = np.searchsorted(ckey, fkey, side="left")
    cnt = np.searchsorted(ckey, fkey, side="right") - first
    q = np.repeat(fbox, cnt)
    start = np.cumsum(cnt) - cnt
    c = cbox[np.arange(q.size) - np.repeat(start, cnt) + np.repeat(first, cnt)]
    cell_of = np.repeat(np.arange(fkey.size), cnt)  # the shared cell of each candidate
    # One axis at a time on contiguous columns, dropping the pairs apart on it (most
    # candidates): gathering (N, 3) rows for all of them was 60 % of this function.
    lows: list[np.ndarray] = []
    for axis in range(3):
        f = fine_ids[q]
        lo_ax = np.maximum(lo_f[:, axis][f], lo_c[:, axis][c])
        ok = lo_ax <= np.minimum(hi_f[:, axis][f], hi_c[:, axis][c])
        q, c, cell_of = q[ok], c[ok], cell_of[ok]
        lows = [x[ok] for x in lows] + [lo_ax[ok]]
    lo = np.stack(lows, axis=1)
    # Boxes sharing several cells meet in each of them: a pair is kept only in the cell
    # holding the lower corner of the two boxes' intersection (exactly one cell, which
    # both boxes cover), which spares a unique() of about 10 candidates per pair.
    ok = linear(index(lo)) == fkey[cell_of]
    q, c = q[ok], c[ok]
    return fine_ids[q], c


def tet_intersection_fractions(
    fine_nodes: np.ndarray,
    fine_elems: np.ndarray,
    coarse_nodes: np.ndarray,
    coarse_elems: np.ndarray,
) -> sp.csr_matrix:
    """Fraction of every fine tetrahedron inside every coarse tetrahedron.

    Parameters
    ----------
    fine_nodes, coarse_nodes : ndarray of shape (n, 3)
        Node coordinates, metres (same frame).
    fine_elems, coarse_elems : ndarray of shape (m, 4)
        Tetrahedra, 0-based.

    Returns
    -------
    csr_matrix of shape (n_fine, n_coarse)
        ``vol(fine_i & coarse_j) / vol(fine_i)``; rows sum to 1 where the coarse mesh
        covers the fine element, and ``c2f.T @ vol_fine`` equals the coarse volumes where
        the fine mesh covers the coarse one.

    Examples
    --------
    Two tetrahedra splitting the unit-cube corner, seen from a single coarse tetrahedron:

    >>> nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0, 0]], float)
    >>> fine = np.array([[0, 4, 2, 3], [4, 1, 2, 3]])
    >>> c2f = tet_intersection_fractions(nodes, fine, nodes, np.array([[0, 1, 2, 3]]))
    >>> c2f.toarray().ravel().tolist()
    [1.0, 1.0]
    """
    t0 = time.perf_counter()
    fine_nodes = np.asarray(fine_nodes, dtype=np.float64)
    coarse_nodes = np.asarray(coarse_nodes, dtype=np.float64)
    fine_elems = np.asarray(fine_elems, dtype=np.int64)
    coarse_elems = np.asarray(coarse_elems, dtype=np.int64)
    if fine_nodes.shape[1] != 3 or coarse_nodes.shape[1] != 3:
        raise ModelError("coarse2fine is implemented for 3D tetrahedral meshes only")
    m_f, m_c = fine_elems.shape[0], coarse_elems.shape[0]
    xf = fine_nodes[fine_elems]
    xc = coarse_nodes[coarse_elems]
    gc, hc, _ = _barycentric_maps(coarse_nodes, coarse_elems)
    gf, hf, _ = _barycentric_maps(fine_nodes, fine_elems)
    nb = face_adjacency(coarse_elems).neighbor  # nb[k, i]: across the face opposite i
    seeds = _locate(xf.mean(axis=1), xc.mean(axis=1), gc, hc, nb)
    t1 = time.perf_counter()
    # Fine elements in chunks bound the memory of the pair arrays (~1 kB per pair).
    parts = [(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))]
    seen_keys = [np.zeros(0, np.int64)]
    n_pairs = 0
    for lo in range(0, m_f, _CHUNK):
        s_chunk = np.full(m_f, -1, dtype=np.int64)
        s_chunk[lo : lo + _CHUNK] = seeds[lo : lo + _CHUNK]
        for fi, ci, lam, low in _bfs_pairs(xf, gc, hc, nb, s_chunk):
            parts.append(_pair_fractions(fi, ci, lam, xc, gf, hf, low))
            seen_keys.append(fi * np.int64(m_c) + ci)
            n_pairs += fi.size
    rows, cols, vals = (np.concatenate([p[i] for p in parts]) for i in range(3))

    # Fine elements not fully covered: compare against every overlapping bounding box.
    cover = np.bincount(rows, vals, minlength=m_f)
    short = np.flatnonzero(cover < 1.0 - 1e-9)
    if short.size:
        f2, c2 = _bbox_pairs(xf.min(axis=1), xf.max(axis=1), xc.min(axis=1), xc.max(axis=1), short)
        seen = np.sort(np.concatenate(seen_keys))
        key = f2 * np.int64(m_c) + c2
        pos = np.minimum(np.searchsorted(seen, key), seen.size - 1) if seen.size else key * 0
        new = (seen[pos] != key) if seen.size else np.ones(key.size, bool)
        f2, c2 = f2[new], c2[new]
        lam2 = _lam(xf[f2], gc[c2], hc[c2])
        live = ~_separated(lam2)
        r2, k2, v2 = _pair_fractions(f2[live], c2[live], lam2[live], xc, gf, hf)
        rows, cols, vals = (np.concatenate(z) for z in ((rows, r2), (cols, k2), (vals, v2)))
        n_pairs += f2.size
    c2f = sp.csr_matrix((vals, (rows, cols)), shape=(m_f, m_c))
    log.info(
        "coarse2fine %d x %d: %d pairs tested, %d fine elems rechecked, nnz %d, "
        "search %.3f s, total %.3f s",
        m_f,
        m_c,
        n_pairs,
        short.size,
        c2f.nnz,
        t1 - t0,
        time.perf_counter() - t0,
    )
    return c2f


def _pair_fractions(fi, ci, lam, xc, gf, hf, low=None):
    """(rows, cols, fractions) for candidate pairs with fine vertices ``lam`` (``low``:
    their :func:`_min4`, if known)."""
    inside = (_min4(lam) if low is None else low) >= -_EPS
    full = (inside[:, 0] & inside[:, 1]) & (inside[:, 2] & inside[:, 3])
    part = np.flatnonzero(~full)
    frac = clipped_fractions(lam[part]) if part.size else np.zeros(0)
    nz = frac > 0
    # A fine face plane with every coarse vertex (to _EPS) behind it leaves no overlap.
    # Clipping gives such pairs 0 (or a sliver of at most ~3 _EPS), so only the few
    # tiny fractions are tested, in fine barycentric coordinates of the coarse vertices
    # (testing every pair first cost more than clipping the ~12 % it drops).
    tiny = np.flatnonzero(nz & (frac < _SLIVER))
    if tiny.size:
        t = part[tiny]
        nz[tiny[_separated(_lam(xc[ci[t]], gf[fi[t]], hf[fi[t]]))]] = False
    part, frac = part[nz], frac[nz]
    rows = np.concatenate([fi[full], fi[part]])
    cols = np.concatenate([ci[full], ci[part]])
    vals = np.concatenate([np.ones(int(full.sum())), frac])
    return rows, cols, vals


def coarse2fine(fine_model: ForwardModel, coarse_model: ForwardModel) -> sp.csr_matrix:
    """Exact coarse-to-fine mapping between the tetrahedra of two models.

    Parameters
    ----------
    fine_model : ForwardModel
        The forward (fine) mesh.
    coarse_model : ForwardModel
        The reconstruction (coarse) mesh, in the same coordinate frame.

    Returns
    -------
    csr_matrix of shape (fine_model.n_elems, coarse_model.n_elems)
        ``c2f[i, j]`` = fraction of fine element ``i`` inside coarse element ``j``
        (EIDORS ``fwd_model.coarse2fine``); ``c2f @ x_coarse`` gives fine values.

    Raises
    ------
    ModelError
        For 2D models or degenerate tetrahedra.
    """
    if fine_model.dim != 3 or coarse_model.dim != 3:
        raise ModelError("coarse2fine is implemented for 3D tetrahedral meshes only")
    return tet_intersection_fractions(
        fine_model.nodes, fine_model.elems, coarse_model.nodes, coarse_model.elems
    )


def parameter_map(
    c2f: sp.spmatrix, fine_model: ForwardModel, coarse_model: ForwardModel
) -> sp.csr_matrix:
    """A dual-model parametrisation in which every fine element follows the coarse mesh.

    Two meshes of one body made from different surfaces never cover each other exactly:
    fine elements at the skin lie partly (or, rarely, wholly) outside the coarse mesh, and
    with the exact fractions ``c2f @ x`` gives them a conductivity scaled down by their
    covered fraction (zero when uncovered). Here each row is divided by its sum, so a fine
    element takes the volume-weighted mean of the coarse cells it overlaps, and an
    uncovered fine element takes its nearest coarse cell (by centroid). A homogeneous
    coarse image then maps to the same homogeneous fine conductivity.

    Parameters
    ----------
    c2f : sparse matrix of shape (n_fine, n_coarse)
        Exact fractions from :func:`coarse2fine`.
    fine_model, coarse_model : ForwardModel

    Returns
    -------
    csr_matrix of shape (n_fine, n_coarse)
        Rows sum to 1.

    Examples
    --------
    >>> c = sp.csr_matrix(np.array([[0.5, 0.0], [0.25, 0.5], [0.0, 0.0]]))
    >>> from solver.examples import cube_resistor
    >>> m = cube_resistor()
    >>> f = m.with_(elems=m.elems[:3])
    >>> np.asarray(parameter_map(c, f, m.with_(elems=m.elems[:2])).sum(1)).ravel().tolist()
    [1.0, 1.0, 1.0]
    """
    c2f = sp.csr_matrix(c2f, dtype=np.float64)
    rows = np.asarray(c2f.sum(axis=1)).ravel()
    covered = rows > 0
    scale = np.where(covered, 1.0 / np.where(covered, rows, 1.0), 0.0)
    out = sp.diags(scale) @ c2f
    missing = np.flatnonzero(~covered)
    if missing.size:
        fc = fine_model.nodes[fine_model.elems[missing]].mean(axis=1)
        cc = coarse_model.nodes[coarse_model.elems].mean(axis=1)
        _, nearest = cKDTree(cc).query(fc)
        fill = sp.csr_matrix((np.ones(missing.size), (missing, nearest)), shape=c2f.shape)
        out = out + fill
        log.info(
            "parameter map: %d fine elements outside the coarse mesh take their nearest "
            "coarse cell",
            missing.size,
        )
    return sp.csr_matrix(out)
