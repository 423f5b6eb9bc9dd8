"""Sparse direct solves: factorise once, solve for every right-hand side.

Real symmetric positive definite systems go to CHOLMOD (scikit-sparse) when it is
importable; measured here it is 15-30 times faster than SuperLU on 3D P1 matrices.
Complex symmetric systems (complex contact impedance or admittivity) are not Hermitian,
which CHOLMOD's LL^H cannot factor, so they - and everything when scikit-sparse is absent -
use SuperLU with a symmetric ordering.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from solver.errors import SolverError

log = logging.getLogger(__name__)

try:  # optional fast path
    from sksparse import cholmod as _cholmod
except ImportError:  # pragma: no cover - depends on the installation
    _cholmod = None

__all__ = ["HAVE_CHOLMOD", "Factor", "SymbolicCache", "factorize"]

HAVE_CHOLMOD = _cholmod is not None


@dataclass(frozen=True, eq=False)
class Factor:
    """A factorised sparse matrix; :meth:`solve` handles one or many right-hand sides.

    Attributes
    ----------
    method : str
        ``"cholmod"`` or ``"superlu"``.
    shape : tuple of int
        Matrix shape.
    """

    method: str
    shape: tuple[int, int]
    _impl: Any = field(repr=False)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve ``A x = b`` for ``b`` of shape ``(n,)`` or ``(n, k)``.

        Sparse right-hand sides are made dense first (results are dense anyway).
        """
        if sp.issparse(b):
            b = b.toarray()
        b = np.asarray(b)
        if self.method == "cholmod":
            if np.iscomplexobj(b):
                return self._impl.solve_A(b.real) + 1j * self._impl.solve_A(b.imag)
            return self._impl.solve_A(b)
        if np.iscomplexobj(b) and not self._impl.U.dtype.kind == "c":
            return self._impl.solve(np.ascontiguousarray(b.real)) + 1j * self._impl.solve(
                np.ascontiguousarray(b.imag)
            )
        return self._impl.solve(np.asarray(b, dtype=self._impl.U.dtype))

    @property
    def cholesky(self) -> Any:
        """The CHOLMOD factor object (``None`` for SuperLU)."""
        return self._impl if self.method == "cholmod" else None


@dataclass(eq=False)
class SymbolicCache:
    """Holds a CHOLMOD symbolic analysis so refactorising the same pattern is cheaper."""

    symbolic: Any = None
    pattern_key: tuple | None = None


def _is_real(a: sp.spmatrix) -> bool:
    return not np.iscomplexobj(a.data) or not np.any(a.data.imag)


def factorize(
    a: sp.spmatrix, *, method: str = "auto", cache: SymbolicCache | None = None
) -> Factor:
    """Factorise a symmetric sparse matrix for repeated solves.

    Parameters
    ----------
    a : sparse matrix of shape (n, n)
        Symmetric (complex symmetric allowed); real ones must be positive definite for
        CHOLMOD.
    method : {"auto", "cholmod", "superlu"}
        ``"auto"`` picks CHOLMOD for real matrices when scikit-sparse is installed.
    cache : SymbolicCache, optional
        Reuses the fill-reducing ordering and symbolic analysis between calls with the same
        sparsity pattern (CHOLMOD only).

    Returns
    -------
    Factor

    Raises
    ------
    SolverError
        If the matrix is singular / not positive definite.

    Examples
    --------
    >>> f = factorize(sp.csc_matrix(np.array([[2.0, -1.0], [-1.0, 2.0]])))
    >>> np.round(f.solve(np.array([1.0, 1.0])), 12).tolist()
    [1.0, 1.0]
    """
    a = sp.csc_matrix(a)
    real = _is_real(a)
    if real and np.iscomplexobj(a.data):
        a = sp.csc_matrix((a.data.real, a.indices, a.indptr), shape=a.shape)
    if method == "auto":
        method = "cholmod" if (real and HAVE_CHOLMOD) else "superlu"
    if method == "cholmod":
        if not HAVE_CHOLMOD:
            raise SolverError("method='cholmod' needs scikit-sparse (pip install scikit-sparse)")
        if not real:
            raise SolverError(
                "CHOLMOD cannot factor a complex symmetric (non-Hermitian) matrix; "
                "use method='superlu'"
            )
        return _factor_cholmod(a, cache)
    if method != "superlu":
        raise SolverError(f"unknown method {method!r}; use 'auto', 'cholmod' or 'superlu'")
    try:
        lu = spla.splu(
            a,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
    except RuntimeError as exc:  # "Factor is exactly singular"
        raise SolverError(
            f"system matrix is singular ({exc}); check ground node and model"
        ) from exc
    return Factor("superlu", a.shape, lu)


def _analyze(a: sp.csc_matrix):
    """Symbolic analysis; METIS nested dissection gives ~25% less fill than AMD on 3D P1
    matrices (measured: 1.48 M vs 2.00 M entries of L for the 12 k-node thorax)."""
    try:
        return _cholmod.analyze(a, mode="supernodal", ordering_method="metis")
    except _cholmod.CholmodError:  # CHOLMOD built without METIS
        return _cholmod.analyze(a, mode="supernodal")


def _factor_cholmod(a: sp.csc_matrix, cache: SymbolicCache | None) -> Factor:
    key = (a.shape, a.indptr.size, a.indices.size)
    try:
        if cache is not None:
            if cache.symbolic is None or cache.pattern_key != key:
                cache.symbolic = _analyze(a)
                cache.pattern_key = key
            f = cache.symbolic.cholesky(a)
        else:
            f = _analyze(a).cholesky(a)
    except _cholmod.CholmodNotPositiveDefiniteError as exc:
        raise SolverError(
            "system matrix is not positive definite: a conductivity or contact impedance "
            "is not positive, or part of the mesh is not connected to the ground node"
        ) from exc
    return Factor("cholmod", a.shape, f)
