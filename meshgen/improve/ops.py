"""Building blocks of the tet-mesh improvement: quality measure, adjacency, local operations.

The quality ``q`` of a tet is scaled so that ``q >= 1`` means exactly "every dihedral angle
in [10.7, 164.8] degrees and aspect ratio at most 10" (the targets of the quality report):

    q = min( min_e g(theta_e), 10 / aspect ),   g = sin(theta) / sin(10.7)   (theta <= 90)
                                               g = sin(theta) / sin(15.2)   (theta >  90)

Inverted or flat tets get ``q = -1`` so no operation can accept them.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from solver.topology import TET_FACES, face_adjacency

__all__ = ["TetTopology", "in_sorted", "tet_quality"]

_FACE_PAIRS = np.array([[2, 3], [1, 3], [1, 2], [0, 3], [0, 2], [0, 1]])
_SIN_LO = np.sin(np.radians(10.7))
_SIN_HI = np.sin(np.radians(180.0 - 164.8))


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    # a0 b0 + a1 b1 + a2 b2, left to right as written, summed in place (fewer temporaries)
    out = a[0] * b[0]
    out += a[1] * b[1]
    out += a[2] * b[2]
    return out


def in_sorted(values: np.ndarray, sorted_keys: np.ndarray) -> np.ndarray:
    """``np.isin(values, sorted_keys)`` for integer ``sorted_keys`` sorted ascending.

    One binary search per value instead of ``np.isin``'s sort of both arrays (the edge keys
    of every tet against those of the bad ones: most of an edge-removal pass's setup).

    Examples
    --------
    >>> in_sorted(np.array([[4, 1], [7, 9]]), np.array([1, 4, 9])).tolist()
    [[True, True], [False, True]]
    """
    values = np.asarray(values)
    sorted_keys = np.asarray(sorted_keys)
    if sorted_keys.dtype.kind not in "iu" or values.dtype.kind not in "iu":
        return np.isin(values, sorted_keys)  # byte-string face keys (huge meshes)
    if sorted_keys.size == 0:
        return np.zeros(values.shape, dtype=bool)
    pos = np.minimum(np.searchsorted(sorted_keys, values), sorted_keys.size - 1)
    return sorted_keys[pos] == values


def tet_quality(p: np.ndarray) -> np.ndarray:
    """Quality ``q`` of tets given by their corner coordinates ``p`` of shape (k, 4, 3).

    Examples
    --------
    >>> regular = np.array([[1, 1, 1], [1, -1, -1], [-1, -1, 1], [-1, 1, -1]], float)
    >>> round(float(tet_quality(regular[None])[0]), 3)
    5.078
    """
    # (4, 3, k): corner, component, tet; contiguous, so that each coordinate row below is
    # a dense array (a third faster than strided views of ``p``)
    c = np.ascontiguousarray(np.moveaxis(p, (1, 2), (0, 1)))
    p0, p1, p2, p3 = c[0], c[1], c[2], c[3]
    e01, e02, e03 = p1 - p0, p2 - p0, p3 - p0
    e12, e13, e23 = p2 - p1, p3 - p1, p3 - p2
    # Outward area vectors (times 2) of the faces opposite corners 0..3.
    n = [_cross(e12, e13), _cross(e03, e02), _cross(e01, e03), _cross(e02, e01)]
    vol6 = _dot(e01, _cross(e02, e03))
    area = [np.sqrt(_dot(v, v)) for v in n]
    inv = [1.0 / np.maximum(a, 1e-300) for a in area]
    g = None
    for i, j in _FACE_PAIRS:
        cos = -_dot(n[i], n[j]) * inv[i] * inv[j]
        # 1 - cos^2 <= 1 always, so only the lower clip bound can act; the factor is
        # chosen before the product (the same product as multiplying both and choosing)
        sin = np.sqrt(np.maximum(1.0 - cos * cos, 0.0))
        gi = sin * np.where(cos >= 0.0, 1.0 / _SIN_LO, 1.0 / _SIN_HI)
        g = gi if g is None else np.minimum(g, gi)
    l2 = np.maximum.reduce([_dot(e, e) for e in (e01, e02, e03, e12, e13, e23)])
    lmax = np.sqrt(l2)
    amax = np.maximum.reduce(area)
    with np.errstate(divide="ignore", invalid="ignore"):
        q_aspect = 10.0 * vol6 / (lmax * amax)
    q = np.minimum(g, q_aspect)
    return np.where(vol6 > 1e-12 * l2 * lmax, q, -1.0)


class TetTopology:
    """Faces, neighbours, constrained nodes and node-to-tet incidence of a tet mesh.

    Parameters
    ----------
    elems : ndarray of shape (m, 4)
        Positively oriented tets.
    regions : ndarray of shape (m,)
        Region id per tet; faces between different regions are interfaces.
    n_nodes : int
    """

    def __init__(self, elems: np.ndarray, regions: np.ndarray, n_nodes: int):
        self.elems = elems
        self.regions = regions
        self.n_nodes = n_nodes
        m = elems.shape[0]
        #: Tet across local face k (opposite vertex k), -1 on the boundary.
        self.neighbor = face_adjacency(elems, n_nodes).neighbor
        nb = self.neighbor
        own = np.repeat(regions[:, None], 4, axis=1)
        other = np.where(nb >= 0, regions[np.maximum(nb, 0)], -1)
        #: Local faces that are boundary or region interfaces (never changed).
        self.constrained_face = (nb < 0) | (other != own)
        fixed = np.zeros(n_nodes, dtype=bool)
        cf = self.constrained_face
        for k in range(4):
            fixed[elems[cf[:, k]][:, TET_FACES[k]].ravel()] = True
        #: Nodes on the boundary or an interface.
        self.fixed = fixed
        rows = elems.ravel()
        cols = np.repeat(np.arange(m), 4)
        #: Sparse (n_nodes, m) node-tet incidence.
        self.incidence = sparse.csr_matrix(
            (np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n_nodes, m)
        )
