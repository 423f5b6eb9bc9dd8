"""First-order (P1) finite elements on triangles and tetrahedra.

Everything here is vectorised over elements: gradients come from one batched inverse of
the ``(m, dim, dim)`` edge matrices, local stiffness matrices are ``(m, dim+1, dim+1)``
and the global matrix is assembled once into CSR.  :class:`StiffnessPattern` keeps the
CSR structure and the per-element local matrices so that a new conductivity only costs a
weighted sum (used by forward solves inside Gauss-Newton iterations and benchmarks).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from solver.errors import ModelError

__all__ = [
    "StiffnessPattern",
    "elem_volumes",
    "p1_gradients",
    "stiffness",
]


def p1_gradients(nodes: np.ndarray, elems: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the P1 basis functions and element volumes.

    Parameters
    ----------
    nodes : ndarray of shape (n_nodes, dim)
        Node coordinates in metres, ``dim`` 2 or 3.
    elems : ndarray of shape (m, dim + 1)
        Simplices, 0-based node indices; orientation does not matter.

    Returns
    -------
    grads : ndarray of shape (m, dim + 1, dim)
        ``grads[k, i]`` is the (constant) gradient of the basis function of local vertex
        ``i`` in element ``k``, in 1/m.
    vol : ndarray of shape (m,)
        Element volumes (areas in 2D), always positive, in m^3 (m^2).

    Raises
    ------
    ModelError
        If an element is degenerate (zero volume).

    Examples
    --------
    >>> g, v = p1_gradients(np.array([[0., 0.], [1., 0.], [0., 1.]]), np.array([[0, 1, 2]]))
    >>> g[0].tolist(), float(v[0])
    ([[-1.0, -1.0], [1.0, 0.0], [0.0, 1.0]], 0.5)
    """
    grads_t, vol = _gradients_soa(nodes, elems)
    # (k, dim, m) -> (m, k, dim): one transposing copy
    return np.ascontiguousarray(np.moveaxis(grads_t, 2, 0)), vol


def _gradients_soa(nodes: np.ndarray, elems: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`p1_gradients` laid out component-major: ``grads_t[i, d, k] = grads[k, i, d]``.

    This is the layout every vectorised product over elements wants (contiguous rows of
    length ``m``); the element-major ``(m, k, dim)`` array is made from it only on demand.
    """
    det, cof, vol = _checked_cofactors(nodes, elems)
    return _grads_from_cofactors(det, cof), vol


def _checked_cofactors(
    nodes: np.ndarray, elems: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Determinants, cofactors (see :func:`_det_cofactors_soa`) and volumes of the
    simplices; :class:`ModelError` for a degenerate one."""
    nodes = np.asarray(nodes, dtype=np.float64)
    elems = np.asarray(elems, dtype=np.int64)
    dim = nodes.shape[1]
    det, cof, edges = _det_cofactors_soa(nodes, elems)
    fact = 2.0 if dim == 2 else 6.0
    vol = np.abs(det) / fact
    scale = np.abs(edges.reshape(dim * dim, -1)).max(axis=0) ** dim
    bad = ~(np.abs(det) > 1e-13 * scale)
    if np.any(bad):
        k = np.flatnonzero(bad)
        raise ModelError(
            f"{k.size} degenerate element(s) with zero volume, first is element {k[0]} "
            f"(nodes {elems[k[0]].tolist()}); remove or repair them"
        )
    return det, cof, vol


def _grads_from_cofactors(det: np.ndarray, cof: np.ndarray) -> np.ndarray:
    """Component-major gradients ``(dim+1, dim, m)`` from determinants and cofactors."""
    # Rows of the edge matrix are x_i - x_0, so grad(phi_i) for i >= 1 are the columns of
    # its inverse (cofactors / det), and grad(phi_0) = -sum of the others (the basis sums
    # to one).  The closed form is ~10x faster than a batched np.linalg.inv of 3x3s.
    dim = cof.shape[0]
    grads_t = np.empty((dim + 1, dim, det.size))
    np.divide(cof, det, out=grads_t[1:])
    np.add(grads_t[1], grads_t[2], out=grads_t[0])
    for i in range(3, dim + 1):
        grads_t[0] += grads_t[i]
    np.negative(grads_t[0], out=grads_t[0])
    return grads_t


def _det_cofactors_soa(
    nodes: np.ndarray, elems: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Determinant, cofactor rows and edge vectors of every simplex, component-major.

    ``edges[i, d]`` is component ``d`` of ``x_{i+1} - x_0`` and ``cof[i]`` the row ``i`` of
    ``det * inv(E).T``: for 3D ``e2 x e3, e3 x e1, e1 x e2``, in 2D the edge vectors
    rotated by a right angle.  Gathered one coordinate at a time: ``nodes[elems]`` on the
    ``(n, dim)`` array copies 24-byte rows and is ~10x slower than gathering from the
    ``(n,)`` coordinate columns, and numpy's batched ``det``/``inv`` call LAPACK once per
    small matrix.
    """
    dim = nodes.shape[1]
    m = elems.shape[0]
    coords = [np.ascontiguousarray(nodes[:, d]) for d in range(dim)]
    corner = [np.ascontiguousarray(elems[:, i]) for i in range(dim + 1)]
    x0 = [c[corner[0]] for c in coords]
    edges = np.empty((dim, dim, m))
    for i in range(dim):
        for d in range(dim):
            np.subtract(coords[d][corner[i + 1]], x0[d], out=edges[i, d])
    cof = np.empty_like(edges)
    if dim == 2:
        a, b = edges
        det = a[0] * b[1] - a[1] * b[0]
        # 0 - x rather than -x: no negative zeros in the gradients
        cof[0, 0], cof[0, 1] = b[1], 0.0 - b[0]
        cof[1, 0], cof[1, 1] = 0.0 - a[1], a[0]
        return det, cof, edges
    e1, e2, e3 = edges
    for row, (u, v) in enumerate(((e2, e3), (e3, e1), (e1, e2))):
        for d in range(3):
            p, q = (d + 1) % 3, (d + 2) % 3
            np.multiply(u[p], v[q], out=cof[row, d])
            cof[row, d] -= u[q] * v[p]
    det = e1[0] * cof[0, 0] + e1[1] * cof[0, 1] + e1[2] * cof[0, 2]
    return det, cof, edges


def elem_volumes(nodes: np.ndarray, elems: np.ndarray, *, signed: bool = False) -> np.ndarray:
    """Element volumes (areas in 2D) from the determinant of the edge vectors.

    The one volume routine of the project; unlike :func:`p1_gradients` it does not reject
    degenerate elements.

    Parameters
    ----------
    nodes : ndarray of shape (n_nodes, dim)
        Node coordinates, ``dim`` 2 or 3.
    elems : ndarray of shape (m, dim + 1)
        Simplices, 0-based.
    signed : bool
        Keep the sign: positive for positively oriented elements (``x1 - x0, x2 - x0,
        x3 - x0`` right-handed), negative for inverted ones.

    Returns
    -------
    ndarray of shape (m,)
        Volumes in the units of ``nodes`` cubed (squared in 2D).

    Examples
    --------
    >>> float(elem_volumes(np.eye(4, 3), np.array([[3, 0, 1, 2]]))[0])
    0.16666666666666666
    >>> float(elem_volumes(np.eye(4, 3), np.array([[3, 1, 0, 2]]), signed=True)[0])
    -0.16666666666666666
    """
    nodes = np.asarray(nodes, dtype=np.float64)
    det, _, _ = _det_cofactors_soa(nodes, np.asarray(elems, dtype=np.int64))
    fact = 2.0 if nodes.shape[1] == 2 else 6.0
    return det / fact if signed else np.abs(det) / fact


@dataclass(frozen=True, eq=False)
class StiffnessPattern:
    """CSR structure of the P1 stiffness matrix with the per-element local matrices.

    Attributes
    ----------
    n_nodes : int
        Matrix size.
    indptr, indices : ndarray
        CSR structure of the assembled matrix (sorted, no duplicates).
    slot : ndarray of shape (m * (dim+1)**2,)
        Position in the CSR data array of every local entry, element-major.
    local : ndarray of shape (m, dim+1, dim+1)
        ``vol * grads @ grads.T`` per element (unit conductivity), in S/m * m; computed
        at first use.
    local_upper : ndarray of shape (m, (dim+1)(dim+2)/2)
        Its upper triangle (``np.triu_indices(dim+1)`` order), computed at first use.
    local_upper_t : ndarray of shape ((dim+1)(dim+2)/2, m)
        The same, entry-major.
    det, cof : ndarray of shape (m,), (dim, dim, m)
        Determinant and cofactor rows of each element's edge matrix (the gradients of the
        basis functions of vertices ``1..dim`` are ``cof / det``).
    grads, vol : ndarray
        As returned by :func:`p1_gradients` (``grads`` made at first use).
    grads_t : ndarray of shape (dim+1, dim, m)
        The gradients component-major, ``grads_t[i, d, k] = grads[k, i, d]`` (made at
        first use).
    """

    n_nodes: int
    elems: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    slot: np.ndarray
    det: np.ndarray
    cof: np.ndarray
    vol: np.ndarray

    @cached_property
    def grads_t(self) -> np.ndarray:
        """Basis-function gradients component-major, ``(dim+1, dim, m)``, 1/m."""
        return _grads_from_cofactors(self.det, self.cof)

    @cached_property
    def grads(self) -> np.ndarray:
        """Basis-function gradients per element, ``(m, dim+1, dim)``, 1/m."""
        # only field plots, sensitivities and Jacobians need this layout: not made by a
        # forward solve
        return np.ascontiguousarray(np.moveaxis(self.grads_t, 2, 0))

    @cached_property
    def local(self) -> np.ndarray:
        """Local stiffness matrices for unit conductivity, ``(m, dim+1, dim+1)``."""
        local = np.matmul(self.grads, np.swapaxes(self.grads, 1, 2))
        local *= self.vol[:, None, None]
        return local

    @cached_property
    def local_upper(self) -> np.ndarray:
        """Upper triangles of :attr:`local`, ``(m, (dim+1)(dim+2)/2)``, C-contiguous."""
        if "local" in self.__dict__ and "local_upper_t" not in self.__dict__:
            iu, ju = np.triu_indices(self.grads_t.shape[0])
            return np.ascontiguousarray(self.local[:, iu, ju])
        return np.ascontiguousarray(self.local_upper_t.T)

    @cached_property
    def local_upper_t(self) -> np.ndarray:
        """:attr:`local_upper` entry-major, ``((dim+1)(dim+2)/2, m)``: row ``p`` is local entry
        ``np.triu_indices(dim+1)[:][p]`` of every element (the layout the system assembly
        uses, without a transposing copy)."""
        # Straight from the cofactors: vol * grad_i . grad_j = cof_i . cof_j / (dim! |det|)
        # for the vertices i, j >= 1; vertex 0's entries follow from the zero row sums (the
        # basis sums to one), so only dim (dim + 1) / 2 products are made, and no gradients.
        cof, dim = self.cof, self.cof.shape[0]
        k = dim + 1
        w = 1.0 / ((2.0 if dim == 2 else 6.0) * np.abs(self.det))
        gram = np.empty((dim, dim, self.vol.size))
        for a in range(dim):
            for b in range(a, dim):
                np.einsum("dm,dm->m", cof[a], cof[b], out=gram[a, b])
                gram[a, b] *= w
                gram[b, a] = gram[a, b]
        rows = gram.sum(axis=1)  # (dim, m): sum over j >= 1 of entry (a + 1, j)
        out = np.empty((k * (k + 1) // 2, self.vol.size))
        for p, (i, j) in enumerate(zip(*np.triu_indices(k), strict=True)):
            if i == 0 and j == 0:
                np.sum(rows, axis=0, out=out[p])
            elif i == 0:
                np.negative(rows[j - 1], out=out[p])
            else:
                out[p] = gram[i - 1, j - 1]
        return out

    @classmethod
    def build(cls, nodes: np.ndarray, elems: np.ndarray, csr: bool = True) -> StiffnessPattern:
        """Precompute gradients, local matrices and (with ``csr``) the CSR structure."""
        elems = np.asarray(elems, dtype=np.int64)
        det, cof, vol = _checked_cofactors(nodes, elems)
        n = int(np.asarray(nodes).shape[0])
        if not csr:
            empty = np.zeros(0, dtype=np.int64)
            return cls(n, elems, empty, empty, empty, det, cof, vol)
        k = elems.shape[1]
        rows = np.repeat(elems, k, axis=1).ravel()
        cols = np.tile(elems, (1, k)).ravel()
        key = rows * n + cols
        uniq, slot = np.unique(key, return_inverse=True)
        urows = uniq // n
        indices = (uniq % n).astype(np.int64)
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(indptr, urows + 1, 1)
        np.cumsum(indptr, out=indptr)
        return cls(n, elems, indptr, indices, slot.ravel(), det, cof, vol)

    @property
    def nnz(self) -> int:
        """Number of stored entries of the assembled matrix."""
        return int(self.indices.size)

    def data(self, sigma: np.ndarray) -> np.ndarray:
        """CSR data array for element conductivities ``sigma`` (shape ``(m,)``)."""
        vals = (self.local * np.asarray(sigma)[:, None, None]).ravel()
        if np.iscomplexobj(vals):
            return np.bincount(self.slot, vals.real, self.nnz) + 1j * np.bincount(
                self.slot, vals.imag, self.nnz
            )
        return np.bincount(self.slot, vals, self.nnz)

    def matrix(self, sigma: np.ndarray) -> sp.csr_matrix:
        """Assembled stiffness matrix ``(n_nodes, n_nodes)`` for conductivities ``sigma``."""
        return sp.csr_matrix(
            (self.data(sigma), self.indices, self.indptr), shape=(self.n_nodes, self.n_nodes)
        )


def stiffness(
    nodes: np.ndarray, elems: np.ndarray, sigma: float | np.ndarray = 1.0
) -> sp.csr_matrix:
    """Assemble the P1 stiffness matrix ``sum_k sigma_k vol_k G_k G_k^T``.

    Parameters
    ----------
    nodes : ndarray of shape (n_nodes, dim)
        Node coordinates in metres.
    elems : ndarray of shape (m, dim + 1)
        Simplices, 0-based.
    sigma : float or ndarray of shape (m,)
        Element conductivity in S/m (complex allowed).

    Returns
    -------
    csr_matrix of shape (n_nodes, n_nodes)
        Symmetric, zero row sums.

    Examples
    --------
    >>> K = stiffness(np.array([[0., 0.], [1., 0.], [0., 1.]]), np.array([[0, 1, 2]]))
    >>> K.toarray().tolist()
    [[1.0, -0.5, -0.5], [-0.5, 0.5, 0.0], [-0.5, 0.0, 0.5]]
    """
    elems = np.asarray(elems, dtype=np.int64)
    sig = np.broadcast_to(np.asarray(sigma), (elems.shape[0],))
    return StiffnessPattern.build(nodes, elems).matrix(sig)
