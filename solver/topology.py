"""Simplex topology shared by the solver, the mesh generator and the EIDORS bridge.

* :data:`TET_FACES`, :data:`TET_EDGES`, :data:`TRI_EDGES`: local face / edge tables;
* :func:`face_keys`: one key per row of node indices, independent of the order inside the
  row (faces, edges), for matching rows between arrays with sorts and ``searchsorted``;
* :func:`face_adjacency`: elements across each face, pairs of face neighbours, boundary
  faces.

Key rule (the only one in the project): each row is sorted and read as the digits of a
base-``n_nodes`` number, ``((s0 * n + s1) * n + s2)``, an ``int64``.  When
``n_nodes ** k`` does not fit in ``int64`` (``k`` nodes per row: above 2,097,152 nodes for
triangles, never in practice for edges) the keys are instead fixed-width big-endian byte
strings (numpy ``void`` of ``8 k`` bytes).  Both kinds compare equal exactly when the
sorted rows are equal and sort in the same (lexicographic) order, so equality, ``sort``,
``argsort``, ``searchsorted``, ``unique`` and ``isin`` give the same results; only
arithmetic on the keys is not possible, so callers never decode them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.errors import ModelError
from solver.sorting import sorted_unique, sorted_with_order

__all__ = ["TET_EDGES", "TET_FACES", "TRI_EDGES", "FaceAdjacency", "face_adjacency", "face_keys"]


def _table(rows: list[list[int]]) -> np.ndarray:
    a = np.array(rows, dtype=np.int64)
    a.setflags(write=False)  # shared module constants: callers must not change them
    return a


#: Local faces of a tetrahedron, shape (4, 3): face ``k`` is opposite vertex ``k`` and is
#: counter-clockwise seen from outside a positively oriented tet (outward normal).
TET_FACES = _table([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
#: Local edges of a tetrahedron, shape (6, 2), vertex pairs ``(i, j)``, ``i < j``.
TET_EDGES = _table([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
#: Local edges of a triangle, shape (3, 2): edge ``k`` is opposite vertex ``k`` and runs
#: counter-clockwise for a positively oriented triangle.
TRI_EDGES = _table([[1, 2], [2, 0], [0, 1]])

_INT64_KEY_LIMIT = 2**63  # largest key n**k - 1 must stay <= 2**63 - 1


def face_keys(rows: np.ndarray, n_nodes: int, *, unique: bool = False) -> np.ndarray:
    """One key per row of node indices, independent of the order within the row.

    Parameters
    ----------
    rows : ndarray of shape (m, k)
        Non-negative node indices below ``n_nodes`` (edges ``k = 2``, triangles ``k = 3``).
    n_nodes : int
        Number of nodes (the base of the key).
    unique : bool
        Return the sorted distinct keys instead (sort-based, see
        :func:`solver.sorting.sorted_unique`).

    Returns
    -------
    ndarray of shape (m,)
        ``int64`` keys ``((s0 * n + s1) * n + s2)`` of the sorted row ``s`` while
        ``n_nodes ** k <= 2 ** 63``; beyond that big-endian byte-string keys (``void`` of
        ``8 k`` bytes) with the same equality and order (see the module docstring).

    Raises
    ------
    ModelError
        If ``rows`` is not 2-D or holds an index outside ``[0, n_nodes)`` (keys would
        collide silently).

    Examples
    --------
    >>> face_keys(np.array([[2, 0, 1], [0, 1, 2], [0, 1, 3]]), 4).tolist()
    [6, 6, 7]
    >>> big = face_keys(np.array([[2, 0, 1], [0, 1, 2]]), 10**7)  # 10**21 > 2**63
    >>> big.dtype.itemsize, bool(big[0] == big[1])
    (24, True)
    """
    s = _sorted_rows(np.asarray(rows, dtype=np.int64))
    if s.ndim != 2:
        raise ModelError(f"face_keys needs a 2-D array of node indices, got shape {s.shape}")
    m, k = s.shape
    n = int(n_nodes)
    if m and k and (s[:, 0].min() < 0 or s[:, -1].max() >= n):
        raise ModelError(
            f"face_keys: node indices must lie in [0, {n}), got {int(s[:, 0].min())} .. "
            f"{int(s[:, -1].max())}"
        )
    if max(n, 1) ** k <= _INT64_KEY_LIMIT:
        key = s[:, 0].copy() if k else np.zeros(m, dtype=np.int64)
        for j in range(1, k):  # tiny loop over the row's corners
            key *= n
            key += s[:, j]
    else:
        # Big-endian digits make byte-wise (memcmp) order equal to numeric row order.
        key = np.ascontiguousarray(s.astype(">i8")).view(np.dtype((np.void, 8 * k))).ravel()
    if not unique:
        return key
    if key.dtype == np.int64:
        return sorted_unique(key)
    key = np.sort(key)
    keep = np.ones(key.size, dtype=bool)
    keep[1:] = key[1:] != key[:-1]  # np.not_equal has no loop for void keys
    return key[keep]


#: Compare-exchange networks that sort 2, 3 or 4 columns (column pairs, in order).
_NETWORKS = {2: [(0, 1)], 3: [(0, 1), (1, 2), (0, 1)], 4: [(0, 1), (2, 3), (0, 2), (1, 3), (1, 2)]}


def _sorted_rows(rows: np.ndarray) -> np.ndarray:
    """``np.sort(rows, axis=1)``; rows of 2-4 by column-wise min/max (a sorting network),
    several times faster than numpy's per-row sort on the short rows of mesh faces."""
    if rows.ndim != 2 or rows.shape[1] not in _NETWORKS:
        return np.sort(rows, axis=1)
    cols = [rows[:, j] for j in range(rows.shape[1])]
    for i, j in _NETWORKS[rows.shape[1]]:
        cols[i], cols[j] = np.minimum(cols[i], cols[j]), np.maximum(cols[i], cols[j])
    return np.stack(cols, axis=1)


@dataclass(frozen=True, eq=False)
class FaceAdjacency:
    """Face neighbours of the simplices of a mesh (see :func:`face_adjacency`).

    Attributes
    ----------
    elems : ndarray of shape (m, k)
        The simplices (``k = 4`` tetrahedra, ``k = 3`` triangles).
    local_faces : ndarray of shape (k, k - 1)
        :data:`TET_FACES` or :data:`TRI_EDGES`: local face ``j`` is opposite vertex ``j``.
    neighbor : ndarray of shape (m, k)
        Element across local face ``j`` of each element, ``-1`` on the boundary.
    pairs : ndarray of shape (p, 2)
        Elements ``(i, j)``, ``i < j``, sharing a face, in the order of the face keys
        (lexicographic order of the sorted face).
    """

    elems: np.ndarray
    local_faces: np.ndarray
    neighbor: np.ndarray
    pairs: np.ndarray

    def boundary(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Faces that belong to one element only, in (element, local face) order.

        Returns
        -------
        faces : ndarray of shape (b, k - 1)
            Rows of :attr:`local_faces` (outward for positively oriented elements).
        owner : ndarray of shape (b,)
            Element of each face.
        local : ndarray of shape (b,)
            Local face index (the vertex of ``owner`` opposite the face).
        """
        owner, local = np.nonzero(self.neighbor < 0)
        return self.elems[owner[:, None], self.local_faces[local]], owner, local


def face_adjacency(elems: np.ndarray, n_nodes: int | None = None) -> FaceAdjacency:
    """Element neighbours across faces of a tetrahedral (or triangular) mesh.

    Faces of all elements are keyed with :func:`face_keys` in (element, local face) order
    and stably sorted; consecutive equal keys are neighbours.  In a conforming mesh every
    face has one or two elements; a face of three or more (a non-conforming mesh) links
    consecutive elements of that sorted order.

    Parameters
    ----------
    elems : ndarray of shape (m, 4) or (m, 3)
        Simplices, 0-based node indices.
    n_nodes : int, optional
        Number of nodes; default ``elems.max() + 1`` (the result does not depend on it).

    Returns
    -------
    FaceAdjacency

    Raises
    ------
    ModelError
        For elements that are not triangles or tetrahedra.

    Examples
    --------
    >>> adj = face_adjacency(np.array([[0, 1, 2, 3], [1, 2, 3, 4]]))
    >>> adj.neighbor.tolist(), adj.pairs.tolist()
    ([[1, -1, -1, -1], [-1, -1, -1, 0]], [[0, 1]])
    >>> faces, owner, local = adj.boundary()
    >>> faces.shape, owner.tolist()
    ((6, 3), [0, 0, 0, 1, 1, 1])
    """
    elems = np.asarray(elems, dtype=np.int64)
    if elems.ndim != 2 or elems.shape[1] not in (3, 4):
        raise ModelError(f"face_adjacency needs triangles or tetrahedra, got {elems.shape}")
    m, k = elems.shape
    table = TET_FACES if k == 4 else TRI_EDGES
    n = (int(elems.max()) + 1 if elems.size else 1) if n_nodes is None else int(n_nodes)
    key = face_keys(elems[:, table].reshape(-1, k - 1), n)
    if key.dtype == np.int64:
        ks, order = sorted_with_order(key, max(n, 1) ** (k - 1))
    else:
        order = np.argsort(key, kind="stable")
        ks = key[order]
    i = np.flatnonzero(ks[1:] == ks[:-1])
    a, b = order[i], order[i + 1]  # flat (element, local face) slots of equal faces
    neighbor = np.full(m * k, -1, dtype=np.int64)
    # Second assignment wins for slots listed twice (faces of 3+ elements): kept as the
    # improvement code has always done it, so its results do not change.
    neighbor[a] = b // k
    neighbor[b] = a // k
    ea, eb = a // k, b // k
    pairs = np.stack([np.minimum(ea, eb), np.maximum(ea, eb)], axis=1)
    return FaceAdjacency(elems, table, neighbor.reshape(m, k), pairs)
