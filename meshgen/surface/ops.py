"""Local operations of the surface remeshing (:mod:`meshgen.surface.remesh`).

Each pass acts on an independent set of edges chosen deterministically (by length or
gain, index tie-break): splits of edges that are the longest of both their faces,
collapses of edges whose endpoint stars are disjoint (link condition, no long new edge,
no turned face), flips towards valence 6 or the Delaunay criterion on nearly flat pairs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from meshgen.surface.topology import edge_table, remove_unused_points

__all__ = ["collapse_short_edges", "face_area_vectors", "flip_pass", "split_pass", "unit"]


def face_area_vectors(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Right-hand-rule normals of the faces scaled by twice their area (not unit length).

    The one cross product of the package: :func:`meshgen.electrodes.geometry.face_normals`
    normalises these into unit normals and areas; callers here normalise with
    :func:`unit` or weight by area.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    faces : ndarray of shape (m, 3)

    Returns
    -------
    ndarray of shape (m, 3)
        ``(b - a) x (c - a)`` per face ``(a, b, c)``.

    Examples
    --------
    >>> face_area_vectors(np.eye(3), np.array([[0, 1, 2]])).tolist()
    [[1.0, 1.0, 1.0]]
    """
    # On coordinate columns (1-d gathers and products, the result's columns written once):
    # the same operations per face as on gathered rows, a third of the time.
    pts = np.asarray(points)
    corners = [np.asarray(faces[:, j]) for j in range(3)]
    u, v = [], []
    for x in range(3):
        col = np.ascontiguousarray(pts[:, x])
        a = col[corners[0]]
        u.append(col[corners[1]] - a)
        v.append(col[corners[2]] - a)
    out = np.empty((len(corners[0]), 3), dtype=u[0].dtype)
    for x in range(3):
        y, z = (x + 1) % 3, (x + 2) % 3
        np.subtract(u[y] * v[z], u[z] * v[y], out=out[:, x])
    return out


def unit(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]
    # a plain division, then zero where the norm is not positive: the same numbers as
    # np.divide(..., where=n > 0) into zeros, at a third of its cost
    with np.errstate(divide="ignore", invalid="ignore"):
        out = v / n
    zero = ~(n[..., 0] > 0)
    if zero.any():
        out[zero] = 0.0
    return out


def _norm3(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=-1)`` of vectors along a last axis of length 3, bit for bit.

    The same sums in the same order, ``(x x + y y) + z z``, on whole columns: numpy
    reduces a short axis one row at a time, ten times slower on the remeshing's arrays.
    """
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def _cross3(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``np.cross(u, v)`` of (n, 3) rows, bit for bit: numpy's products and differences
    (``u1 v2 - u2 v1``, ...) on columns, without its generic machinery (5x faster here)."""
    out = np.empty(np.broadcast_shapes(u.shape, v.shape), dtype=np.result_type(u, v))
    for x in range(3):
        y, z = (x + 1) % 3, (x + 2) % 3
        np.subtract(u[:, y] * v[:, z], u[:, z] * v[:, y], out=out[:, x])
    return out


def _row_max3(v: np.ndarray) -> np.ndarray:
    """``v.max(axis=1)`` of an (n, 3) array, columnwise (same values, a tenth of the time)."""
    return np.maximum(np.maximum(v[:, 0], v[:, 1]), v[:, 2])


def _row_min3(v: np.ndarray) -> np.ndarray:
    """``v.min(axis=1)`` of an (n, 3) array (no NaN), columnwise."""
    return np.minimum(np.minimum(v[:, 0], v[:, 1]), v[:, 2])


def _stable_float_order(values: np.ndarray) -> np.ndarray:
    """``np.argsort(values, kind="stable")`` of a float array, bit for bit.

    numpy's stable sort of floats is a merge sort several times slower than its default
    sort; the default sort's order is the stable one wherever the values differ, and the
    runs of equal values (ties; -0.0 equals 0.0) are put in index order by one sort of
    ``run << bits | index`` packed into int64. NaN (never in lengths or gains) is left
    to numpy.
    """
    n = values.size
    if n < 2 or np.isnan(values).any():
        return np.argsort(values, kind="stable")
    order = np.argsort(values)
    s = values[order]
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(s[1:], s[:-1], out=new[1:])
    if new.all():
        return order
    shift = int(n - 1).bit_length()
    packed = np.cumsum(new, dtype=np.int64) - 1
    packed <<= shift
    packed |= order
    packed.sort()
    packed &= (1 << shift) - 1
    return packed


def _edge_rank(lengths: np.ndarray, descending: bool) -> np.ndarray:
    """Rank of each edge by length with the edge index as tie-break (deterministic)."""
    ids = np.arange(lengths.size)
    # a stable sort breaks ties by index: lexsort((ids, lengths)) at half the cost
    order = _stable_float_order(-lengths if descending else lengths)
    rank = np.empty(lengths.size, dtype=np.int64)
    rank[order] = ids
    return rank


def split_pass(
    points: np.ndarray, faces: np.ndarray, size: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Split at their midpoint the edges longer than 4/3 of the sizing that are the
    longest edge of both their faces (an independent set: no face is split twice).

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    faces : ndarray of shape (m, 3)
    size : ndarray of shape (n,)
        Target edge length at each vertex.

    Returns
    -------
    points, faces, size : ndarray
        New points appended, each with the mean size of its edge.
    n_split : int
    """
    table = edge_table(faces)
    e = table.edges
    length = _norm3(points[e[:, 0]] - points[e[:, 1]])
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


def _tri_min_angle(p: np.ndarray) -> np.ndarray:
    """Smallest angle (degrees) of triangles given by their corners, shape (m, 3, 3)."""
    e = [p[:, (j + 1) % 3] - p[:, j] for j in range(3)]
    cos = [
        np.einsum("ij,ij->i", unit(e[j]), unit(-e[(j + 2) % 3])).clip(-1.0, 1.0) for j in range(3)
    ]
    return np.degrees(np.arccos(np.max(cos, axis=0)))


def collapse_short_edges(
    points: np.ndarray,
    faces: np.ndarray,
    size: np.ndarray,
    short: float = 0.8,
    stretch: float = 4.0 / 3.0,
    min_cos: float = 0.5,
    only_faces: np.ndarray | None = None,
    fixed: np.ndarray | None = None,
    kept: dict | None = None,
    skip: np.ndarray | None = None,
    min_angle: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Collapse an independent set of edges shorter than ``short`` times the sizing.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    faces : ndarray of shape (m, 3)
        A closed, consistently oriented manifold.
    size : ndarray of shape (n,)
        Target edge length at each vertex.
    short : float
        Candidates are edges shorter than ``short`` times the mean size at their ends.
    stretch : float
        A collapse is refused when a new edge would exceed ``stretch`` times the sizing
        at its ends ...
    min_cos : float
        ... or a face would turn by more than ``arccos(min_cos)``.
    only_faces : ndarray of bool, optional
        A face mask: the candidates are instead the shortest edges of those faces.
    fixed : ndarray of bool, optional
        A vertex mask of vertices that stay where they are: an edge with one fixed end
        collapses onto that end, an edge with two is never collapsed.
    kept : dict, optional
        Receives the masks of the surviving faces (``"faces"``, in order) and points
        (``"points"``), and the edges that were chosen but refused (``"refused"``,
        vertex pairs before the renumbering).
    skip : ndarray of shape (k, 2), optional
        Vertex pairs that are not candidates.
    min_angle : float
        Refuse collapses that leave a triangle with an angle below this (degrees), unless
        it had one before.

    Returns
    -------
    points, faces, size : ndarray
        The surface after the collapses (unused points removed).
    n_collapsed : int
    """
    n = points.shape[0]
    table = edge_table(faces)
    e = table.edges
    length = _norm3(points[e[:, 0]] - points[e[:, 1]])
    cand = _collapse_candidates(table, length, size, n, short, only_faces, fixed, skip)
    if kept is not None:
        kept["refused"] = np.zeros((0, 2), dtype=np.int64)
    if not cand.any():
        return points, faces, size, 0
    idx = _independent_collapses(e, faces, length, cand, n)
    if idx.size == 0:
        return points, faces, size, 0
    a, b = e[idx, 0], e[idx, 1]
    if fixed is not None:  # the kept vertex ``a`` is the fixed one
        swap = fixed[b]
        a, b = np.where(swap, b, a), np.where(swap, a, b)
    mid = 0.5 * (points[a] + points[b])
    if fixed is not None:
        mid[fixed[a]] = points[a[fixed[a]]]
    ok = _link_condition(e, faces, a, b, n)
    ok &= ~_collapse_harms_faces(
        points, faces, size, a, b, mid, fixed, stretch=stretch, min_cos=min_cos,
        min_angle=min_angle,
    )  # fmt: skip
    if kept is not None:
        kept["refused"] = np.stack([a[~ok], b[~ok]], axis=1)
    if not ok.any():
        return points, faces, size, 0
    return _apply_collapses(points, faces, size, a[ok], b[ok], mid[ok], fixed, kept)


def _collapse_candidates(
    table: Any,
    length: np.ndarray,
    size: np.ndarray,
    n: int,
    short: float,
    only_faces: np.ndarray | None,
    fixed: np.ndarray | None,
    skip: np.ndarray | None,
) -> np.ndarray:
    """Edges that may be collapsed: short ones (or the shortest of ``only_faces``), not
    between two fixed vertices, not in ``skip``.

    Parameters
    ----------
    table : EdgeTable
        Edges of the surface (:func:`meshgen.surface.topology.edge_table`).
    length : ndarray of shape (n_edges,)
    size : ndarray of shape (n,)
    n : int
        Number of points (the key of a vertex pair is ``i * n + j``).
    short, only_faces, fixed, skip
        As in :func:`collapse_short_edges`.

    Returns
    -------
    ndarray of bool, shape (n_edges,)
    """
    e = table.edges
    if only_faces is None:
        cand = length < short * (0.5 * (size[e[:, 0]] + size[e[:, 1]]))
    else:
        fe = table.face_edges[only_faces]
        cand = np.zeros(e.shape[0], dtype=bool)
        cand[fe[np.arange(fe.shape[0]), np.argmin(length[fe], axis=1)]] = True
    if fixed is not None:
        cand &= ~(fixed[e[:, 0]] & fixed[e[:, 1]])
    if skip is not None and len(skip):
        sk = np.sort(np.asarray(skip, dtype=np.int64), axis=1)
        cand &= ~np.isin(e[:, 0] * n + e[:, 1], sk[:, 0] * n + sk[:, 1])
    return cand


def _independent_collapses(
    e: np.ndarray, faces: np.ndarray, length: np.ndarray, cand: np.ndarray, n: int
) -> np.ndarray:
    """Candidates that are the shortest candidate at both endpoints and whose stars are
    disjoint (a face touches the endpoints of one chosen edge only).

    Parameters
    ----------
    e : ndarray of shape (n_edges, 2)
    faces : ndarray of shape (m, 3)
    length : ndarray of shape (n_edges,)
    cand : ndarray of bool, shape (n_edges,)
    n : int
        Number of points.

    Returns
    -------
    ndarray of int64
        Chosen edge indices, ascending.
    """
    int_rank = _edge_rank(length, descending=False)
    rank = int_rank.astype(np.float64)
    rank[~cand] = np.inf
    vmin = np.full(n, np.inf)
    np.minimum.at(vmin, e[:, 0], rank)
    np.minimum.at(vmin, e[:, 1], rank)
    sel = cand & (rank == vmin[e[:, 0]]) & (rank == vmin[e[:, 1]])
    owner = np.full(n, np.inf)
    owner[e[sel, 0]] = rank[sel]
    owner[e[sel, 1]] = rank[sel]
    fo = owner[faces]
    fmin = _row_min3(fo)
    lose = np.isfinite(fo) & (fo > fmin[:, None])
    # ranks are edge positions 0 .. n_edges - 1: a table of the lost ones, not np.isin
    lost = np.zeros(rank.size, dtype=bool)
    lost[fo[lose].astype(np.int64)] = True
    sel &= ~lost[int_rank]
    return np.flatnonzero(sel)


def _link_condition(
    e: np.ndarray, faces: np.ndarray, a: np.ndarray, b: np.ndarray, n: int
) -> np.ndarray:
    """Whether collapsing ``a``-``b`` keeps a manifold without a fold: exactly two common
    neighbours (the opposite vertices), both of valence > 3.

    Parameters
    ----------
    e : ndarray of shape (n_edges, 2)
    faces : ndarray of shape (m, 3)
    a, b : ndarray of int64, shape (k,)
        The endpoints of the chosen edges (no vertex in two of them).
    n : int
        Number of points.

    Returns
    -------
    ndarray of bool, shape (k,)
    """
    k = a.size

    def neighbour_keys(ends: np.ndarray) -> np.ndarray:
        # ``t * n + c`` for every neighbour ``c`` of ``ends[t]``: the other corners of
        # the faces at it (only those faces are read, not an adjacency of the surface)
        which = np.full(n, -1, dtype=np.int64)
        which[ends] = np.arange(k)
        fw = which[faces]
        f, j = np.nonzero(fw >= 0)
        t = fw[f, j]
        c = np.concatenate([faces[f, (j + 1) % 3], faces[f, (j + 2) % 3]])
        return np.unique(np.concatenate([t, t]) * n + c)

    # the keys in both (sorted, each list duplicate-free): a search of one in the other
    # gives what sorting their concatenation and taking the repeats gave
    ka, kb = neighbour_keys(a), neighbour_keys(b)
    at = np.searchsorted(kb, ka).clip(max=max(kb.size - 1, 0))
    common = ka[kb[at] == ka] if kb.size else ka[:0]
    row, col = common // n, common % n
    n_common = np.bincount(row, minlength=k)
    valence = np.bincount(e.ravel(), minlength=n)
    low_valence = np.zeros(k, dtype=bool)
    low_valence[row[valence[col] <= 3]] = True
    return (n_common == 2) & ~low_valence


def _collapse_harms_faces(
    points: np.ndarray,
    faces: np.ndarray,
    size: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    mid: np.ndarray,
    fixed: np.ndarray | None,
    *,
    stretch: float,
    min_cos: float,
    min_angle: float,
) -> np.ndarray:
    """Whether a collapse would turn, stretch or sharpen one of the faces that move.

    Parameters
    ----------
    points, faces, size
        The surface and its sizing.
    a, b : ndarray of int64, shape (k,)
        Kept and removed endpoint of each collapse.
    mid : ndarray of shape (k, 3)
        Where the merged vertex goes.
    fixed : ndarray of bool, optional
        Fixed vertices (keep their size).
    stretch, min_cos, min_angle
        As in :func:`collapse_short_edges`.

    Returns
    -------
    ndarray of bool, shape (k,)
    """
    n = points.shape[0]
    which = np.full(n, -1, dtype=np.int64)
    which[a] = np.arange(a.size)
    which[b] = np.arange(a.size)
    fw = which[faces]
    at_any = fw >= 0
    touched = at_any[:, 0] | at_any[:, 1] | at_any[:, 2]
    fid = _row_max3(fw)
    is_a = np.zeros(n, dtype=bool)
    is_a[a] = True
    is_b = np.zeros(n, dtype=bool)
    is_b[b] = True
    in_a = is_a[faces] & (fw >= 0)
    in_b = is_b[faces] & (fw >= 0)
    # the two faces on the edge vanish; every other face at a or b moves
    in_ab = in_a.view(np.int8) + in_b.view(np.int8)
    both = (in_ab[:, 0] + in_ab[:, 1] + in_ab[:, 2]) == 2
    mf = np.flatnonzero(touched & ~both)
    owner_edge = fid[mf]
    new_p = points[faces[mf]]  # (a gather: already a copy)
    at = at_any[mf]
    n_at = at.view(np.int8)
    n_at = n_at[:, 0] + n_at[:, 1] + n_at[:, 2]
    new_p[at] = np.repeat(mid[owner_edge], n_at, axis=0)
    old_n = unit(face_area_vectors(points, faces[mf]))
    nn = _cross3(new_p[:, 1] - new_p[:, 0], new_p[:, 2] - new_p[:, 0])
    bad_face = np.einsum("ij,ij->i", unit(nn), old_n) < min_cos
    # New edges (those at the merged vertex) against the sizing at both of their ends.
    vs = size[faces[mf]]
    merged = 0.5 * (size[a] + size[b])
    if fixed is not None:
        merged[fixed[a]] = size[a[fixed[a]]]
    vs[at] = np.repeat(merged[owner_edge], n_at)
    limit = stretch * 0.5 * (vs + np.roll(vs, -1, axis=1))
    new_edge = at | np.roll(at, -1, axis=1)
    edge_len = _norm3(new_p - np.roll(new_p, -1, axis=1))
    long = new_edge & (edge_len > limit)
    bad_face |= long[:, 0] | long[:, 1] | long[:, 2]
    if min_angle > 0:
        bad_face |= (_tri_min_angle(new_p) < min_angle) & (
            _tri_min_angle(points[faces[mf]]) >= min_angle
        )
    bad = np.zeros(a.size, dtype=bool)
    np.logical_or.at(bad, owner_edge, bad_face)
    return bad


def _apply_collapses(
    points: np.ndarray,
    faces: np.ndarray,
    size: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    mid: np.ndarray,
    fixed: np.ndarray | None,
    kept: dict | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Merge each ``b`` into ``a`` at ``mid``, drop the degenerate faces and unused points.

    Parameters
    ----------
    points, faces, size
        The surface and its sizing (not modified).
    a, b : ndarray of int64, shape (k,)
        Kept and removed endpoint of each accepted collapse.
    mid : ndarray of shape (k, 3)
    fixed : ndarray of bool, optional
        Fixed vertices keep their size.
    kept : dict, optional
        Receives the ``"faces"`` and ``"points"`` masks (see :func:`collapse_short_edges`).

    Returns
    -------
    points, faces, size : ndarray
    n_collapsed : int
    """
    n = points.shape[0]
    points = points.copy()
    size = size.copy()
    keep_size = fixed[a] if fixed is not None else np.zeros(a.size, dtype=bool)
    size[a] = np.where(keep_size, size[a], 0.5 * (size[a] + size[b]))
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
    if kept is not None:
        kept["faces"], kept["points"] = keep, used
    points, faces = remove_unused_points(points, faces)
    return points, faces, size[used], int(a.size)


def flip_pass(
    points: np.ndarray,
    faces: np.ndarray,
    mode: str,
    max_crease_deg: float,
    only_faces: np.ndarray | None = None,
    max_turn_deg: float | None = None,
    frozen_faces: np.ndarray | None = None,
    min_angle: float = 0.0,
) -> tuple[np.ndarray, int]:
    """Flip an independent set of edges ("valence" or "delaunay" criterion).

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    faces : ndarray of shape (m, 3)
        A closed, consistently oriented manifold.
    mode : {"valence", "delaunay"}
        Flip towards valence 6, or where the angles opposite an edge sum beyond pi.
    max_crease_deg : float
        Only where the two faces meet at less than this.
    only_faces : ndarray of bool, optional
        A face mask: only the longest edge of each of those faces is a candidate.
    max_turn_deg : float, optional
        The new faces turn by less than this from the old pair's mean normal (default
        ``max_crease_deg``).
    frozen_faces : ndarray of bool, optional
        A face mask whose edges are never flipped.
    min_angle : float
        Refuse flips that leave a triangle with an angle below this (degrees) and below
        the old faces' smallest.

    Returns
    -------
    faces : ndarray of shape (m, 3)
    n_flipped : int
    """
    table = edge_table(faces)
    ef = table.edge_faces()
    el = table.edge_local()
    e = table.edges
    f0, f1 = ef[:, 0], ef[:, 1]
    a = faces[f0, el[:, 0]]
    b = faces[f0, (el[:, 0] + 1) % 3]
    c = faces[f0, (el[:, 0] + 2) % 3]
    d = faces[f1, (el[:, 1] + 2) % 3]
    # Each face's normal once (not once per edge); every number below is computed row by
    # row, so taking rows of it, or computing only the rows of the edges still allowed,
    # gives the same bits as computing them for every edge.
    fn = unit(face_area_vectors(points, faces))
    n0, n1 = fn[f0], fn[f1]
    flat = np.einsum("ij,ij->i", n0, n1) > np.cos(np.radians(max_crease_deg))
    gain, ok = _flip_gain(points, e, (a, b, c, d), mode)
    cos_lim = np.cos(np.radians(max_crease_deg))
    turn_lim = np.cos(np.radians(max_crease_deg if max_turn_deg is None else max_turn_deg))
    ok &= flat & (c != d) & (gain > 1e-9)
    if frozen_faces is not None:
        ok &= ~frozen_faces[f0] & ~frozen_faces[f1]
    if only_faces is not None:
        length = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
        fe = table.face_edges[only_faces]
        allowed = np.zeros(e.shape[0], dtype=bool)
        allowed[fe[np.arange(fe.shape[0]), np.argmax(length[fe], axis=1)]] = True
        ok &= allowed
    # The new faces' shape and turn, for the edges that are still candidates only.
    cand = np.flatnonzero(ok)
    new0 = np.stack([a[cand], d[cand], c[cand]], axis=1)
    new1 = np.stack([d[cand], b[cand], c[cand]], axis=1)
    keep = np.ones(cand.size, dtype=bool)
    if min_angle > 0:
        new_min = np.minimum(_tri_min_angle(points[new0]), _tri_min_angle(points[new1]))
        old_min = np.minimum(
            _tri_min_angle(points[faces[f0[cand]]]), _tri_min_angle(points[faces[f1[cand]]])
        )
        keep &= (new_min >= min_angle) | (new_min > old_min)
    m0 = unit(face_area_vectors(points, new0))
    m1 = unit(face_area_vectors(points, new1))
    avg = unit(n0[cand] + n1[cand])
    keep &= (np.einsum("ij,ij->i", m0, m1) > cos_lim) & (np.einsum("ij,ij->i", m0, avg) > turn_lim)
    keep &= np.einsum("ij,ij->i", m1, avg) > turn_lim
    ok[cand] = keep
    # The new edge (c, d) must not exist already (the edges' keys are sorted).
    nkey = points.shape[0]
    new_key = np.minimum(c, d) * nkey + np.maximum(c, d)
    old_key = e[:, 0] * nkey + e[:, 1]
    at = np.searchsorted(old_key, new_key[cand]).clip(max=old_key.size - 1)
    ok[cand] &= old_key[at] != new_key[cand]
    idx = _independent_flips(table, ok, gain, new_key)
    if idx.size == 0:
        return faces, 0
    faces = faces.copy()
    faces[f0[idx]] = np.stack([a[idx], d[idx], c[idx]], axis=1)
    faces[f1[idx]] = np.stack([d[idx], b[idx], c[idx]], axis=1)
    return faces, int(idx.size)


def _flip_gain(
    points: np.ndarray,
    e: np.ndarray,
    abcd: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    mode: str,
) -> tuple[np.ndarray, np.ndarray]:
    """What flipping each edge ``a``-``b`` into ``c``-``d`` gains, and whether it may.

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    e : ndarray of shape (n_edges, 2)
    abcd : tuple of ndarray
        Per edge: its ends ``a``, ``b`` and the opposite vertices ``c``, ``d``.
    mode : {"valence", "delaunay"}
        ``"valence"``: the drop of the squared distance of the four valences from 6 (no
        end may fall to valence 3); ``"delaunay"``: how far the two angles opposite the
        edge sum beyond pi.

    Returns
    -------
    gain : ndarray of float64, shape (n_edges,)
    ok : ndarray of bool, shape (n_edges,)
    """
    a, b, c, d = abcd
    if mode == "valence":
        val = np.bincount(e.ravel(), minlength=points.shape[0]).astype(np.int64)
        before = (val[a] - 6) ** 2 + (val[b] - 6) ** 2 + (val[c] - 6) ** 2 + (val[d] - 6) ** 2
        after = (val[a] - 7) ** 2 + (val[b] - 7) ** 2 + (val[c] - 5) ** 2 + (val[d] - 5) ** 2
        return (before - after).astype(np.float64), (val[a] > 3) & (val[b] > 3)

    def angle(at, p, q):
        u = unit(points[p] - points[at])
        v = unit(points[q] - points[at])
        return np.arccos(np.clip(np.einsum("ij,ij->i", u, v), -1.0, 1.0))

    return angle(c, a, b) + angle(d, b, a) - np.pi, np.ones(e.shape[0], dtype=bool)


def _independent_flips(
    table: Any, ok: np.ndarray, gain: np.ndarray, new_key: np.ndarray
) -> np.ndarray:
    """Allowed flips that are the best of both their faces, each new edge made once.

    Parameters
    ----------
    table : EdgeTable
        Edges of the surface.
    ok : ndarray of bool, shape (n_edges,)
        Allowed flips.
    gain : ndarray of shape (n_edges,)
        Their gain (ties broken by edge index).
    new_key : ndarray of int64, shape (n_edges,)
        Key of the edge each flip creates.

    Returns
    -------
    ndarray of int64
        Edges to flip, ascending.
    """
    score = np.where(ok, gain, -np.inf)
    order = _stable_float_order(-score)  # ties by index, as lexsort with the index
    srank = np.empty(score.size, dtype=np.int64)
    srank[order] = np.arange(score.size)
    best_local = np.argmin(srank[table.face_edges], axis=1)
    best = table.face_edges[np.arange(table.face_edges.shape[0]), best_local]
    chosen = ok & (np.bincount(best, minlength=ok.shape[0]) == 2)
    # Two flips might create the same new edge; keep the first.
    idx = np.flatnonzero(chosen)
    _, first = np.unique(new_key[idx], return_index=True)
    return idx[np.sort(first)]
