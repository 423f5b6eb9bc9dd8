"""solver.topology: local tables, the one face-key rule, face adjacency."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

from solver.assembly import elem_volumes
from solver.errors import ModelError
from solver.model import boundary_faces
from solver.topology import TET_EDGES, TET_FACES, TRI_EDGES, face_adjacency, face_keys


@pytest.fixture(scope="module")
def tets():
    """A random Delaunay tet mesh, positively oriented."""
    rng = np.random.default_rng(7)
    pts = rng.random((300, 3))
    elems = Delaunay(pts).simplices.astype(np.int64)
    neg = elem_volumes(pts, elems, signed=True) < 0
    elems[neg] = elems[neg][:, [0, 2, 1, 3]]
    return pts, elems


# --- reference copies of the implementations this module replaced -----------------
def _old_keys(rows, n):
    f = np.sort(np.asarray(rows, dtype=np.int64), axis=1)
    key = f[:, 0]
    for j in range(1, f.shape[1]):
        key = key * n + f[:, j]
    return key


def _old_neighbours(elems):  # solver/c2f.py and meshgen TetTopology
    m = elems.shape[0]
    faces = np.sort(elems[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    n = int(elems.max()) + 1
    key = (faces[:, 0] * n + faces[:, 1]) * n + faces[:, 2]
    order = np.argsort(key, kind="stable")
    key = key[order]
    same = np.flatnonzero(key[1:] == key[:-1])
    nb = np.full(4 * m, -1, dtype=np.int64)
    a, b = order[same], order[same + 1]
    nb[a] = b // 4
    nb[b] = a // 4
    return nb.reshape(m, 4)


def _old_pairs(elems):  # solver/priors.py face_neighbours
    m, k = elems.shape
    faces = np.sort(np.concatenate([np.delete(elems, v, axis=1) for v in range(k)]), axis=1)
    owner = np.tile(np.arange(m), k)
    order = np.argsort(_old_keys(faces, int(elems.max()) + 1), kind="stable")
    key, owner = _old_keys(faces, int(elems.max()) + 1)[order], owner[order]
    same = np.flatnonzero(key[1:] == key[:-1])
    a, b = owner[same], owner[same + 1]
    return np.minimum(a, b), np.maximum(a, b)


# --- tables -------------------------------------------------------------------------
def test_tables_face_k_opposite_vertex_k_and_outward():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    assert elem_volumes(p, np.array([[0, 1, 2, 3]]), signed=True)[0] > 0
    for k, f in enumerate(TET_FACES):
        assert k not in f
        a, b, c = p[f]
        normal = np.cross(b - a, c - a)
        assert normal @ (a - p[k]) > 0  # points away from the opposite vertex
    assert sorted(map(tuple, TET_EDGES.tolist())) == [
        (i, j) for i in range(4) for j in range(i + 1, 4)
    ]
    assert [k not in e for k, e in enumerate(TRI_EDGES)] == [True] * 3
    with pytest.raises(ValueError):
        TET_FACES[0, 0] = 5  # shared constants are read-only


# --- keys ---------------------------------------------------------------------------
@pytest.mark.parametrize("k", [2, 3, 4])
def test_keys_equal_the_old_formula_and_ignore_row_order(k):
    # rows of 2-4 are sorted by a min/max network, not np.sort: same keys
    rng = np.random.default_rng(k)
    n = 5000
    rows = rng.integers(0, n, size=(2000, k))
    key = face_keys(rows, n)
    assert key.dtype == np.int64
    np.testing.assert_array_equal(key, _old_keys(rows, n))
    np.testing.assert_array_equal(face_keys(rows[:, ::-1], n), key)
    np.testing.assert_array_equal(face_keys(rows, n, unique=True), np.unique(key))


def test_overflow_rule_byte_keys_keep_equality_and_order():
    # 2**21 nodes: 2**63 - 1 is the largest triangle key, still int64.
    assert face_keys(np.array([[0, 1, 2**21 - 1]]), 2**21).dtype == np.int64
    assert face_keys(np.array([[0, 1, 2]]), 2**21 + 1).dtype.kind == "V"
    n = 10**7  # 10**21 > 2**63: int64 keys would overflow
    rng = np.random.default_rng(3)
    rows = rng.integers(0, n, size=(3000, 3))
    rows[1000:1500] = rows[:500, ::-1]  # repeats in another vertex order
    big = face_keys(rows, n)
    assert big.dtype.kind == "V" and big.dtype.itemsize == 24
    # Keys computed in another call (other array, other order) still match.
    again = face_keys(rows[::-1][:, [1, 2, 0]], n)[::-1]
    assert np.all(big == again)
    # Order and equality are those of the sorted rows (what int64 keys would give).
    srt = np.sort(rows, axis=1)
    lex = np.lexsort(srt.T[::-1])
    np.testing.assert_array_equal(np.argsort(big, kind="stable"), lex)
    u = face_keys(rows, n, unique=True)
    assert u.size == np.unique(srt, axis=0).shape[0] == 2500
    assert np.isin(big[:10], u).all()
    pos = np.searchsorted(u, big)
    assert np.all(u[pos] == big)


def test_keys_reject_indices_outside_the_node_range():
    with pytest.raises(ModelError, match="node indices"):
        face_keys(np.array([[0, 1, 4]]), 4)
    with pytest.raises(ModelError, match="node indices"):
        face_keys(np.array([[-1, 1, 2]]), 4)
    assert face_keys(np.zeros((0, 3), dtype=np.int64), 4).shape == (0,)


# --- adjacency ----------------------------------------------------------------------
def test_adjacency_of_a_known_mesh():
    # Two tets sharing face (1, 2, 3), a third sharing face (2, 3, 4) with the second.
    elems = np.array([[0, 1, 2, 3], [1, 2, 3, 4], [2, 3, 4, 5]])
    adj = face_adjacency(elems)
    assert adj.neighbor.tolist() == [[1, -1, -1, -1], [2, -1, -1, 0], [-1, -1, -1, 1]]
    assert adj.pairs.tolist() == [[0, 1], [1, 2]]
    faces, owner, local = adj.boundary()
    assert owner.tolist() == [0, 0, 0, 1, 1, 2, 2, 2]
    assert local.tolist() == [1, 2, 3, 1, 2, 0, 1, 2]
    assert {tuple(sorted(f)) for f in faces.tolist()} == {
        tuple(f) for f in boundary_faces(elems).tolist()
    }
    tri = face_adjacency(np.array([[0, 1, 2], [2, 1, 3]]))  # 2D: edges opposite vertices
    assert tri.neighbor.tolist() == [[1, -1, -1], [-1, -1, 0]]


def test_adjacency_equals_the_old_implementations(tets):
    pts, elems = tets
    adj = face_adjacency(elems)
    np.testing.assert_array_equal(adj.neighbor, _old_neighbours(elems))
    i, j = _old_pairs(elems)
    np.testing.assert_array_equal(adj.pairs[:, 0], i)
    np.testing.assert_array_equal(adj.pairs[:, 1], j)
    # Boundary faces are outward: their normals point away from the owner's centroid.
    faces, owner, _ = adj.boundary()
    p = pts[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    out = p.mean(axis=1) - pts[elems[owner]].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", normal, out) > 0)
    np.testing.assert_array_equal(np.unique(np.sort(faces, axis=1), axis=0), boundary_faces(elems))


def test_adjacency_rejects_other_cells():
    with pytest.raises(ModelError, match="triangles or tetrahedra"):
        face_adjacency(np.array([[0, 1]]))


def test_signed_volumes():
    p = np.eye(4, 3)
    v = elem_volumes(p, np.array([[3, 0, 1, 2], [3, 1, 0, 2]]), signed=True)
    np.testing.assert_array_equal(v, [1 / 6, -1 / 6])
    np.testing.assert_array_equal(elem_volumes(p, np.array([[3, 1, 0, 2]])), [1 / 6])
