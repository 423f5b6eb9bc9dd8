"""Interior edge collapse for the mesh improvement (:mod:`meshgen.improve`).

A bad tet with one edge much shorter than the others (two nodes almost merged) cannot be
fixed by moving a node or flipping: the edge has to go. The collapse merges the two ends
at their midpoint when

* both ends are free (neither on the boundary nor on an interface), so every tet involved
  is of one region and no surface changes;
* the link condition holds (the nodes adjacent to both ends are exactly those around the
  edge), so the mesh stays a manifold;
* every changed tet keeps a positive volume and the worst quality around the edge rises.

Collapses of one pass touch disjoint sets of tets; the pass is undone as a whole if the
result were not conforming (a face used by three tets), which the checks above prevent
in all but degenerate cases.
"""

from __future__ import annotations

import numpy as np

from meshgen.improve.ops import TetTopology, tet_quality
from solver.topology import TET_EDGES, TET_FACES, face_keys

__all__ = ["collapse_short_interior_edges"]


def _conforming(elems: np.ndarray, n_nodes: int) -> bool:
    """No face is shared by more than two tets."""
    key = np.sort(face_keys(elems[:, TET_FACES].reshape(-1, 3), n_nodes))
    return not bool(np.any(key[2:] == key[:-2]))


def collapse_short_interior_edges(
    nodes, elems, regions, topo: TetTopology, q, goal, max_ratio: float = 0.35
):
    """Collapse the short edges of bad tets; returns ``(nodes, elems, regions, q, count)``.

    ``max_ratio``: only edges shorter than this fraction of their tet's longest edge.
    """
    n = nodes.shape[0]
    bad = np.flatnonzero(q < goal)
    if bad.size == 0:
        return nodes, elems, regions, q, 0
    p = nodes[elems[bad]]
    length = np.linalg.norm(p[:, TET_EDGES[:, 0]] - p[:, TET_EDGES[:, 1]], axis=2)
    j = np.argmin(length, axis=1)
    short = length[np.arange(bad.size), j] < max_ratio * length.max(axis=1)
    a = elems[bad, TET_EDGES[j, 0]]
    b = elems[bad, TET_EDGES[j, 1]]
    keep = short & ~topo.fixed[a] & ~topo.fixed[b]
    if not keep.any():
        return nodes, elems, regions, q, 0
    ab = np.sort(np.stack([a[keep], b[keep]], axis=1), axis=1)
    _, first = np.unique(face_keys(ab, n), return_index=True)  # distinct edges, row order
    ab = ab[first]
    a, b = ab[:, 0], ab[:, 1]
    k = ab.shape[0]
    inc = topo.incidence.astype(np.int64)
    star = (inc[a] + inc[b]).tocoo()  # value 2: the tet holds the edge and disappears
    op, tet, both = star.row, star.col, star.data == 2
    mid = 0.5 * (nodes[a] + nodes[b])
    # Link condition, counted: common neighbours of a and b = vertices around the edge.
    adj = (inc @ inc.T).tocsr()
    adj.data[:] = 1
    common = np.asarray(adj[a].multiply(adj[b]).sum(axis=1)).ravel() - 2  # minus a, b
    ring_tets = elems[tet[both]]
    ring_op = op[both]
    ring_ok = np.zeros(k, dtype=bool)
    ring_count = np.zeros(k, dtype=np.int64)
    pairs = np.unique(np.stack([np.repeat(ring_op, 4), ring_tets.ravel()], axis=1), axis=0)
    np.add.at(ring_count, pairs[:, 0], 1)
    ring_ok = common == ring_count - 2
    # Quality of the changed tets with the merged node at the midpoint.
    moved = ~both
    pts = nodes[elems[tet[moved]]]
    hit = (elems[tet[moved]] == a[op[moved], None]) | (elems[tet[moved]] == b[op[moved], None])
    pts[hit] = np.repeat(mid[op[moved]], hit.sum(axis=1), axis=0)
    new_q = tet_quality(pts)
    new_min = np.full(k, np.inf)
    np.minimum.at(new_min, op[moved], new_q)
    old_min = np.full(k, np.inf)
    np.minimum.at(old_min, op, q[tet])
    good = ring_ok & (new_min > 0) & (new_min > old_min + 1e-6)
    if not good.any():
        return nodes, elems, regions, q, 0
    # Disjoint stars: a tet may take part in one collapse only (best gain first).
    gain = np.where(good, new_min - old_min, -np.inf)
    order = np.lexsort((np.arange(k), -gain))
    rank = np.empty(k, dtype=np.int64)
    rank[order] = np.arange(k)
    best = np.full(elems.shape[0], np.iinfo(np.int64).max)
    np.minimum.at(best, tet[good[op]], rank[op[good[op]]])
    lost = np.zeros(k, dtype=bool)
    np.logical_or.at(lost, op, best[tet] != rank[op])
    chosen = good & ~lost
    if not chosen.any():
        return nodes, elems, regions, q, 0
    ca, cb = a[chosen], b[chosen]
    new_nodes = nodes.copy()
    new_nodes[ca] = mid[chosen]
    remap = np.arange(n)
    remap[cb] = ca
    drop = np.zeros(elems.shape[0], dtype=bool)
    drop[tet[both & chosen[op]]] = True
    new_elems = remap[elems[~drop]]
    new_regions = regions[~drop]
    if not _conforming(new_elems, n):  # pragma: no cover - guarded by the link condition
        return nodes, elems, regions, q, 0
    changed = np.zeros(elems.shape[0], dtype=bool)
    changed[tet[chosen[op]]] = True
    new_q = q[~drop].copy()
    ch = changed[~drop]
    new_q[ch] = tet_quality(new_nodes[new_elems[ch]])
    return new_nodes, new_elems, new_regions, new_q, int(chosen.sum())
