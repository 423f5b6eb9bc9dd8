"""Coarsen the skin around imprinted electrodes to a graded size.

Imprinting re-triangulates a patch around each electrode one after the other; where the
patches of neighbouring electrodes meet, each keeps the other's fine boundary edges, so
the skin between the electrodes of a ring ends up much finer than it needs to be (and
TetGen grades its tets from those small faces into the body). This pass brings the new
skin triangles back to the size field

    h(x) = min(h_skin, h_e + grading * d(x)),

``d`` the distance from the nearest electrode's outline, by edge collapses and
tangential smoothing projected back onto the imprinted surface, then Delaunay flips. Electrode
triangles, their vertices (so the outlines and areas), and every vertex of the skin that
imprinting did not create stay exactly as they are. On the LIDC thorax (default sizes,
2 x 16 electrodes of r = 10 mm as 13-gons) the forward skin goes from 8.3k to 5.9k
triangles (4.5k without electrodes).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from meshgen.electrodes.geometry import closest_point_on_triangles
from meshgen.electrodes.tri2d import triangle_min_angles as _min_angles
from meshgen.surface.ops import collapse_short_edges, flip_pass
from meshgen.surface.remesh import guarded_move, tangential_relax
from meshgen.types import TriSurface

__all__ = ["coarsen_around_electrodes", "graded_size", "project_onto"]

log = logging.getLogger(__name__)

#: Size increase (metres per metre) away from an electrode outline.
GRADING = 0.8
#: Skin triangles with a smaller angle (degrees) are cleaned up at the end.
MIN_ANGLE = 20.0
#: Rounds of collapses and smoothing. On the LIDC forward skin the first three make 97 %
#: of the collapses (957, 124, 20 of ~1,150); rounds 5-10 made ~35 more at 12 passes each,
#: about a third of the coarsening's time, and left the smallest angles a little worse.
ROUNDS = 4


def graded_size(
    x: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    h_e: np.ndarray,
    h_skin: np.ndarray,
    grading: float = GRADING,
) -> np.ndarray:
    """Target edge length at points ``x`` (k, 3): ``min_j min(h_skin_j, h_e_j + g d_j)``.

    ``d_j`` is the distance from electrode ``j``'s circumscribed circle (centre distance
    minus radius, at least 0); all lengths in metres.
    """
    d = np.linalg.norm(x[:, None, :] - centres[None], axis=2) - radii[None]
    h = np.minimum(h_skin[None], h_e[None] + grading * np.maximum(d, 0.0))
    return h.min(axis=1)


def project_onto(
    ref_points: np.ndarray,
    ref_faces: np.ndarray,
    x: np.ndarray,
    k: int = 8,
    tree: cKDTree | None = None,
) -> np.ndarray:
    """Closest points of ``x`` (q, 3) on the reference triangle surface.

    Each point is tested against the ``k`` faces with the nearest centroids (the points
    are close to the surface and move little, so the closest face is among them).
    ``tree``: a ``cKDTree`` of those centroids (``ref_points[ref_faces].mean(axis=1)``),
    for a caller projecting onto the same surface again and again.
    """
    if x.shape[0] == 0:
        return x.copy()
    tri = ref_points[ref_faces]
    if tree is None:
        tree = cKDTree(tri.mean(axis=1))
    k = min(k, ref_faces.shape[0])
    _, cand = tree.query(x, k=k)
    cand = cand.reshape(x.shape[0], k)
    q = np.repeat(x, k, axis=0)
    t = tri[cand.ravel()]
    cp = closest_point_on_triangles(q, t[:, 0], t[:, 1], t[:, 2]).reshape(-1, k, 3)
    dist = np.linalg.norm(cp - x[:, None], axis=2)
    return cp[np.arange(x.shape[0]), np.argmin(dist, axis=1)]


def coarsen_around_electrodes(
    surface: TriSurface,
    movable: np.ndarray,
    centres: Sequence[np.ndarray],
    radii: Sequence[float],
    h_e: Sequence[float],
    h_skin: Sequence[float],
    *,
    grading: float = GRADING,
    rounds: int = ROUNDS,
) -> TriSurface:
    """Collapse and smooth the new skin triangles around electrodes to a graded size.

    Parameters
    ----------
    surface : TriSurface
        Imprinted skin, metres; electrode ``k``'s faces carry marker ``k``.
    movable : ndarray of bool, shape (n_points,)
        Vertices the imprinting created (others stay, as do all electrode vertices).
    centres, radii, h_e, h_skin : sequences, one entry per electrode
        Electrode centres (3,), circumradii, electrode triangle sizes and the skin's edge
        length around each, metres.
    grading : float
        Size increase per unit distance from an outline.
    rounds : int
        Rounds of collapses and smoothing.

    Returns
    -------
    TriSurface
        Same electrode faces (same points, markers), fewer skin faces.
    """
    pts = surface.points.copy()
    faces = surface.faces.copy()
    markers = surface.markers.copy()
    if not len(centres):
        return surface
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radii, dtype=np.float64)
    he = np.asarray(h_e, dtype=np.float64)
    hs = np.maximum(np.asarray(h_skin, dtype=np.float64), he)
    ref_p, ref_f = pts.copy(), faces.copy()
    ref = (ref_p, ref_f, cKDTree(ref_p[ref_f].mean(axis=1)))  # the surface to project onto
    n0 = faces.shape[0]
    for _ in range(rounds):
        fixed = ~movable
        fixed[np.unique(faces[markers > 0])] = True
        size = graded_size(pts, c, r, he, hs, grading)
        n_coll = 0
        skip = np.zeros((0, 2), dtype=np.int64)
        for _ in range(12):
            # Edges refused once (their collapse would stretch or turn faces) are skipped
            # in the next passes, so that their neighbours get their turn.
            kept: dict = {}
            pts, faces, size, k = collapse_short_edges(
                pts, faces, size, fixed=fixed, kept=kept, skip=skip, min_angle=MIN_ANGLE
            )
            refused = kept["refused"]
            if k:
                markers = markers[kept["faces"]]
                new_index = np.cumsum(kept["points"]) - 1
                alive = kept["points"][skip].all(axis=1) if len(skip) else np.zeros(0, bool)
                skip = new_index[skip[alive]]
                alive = kept["points"][refused].all(axis=1)
                refused = new_index[refused[alive]]
                movable, fixed = movable[kept["points"]], fixed[kept["points"]]
            skip = np.concatenate([skip, refused])
            n_coll += k
            if k == 0 and len(refused) == 0:
                break
        # No valence flips here: flip_pass picks flips that share vertices, and on the
        # imprinted skins its passes raised the valence deviation instead (LIDC forward
        # skin: squared deviation 1786 -> 2562 -> 2642 -> 3584 in three passes, ~1,400 flips
        # in every pass of every round, all over the skin) at a third of this function's
        # time; without them the skin has fewer faces and a larger smallest angle.
        pts = _smooth(pts, faces, fixed, ref)
        if n_coll == 0:
            break
    for _ in range(4):
        faces, k = flip_pass(pts, faces, "delaunay", 30.0, frozen_faces=markers > 0)
        if k == 0:
            break
    pts = _smooth(pts, faces, fixed, ref, weight=0.3)
    size = graded_size(pts, c, r, he, hs, grading)
    # Needles and caps next to fixed vertices: collapse the short edge of a needle (onto
    # its fixed end), flip the long edge of a cap.
    for _ in range(4):
        bad = (_min_angles(pts, faces) < MIN_ANGLE) & (markers == 0)
        if not bad.any():
            break
        kept = {}
        pts, faces, size, k1 = collapse_short_edges(
            pts, faces, size, stretch=2.0, min_cos=0.2, only_faces=bad, fixed=fixed, kept=kept
        )
        if k1:
            markers = markers[kept["faces"]]
            movable, fixed = movable[kept["points"]], fixed[kept["points"]]
        bad = (_min_angles(pts, faces) < MIN_ANGLE) & (markers == 0)
        faces, k2 = flip_pass(
            pts, faces, "delaunay", 60.0, only_faces=bad, max_turn_deg=60.0,
            frozen_faces=markers > 0,
        )  # fmt: skip
        if k1 + k2 == 0:
            break
    log.debug("coarsened the skin around %d electrodes: %d -> %d faces", len(c), n0, len(faces))
    return TriSurface(pts, faces, markers, name=surface.name)


def _smooth(pts, faces, fixed, ref, weight: float = 0.5):
    moved = tangential_relax(pts, faces, weight=weight, fixed=fixed)
    free = np.flatnonzero(~fixed)
    ref_p, ref_f, tree = ref
    moved[free] = project_onto(ref_p, ref_f, moved[free], tree=tree)
    # A move that would turn a face by more than ~80 degrees is undone, and so is one that
    # makes a triangle much poorer (a flat cap can fold over in one step).
    out = guarded_move(pts, faces, moved)
    before = _min_angles(pts, faces)
    for _ in range(5):
        after = _min_angles(out, faces)
        worse = (after < 0.5 * MIN_ANGLE) & (after < before)
        back = np.unique(faces[worse].ravel())
        back = back[np.any(out[back] != pts[back], axis=1)]
        if back.size == 0:
            break
        out[back] = pts[back]
    return out
