"""Flips for the mesh improvement (:mod:`meshgen.improve`): edge removal and 2-3 face flips.

Edge removal replaces the closed ring of ``n`` tets around an interior edge (3 <= n <= 7,
all of one region, or all but one "cap" tet of another region whose two faces at the edge
are interfaces) by the best of the fan triangulations of the ring, ``2 (n - 2)`` tets; the
3-2 and 4-4 flips are its smallest cases. A 2-3 flip replaces two tets sharing an
interior face of one region by three around the segment joining their apexes. Every
operation is kept only if it raises the worst quality of the tets it replaces; those of a
pass touch disjoint tets.
"""

from __future__ import annotations

import numpy as np

from meshgen.improve.ops import TetTopology, in_sorted, tet_quality
from solver.sorting import run_starts
from solver.topology import TET_EDGES, TET_FACES, face_keys

__all__ = ["choose_independent", "edge_removal_pass", "face_flip_pass"]

# For local edge (i, j) of a tet, the other two local vertices (k, l) ordered so that
# (i, j, k, l) is an even permutation of (0, 1, 2, 3): then (a, b, p, q) is positive.
_EDGE_OTHERS = np.array([[2, 3], [3, 1], [1, 2], [0, 3], [2, 0], [0, 1]])


def _edge_rings(elems: np.ndarray, n_nodes: int, tets: np.ndarray):
    """Closed rings around the edges of ``tets``.

    Returns ``{ring size: (edge endpoints (k, 2), ring tets (k, size), ring vertices
    (k, size))}``; ring vertex ``s`` is the link ``p -> q`` of ring tet ``s``, so that
    ``(a, b, ring[s], ring[s + 1])`` is a positive tet.
    """
    a = elems[:, TET_EDGES[:, 0]]
    b = elems[:, TET_EDGES[:, 1]]
    p = elems[:, _EDGE_OTHERS[:, 0]]
    qv = elems[:, _EDGE_OTHERS[:, 1]]
    swap = a > b
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    p, qv = np.where(swap, qv, p), np.where(swap, p, qv)
    edge = np.stack([a, b], axis=2)  # (m, 6, 2), a < b
    key = face_keys(edge.reshape(-1, 2), n_nodes)
    want = face_keys(edge[tets].reshape(-1, 2), n_nodes, unique=True)
    sel = np.flatnonzero(in_sorted(key, want))
    key_s = key[sel]
    tet_s = sel // 6
    a_s, b_s = a.ravel()[sel], b.ravel()[sel]
    p_s, q_s = p.ravel()[sel], qv.ravel()[sel]
    order = np.lexsort((p_s, key_s))
    key_s, tet_s, p_s, q_s = key_s[order], tet_s[order], p_s[order], q_s[order]
    a_s, b_s = a_s[order], b_s[order]
    # groups of one edge: runs of the sorted keys (np.unique's first index and counts)
    start = np.flatnonzero(run_starts(key_s))
    count = np.diff(np.append(start, key_s.size))
    out = {}
    for size in range(3, 8):
        ed = np.flatnonzero(count == size)
        if ed.size == 0:
            continue
        st = start[ed]
        # Walk the ring: from link p -> q find the link starting at q (links sorted by p).
        ring = np.empty((ed.size, size), dtype=np.int64)
        ring_t = np.empty((ed.size, size), dtype=np.int64)
        ok = np.ones(ed.size, dtype=bool)
        cur = np.zeros(ed.size, dtype=np.int64)  # offset of the current link in the group
        for s in range(size):
            ring[:, s] = p_s[st + cur]
            ring_t[:, s] = tet_s[st + cur]
            nxt_vertex = q_s[st + cur]
            grp_p = p_s[st[:, None] + np.arange(size)]
            hit = grp_p == nxt_vertex[:, None]
            ok &= hit.sum(axis=1) == 1
            cur = np.argmax(hit, axis=1)
        ok &= cur == 0  # back at the first link after `size` steps
        srt = np.sort(ring, axis=1)
        ok &= (np.diff(srt, axis=1) != 0).all(axis=1)  # one cycle, not two shorter ones
        ab = np.stack([a_s[st], b_s[st]], axis=1)  # the edge of each group
        out[size] = (ab[ok], ring_t[ok], ring[ok])
    return out


def choose_independent(op_tets: np.ndarray, gains: np.ndarray, m: int) -> np.ndarray:
    """Indices of operations (rows of ``op_tets``, -1 padded) no better operation overlaps."""
    if gains.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort((np.arange(gains.size), -gains))
    rank = np.empty(gains.size, dtype=np.int64)
    rank[order] = np.arange(gains.size)
    valid = op_tets >= 0
    best = np.full(m, np.iinfo(np.int64).max)
    r2 = np.broadcast_to(rank[:, None], op_tets.shape)
    np.minimum.at(best, op_tets[valid], r2[valid])
    mine = np.where(valid, best[np.maximum(op_tets, 0)] == r2, True)
    return np.flatnonzero(mine.all(axis=1))


def edge_removal_pass(nodes, elems, regions, topo: TetTopology, q, goal, con_edges):
    """Remove interior edges of bad tets, re-triangulating their ring with the best fan.

    ``con_edges`` are the sorted keys of the boundary and interface edges
    (``face_keys(..., unique=True)``).
    """
    n = nodes.shape[0]
    bad = np.flatnonzero(q < goal)
    if bad.size == 0:
        return elems, regions, q, 0
    rings = _edge_rings(elems, n, bad)
    ops_tets, ops_new, ops_region, gains = [], [], [], []
    for size, (ab, ring_t, ring) in rings.items():
        reg = regions[ring_t]
        same = (reg == reg[:, :1]).all(axis=1)
        # An interface cap: one tet of another region whose two faces at the edge are
        # interfaces; it may join the ring's region.
        major = np.where((reg == reg[:, 1:2]).sum(axis=1) >= size - 1, reg[:, 1], reg[:, 0])
        n_other = (reg != major[:, None]).sum(axis=1)
        ok = same | (n_other == 1)
        if not ok.any():
            continue
        ab, ring_t, ring, major = ab[ok], ring_t[ok], ring[ok], major[ok]
        old_q = q[ring_t].min(axis=1)
        a, b = ab[:, 0], ab[:, 1]
        best_q = np.full(ab.shape[0], -np.inf)
        best_tets = np.zeros((ab.shape[0], 2 * (size - 2), 4), dtype=np.int64)
        for k0 in range(size if size > 3 else 1):
            idx = [(k0, (k0 + i) % size, (k0 + i + 1) % size) for i in range(1, size - 1)]
            tb = [np.stack([ring[:, x], ring[:, y], ring[:, z], b], 1) for x, y, z in idx]
            ta = [np.stack([ring[:, x], ring[:, z], ring[:, y], a], 1) for x, y, z in idx]
            new = np.stack(tb + ta, axis=1)
            nq = tet_quality(nodes[new.reshape(-1, 4)]).reshape(new.shape[0], -1).min(axis=1)
            better = nq > best_q
            best_q[better] = nq[better]
            best_tets[better] = new[better]
        gain = best_q - old_q
        good = (gain > 1e-6) & (best_q > 0)
        # A cap joining another region moves an interface onto its edge cd, which must not
        # be on an interface or the boundary already (that would pinch the surface).
        odd = reg[ok] != major[:, None]
        ci = np.flatnonzero(odd.any(axis=1) & good)
        if ci.size:
            t_cap = ring_t[ci, np.argmax(odd[ci], axis=1)]
            e4 = elems[t_cap]
            at_ab = (e4 == a[ci, None]) | (e4 == b[ci, None])
            cd = np.sort(np.where(at_ab, -1, e4), axis=1)[:, 2:]
            good[ci[in_sorted(face_keys(cd, n), con_edges)]] = False
        g = np.flatnonzero(good)
        pad = np.full((g.size, 7), -1, dtype=np.int64)
        pad[:, :size] = ring_t[g]
        ops_tets.append(pad)
        ops_new.append(best_tets[g].reshape(-1, 4))
        ops_region.append(np.repeat(major[g], 2 * (size - 2)))
        gains.append(gain[g])
    if not ops_tets:
        return elems, regions, q, 0
    op_tets = np.concatenate(ops_tets)
    n_new = 2 * ((op_tets >= 0).sum(axis=1) - 2)
    new_all = np.concatenate(ops_new)
    reg_all = np.concatenate(ops_region)
    chosen = choose_independent(op_tets, np.concatenate(gains), elems.shape[0])
    if chosen.size == 0:
        return elems, regions, q, 0
    start = np.r_[0, np.cumsum(n_new)[:-1]]
    cnt = n_new[chosen]
    take = np.repeat(start[chosen] - np.r_[0, np.cumsum(cnt)[:-1]], cnt) + np.arange(cnt.sum())
    drop = op_tets[chosen]
    keep = np.ones(elems.shape[0], dtype=bool)
    keep[drop[drop >= 0]] = False
    new = new_all[take]
    elems = np.concatenate([elems[keep], new])
    regions = np.concatenate([regions[keep], reg_all[take]])
    q = np.concatenate([q[keep], tet_quality(nodes[new])])
    return elems, regions, q, int(chosen.size)


def face_flip_pass(nodes, elems, regions, topo: TetTopology, q, goal):
    """2-3 flips of interior, same-region faces of bad tets."""
    bad = np.flatnonzero(q < goal)
    if bad.size == 0:
        return elems, regions, q, 0
    t_idx, k_idx = np.nonzero(~topo.constrained_face[bad])
    t1 = bad[t_idx]
    t2 = topo.neighbor[t1, k_idx]
    face = elems[t1[:, None], TET_FACES[k_idx]]
    p = elems[t1, k_idx]
    qv = elems[t2].sum(axis=1) - face.sum(axis=1)
    u, v, w = face[:, 0], face[:, 1], face[:, 2]
    new = np.stack(
        [np.stack([u, v, p, qv], 1), np.stack([v, w, p, qv], 1), np.stack([w, u, p, qv], 1)], 1
    )
    nq = tet_quality(nodes[new.reshape(-1, 4)]).reshape(-1, 3)
    # (u, v, w) is outward from t1, so p lies behind it and q in front: the three tets
    # are positive exactly when the segment p-q crosses the face.
    new_q = nq.min(axis=1)
    old_q = np.minimum(q[t1], q[t2])
    gain = new_q - old_q
    good = np.flatnonzero((gain > 1e-6) & (new_q > 0))
    # Each face may appear from both sides; keep one.
    pair = np.stack([np.minimum(t1, t2), np.maximum(t1, t2)], 1)[good]
    _, first = np.unique(pair, axis=0, return_index=True)
    good = good[np.sort(first)]
    ops = np.stack([t1[good], t2[good]], axis=1)
    chosen = choose_independent(ops, gain[good], elems.shape[0])
    if chosen.size == 0:
        return elems, regions, q, 0
    gi = good[chosen]
    keep = np.ones(elems.shape[0], dtype=bool)
    keep[t1[gi]] = False
    keep[t2[gi]] = False
    new_e = new[gi].reshape(-1, 4)
    new_r = np.repeat(regions[t1[gi]], 3)
    q = np.concatenate([q[keep], nq[gi].ravel()])
    return (
        np.concatenate([elems[keep], new_e]),
        np.concatenate([regions[keep], new_r]),
        q,
        int(gi.size),
    )
