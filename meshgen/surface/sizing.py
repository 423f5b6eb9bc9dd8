"""Sizing fields and volume matching for the surface triangulation (:mod:`meshgen.surface`)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from meshgen.surface.field import ImplicitSurface
from meshgen.surface.topology import edge_table, vertex_normals

__all__ = ["feature_sizing", "local_sizing", "match_volume", "signed_volume"]


def match_volume(
    points: np.ndarray, faces: np.ndarray, target: float, max_shift: float
) -> np.ndarray:
    """Shift every vertex along its normal by one common distance so that the enclosed
    volume is ``target``: triangles whose corners lie on a convex surface cut inside it,
    which would make every organ a little too small (by about h^2 / 8R)."""
    vol = signed_volume(points, faces)
    p = points[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    shift = float(np.clip((target - vol) / area, -max_shift, max_shift))
    out = points + shift * vertex_normals(points, faces)
    # Normals are not exact offsets; one secant step on the volume is enough.
    vol2 = signed_volume(out, faces)
    if vol2 != vol:
        shift2 = float(np.clip(shift * (target - vol) / (vol2 - vol), -max_shift, max_shift))
        out = points + shift2 * vertex_normals(points, faces)
    return out


def feature_sizing(
    implicit: ImplicitSurface,
    points: np.ndarray,
    faces: np.ndarray,
    edge: float,
    min_edge: float,
    grading: float = 0.4,
):
    """Sizing field for :func:`remesh` (a callable of points).

    ``edge``, shortened to half the local thickness of the organ or of the gap outside it
    (rays along the vertex normals), never below ``min_edge``, graded so that sizes change
    by at most ``grading`` mm per mm.
    """
    normals = vertex_normals(points, faces)
    step = 0.25 * min_edge
    ts = np.arange(step, 1.5 * edge + step, step)
    n = points.shape[0]
    size = np.full(n, edge)
    for sign in (-1.0, 1.0):  # inwards: thickness; outwards: width of the gap
        x = points[None] + sign * ts[:, None, None] * normals[None]
        f = implicit.value(x.reshape(-1, 3)).reshape(ts.size, n)
        crossed = f < 0 if sign < 0 else f > 0
        hit = crossed.any(axis=0)
        first = ts[np.argmax(crossed, axis=0)]
        size = np.where(hit, np.minimum(size, 0.5 * first), size)
    table = edge_table(faces)
    e = table.edges
    length = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
    size = np.clip(size, min_edge, edge)
    for _ in range(20):  # grade: h_v <= h_u + grading * |x_u - x_v|
        new = size.copy()
        np.minimum.at(new, e[:, 0], size[e[:, 1]] + grading * length)
        np.minimum.at(new, e[:, 1], size[e[:, 0]] + grading * length)
        if np.array_equal(new, size):
            break
        size = new
    tree = cKDTree(points)

    def sizing(x: np.ndarray) -> np.ndarray:
        _, i = tree.query(x)
        return size[i]

    sizing.values = size  # type: ignore[attr-defined]
    return sizing


def local_sizing(base, spots: list[np.ndarray], edge: float, min_edge: float):
    """``base`` sizing halved (per refinement level) within ~2 edges of ``spots``."""
    trees = [cKDTree(s) for s in spots]

    def sizing(x: np.ndarray) -> np.ndarray:
        h = np.asarray(base(x), dtype=np.float64).copy()
        for tree in trees:
            d, _ = tree.query(x)
            h *= 1.0 - 0.5 * np.exp(-((d / (2.0 * edge)) ** 2))
        return np.maximum(h, 0.5 * min_edge)

    return sizing


def signed_volume(points: np.ndarray, faces: np.ndarray) -> float:
    p = points[faces]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)
