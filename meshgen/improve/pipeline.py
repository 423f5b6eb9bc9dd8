"""Tet-mesh improvement after TetGen: smart smoothing, edge collapse and removal, 2-3 flips,
cap removal.

TetGen's own optimiser only acts on dihedral angles above ~172 degrees; this pass drives
every tet to the report's targets (dihedral angles in [10.7, 164.8], aspect ratio <= 10),
measured by :func:`meshgen.improve.ops.tet_quality` (``q >= 1`` = on target).

Rules that keep the mesh valid:

* nodes on the outer boundary or on a region interface never move, so surfaces, electrode
  facets and region volumes are untouched by smoothing;
* faces on the boundary or an interface are never flipped; an edge is removed only when
  the tets around it form a closed ring of one region;
* a flat "cap" tet lying on two faces of the outer boundary with the same marker is cut
  off (the boundary takes its two inner faces: a surface edge flip of sub-mm height); a cap
  on an interface joins the region on the other side, inside the edge removal that fixes
  it or, when it lies on two or three interface faces (a shallow pit of an organ surface
  whose nodes never move), on its own before the next round's flips;
* every operation is accepted only when it raises the worst quality of the tets it
  touches, and no operation creates a tet of non-positive volume.

All operations of one pass act on disjoint sets of tets (or non-adjacent nodes), chosen
deterministically (worst first, index tie-break), so the result depends only on the input.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from meshgen.improve.collapse import collapse_short_interior_edges
from meshgen.improve.flips import edge_removal_pass, face_flip_pass
from meshgen.improve.ops import TetTopology, in_sorted, tet_quality
from meshgen.types import TetMesh
from solver.assembly import elem_volumes
from solver.sorting import run_starts
from solver.topology import TET_FACES, TRI_EDGES, face_keys

__all__ = ["ImproveStats", "improve_mesh", "orient_positive"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ImproveStats:
    """What the improvement did: counts of operations and bad tets before/after."""

    bad_before: int
    bad_after: int
    moved_nodes: int
    edge_collapses: int
    edge_removals: int
    face_flips: int
    caps_removed: int
    rounds: int


def orient_positive(nodes: np.ndarray, elems: np.ndarray) -> np.ndarray:
    """``elems`` with the last two nodes swapped wherever the volume is negative."""
    vol = elem_volumes(nodes, elems, signed=True)
    out = elems.copy()
    neg = vol < 0
    out[neg, 2], out[neg, 3] = elems[neg, 3], elems[neg, 2]
    return out


def _node_min(values: np.ndarray, elems: np.ndarray, n: int) -> np.ndarray:
    out = np.full(n, np.inf)
    np.minimum.at(out, elems.ravel(), np.repeat(values, 4))
    return out


def _smooth_pass(nodes, elems, topo: TetTopology, q, goal):
    """Move an independent set of free nodes of bad tets to a better position."""
    n = nodes.shape[0]
    bad = q < goal
    cand = np.zeros(n, dtype=bool)
    cand[elems[bad].ravel()] = True
    cand &= ~topo.fixed
    if not cand.any():
        return nodes, q, 0
    nq = _node_min(q, elems, n)
    order = np.lexsort((np.arange(n), nq))
    key = np.empty(n, dtype=np.float64)
    key[order] = np.arange(n)
    key[~cand] = np.inf
    # A tet may hold one moving node: the candidate with the smallest key in it.
    tkey = key[elems].min(axis=1)
    blocked = np.zeros(n, dtype=bool)
    blocked[elems.ravel()[np.repeat(tkey, 4) < key[elems].ravel()]] = True
    move = cand & ~blocked
    mv = np.flatnonzero(move)
    sub = topo.incidence[mv].tocoo()
    pair_node, pair_tet = sub.row, sub.col  # local node index into mv, tet index
    # the rows of a CSR slice come in order, every moving node in at least one tet: the
    # per-node minima are reductions over runs (exact, as np.minimum.at), the per-node
    # sums weighted bincounts (the same sequential sums as np.add.at on zeros)
    node_start = np.flatnonzero(run_starts(pair_node))
    pair_j = np.argmax(elems[pair_tet] == mv[pair_node][:, None], axis=1)
    base = nodes[elems[pair_tet]]
    k = mv.size

    def min_q(pos: np.ndarray) -> np.ndarray:
        p = base.copy()
        p[np.arange(pair_tet.size), pair_j] = pos[pair_node]
        return np.minimum.reduceat(tet_quality(p), node_start) if k else np.zeros(0)

    def soft_min(pos: np.ndarray, tau: float = 0.05) -> np.ndarray:
        p = base.copy()
        p[np.arange(pair_tet.size), pair_j] = pos[pair_node]
        qq = np.maximum(tet_quality(p), -1.0)
        w = np.bincount(pair_node, weights=np.exp(-qq / tau), minlength=k)
        return -tau * np.log(w)

    x0 = nodes[mv]
    current = min_q(x0)
    # Neighbour centroid (every other corner of every incident tet).
    others = base.sum(axis=1) - base[np.arange(pair_tet.size), pair_j]
    csum = np.stack(
        [np.bincount(pair_node, weights=others[:, c], minlength=k) for c in range(3)], 1
    )
    cnt = np.bincount(pair_node, minlength=k)
    centroid = csum / (3.0 * cnt)[:, None]
    scale = np.bincount(
        pair_node,
        weights=np.linalg.norm(base - x0[pair_node][:, None], axis=2).sum(1) / 3,
        minlength=k,
    )
    scale /= cnt
    # Gradient of the soft minimum by central differences.
    h = 1e-3 * scale
    grad = np.zeros((k, 3))
    for axis in range(3):
        d = np.zeros((k, 3))
        d[:, axis] = h
        grad[:, axis] = (soft_min(x0 + d) - soft_min(x0 - d)) / (2.0 * h)
    gdir = grad / np.maximum(np.linalg.norm(grad, axis=1), 1e-300)[:, None]
    cands = [x0 + t * (centroid - x0) for t in (1.0, 0.5, 0.25)]
    cands += [x0 + (s * scale)[:, None] * gdir for s in (0.5, 0.3, 0.2, 0.1, 0.05, 0.02, 0.005)]
    best = x0.copy()
    best_q = current.copy()
    for c in cands:
        cq = min_q(c)
        better = cq > best_q + 1e-9
        best[better] = c[better]
        best_q[better] = cq[better]
    moved = best_q > current + 1e-9
    nodes = nodes.copy()
    nodes[mv[moved]] = best[moved]
    touched = np.unique(pair_tet[moved[pair_node]])
    q = q.copy()
    q[touched] = tet_quality(nodes[elems[touched]])
    return nodes, q, int(moved.sum())


def _cap_pass(nodes, elems, regions, topo: TetTopology, q, goal, bkeys, bmarks):
    """Cut off bad tets lying on two (or three) outer-boundary faces of one marker.

    Two faces: the boundary takes the tet's two inner faces (an edge flip of the surface).
    Three faces: their common vertex, used by no other tet, leaves the mesh with it.
    """
    n = nodes.shape[0]
    on_bdy = topo.neighbor < 0
    n_bdy = on_bdy.sum(axis=1)
    cand = np.flatnonzero(((n_bdy == 2) | (n_bdy == 3)) & (q < goal))
    if cand.size == 0:
        return elems, regions, q, bkeys, bmarks, 0
    order = np.argsort(bkeys)
    sk = bkeys[order]
    tri = elems[cand][:, TET_FACES]  # (k, 4, 3)
    keys = face_keys(tri.reshape(-1, 3), n)
    pos = np.clip(np.searchsorted(sk, keys), 0, sk.size - 1)
    mark = np.where(sk[pos] == keys, bmarks[order[pos]], -999).reshape(-1, 4)
    cb = on_bdy[cand]
    first = np.where(cb, mark, np.iinfo(np.int64).max).min(axis=1)
    same_marker = np.all(~cb | (mark == first[:, None]), axis=1) & (first != -999)
    # The inner faces must be plain interior faces (not interfaces to another region).
    plain = topo.constrained_face[cand].sum(axis=1) == n_bdy[cand]
    ok = same_marker & plain
    two = n_bdy[cand] == 2
    # Two faces: the edge cd joining the vertices opposite them must not be on the
    # boundary already (the surface would pinch there).
    bl = np.argsort(~cb, axis=1, kind="stable")
    c = elems[cand, bl[:, 0]]
    d = elems[cand, bl[:, 1]]
    bi, bk = np.nonzero(on_bdy)
    btri = elems[bi[:, None], TET_FACES[bk]]
    bedges = face_keys(btri[:, TRI_EDGES].reshape(-1, 2), n, unique=True)
    cdk = face_keys(np.stack([c, d], axis=1), n)
    ok &= ~two | ~in_sorted(cdk, bedges)
    # Three faces: their common vertex (opposite the inner face) must be in no other tet.
    apex = elems[cand, bl[:, 3]]
    uses = np.bincount(elems.ravel(), minlength=n)
    ok &= two | (uses[apex] == 1)
    # Two caps sharing a face would both expose it; keep caps not adjacent to another.
    sel = cand[ok]
    lonely = ~in_sorted(topo.neighbor[sel], sel).any(axis=1)  # sel ascends
    sel, mk = sel[lonely], first[ok][lonely]
    if sel.size == 0:
        return elems, regions, q, bkeys, bmarks, 0
    ti, kk = np.nonzero(~on_bdy[sel])
    new_tri = elems[sel[ti][:, None], TET_FACES[kk]]
    oi, ok_ = np.nonzero(on_bdy[sel])
    old_tri = elems[sel[oi][:, None], TET_FACES[ok_]]
    drop = np.isin(bkeys, face_keys(old_tri, n))
    bkeys = np.concatenate([bkeys[~drop], face_keys(new_tri, n)])
    bmarks = np.concatenate([bmarks[~drop], mk[ti]])
    keep = np.ones(elems.shape[0], dtype=bool)
    keep[sel] = False
    return elems[keep], regions[keep], q[keep], bkeys, bmarks, int(sel.size)


def _interface_cap_pass(nodes, elems, regions, topo: TetTopology, q, goal):
    """Bad tets lying on two or three faces of one region interface join the region on the
    other side (a flat tet filling a shallow pit of an organ surface, whose four nodes are
    all on the surface and so never move); the flips of the next round can then fix them.
    The interface moves onto the tet's other faces: a volume change of that flat tet.
    """
    n = nodes.shape[0]
    nb = topo.neighbor
    con = topo.constrained_face
    n_con = con.sum(axis=1)
    cand = np.flatnonzero(((n_con == 2) | (n_con == 3)) & (q < goal) & (nb >= 0).all(axis=1))
    if cand.size == 0:
        return regions, 0
    other = np.where(con[cand], regions[nb[cand]], -1)
    target = other.max(axis=1)
    ok = np.all(~con[cand] | (other == target[:, None]), axis=1)
    cb = con[cand]
    bl = np.argsort(~cb, axis=1, kind="stable")  # constrained local faces first
    two = n_con[cand] == 2
    # Two faces: the edge joining the vertices opposite them must not be on an interface
    # or the boundary already (the surface would pinch there).
    c, d = elems[cand, bl[:, 0]], elems[cand, bl[:, 1]]
    cdk = face_keys(np.stack([c, d], axis=1), n)
    ok &= ~two | ~in_sorted(cdk, _constrained_edges(elems, topo, n))
    # Three faces: their common vertex must be in no other tet of this tet's region.
    apex = elems[cand, bl[:, 3]]
    same = np.zeros(n, dtype=np.int64)
    for r in np.unique(regions[cand]):  # loop over the few regions
        in_r = regions == r
        cnt = np.bincount(elems[in_r].ravel(), minlength=n)
        sel = regions[cand] == r
        same[apex[sel]] = cnt[apex[sel]]
    ok &= two | (same[apex] == 1)
    sel = cand[ok]
    # Neighbouring caps would change each other's interfaces: keep isolated ones.
    lonely = ~in_sorted(nb[sel], sel).any(axis=1)  # sel ascends
    sel = sel[lonely]
    if sel.size == 0:
        return regions, 0
    regions = regions.copy()
    regions[sel] = target[ok][lonely]
    return regions, int(sel.size)


def _constrained_edges(elems: np.ndarray, topo: TetTopology, n: int) -> np.ndarray:
    ti, kk = np.nonzero(topo.constrained_face)
    tri = elems[ti[:, None], TET_FACES[kk]]
    return face_keys(tri[:, TRI_EDGES].reshape(-1, 2), n, unique=True)


def _topology(
    elems: np.ndarray, regions: np.ndarray, n: int, last: TetTopology | None
) -> TetTopology:
    """The :class:`TetTopology` of ``elems``: ``last`` again when a pass left the tets and
    regions as they were (building one is the improvement's largest fixed cost). It holds
    copies, so that a pass changing the arrays in place cannot make it look current."""
    if (
        last is not None
        and np.array_equal(last.elems, elems)
        and np.array_equal(last.regions, regions)
    ):
        return last
    return TetTopology(elems.copy(), regions.copy(), n)


def improve_mesh(
    mesh: TetMesh, *, goal: float = 1.25, max_rounds: int = 12, smooth_passes: int = 4
) -> tuple[TetMesh, ImproveStats]:
    """Improve ``mesh`` until every tet has quality ``q >= goal`` or nothing helps.

    Parameters
    ----------
    mesh : TetMesh
        Tets of either orientation; regions and boundary markers are kept.
    goal : float
        Target quality (``1`` = on the report's bounds; a little above leaves margin).
    max_rounds : int
        Rounds of (smoothing passes, interior edge collapses, edge removals, 2-3 flips,
        cap removals).
    smooth_passes : int
        Smoothing passes per round.

    Returns
    -------
    TetMesh, ImproveStats
        Positively oriented mesh (unused nodes dropped) and what was done.
    """
    nodes = mesh.nodes.copy()
    n = nodes.shape[0]
    elems = orient_positive(nodes, mesh.elems)
    regions = mesh.elem_regions.copy()
    bkeys = face_keys(mesh.boundary, n)
    bmarks = mesh.boundary_markers.copy()
    q = tet_quality(nodes[elems])
    bad_before = int((q < 1.0).sum())
    moved = removals = flips = caps = collapses = 0
    rounds = 0
    topo = None
    for rounds in range(1, max_rounds + 1):
        topo = _topology(elems, regions, n, topo)
        before = int((q < goal).sum())
        for _ in range(smooth_passes):
            nodes, q, k = _smooth_pass(nodes, elems, topo, q, goal)
            moved += k
            if k == 0:
                break
        nodes, elems, regions, q, k0 = collapse_short_interior_edges(
            nodes, elems, regions, topo, q, goal
        )
        topo = _topology(elems, regions, n, topo)
        con = _constrained_edges(elems, topo, n)
        elems, regions, q, k1 = edge_removal_pass(nodes, elems, regions, topo, q, goal, con)
        topo = _topology(elems, regions, n, topo)
        elems, regions, q, k2 = face_flip_pass(nodes, elems, regions, topo, q, goal)
        topo = _topology(elems, regions, n, topo)
        elems, regions, q, bkeys, bmarks, k3 = _cap_pass(
            nodes, elems, regions, topo, q, goal, bkeys, bmarks
        )
        topo = _topology(elems, regions, n, topo)
        regions, k4 = _interface_cap_pass(nodes, elems, regions, topo, q, goal)
        k3 += k4
        removals, flips, caps = removals + k1, flips + k2, caps + k3
        collapses += k0
        after = int((q < goal).sum())
        log.debug(
            "improve round %d: %d -> %d below goal (%d collapses, %d edge removals, "
            "%d flips, %d caps)",
            rounds,
            before,
            after,
            k0,
            k1,
            k2,
            k3,
        )
        if after == 0 or (k0 + k1 + k2 + k3 == 0 and after >= before):
            break
    topo = _topology(elems, regions, n, topo)
    ti, kk = np.nonzero(topo.neighbor < 0)
    boundary = elems[ti[:, None], TET_FACES[kk]]
    order = np.argsort(bkeys)
    sk = bkeys[order]
    keys = face_keys(boundary, n)
    pos = np.clip(np.searchsorted(sk, keys), 0, max(sk.size - 1, 0))
    if sk.size == 0 or np.any(sk[pos] != keys):
        raise RuntimeError("mesh improvement lost track of boundary faces (internal error)")
    markers = bmarks[order[pos]]
    used = np.zeros(n, dtype=bool)
    used[elems.ravel()] = True
    new_index = np.cumsum(used) - 1
    out = TetMesh(
        nodes=nodes[used],
        elems=new_index[elems],
        elem_regions=regions,
        boundary=new_index[boundary],
        boundary_markers=markers,
        meta=dict(mesh.meta),
    )
    stats = ImproveStats(
        bad_before=bad_before,
        bad_after=int((q < 1.0).sum()),
        moved_nodes=moved,
        edge_collapses=collapses,
        edge_removals=removals,
        face_flips=flips,
        caps_removed=caps,
        rounds=rounds,
    )
    return out, stats
