"""Isotropic remeshing of closed triangle surfaces onto an implicit surface.

The classic loop of split / collapse / flip / tangential relaxation / projection (Botsch &
Kobbelt, "A remeshing approach to multiresolution modeling", 2004), written on whole arrays:
each pass picks an *independent* set of edges (no two touching the same face), so the
operations of one pass can be applied at once without interfering.

* split: an edge longer than 4/3 L that is the longest edge of both its faces;
* collapse: an edge shorter than 4/5 L whose endpoints' stars are disjoint from every other
  selected collapse, kept only when it passes the link condition, creates no edge longer
  than 4/3 L and turns no face by more than 60 degrees;
* flip: towards valence 6 (or, in the final passes, the Delaunay criterion), only where the
  two faces are nearly coplanar;
* relaxation: the area-weighted centroid of the vertex ring, tangential part only, then
  Newton projection onto ``f = 0``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from scipy import sparse

from meshgen.surface_check import intersecting_pairs
from meshgen.surface_topology import edge_table, remove_unused_points

__all__ = ["delaunay_flips", "remesh", "tangential_relax"]

log = logging.getLogger(__name__)

Projector = Callable[[np.ndarray], np.ndarray]


def _face_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area vectors (times 2) of the faces, shape (m, 3)."""
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    u, v = (b - a).T, (c - a).T
    return np.stack(
        [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]],
        axis=1,
    )


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def _edge_rank(lengths: np.ndarray, descending: bool) -> np.ndarray:
    """Rank of each edge by length with the edge index as tie-break (deterministic)."""
    ids = np.arange(lengths.size)
    order = np.lexsort((ids, -lengths if descending else lengths))
    rank = np.empty(lengths.size, dtype=np.int64)
    rank[order] = ids
    return rank


def _split_pass(points: np.ndarray, faces: np.ndarray, size: np.ndarray):
    table = edge_table(faces)
    e = table.edges
    length = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
    max_len = 4.0 / 3.0 * 0.5 * (size[e[:, 0]] + size[e[:, 1]])
    rank = _edge_rank(length, descending=True)
    local = np.argmin(rank[table.face_edges], axis=1)  # longest edge of each face
    longest = table.face_edges[np.arange(faces.shape[0]), local]
    both = np.bincount(longest, minlength=e.shape[0]) == 2
    split = both & (length > max_len)
    n_split = int(split.sum())
    if n_split == 0:
        return points, faces, size, 0
    new_id = np.full(e.shape[0], -1, dtype=np.int64)
    new_id[split] = points.shape[0] + np.arange(n_split)
    mids = 0.5 * (points[e[split, 0]] + points[e[split, 1]])
    size = np.concatenate([size, 0.5 * (size[e[split, 0]] + size[e[split, 1]])])
    hit = split[longest]
    f = faces[hit]
    j = local[hit]
    rows = np.arange(f.shape[0])
    a, b, c = f[rows, j], f[rows, (j + 1) % 3], f[rows, (j + 2) % 3]
    m = new_id[longest[hit]]
    new_faces = np.concatenate([faces[~hit], np.stack([a, m, c], 1), np.stack([m, b, c], 1)])
    return np.concatenate([points, mids]), new_faces, size, n_split


def _collapse_pass(
    points: np.ndarray,
    faces: np.ndarray,
    size: np.ndarray,
    short: float = 0.8,
    stretch: float = 4.0 / 3.0,
    min_cos: float = 0.5,
    only_faces: np.ndarray | None = None,
):
    """Collapse an independent set of edges shorter than ``short`` times the sizing.

    A collapse is refused when a new edge would exceed ``stretch`` times the sizing at its
    ends or a face would turn by more than ``arccos(min_cos)``. With ``only_faces`` (a
    face mask) the candidates are instead the shortest edges of those faces.
    """
    n = points.shape[0]
    table = edge_table(faces)
    e = table.edges
    length = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
    edge_size = 0.5 * (size[e[:, 0]] + size[e[:, 1]])
    if only_faces is None:
        cand = length < short * edge_size
    else:
        fe = table.face_edges[only_faces]
        cand = np.zeros(e.shape[0], dtype=bool)
        cand[fe[np.arange(fe.shape[0]), np.argmin(length[fe], axis=1)]] = True
    if not cand.any():
        return points, faces, size, 0
    rank = _edge_rank(length, descending=False).astype(np.float64)
    rank[~cand] = np.inf
    # An edge is a candidate when it is the shortest short edge at both of its endpoints.
    vmin = np.full(n, np.inf)
    np.minimum.at(vmin, e[:, 0], rank)
    np.minimum.at(vmin, e[:, 1], rank)
    sel = cand & (rank == vmin[e[:, 0]]) & (rank == vmin[e[:, 1]])
    # Stars must be disjoint: a face may touch the endpoints of one selected edge only.
    owner = np.full(n, np.inf)
    owner[e[sel, 0]] = rank[sel]
    owner[e[sel, 1]] = rank[sel]
    fo = owner[faces]
    fmin = fo.min(axis=1)
    lose = np.isfinite(fo) & (fo > fmin[:, None])
    lost_rank = np.unique(fo[lose])
    sel &= ~np.isin(rank, lost_rank)
    idx = np.flatnonzero(sel)
    if idx.size == 0:
        return points, faces, size, 0
    a, b = e[idx, 0], e[idx, 1]
    # Link condition: exactly two common neighbours (the opposite vertices), both of
    # valence > 3, so that the collapse keeps a manifold without a fold.
    adj = sparse.coo_matrix(
        (np.ones(2 * e.shape[0]), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
        shape=(n, n),
    ).tocsr()
    common = adj[a].multiply(adj[b])
    n_common = np.asarray(common.sum(axis=1)).ravel()
    valence = np.asarray(adj.sum(axis=1)).ravel()
    cc = common.tocoo()
    low_valence = np.zeros(idx.size, dtype=bool)
    np.logical_or.at(low_valence, cc.row, valence[cc.col] <= 3)
    ok = (n_common == 2) & ~low_valence
    # Geometry: collapse to the midpoint; faces around a or b must not flip or stretch.
    mid = 0.5 * (points[a] + points[b])
    which = np.full(n, -1, dtype=np.int64)
    which[a] = np.arange(idx.size)
    which[b] = np.arange(idx.size)
    fw = which[faces]
    touched = (fw >= 0).any(axis=1)
    fid = fw.max(axis=1)
    in_a = np.isin(faces, a) & (fw >= 0)
    in_b = np.isin(faces, b) & (fw >= 0)
    both = (in_a.sum(axis=1) + in_b.sum(axis=1)) == 2
    moved = touched & ~both
    mf = np.flatnonzero(moved)
    owner_edge = fid[mf]
    new_p = points[faces[mf]].copy()
    at = fw[mf] >= 0
    new_p[at] = np.repeat(mid[owner_edge], at.sum(axis=1), axis=0)
    old_n = _unit(_face_normals(points, faces[mf]))
    nn = np.cross(new_p[:, 1] - new_p[:, 0], new_p[:, 2] - new_p[:, 0])
    bad_face = np.einsum("ij,ij->i", _unit(nn), old_n) < min_cos
    # New edges (those at the merged vertex) against the sizing at both of their ends.
    vs = size[faces[mf]].copy()
    merged = 0.5 * (size[a] + size[b])
    vs[at] = np.repeat(merged[owner_edge], at.sum(axis=1))
    limit = stretch * 0.5 * (vs + np.roll(vs, -1, axis=1))
    new_edge = at | np.roll(at, -1, axis=1)
    edge_len = np.linalg.norm(new_p - np.roll(new_p, -1, axis=1), axis=2)
    bad_face |= (new_edge & (edge_len > limit)).any(axis=1)
    bad = np.zeros(idx.size, dtype=bool)
    np.logical_or.at(bad, owner_edge, bad_face)
    ok &= ~bad
    if not ok.any():
        return points, faces, size, 0
    a, b, mid = a[ok], b[ok], mid[ok]
    points = points.copy()
    size = size.copy()
    size[a] = 0.5 * (size[a] + size[b])
    points[a] = mid
    remap = np.arange(n)
    remap[b] = a
    faces = remap[faces]
    keep = (
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    )
    faces = faces[keep]
    used = np.zeros(n, dtype=bool)
    used[faces.ravel()] = True
    points, faces = remove_unused_points(points, faces)
    return points, faces, size[used], int(ok.sum())


def _flip_pass(
    points: np.ndarray,
    faces: np.ndarray,
    mode: str,
    max_crease_deg: float,
    only_faces: np.ndarray | None = None,
    max_turn_deg: float | None = None,
):
    """Flip an independent set of edges ("valence" or "delaunay" criterion).

    Only where the two faces meet at less than ``max_crease_deg`` and the new faces turn
    by less than ``max_turn_deg`` (default the same) from their mean normal; with
    ``only_faces`` only the longest edge of each of those faces is a candidate."""
    table = edge_table(faces)
    ef = table.edge_faces()
    el = table.edge_local()
    e = table.edges
    f0, f1 = ef[:, 0], ef[:, 1]
    a = faces[f0, el[:, 0]]
    b = faces[f0, (el[:, 0] + 1) % 3]
    c = faces[f0, (el[:, 0] + 2) % 3]
    d = faces[f1, (el[:, 1] + 2) % 3]
    n0 = _unit(_face_normals(points, faces[f0]))
    n1 = _unit(_face_normals(points, faces[f1]))
    flat = np.einsum("ij,ij->i", n0, n1) > np.cos(np.radians(max_crease_deg))
    if mode == "valence":
        val = np.bincount(e.ravel(), minlength=points.shape[0]).astype(np.int64)
        before = (val[a] - 6) ** 2 + (val[b] - 6) ** 2 + (val[c] - 6) ** 2 + (val[d] - 6) ** 2
        after = (val[a] - 7) ** 2 + (val[b] - 7) ** 2 + (val[c] - 5) ** 2 + (val[d] - 5) ** 2
        gain = (before - after).astype(np.float64)
        ok = (val[a] > 3) & (val[b] > 3)
    else:  # Delaunay: flip when the two angles opposite the edge sum to more than pi

        def angle(at, p, q):
            u = _unit(points[p] - points[at])
            v = _unit(points[q] - points[at])
            return np.arccos(np.clip(np.einsum("ij,ij->i", u, v), -1.0, 1.0))

        gain = angle(c, a, b) + angle(d, b, a) - np.pi
        ok = np.ones(e.shape[0], dtype=bool)
    new0 = np.stack([a, d, c], axis=1)
    new1 = np.stack([d, b, c], axis=1)
    m0 = _unit(_face_normals(points, new0))
    m1 = _unit(_face_normals(points, new1))
    avg = _unit(n0 + n1)
    cos_lim = np.cos(np.radians(max_crease_deg))
    turn_lim = np.cos(np.radians(max_crease_deg if max_turn_deg is None else max_turn_deg))
    ok &= flat & (c != d) & (gain > 1e-9)
    if only_faces is not None:
        length = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
        fe = table.face_edges[only_faces]
        allowed = np.zeros(e.shape[0], dtype=bool)
        allowed[fe[np.arange(fe.shape[0]), np.argmax(length[fe], axis=1)]] = True
        ok &= allowed
    ok &= (np.einsum("ij,ij->i", m0, m1) > cos_lim) & (np.einsum("ij,ij->i", m0, avg) > turn_lim)
    ok &= np.einsum("ij,ij->i", m1, avg) > turn_lim
    # The new edge (c, d) must not exist already.
    nkey = points.shape[0]
    new_key = np.minimum(c, d) * nkey + np.maximum(c, d)
    old_key = e[:, 0] * nkey + e[:, 1]
    ok &= ~np.isin(new_key, old_key)
    score = np.where(ok, gain, -np.inf)
    order = np.lexsort((np.arange(score.size), -score))
    srank = np.empty(score.size, dtype=np.int64)
    srank[order] = np.arange(score.size)
    best_local = np.argmin(srank[table.face_edges], axis=1)
    best = table.face_edges[np.arange(faces.shape[0]), best_local]
    chosen = ok & (np.bincount(best, minlength=e.shape[0]) == 2)
    # Two flips might create the same new edge; keep the first.
    idx = np.flatnonzero(chosen)
    _, first = np.unique(new_key[idx], return_index=True)
    idx = idx[np.sort(first)]
    if idx.size == 0:
        return faces, 0
    faces = faces.copy()
    faces[f0[idx]] = new0[idx]
    faces[f1[idx]] = new1[idx]
    return faces, int(idx.size)


def tangential_relax(
    points: np.ndarray, faces: np.ndarray, weight: float = 0.5, fixed: np.ndarray | None = None
) -> np.ndarray:
    """Move each vertex towards the area-weighted centroid of its ring, within its tangent plane.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    faces : ndarray of shape (m, 3)
    weight : float
        Fraction of the way to the centroid.
    fixed : ndarray of bool, shape (n,), optional
        Vertices that must not move.
    """
    fn = _face_normals(points, faces)
    area = 0.5 * np.sqrt(np.einsum("ij,ij->i", fn, fn))
    cen = (points[faces[:, 0]] + points[faces[:, 1]] + points[faces[:, 2]]) / 3.0
    n = points.shape[0]
    wsum = np.zeros(n)
    csum = np.zeros((n, 3))
    nsum = np.zeros((n, 3))
    for j in range(3):
        np.add.at(wsum, faces[:, j], area)
        np.add.at(csum, faces[:, j], cen * area[:, None])
        np.add.at(nsum, faces[:, j], fn)
    target = csum / np.maximum(wsum, 1e-300)[:, None]
    normal = _unit(nsum)
    move = target - points
    move -= np.einsum("ij,ij->i", move, normal)[:, None] * normal
    if fixed is not None:
        move[fixed] = 0.0
    return points + weight * move


def guarded_move(
    points: np.ndarray,
    faces: np.ndarray,
    new_points: np.ndarray,
    min_cos: float = 0.2,
    check: np.ndarray | None = None,
) -> np.ndarray:
    """``new_points``, except that vertices of faces the move would turn by more than
    ``arccos(min_cos)``, or (among the faces selected by ``check``, a boolean mask of
    faces) make intersect another face, keep their old position.

    Smoothing and projection must not fold the surface through itself in narrow places.
    """
    old_n = _unit(_face_normals(points, faces))
    out = new_points.copy()
    for _ in range(5):
        new_n = _unit(_face_normals(out, faces))
        bad = np.einsum("ij,ij->i", old_n, new_n) < min_cos
        if not bad.any():
            break
        back = np.unique(faces[bad].ravel())
        out[back] = points[back]
    if check is not None and check.any():
        # A move may also push a face through a nearby, unrelated part of the surface.
        sub = faces[check]
        for _ in range(6):
            pairs = intersecting_pairs(out, sub)
            if pairs.size == 0:
                break
            back = np.unique(sub[pairs.ravel()].ravel())
            moved = back[np.any(out[back] != points[back], axis=1)]
            if moved.size == 0:
                break
            out[moved] = points[moved]
    return out


def delaunay_flips(
    points: np.ndarray, faces: np.ndarray, max_passes: int = 10, max_crease_deg: float = 10.0
) -> np.ndarray:
    """Flip edges of nearly flat face pairs until the surface is locally Delaunay."""
    for _ in range(max_passes):
        faces, k = _flip_pass(points, faces, "delaunay", max_crease_deg)
        if k == 0:
            break
    return faces


def _guard_faces(guard, points: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    if guard is None:
        return None
    return np.asarray(guard(points), dtype=bool)[faces].any(axis=1)


def _min_angles(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    p = points[faces]
    e = [p[:, (j + 1) % 3] - p[:, j] for j in range(3)]
    ang = []
    for j in range(3):
        u, v = _unit(e[j]), _unit(-e[(j + 2) % 3])
        ang.append(np.arccos(np.clip(np.einsum("ij,ij->i", u, v), -1.0, 1.0)))
    return np.degrees(np.min(ang, axis=0))


def sliver_cleanup(
    points: np.ndarray,
    faces: np.ndarray,
    size: np.ndarray,
    min_angle: float = 12.0,
    passes: int = 4,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Remove triangles with an angle below ``min_angle`` degrees that the regular rules
    leave at sharp features: collapse the short edge of a needle, flip the long edge of
    a cap. Looser limits than the remeshing (new edges up to 2.5 x the size, faces may
    turn up to 90 degrees, creases up to 60 degrees); TetGen refines hard around such
    triangles and the resulting tets are beyond repair."""
    for _ in range(passes):
        bad = _min_angles(points, faces) < min_angle
        if not bad.any():
            break
        points, faces, size, k1 = _collapse_pass(
            points, faces, size, stretch=2.5, min_cos=0.0, only_faces=bad
        )
        bad = _min_angles(points, faces) < min_angle
        faces, k2 = _flip_pass(points, faces, "delaunay", 120.0, only_faces=bad, max_turn_deg=70.0)
        if k1 + k2 == 0:
            break
    return points, faces, size


def remesh(
    points: np.ndarray,
    faces: np.ndarray,
    target: float | Callable[[np.ndarray], np.ndarray],
    project: Projector | None = None,
    iterations: int = 10,
    guard: Callable[[np.ndarray], np.ndarray] | None = None,
    max_passes: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Isotropic remeshing of a closed manifold surface to edge length ``target``.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
        Vertices (any length unit; ``target`` uses the same).
    faces : ndarray of shape (m, 3)
        Consistently oriented triangles of a closed 2-manifold.
    target : float or callable
        Desired edge length, or a function giving it at (k, 3) points (a sizing field).
    project : callable, optional
        Maps (k, 3) points onto the reference surface; without it vertices stay on the
        current (piecewise-linear) surface only approximately.
    iterations : int
        Number of split/collapse/flip/relax rounds.
    guard : callable, optional
        Maps (n, 3) vertices to a boolean mask of where smoothing moves must be checked
        for self-intersections (narrow places); moves that would intersect are undone.
    max_passes : int
        Split, collapse and flip passes per round (each pass acts on an independent set).

    Returns
    -------
    points, faces : ndarray
        The remeshed surface, still closed and oriented.

    Examples
    --------
    >>> import pyvista as pv
    >>> s = pv.Icosphere(radius=1.0, nsub=3)
    >>> f = s.faces.reshape(-1, 4)[:, 1:]
    >>> unit = lambda x: x / np.linalg.norm(x, axis=1, keepdims=True)
    >>> p, f2 = remesh(np.asarray(s.points), f, 0.5, unit)
    >>> bool(80 < f2.shape[0] < 160)
    True
    """
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)

    def sizing(x: np.ndarray) -> np.ndarray:
        if callable(target):
            return np.asarray(target(x), dtype=np.float64)
        return np.full(x.shape[0], float(target))

    for it in range(iterations):
        n_split = n_coll = n_flip = 0
        size = sizing(points)
        for _ in range(max_passes):
            points, faces, size, k = _split_pass(points, faces, size)
            n_split += k
            if k == 0:
                break
        for _ in range(max_passes):
            points, faces, size, k = _collapse_pass(points, faces, size)
            n_coll += k
            if k == 0:
                break
        for _ in range(max_passes):
            faces, k = _flip_pass(points, faces, "valence", 30.0)
            n_flip += k
            if k == 0:
                break
        moved = tangential_relax(points, faces)
        if project is not None:
            moved = project(moved)
        points = guarded_move(points, faces, moved, check=_guard_faces(guard, points, faces))
        log.debug(
            "remesh round %d: %d splits, %d collapses, %d flips, %d faces",
            it,
            n_split,
            n_coll,
            n_flip,
            faces.shape[0],
        )
    # Edges far below their size survive where the strict rules block every collapse
    # (sharp rims next to much larger triangles); remove them with looser limits.
    size = sizing(points)
    for _ in range(max_passes):
        points, faces, size, k = _collapse_pass(
            points, faces, size, short=0.4, stretch=2.0, min_cos=0.2
        )
        if k == 0:
            break
    points, faces, size = sliver_cleanup(points, faces, size)
    # End on Delaunay flips: a surface edge whose opposite angles sum to more than pi lets
    # TetGen put a flat "cap" tet on the two faces; relaxation in between keeps the sizes.
    for _ in range(3):
        faces = delaunay_flips(points, faces, max_crease_deg=40.0)
        moved = tangential_relax(points, faces, weight=0.3)
        if project is not None:
            moved = project(moved)
        points = guarded_move(points, faces, moved, check=_guard_faces(guard, points, faces))
    faces = delaunay_flips(points, faces, max_crease_deg=40.0)
    return points, faces
