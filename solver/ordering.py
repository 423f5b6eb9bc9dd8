"""Fill-reducing orderings from the mesh geometry: geometric nested dissection.

A mesh embedded in 3D with bounded element aspect ratio is split well by planes.  Each
part is cut by the plane, among a few directions and positions near its median, that the
fewest mesh edges cross; the smallest set of nodes touching every crossing edge (a minimum
vertex cover of the bipartite graph of crossing edges, Koenig's theorem) is the separator,
ordered after both halves.  All parts of one level are cut at once (vectorised).

Measured (MKL PARDISO factor entries / Mflop of the factorisation; ``bench_solver.py
--orderings``): on the EIDORS extruded thorax (12,247 free nodes) METIS 1.48 M / 426,
CHOLMOD nesdis 1.45 M / 414, AMD 2.13 M / 1045, this ordering 1.65 M / 460; on the graded
LIDC forward mesh (10,514 free nodes) METIS 1.27 M / 355, nesdis 1.26 M / 358, AMD
1.98 M / 1035, this ordering 1.56 M / 454.  In numpy it costs about what MKL's own METIS
costs inside a PARDISO analysis, so :func:`solver.forward.forward` keeps MKL's METIS for
a mesh without a stored ordering; this module is the pure numpy/scipy alternative
(no METIS, no CHOLMOD) and the comparison point of the benchmark.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, maximum_bipartite_matching

from solver.errors import SolverError
from solver.sorting import stable_argsort

__all__ = ["geometric_nested_dissection", "pattern_edges", "separator_cover"]

# Cut directions: the axes, then the body and face diagonals (tried in this order).
_DIRECTIONS = np.array(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [1, 1, -1], [1, -1, 1], [-1, 1, 1]], dtype=float
)
_DIRECTIONS /= np.linalg.norm(_DIRECTIONS, axis=1)[:, None]


def pattern_edges(indptr: np.ndarray, indices: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The strict upper-triangle entries of a CSR pattern among its first ``n`` unknowns.

    Parameters
    ----------
    indptr, indices : ndarray
        CSR pattern (e.g. the upper triangle of a system matrix).
    n : int
        Only entries whose row and column are both below ``n`` are kept (the node block of
        a CEM system, whose electrode unknowns come last).

    Returns
    -------
    lo, hi : ndarray of int64
        Row and column of each kept entry, ``lo < hi``.

    Examples
    --------
    >>> lo, hi = pattern_edges(np.array([0, 2, 3, 4]), np.array([0, 2, 1, 2]), 3)
    >>> lo.tolist(), hi.tolist()
    ([0], [2])
    """
    indptr = np.asarray(indptr, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    rows = np.repeat(np.arange(indptr.size - 1, dtype=np.int64), np.diff(indptr))
    keep = (indices > rows) & (indices < n) & (rows < n)
    return rows[keep], indices[keep]


def separator_cover(left_end: np.ndarray, right_end: np.ndarray, n: int) -> np.ndarray:
    """A minimum set of nodes touching every given edge between two sides.

    The edges join ``left_end[i]`` on one side to ``right_end[i]`` on the other, so they
    form a bipartite graph; by Koenig's theorem a maximum matching gives a minimum vertex
    cover: the left nodes not reached from an unmatched left node by an alternating path,
    and the right nodes that are reached.

    Parameters
    ----------
    left_end, right_end : ndarray of int
        The two ends of each crossing edge (node indices below ``n``; the two sets are
        disjoint).
    n : int
        Number of nodes.

    Returns
    -------
    ndarray of shape (n,), bool
        The separator nodes.

    Examples
    --------
    >>> separator_cover(np.array([0, 0, 0]), np.array([1, 2, 3]), 4).tolist()
    [True, False, False, False]
    """
    cover = np.zeros(n, dtype=bool)
    if left_end.size == 0:
        return cover
    mark = np.zeros(n, dtype=np.int64)
    mark[left_end] = 1
    u = np.flatnonzero(mark)
    mark[u] = np.arange(u.size)
    ui = mark[left_end]
    mark[:] = 0
    mark[right_end] = 1
    v = np.flatnonzero(mark)
    mark[v] = np.arange(v.size)
    vi = mark[right_end]
    nu, nv = u.size, v.size
    # the bipartite graph in CSR, rows = left nodes (built directly: no COO conversion)
    by_row = stable_argsort(ui, nu)
    indptr = np.zeros(nu + 1, dtype=np.int64)
    np.cumsum(np.bincount(ui, minlength=nu), out=indptr[1:])
    cols = vi[by_row]
    g = sp.csr_matrix((np.ones(cols.size, dtype=np.int8), cols, indptr), shape=(nu, nv))
    match = maximum_bipartite_matching(g, perm_type="column")  # left -> right, or -1
    free = np.flatnonzero(match < 0)
    partner = np.full(nv, -1, dtype=np.int64)
    partner[match[match >= 0]] = np.flatnonzero(match >= 0)
    # alternating paths from the unmatched left nodes: left -> right along any edge,
    # right -> left along its matching; graph rows: left, right, then a source
    src = nu + nv
    has = partner >= 0
    d_indptr = np.concatenate(
        [indptr, cols.size + np.cumsum(has), [cols.size + int(has.sum()) + free.size]]
    )
    d_indices = np.concatenate([cols + nu, partner[has], free])
    d = sp.csr_matrix(
        (np.ones(d_indices.size, dtype=np.int8), d_indices, d_indptr), shape=(src + 1, src + 1)
    )
    reached = np.zeros(src + 1, dtype=bool)
    reached[breadth_first_order(d, src, directed=True, return_predecessors=False)] = True
    cover[u[~reached[:nu]]] = True
    cover[v[reached[nu:src]]] = True
    return cover


def geometric_nested_dissection(
    coords: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    leaf_size: int = 64,
    directions: int = 3,
    balance: float = 0.4,
    full_levels: int = 64,
) -> np.ndarray:
    """A nested-dissection ordering of a mesh's nodes from their coordinates.

    Parameters
    ----------
    coords : ndarray of shape (n, 2) or (n, 3)
        Node coordinates.
    lo, hi : ndarray of int
        The graph's edges (each once, either orientation), e.g. :func:`pattern_edges`.
    leaf_size : int
        Parts of at most this many nodes are not cut further.
    directions : int
        How many cut directions to try per part: the axes first, then the body diagonals
        (1 to 7; in 2D the two axes at most).
    balance : float
        Each cut leaves at least this fraction of the part's nodes on either side
        (0 < balance <= 0.5).
    full_levels : int
        Levels (from the top) on which every direction is tried; deeper parts are cut
        across their longest axis only (one pass over the edges per level instead of
        ``directions``).

    Returns
    -------
    ndarray of shape (n,), int64
        The nodes in elimination order (``perm[i]`` is eliminated ``i``-th): each part's
        two halves, then its separator.  The same input gives the same ordering.

    Raises
    ------
    SolverError
        Coordinates that are not 2D/3D or not finite, edges out of range, or an option
        out of range.

    Examples
    --------
    A path of 7 nodes on a line is cut in the middle:

    >>> x = np.c_[np.arange(7.0), np.zeros(7), np.zeros(7)]
    >>> e = np.arange(6)
    >>> geometric_nested_dissection(x, e, e + 1, leaf_size=1, directions=1).tolist()
    [1, 0, 3, 6, 5, 4, 2]
    """
    coords = np.asarray(coords, dtype=float)
    if coords.ndim != 2 or coords.shape[1] not in (2, 3) or not np.all(np.isfinite(coords)):
        raise SolverError(
            f"coordinates must be finite, of shape (n, 2) or (n, 3); got {coords.shape}"
        )
    n, dim = coords.shape
    dirs = _DIRECTIONS[:, :dim] if dim == 3 else np.array([[1.0, 0.0], [0.0, 1.0]])
    if not 1 <= directions <= _DIRECTIONS.shape[0]:
        raise SolverError(f"directions={directions} must be between 1 and {len(_DIRECTIONS)}")
    directions = min(directions, dirs.shape[0])
    if not 0.0 < balance <= 0.5 or leaf_size < 1:
        raise SolverError(
            f"need 0 < balance <= 0.5 and leaf_size >= 1 (got {balance}, {leaf_size})"
        )
    lo = np.asarray(lo, dtype=np.int64).ravel()
    hi = np.asarray(hi, dtype=np.int64).ravel()
    if lo.shape != hi.shape or (
        lo.size and (min(lo.min(), hi.min()) < 0 or max(lo.max(), hi.max()) >= n)
    ):
        raise SolverError(f"edges must be two equal-length arrays of node indices below {n}")
    # each direction's global order of the nodes, computed once; a part's order along it is
    # then a stable sort of that order by part (integer keys)
    proj = coords @ dirs[: max(directions, dim)].T
    global_order = [np.argsort(proj[:, d], kind="stable") for d in range(proj.shape[1])]
    perm = np.arange(n, dtype=np.int64)
    starts = np.zeros(1, dtype=np.int64)
    sizes = np.array([n], dtype=np.int64)
    seg_node = np.full(n, -1, dtype=np.int64)
    keep = lo != hi
    elo, ehi = lo[keep], hi[keep]
    level = -1
    while starts.size and n > leaf_size:
        level += 1
        nseg = starts.size
        bounds = np.zeros(nseg, dtype=np.int64)
        np.cumsum(sizes[:-1], out=bounds[1:])
        tot = int(sizes.sum())
        seg_of_pos = np.repeat(np.arange(nseg, dtype=np.int64), sizes)
        pos = np.arange(tot, dtype=np.int64) + np.repeat(starts - bounds, sizes)
        node = perm[pos]
        seg_node[:] = -1
        seg_node[node] = seg_of_pos
        s_lo = seg_node[elo]
        inside = (s_lo >= 0) & (s_lo == seg_node[ehi])
        elo, ehi, eseg = elo[inside], ehi[inside], s_lo[inside]
        sz = sizes[seg_of_pos]
        r = np.arange(tot, dtype=np.int64) - bounds[seg_of_pos]  # candidate split: r on the left
        allowed = (r >= np.ceil(balance * sz)) & (r <= np.floor((1.0 - balance) * sz)) & (r > 0)
        weight = 1.0 + np.abs(r / sz - 0.5)  # ties and near-ties go to balanced cuts
        best_score = np.full(nseg, np.inf)
        best_split = sizes // 2
        best_dir = np.zeros(nseg, dtype=np.int64)
        rank_by_dir = []
        if level < full_levels:
            slots = [np.full(nseg, d, dtype=np.int64) for d in range(directions)]
        else:
            # deep levels: each part's longest axis alone (one pass over the edges)
            xyz = coords[node]
            extent = np.maximum.reduceat(xyz, bounds, axis=0) - np.minimum.reduceat(
                xyz, bounds, axis=0
            )
            slots = [np.argmax(extent, axis=1)]
        for slot in slots:
            rank = np.empty(n, dtype=np.int64)
            for d in np.flatnonzero(np.bincount(slot, minlength=dirs.shape[0])):
                go = global_order[d]
                s = seg_node[go]
                mine = s >= 0
                if len(slots) == 1:
                    mine &= slot[np.maximum(s, 0)] == d
                go, s = go[mine], s[mine]
                ordered = go[stable_argsort(s, nseg)]  # nodes by (part, projection)
                part_sizes = sizes[slot == d]
                offset = np.zeros(part_sizes.size, dtype=np.int64)
                np.cumsum(part_sizes[:-1], out=offset[1:])
                rank[ordered] = np.arange(ordered.size, dtype=np.int64) - np.repeat(
                    offset, part_sizes
                )
            rank_by_dir.append(rank)
            ra, rb = rank[elo], rank[ehi]
            first = bounds[eseg] + np.minimum(ra, rb) + 1
            last = bounds[eseg] + np.maximum(ra, rb) + 1
            # an edge crosses split r (ranks < r on the left) iff min rank < r <= max rank
            crossing = np.cumsum(
                np.bincount(first, minlength=tot + 1) - np.bincount(last, minlength=tot + 1)
            )[:tot]
            score = np.where(allowed, crossing * weight, np.inf)
            low = np.minimum.reduceat(score, bounds)
            at = np.where(score == np.repeat(low, sizes), np.arange(tot), tot)
            arg = np.minimum.reduceat(at, bounds)
            better = low < best_score
            best_score = np.where(better, low, best_score)
            best_split = np.where(better, r[np.minimum(arg, tot - 1)], best_split)
            best_dir = np.where(better, len(rank_by_dir) - 1, best_dir)
        rank = np.stack(rank_by_dir)[best_dir[seg_of_pos], node]
        left_pos = rank < best_split[seg_of_pos]
        left = np.zeros(n, dtype=bool)
        left[node] = left_pos
        cross = left[elo] != left[ehi]
        lend = np.where(left[elo], elo, ehi)[cross]
        rend = np.where(left[elo], ehi, elo)[cross]
        sep = separator_cover(lend, rend, n)[node]
        cls = np.where(sep, 2, np.where(left_pos, 0, 1))
        key = seg_of_pos * 3 + cls
        # parts and separators keep the chosen direction's order (locality within leaves)
        o = stable_argsort(key * tot + rank, 3 * nseg * tot)
        perm[pos] = node[o]
        cnt = np.bincount(key, minlength=3 * nseg).reshape(-1, 3)
        child_start = np.stack([starts, starts + cnt[:, 0]], axis=1).ravel()
        child_size = cnt[:, :2].ravel()
        big = child_size > leaf_size
        starts, sizes = child_start[big], child_size[big]
    return perm
