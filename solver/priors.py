"""Regularisation priors ``RtR`` exactly as EIDORS builds them.

* Tikhonov (``prior_tikhonov``): the identity.
* Laplace (``prior_laplace``): for every face shared by elements ``i`` and ``j``: ``+2`` at
  ``(i, i)`` and ``(j, j)``, ``-2`` at ``(i, j)`` and ``(j, i)``.
* NOSER (``prior_noser``): ``diag(sum(J.^2, 1)) .^ exponent``, exponent 0.5.

Coarse cells of a dual model that no fine element touches have all-zero Jacobian columns
(NOSER would be singular); :func:`active_parameters` finds the others and every prior can
be restricted to them.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from solver.errors import ModelError
from solver.model import ForwardModel
from solver.topology import face_adjacency

__all__ = [
    "active_parameters",
    "face_neighbours",
    "laplace_prior",
    "noser_prior",
    "tikhonov_prior",
]


def face_neighbours(elems: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(i, j)``, ``i < j``, of elements sharing a face (EIDORS ``face2elem``).

    Examples
    --------
    >>> i, j = face_neighbours(np.array([[0, 1, 2, 3], [1, 2, 3, 4], [5, 6, 7, 8]]))
    >>> i.tolist(), j.tolist()
    ([0], [1])
    """
    pairs = face_adjacency(elems).pairs
    return pairs[:, 0], pairs[:, 1]


def laplace_prior(model: ForwardModel, active: np.ndarray | None = None) -> sp.csr_matrix:
    """EIDORS ``prior_laplace`` on the elements of ``model``.

    Parameters
    ----------
    model : ForwardModel
        The reconstruction mesh.
    active : ndarray of bool, optional
        Keep only these elements (rows and columns, and faces between them).

    Returns
    -------
    csr_matrix of shape (n, n)
        ``n`` = number of (active) elements.

    Examples
    --------
    >>> from solver.examples import cube_resistor
    >>> r = laplace_prior(cube_resistor(n=1))
    >>> r.shape, float(r.sum()), int(r.diagonal().max())
    ((6, 6), 0.0, 4)
    """
    i, j = face_neighbours(model.elems)
    n = model.n_elems
    if active is not None:
        active = np.asarray(active, dtype=bool)
        keep = active[i] & active[j]
        new = np.cumsum(active) - 1
        i, j, n = new[i[keep]], new[j[keep]], int(active.sum())
    rows = np.concatenate([i, j, i, j])
    cols = np.concatenate([i, j, j, i])
    vals = np.concatenate([np.full(2 * i.size, 2.0), np.full(2 * i.size, -2.0)])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


def noser_prior(jac: np.ndarray, exponent: float = 0.5) -> sp.csr_matrix:
    """EIDORS ``prior_noser``: ``diag(sum(J.^2, 1)) ** exponent``.

    Parameters
    ----------
    jac : ndarray of shape (n_meas, n)
        Jacobian (columns = parameters). EIDORS squares entries without conjugation, and
        so does this for complex Jacobians.
    exponent : float
        0.5 in EIDORS.

    Raises
    ------
    ModelError
        If a column is all zero (drop such parameters, see :func:`active_parameters`).
    """
    d = np.sum(np.asarray(jac) ** 2, axis=0)
    if np.any(d == 0):
        k = int(np.flatnonzero(d == 0)[0])
        raise ModelError(
            f"Jacobian column {k} is zero (a coarse cell no fine element touches?); "
            "NOSER would be singular - restrict to active parameters"
        )
    return sp.diags(d**exponent).tocsr()


def tikhonov_prior(n: int) -> sp.csr_matrix:
    """EIDORS ``prior_tikhonov``: the ``n x n`` identity."""
    return sp.identity(n, format="csr")


def active_parameters(model: ForwardModel) -> np.ndarray:
    """Parameters that influence the forward model (all, unless a dual model has coarse
    cells that no fine element touches)."""
    if model.coarse2fine is None:
        return np.ones(model.n_elems, dtype=bool)
    c2f = sp.csc_matrix(model.coarse2fine)
    return np.asarray(abs(c2f).sum(axis=0)).ravel() > 0
