"""One meshed region split in two by the labels (the heart and the great vessels).

The heart and the great vessels touch along the valve planes and the vessel roots. Two
closed surfaces kept apart by a gap there lose the gap (on LIDC 17 % of the vessels);
both are blood (the same conductivity), so they are meshed as one closed blood surface,
one TetGen region, and its tets are then given to the heart or the vessels by the labels
(:func:`split_region`). The two regions share tet faces: conformal, with no gap.
"""

from __future__ import annotations

import logging

import numpy as np

from meshgen.errors import TetgenError
from meshgen.surface.field import SmoothedMask
from meshgen.types import ML, MM, TetMesh
from solver.topology import face_adjacency

__all__ = ["split_region"]

log = logging.getLogger(__name__)


def split_region(
    mesh: TetMesh,
    region: int,
    keep: SmoothedMask,
    take: SmoothedMask,
    new_region: int,
    share: float,
    *,
    smooth_passes: int = 2,
) -> tuple[TetMesh, dict[str, float]]:
    """Give ``share`` of the volume of ``region`` to ``new_region``, where ``take`` is.

    Each tet of ``region`` is scored by ``d_take - d_keep`` at its centroid (the masks'
    pseudo signed distances, inside positive): positive nearer the inside of ``take``.
    The highest-scored tets up to ``share`` of the region's volume become ``new_region``
    (a 1-D search for the score threshold on the cumulative volume). A tet whose face
    neighbours in the region are at least three of the other side is then moved to that
    side (``smooth_passes`` times), and the tets around an edge where either side touches
    itself only along the edge join one side: both sides' boundaries are 2-manifolds. What
    that moves is made up by aiming the cut further (up to four cuts, to 0.2 %), then by
    moving single tets across it, nearest the threshold first, that pinch no edge.

    Parameters
    ----------
    mesh : TetMesh
        Metres; ``region`` is one of its ``elem_regions``.
    region : int
        The region split (it keeps the tets not given away).
    keep, take : SmoothedMask
        Smoothed masks (mm) of what stays ``region`` and of what becomes ``new_region``.
    new_region : int
        Region id of the tets given away.
    share : float
        Fraction of the region's volume given away, in (0, 1).
    smooth_passes : int
        Rounds of the neighbour rule (0: none of the rule, the mending, the balancing).

    Returns
    -------
    TetMesh, dict
        The mesh with the new region ids (nodes and tets unchanged) and ``threshold``
        (mm, the score at the cut), ``kept_ml``, ``given_ml``, ``moved`` (tets moved by
        the neighbour rule, the mending and the balancing).

    Raises
    ------
    TetgenError
        ``share`` outside (0, 1), or the mesh has no tets of ``region``.
    """
    if not 0.0 < share < 1.0:
        raise TetgenError(f"share={share!r} of region {region} must be in (0, 1)")
    sel = np.flatnonzero(mesh.elem_regions == region)
    if sel.size == 0:
        raise TetgenError(f"the mesh has no tets of region {region} to split")
    centroids = mesh.nodes[mesh.elems[sel]].mean(axis=1) / MM
    score = take.distance(centroids) - keep.distance(centroids)
    vol = np.abs(mesh.volumes[sel])
    order = np.argsort(-score, kind="stable")
    cum = np.cumsum(vol[order])
    target = share * cum[-1]
    elems = mesh.elems[sel]
    nb = face_adjacency(elems).neighbor
    # The neighbour rule and the mending move volume one way or the other (LIDC: 2 % of the
    # vessels to the heart): the cut aims that much further next time, a few times.
    aim, best = target, None
    for _ in range(4):
        given, threshold, moved = _cut(order, cum, score, aim, elems, nb, smooth_passes)
        miss = target - float(vol[given].sum())
        if best is None or abs(miss) < abs(best[3]):
            best = (given, threshold, moved, miss)
        if abs(miss) <= 2e-3 * target:
            break
        aim = float(np.clip(aim + miss, cum[0], cum[-2]))
    given, threshold, moved, _ = best
    if smooth_passes > 0:
        moved += _balance(elems, nb, given, score, vol, target, 2e-3 * target)
    regions = mesh.elem_regions.copy()
    regions[sel[given]] = new_region
    info = {
        "threshold_mm": round(threshold, 3),
        "kept_ml": round(float(vol[~given].sum()) / ML, 3),
        "given_ml": round(float(vol[given].sum()) / ML, 3),
        "moved": moved,
    }
    log.info(
        "region %d split by the labels: %.1f mL stay, %.1f mL become region %d (score "
        "threshold %.2f mm, %d tets moved by the neighbour rule)",
        region, info["kept_ml"], info["given_ml"], new_region, threshold, moved,
    )  # fmt: skip
    out = TetMesh(
        mesh.nodes, mesh.elems, regions, mesh.boundary, mesh.boundary_markers,
        meta={**mesh.meta, "split": {**mesh.meta.get("split", {}), str(new_region): info}},
    )  # fmt: skip
    return out, info


def _cut(
    order: np.ndarray,
    cum: np.ndarray,
    score: np.ndarray,
    aim: float,
    elems: np.ndarray,
    nb: np.ndarray,
    smooth_passes: int,
) -> tuple[np.ndarray, float, int]:
    """The highest-scored tets up to ``aim`` of cumulative volume, then the neighbour rule
    and the mending of pinched edges: ``(given, threshold, moved)``."""
    # the count whose cumulative volume is nearest the aim
    i = int(np.searchsorted(cum, aim))
    n = i + 1 if i < cum.size and (i == 0 or cum[i] - aim < aim - cum[i - 1]) else i
    n = int(np.clip(n, 1, cum.size - 1))
    given = np.zeros(cum.size, dtype=bool)
    given[order[:n]] = True
    threshold = float(score[order[n - 1]])
    moved = 0
    has = nb >= 0
    for _ in range(smooth_passes):
        other = np.where(has, given[np.maximum(nb, 0)] != given[:, None], False).sum(axis=1)
        flip = np.flatnonzero(other >= 3)
        if flip.size == 0:
            break
        given[flip] = ~given[flip]
        moved += flip.size
    if smooth_passes > 0:
        moved += _mend_pinched_edges(elems, nb, given, score, threshold)
    return given, threshold, moved


#: Local vertex pairs of a tet's six edges, and its four faces (face j opposite vertex j).
_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
_TET_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])


def _pinched_edges(elems: np.ndarray, nb: np.ndarray, given: np.ndarray) -> np.ndarray:
    """Keys of the edges where either side's boundary is not a 2-manifold (more than two of
    its boundary faces meet: the side's tets touch there along the edge only)."""
    n = int(elems.max()) + 1
    keys = []
    for side in (given, ~given):
        # faces of the side's tets whose neighbour is not on the side (or outside)
        out = side[:, None] & ~np.where(nb >= 0, side[np.maximum(nb, 0)], False)
        t, j = np.nonzero(out)
        f = np.sort(elems[t[:, None], _TET_FACES[j]], axis=1)
        e = np.concatenate([f[:, [0, 1]], f[:, [0, 2]], f[:, [1, 2]]])
        k, c = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
        keys.append(k[c != 2])
    return np.unique(np.concatenate(keys))


def _balance(
    elems: np.ndarray,
    nb: np.ndarray,
    given: np.ndarray,
    score: np.ndarray,
    vol: np.ndarray,
    target: float,
    tol: float,
    steps: int = 64,
) -> int:
    """Tets across the cut moved one at a time (``given`` changed in place) until the given
    volume is within ``tol`` of ``target``; tets moved.

    Large tets (coarse sizes: the 3 mm LIDC vessels are a few dozen tets) leave the re-aimed
    cut off by a tet or two. The tet on the interface nearest the threshold that does not
    overshoot goes next; one that would pinch an edge stays.
    """
    tried = np.zeros(given.size, dtype=bool)
    moved = 0
    for _ in range(steps):
        miss = target - float(vol[given].sum())
        if abs(miss) <= tol:
            break
        more = miss > 0
        touching = np.where(nb >= 0, given[np.maximum(nb, 0)] != given[:, None], False)
        cand = np.flatnonzero(
            (given != more) & touching.any(axis=1) & ~tried & (vol < 2.0 * abs(miss))
        )
        if cand.size == 0:
            break
        pick = cand[np.argmax(score[cand])] if more else cand[np.argmin(score[cand])]
        given[pick] = more
        if _pinched_edges(elems, nb, given).size:
            given[pick] = not more
            tried[pick] = True
        else:
            moved += 1
    return moved


def _mend_pinched_edges(
    elems: np.ndarray,
    nb: np.ndarray,
    given: np.ndarray,
    score: np.ndarray,
    threshold: float,
    rounds: int = 8,
) -> int:
    """Make both sides' boundaries 2-manifold (``given`` changed in place); tets moved.

    Around a pinched edge the tets alternate sides more than once: all of them join the
    side their mean score is on, so the edge is inside one side. That can pinch an edge
    next to it; a few rounds settle it (a handful of tets on LIDC).
    """
    n = int(elems.max()) + 1
    e = np.sort(elems[:, _TET_EDGES], axis=2)
    ekey = (e[..., 0] * n + e[..., 1]).ravel()
    tet = np.repeat(np.arange(elems.shape[0]), 6)
    moved = 0
    for _ in range(rounds):
        bad = _pinched_edges(elems, nb, given)
        if bad.size == 0:
            break
        hit = np.isin(ekey, bad)
        t = tet[hit]
        _, which = np.unique(ekey[hit], return_inverse=True)
        mean = np.bincount(which, weights=score[t]) / np.bincount(which)
        side = mean[which] > threshold
        change = given[t] != side
        moved += int(np.unique(t[change]).size)
        given[t] = side
    else:
        left = _pinched_edges(elems, nb, given).size
        if left:
            log.warning("the split left %d edges where a region touches itself only", left)
    return moved
