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

__all__ = [
    "HAVE_CHOLMOD",
    "Factor",
    "SymbolicCache",
    "SymbolicFactor",
    "analyze",
    "factorize",
    "fill_ordering",
]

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


@dataclass(frozen=True, eq=False)
class SymbolicFactor:
    """Fill-reducing ordering and symbolic analysis of one sparsity pattern.

    Made by :func:`analyze`; :meth:`factorize` then only does the numeric factorisation of
    any matrix with the same pattern (new conductivities, contact impedances, ...), which is
    what repeated forward solves on one mesh pay.  With SuperLU (complex systems, or no
    scikit-sparse) there is no reusable analysis and :meth:`factorize` factorises afresh.

    Attributes
    ----------
    method : str
        ``"cholmod"`` or ``"superlu"``.
    shape : tuple of int
        Matrix shape.
    indptr, indices : ndarray
        CSC pattern that was analysed (matrices given to :meth:`factorize` must match).
    ordering : str
        Fill-reducing ordering: ``"metis"``, ``"amd"`` (CHOLMOD) or ``"mmd"`` (SuperLU).

    Examples
    --------
    >>> a = sp.csc_matrix(np.array([[2.0, -1.0], [-1.0, 2.0]]))
    >>> sym = analyze(a)
    >>> f = sym.factorize(a * 3.0)
    >>> np.round(f.solve(np.array([3.0, 3.0])), 12).tolist()
    [1.0, 1.0]
    """

    method: str
    shape: tuple[int, int]
    indptr: np.ndarray = field(repr=False)
    indices: np.ndarray = field(repr=False)
    _impl: Any = field(default=None, repr=False)
    ordering: str = "metis"

    @property
    def permutation(self) -> np.ndarray:
        """The fill-reducing ordering (``P`` of ``L L^T = P A P^T``: the unknowns in
        elimination order); CHOLMOD analyses only.

        Raises
        ------
        SolverError
            For a SuperLU analysis, which orders at factorisation time.
        """
        if self.method != "cholmod":
            raise SolverError("a SuperLU analysis has no ordering before factorisation")
        return np.asarray(self._impl.P(), dtype=np.int64)

    def matches(self, a: sp.spmatrix) -> bool:
        """Whether ``a`` (CSC) has exactly the analysed sparsity pattern."""
        if not (sp.issparse(a) and a.format == "csc"):
            a = sp.csc_matrix(a)
        if a.shape != self.shape:
            return False
        if a.indptr is self.indptr and a.indices is self.indices:
            return True
        return bool(
            np.array_equal(a.indptr, self.indptr) and np.array_equal(a.indices, self.indices)
        )

    def factorize(self, a: sp.spmatrix) -> Factor:
        """Numeric factorisation of ``a``, reusing the ordering and symbolic analysis.

        Parameters
        ----------
        a : sparse matrix
            Same shape and stored pattern as the analysed matrix.

        Returns
        -------
        Factor

        Raises
        ------
        SolverError
            If the pattern differs, or the matrix is not positive definite / singular.
        """
        a = sp.csc_matrix(a)
        if not self.matches(a):
            raise SolverError(
                f"matrix {a.shape} with {a.indices.size} stored entries does not have the "
                f"analysed sparsity pattern ({self.shape}, {self.indices.size} entries); "
                "call analyze() on the new pattern"
            )
        if self.method != "cholmod":
            return factorize(a, method="superlu")
        if not _is_real(a):
            raise SolverError(
                "CHOLMOD cannot factor a complex symmetric (non-Hermitian) matrix; "
                "analyse it with method='superlu'"
            )
        if np.iscomplexobj(a.data):
            a = sp.csc_matrix((a.data.real, a.indices, a.indptr), shape=a.shape)
        return _numeric_cholmod(self._impl, a)


def analyze(a: sp.spmatrix, *, method: str = "auto", ordering: str = "metis") -> SymbolicFactor:
    """Symbolic analysis of a symmetric sparse matrix, for repeated numeric factorisation.

    Parameters
    ----------
    a : sparse matrix of shape (n, n)
        Only its pattern and whether it is real matter.
    method : {"auto", "cholmod", "superlu"}
        As in :func:`factorize`.
    ordering : {"metis", "amd"}
        CHOLMOD fill-reducing ordering.  METIS nested dissection costs ~6x more to compute
        than AMD but leaves ~25% less fill on 3D P1 matrices (1.48 M vs 2.00 M entries of
        L on the 12 k-node extruded thorax), so each refactorisation is ~20% faster: the
        choice when the analysis is reused; AMD for a single solve.

    Returns
    -------
    SymbolicFactor
        ``analyze(a).factorize(b)`` equals ``factorize(b)`` for every ``b`` with the pattern
        of ``a``.

    Raises
    ------
    SolverError
        Unknown method, or ``"cholmod"`` without scikit-sparse or for a complex matrix.
    """
    a = sp.csc_matrix(a)
    method = _pick_method(a, method)
    if ordering not in ("metis", "nesdis", "amd"):
        raise SolverError(f"unknown ordering {ordering!r}; use 'metis', 'nesdis' or 'amd'")
    pattern = (a.shape, a.indptr.copy(), a.indices.copy())
    if method == "superlu":
        return SymbolicFactor("superlu", *pattern, ordering="mmd")
    if np.iscomplexobj(a.data):
        a = sp.csc_matrix((a.data.real, a.indices, a.indptr), shape=a.shape)
    return SymbolicFactor("cholmod", *pattern, _analyze(a, ordering), ordering=ordering)


@dataclass(eq=False)
class SymbolicCache:
    """Holds a :class:`SymbolicFactor` so refactorising the same pattern is cheaper.

    The first factorisation of a pattern is analysed with the cheap AMD ordering (what a
    one-shot solve pays); the first *re*-factorisation replaces it by a METIS analysis,
    kept from then on, whose smaller factor makes every later refactorisation faster.
    """

    symbolic: SymbolicFactor | None = None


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
        sparsity pattern (CHOLMOD only; AMD for the first call, METIS from the second on).
        Without it the analysis uses AMD (cheapest for one factorisation); for explicit
        control use :func:`analyze` and :meth:`SymbolicFactor.factorize`.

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
    method = _pick_method(a, method)
    if method == "cholmod":
        if np.iscomplexobj(a.data):
            a = sp.csc_matrix((a.data.real, a.indices, a.indptr), shape=a.shape)
        if cache is None:
            return analyze(a, method="cholmod", ordering="amd").factorize(a)
        sym = cache.symbolic
        if sym is None or not sym.matches(a):
            cache.symbolic = analyze(a, method="cholmod", ordering="amd")
        elif sym.method == "cholmod" and sym.ordering != "metis":
            cache.symbolic = analyze(a, method="cholmod", ordering="metis")
        return cache.symbolic.factorize(a)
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


def fill_ordering(a: sp.spmatrix, *, ordering: str = "metis") -> np.ndarray:
    """CHOLMOD's fill-reducing ordering of a symmetric sparse pattern.

    Parameters
    ----------
    a : sparse matrix of shape (n, n)
        Only its (symmetric) pattern matters.
    ordering : {"metis", "nesdis", "amd"}
        As in :func:`analyze`, or ``"nesdis"``: CHOLMOD's own nested dissection (METIS
        bisections, constrained AMD on the parts); AMD when CHOLMOD was built without METIS.

    Returns
    -------
    ndarray of shape (n,), int64
        The unknowns in elimination order (``P`` of ``L L^T = P A P^T``).

    Raises
    ------
    SolverError
        Without scikit-sparse, for an unknown ordering or a non-square matrix.

    Examples
    --------
    >>> if HAVE_CHOLMOD:
    ...     p = fill_ordering(sp.eye(3, format="csc"))
    ...     print(sorted(p.tolist()))
    ... else:
    ...     print([0, 1, 2])
    [0, 1, 2]
    """
    if not HAVE_CHOLMOD:
        raise SolverError("fill_ordering needs scikit-sparse (pip install scikit-sparse)")
    if ordering not in ("metis", "nesdis", "amd"):
        raise SolverError(f"unknown ordering {ordering!r}; use 'metis', 'nesdis' or 'amd'")
    a = sp.csc_matrix(a)
    if a.shape[0] != a.shape[1]:
        raise SolverError(f"fill_ordering needs a square matrix, got shape {a.shape}")
    pattern = sp.csc_matrix((np.ones(a.indices.size), a.indices, a.indptr), shape=a.shape)
    try:
        sym = _cholmod.analyze(pattern, mode="simplicial", ordering_method=ordering)
    except _cholmod.CholmodError:  # CHOLMOD built without METIS
        sym = _cholmod.analyze(pattern, mode="simplicial", ordering_method="amd")
    return np.asarray(sym.P(), dtype=np.int64)


def _pick_method(a: sp.csc_matrix, method: str) -> str:
    """Resolve ``"auto"`` and refuse impossible choices."""
    real = _is_real(a)
    if method == "auto":
        return "cholmod" if (real and HAVE_CHOLMOD) else "superlu"
    if method == "cholmod":
        if not HAVE_CHOLMOD:
            raise SolverError("method='cholmod' needs scikit-sparse (pip install scikit-sparse)")
        if not real:
            raise SolverError(
                "CHOLMOD cannot factor a complex symmetric (non-Hermitian) matrix; "
                "use method='superlu'"
            )
        return method
    if method != "superlu":
        raise SolverError(f"unknown method {method!r}; use 'auto', 'cholmod' or 'superlu'")
    return method


def _analyze(a: sp.csc_matrix, ordering: str):
    """Supernodal symbolic analysis with fill-reducing ``ordering`` ("metis" or "amd")."""
    try:
        return _cholmod.analyze(a, mode="supernodal", ordering_method=ordering)
    except _cholmod.CholmodError:  # CHOLMOD built without METIS
        return _cholmod.analyze(a, mode="supernodal", ordering_method="amd")


def _numeric_cholmod(symbolic: Any, a: sp.csc_matrix) -> Factor:
    try:
        f = symbolic.cholesky(a)
    except _cholmod.CholmodNotPositiveDefiniteError as exc:
        raise SolverError(
            "system matrix is not positive definite: a conductivity or contact impedance "
            "is not positive, or part of the mesh is not connected to the ground node"
        ) from exc
    return Factor("cholmod", a.shape, f)
