"""Connectivity of triangle surfaces: edges, adjacency, components, manifold checks.

All functions take ``faces`` of shape ``(n_faces, 3)`` (0-based vertex indices) and work
on whole arrays; local edge ``j`` of face ``f`` is ``(faces[f, j], faces[f, (j + 1) % 3])``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from solver.sorting import stable_argsort
from solver.topology import face_keys

__all__ = [
    "EdgeTable",
    "component_genus",
    "component_volumes",
    "edge_table",
    "face_components",
    "manifold_problems",
    "remove_unused_points",
    "vertex_normals",
    "vertex_sums",
]


@dataclass(frozen=True)
class EdgeTable:
    """Undirected edges of a triangle mesh and how faces use them.

    Attributes
    ----------
    edges : ndarray of shape (n_edges, 2)
        Vertex pairs with ``edges[:, 0] < edges[:, 1]``, sorted by (first, second).
    face_edges : ndarray of shape (n_faces, 3)
        Edge index of local edge ``j`` of every face.
    counts : ndarray of shape (n_edges,)
        Number of faces using each edge (2 on a closed manifold).
    half_order : ndarray of shape (3 n_faces,), optional
        The half-edges (``3 f + j``) grouped by edge, in face order within an edge:
        ``argsort(face_edges.ravel(), kind="stable")``, which :func:`edge_table` gets for
        free; computed on demand when not given.
    """

    edges: np.ndarray
    face_edges: np.ndarray
    counts: np.ndarray
    half_order: np.ndarray | None = field(default=None, repr=False, compare=False)

    def _half_order(self) -> np.ndarray:
        if self.half_order is not None:
            return self.half_order
        return np.argsort(self.face_edges.ravel(), kind="stable")

    def edge_faces(self) -> np.ndarray:
        """The two faces of every edge, shape ``(n_edges, 2)``; needs ``counts == 2``.

        The two faces of an edge are in increasing face order.
        """
        if not np.all(self.counts == 2):
            raise ValueError("edge_faces needs every edge shared by exactly two faces")
        return (self._half_order() // 3).reshape(-1, 2)

    def edge_local(self) -> np.ndarray:
        """Local edge slot (0..2) of each entry of :meth:`edge_faces`, shape ``(n_edges, 2)``."""
        return (self._half_order() % 3).reshape(-1, 2)


def edge_table(faces: np.ndarray) -> EdgeTable:
    """Undirected edges of ``faces`` and the face-to-edge map.

    Examples
    --------
    >>> t = edge_table(np.array([[0, 1, 2], [0, 2, 3]]))
    >>> t.edges.tolist()
    [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]]
    >>> t.counts.tolist()
    [1, 2, 1, 1, 1]
    """
    faces = np.asarray(faces, dtype=np.int64)
    half = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    n = int(faces.max()) + 1 if faces.size else 1
    m = half.shape[0]
    if m == 0:
        empty = np.zeros(0, dtype=np.int64)
        return EdgeTable(np.zeros((0, 2), dtype=np.int64), empty.reshape(0, 3), empty, empty)
    order, ordered = _stable_key_order(half, n)
    # what np.unique(keys, return_index, return_inverse, return_counts) computes, keeping
    # its (stable) sort order for edge_faces / edge_local
    start = np.empty(m, dtype=bool)
    start[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=start[1:])
    inverse = np.empty(m, dtype=np.int64)
    inverse[order] = np.cumsum(start) - 1
    bounds = np.flatnonzero(start)
    counts = np.diff(np.append(bounds, m))
    first = half[order[bounds]]
    # the rows sorted (keys sort like them): min and max into the columns, a twentieth of
    # np.sort along the axis of length 2 (or of a min / max reduction along it)
    edges = np.empty_like(first)
    np.minimum(first[:, 0], first[:, 1], out=edges[:, 0])
    np.maximum(first[:, 0], first[:, 1], out=edges[:, 1])
    return EdgeTable(edges, inverse.reshape(-1, 3), counts, half_order=order)


def _stable_key_order(half: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Stable sort order of the half-edges by undirected edge key, and the sorted keys.

    The keys are :func:`solver.topology.face_keys` of the rows (``min * n + max``), built
    here directly while they fit in int64 so that :func:`stable_argsort` can pack them.
    """
    if n * n < 2**62:
        keys = np.minimum(half[:, 0], half[:, 1]) * n + np.maximum(half[:, 0], half[:, 1])
        order = stable_argsort(keys, n * n)
    else:
        keys = face_keys(half, n)
        order = np.argsort(keys, kind="stable")
    return order, keys[order]


def face_components(faces: np.ndarray) -> np.ndarray:
    """Edge-connected component id of every face, shape ``(n_faces,)``, ids by first face."""
    faces = np.asarray(faces, dtype=np.int64)
    nf = faces.shape[0]
    if nf == 0:
        return np.zeros(0, dtype=np.int64)
    table = edge_table(faces)
    fe = table.face_edges.ravel()
    face_of = np.repeat(np.arange(nf), 3)
    inc = sparse.coo_matrix(
        (np.ones(fe.size), (face_of, fe)), shape=(nf, table.edges.shape[0])
    ).tocsr()
    adj = inc @ inc.T
    _, labels = csgraph.connected_components(adj, directed=False)
    # Renumber by first appearance so that the result does not depend on scipy's order.
    _, first = np.unique(labels, return_index=True)
    rank = np.empty_like(first)
    rank[np.argsort(first)] = np.arange(first.size)
    return rank[labels]


def component_volumes(points: np.ndarray, faces: np.ndarray, comp: np.ndarray) -> np.ndarray:
    """Signed enclosed volume of every component (``comp`` from :func:`face_components`).

    Volumes are in the cube of the points' unit, positive for outward orientation; a piece
    folded flat onto itself (what remeshing leaves of a speck) encloses about none.
    """
    p = np.asarray(points, dtype=np.float64)[faces]
    six = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2]))
    return np.bincount(comp, weights=six, minlength=int(comp.max(initial=-1)) + 1) / 6.0


def component_genus(faces: np.ndarray) -> np.ndarray:
    """Genus of every edge-connected component of a closed surface, shape ``(n_comp,)``.

    Per component ``g = (2 - V + E - F) / 2`` (Euler characteristic ``V - E + F``); a
    sphere has 0, a torus 1. Components are numbered as in :func:`face_components`.

    Raises
    ------
    ValueError
        When an edge is not shared by exactly two faces (the genus of an open or
        non-manifold surface is not defined).

    Examples
    --------
    >>> tetra = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    >>> component_genus(tetra).tolist()
    [0]
    """
    faces = np.asarray(faces, dtype=np.int64)
    if faces.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    table = edge_table(faces)
    if np.any(table.counts != 2):
        raise ValueError(
            f"genus needs a closed surface: {int((table.counts != 2).sum())} edges are not "
            "shared by exactly two faces"
        )
    comp = face_components(faces)
    n_comp = int(comp.max()) + 1
    n_faces = np.bincount(comp, minlength=n_comp)
    # Each edge and vertex lies in one component (that of any face using it).
    edge_comp = np.zeros(table.edges.shape[0], dtype=np.int64)
    edge_comp[table.face_edges.ravel()] = np.repeat(comp, 3)
    n_edges = np.bincount(edge_comp, minlength=n_comp)
    vert_comp = np.full(int(faces.max()) + 1, -1, dtype=np.int64)
    vert_comp[faces.ravel()] = np.repeat(comp, 3)
    n_verts = np.bincount(vert_comp[vert_comp >= 0], minlength=n_comp)
    chi = n_verts - n_edges + n_faces
    return (2 - chi) // 2


def remove_unused_points(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop points no face uses; returns ``(points, faces)`` renumbered, order kept."""
    used = np.zeros(points.shape[0], dtype=bool)
    used[faces.ravel()] = True
    new_index = np.cumsum(used) - 1
    return points[used], new_index[faces]


def vertex_sums(faces: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum at every vertex of the values of the faces at it, shape ``(n,)`` or ``(n, k)``.

    Bit for bit ``for j in range(3): np.add.at(out, faces[:, j], values)`` on zeros: one
    weighted ``np.bincount`` per column over the corner columns one after the other adds
    the same numbers in the same order, about eight times faster.

    Parameters
    ----------
    faces : ndarray of shape (m, 3)
    values : ndarray of shape (m,) or (m, k)
        One value (or row) per face.
    n : int
        Number of vertices.

    Returns
    -------
    ndarray of float64

    Examples
    --------
    >>> vertex_sums(np.array([[0, 1, 2], [0, 2, 3]]), np.array([1.0, 2.0]), 4).tolist()
    [3.0, 1.0, 3.0, 2.0]
    """
    index = np.asarray(faces, dtype=np.int64).T.ravel()  # corner 0 of all faces, then 1, 2
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        return np.bincount(index, weights=np.tile(v, 3), minlength=n)
    out = np.empty((n, v.shape[1]))
    for c in range(v.shape[1]):
        out[:, c] = np.bincount(index, weights=np.tile(v[:, c], 3), minlength=n)
    return out


def vertex_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, shape ``(n_points, 3)`` (zero for unused points)."""
    p = points[faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    vn = vertex_sums(faces, fn, points.shape[0])
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, norm, out=np.zeros_like(vn), where=norm > 0)


def manifold_problems(faces: np.ndarray, n_points: int | None = None) -> list[str]:
    """Why ``faces`` is not a closed, oriented 2-manifold; empty list when it is.

    Checks degenerate faces (repeated vertex), duplicated faces, edges not shared by exactly
    two faces, edges used twice in the same direction (inconsistent orientation) and
    vertices whose incident faces form more than one fan (pinched vertices).
    """
    faces = np.asarray(faces, dtype=np.int64)
    problems: list[str] = []
    if faces.shape[0] < 4:
        return [f"only {faces.shape[0]} faces; a closed surface needs at least 4"]
    degenerate = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    )
    if degenerate.any():
        problems.append(
            f"{int(degenerate.sum())} faces repeat a vertex (first: face "
            f"{int(np.flatnonzero(degenerate)[0])})"
        )
    _, counts = np.unique(face_keys(faces, int(faces.max()) + 1), return_counts=True)
    if (counts > 1).any():
        problems.append(f"{int((counts > 1).sum())} faces are duplicated")
    table = edge_table(faces)
    bad = table.counts != 2
    if bad.any():
        e = table.edges[np.flatnonzero(bad)[0]]
        n_open = int((table.counts == 1).sum())
        n_multi = int((table.counts > 2).sum())
        problems.append(
            f"{n_open} boundary (open) edges and {n_multi} edges with more than two faces "
            f"(first: vertices {int(e[0])}-{int(e[1])})"
        )
        return problems
    half = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    forward = (half[:, 0] < half[:, 1]).astype(np.int64)
    per_edge = np.bincount(table.face_edges.ravel(), weights=forward)
    if np.any(per_edge != 1):
        problems.append(
            f"{int((per_edge != 1).sum())} edges are used twice in the same "
            "direction (faces not consistently oriented)"
        )
    n = int(faces.max()) + 1 if n_points is None else int(n_points)
    pinched = _pinched_vertices(faces, table, n)
    if pinched.size:
        problems.append(f"{pinched.size} pinched (non-manifold) vertices, first: {int(pinched[0])}")
    return problems


def _pinched_vertices(faces: np.ndarray, table: EdgeTable, n_points: int) -> np.ndarray:
    """Vertices whose face fan splits into more than one edge-connected group."""
    nf = faces.shape[0]
    corner_vertex = faces.ravel()  # corner c = 3 f + j sits at vertex faces[f, j]
    # Two corners at the same vertex are linked when their faces share an edge through it:
    # the edge (f, j) joins corners (f, j) and (f, j+1) with the corners of the twin face.
    ef = table.edge_faces()
    el = table.edge_local()
    f0, f1, j0, j1 = ef[:, 0], ef[:, 1], el[:, 0], el[:, 1]
    a = faces[f0, j0]
    c0a = 3 * f0 + j0
    c0b = 3 * f0 + (j0 + 1) % 3
    # In the twin face the same edge is (b, a) for a consistent orientation; locate by vertex.
    c1_at_a = np.where(faces[f1, j1] == a, 3 * f1 + j1, 3 * f1 + (j1 + 1) % 3)
    c1_at_b = np.where(faces[f1, j1] == a, 3 * f1 + (j1 + 1) % 3, 3 * f1 + j1)
    rows = np.concatenate([c0a, c0b])
    cols = np.concatenate([c1_at_a, c1_at_b])
    g = sparse.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(3 * nf, 3 * nf))
    n_comp, labels = csgraph.connected_components(g, directed=False)
    fans = np.zeros(n_points, dtype=np.int64)
    comp_vertex = np.zeros(n_comp, dtype=np.int64)
    comp_vertex[labels] = corner_vertex
    np.add.at(fans, comp_vertex, 1)
    return np.flatnonzero(fans > 1)
