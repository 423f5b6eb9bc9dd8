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

from meshgen.surface.check import intersecting_pairs
from meshgen.surface.ops import (
    collapse_short_edges,
    face_area_vectors,
    flip_pass,
    split_pass,
    unit,
)
from meshgen.surface.topology import vertex_sums

__all__ = ["delaunay_flips", "remesh", "tangential_relax"]

log = logging.getLogger(__name__)

Projector = Callable[[np.ndarray], np.ndarray]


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
    fn = face_area_vectors(points, faces)
    area = 0.5 * np.sqrt(np.einsum("ij,ij->i", fn, fn))
    cen = (points[faces[:, 0]] + points[faces[:, 1]] + points[faces[:, 2]]) / 3.0
    n = points.shape[0]
    wsum = vertex_sums(faces, area, n)
    csum = vertex_sums(faces, cen * area[:, None], n)
    nsum = vertex_sums(faces, fn, n)
    target = csum / np.maximum(wsum, 1e-300)[:, None]
    normal = unit(nsum)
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
    old_n = unit(face_area_vectors(points, faces))
    out = new_points.copy()
    for _ in range(5):
        new_n = unit(face_area_vectors(out, faces))
        bad = np.einsum("ij,ij->i", old_n, new_n) < min_cos
        if not bad.any():
            break
        back = np.unique(faces[bad].ravel())
        out[back] = points[back]
    if check is not None and check.any():
        # A move may also push a face through a nearby, unrelated part of the surface.
        sub = faces[check]
        # Only pairs with a face that changed since the last test can add vertices to undo
        # (a pair of unchanged faces either did not intersect or has all its moved vertices
        # undone already): first the moved faces, then those next to undone vertices.
        changed = np.any(out != points, axis=1)
        for _ in range(6):
            active = changed[sub].any(axis=1)
            if not active.any():
                break
            pairs = intersecting_pairs(out, sub, among=active)
            if pairs.size == 0:
                break
            back = np.unique(sub[pairs.ravel()].ravel())
            moved = back[np.any(out[back] != points[back], axis=1)]
            if moved.size == 0:
                break
            out[moved] = points[moved]
            changed = np.zeros(points.shape[0], dtype=bool)
            changed[moved] = True
    return out


def delaunay_flips(
    points: np.ndarray, faces: np.ndarray, max_passes: int = 10, max_crease_deg: float = 10.0
) -> np.ndarray:
    """Flip edges of nearly flat face pairs until the surface is locally Delaunay."""
    for _ in range(max_passes):
        faces, k = flip_pass(points, faces, "delaunay", max_crease_deg)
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
        u, v = unit(e[j]), unit(-e[(j + 2) % 3])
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
        points, faces, size, k1 = collapse_short_edges(
            points, faces, size, stretch=2.5, min_cos=0.0, only_faces=bad
        )
        bad = _min_angles(points, faces) < min_angle
        faces, k2 = flip_pass(points, faces, "delaunay", 120.0, only_faces=bad, max_turn_deg=70.0)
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
            points, faces, size, k = split_pass(points, faces, size)
            n_split += k
            if k == 0:
                break
        for _ in range(max_passes):
            points, faces, size, k = collapse_short_edges(points, faces, size)
            n_coll += k
            if k == 0:
                break
        for _ in range(max_passes):
            faces, k = flip_pass(points, faces, "valence", 30.0)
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
        points, faces, size, k = collapse_short_edges(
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
