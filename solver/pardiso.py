"""Intel MKL PARDISO through ctypes: sparse symmetric factorisation and its Schur complement.

Opt-in (``pip install thoraxmesh[pardiso]`` installs Intel's ``mkl`` wheel, under Intel's
Simplified Software Licence, not the GPL): nothing here is imported from MKL until
:func:`available` or :class:`PardisoSystem` needs it, and every caller keeps CHOLMOD as
the fallback when the library is absent.

The library is ``libmkl_rt`` of the ``mkl`` wheel (``sys.prefix/lib``), else whatever the
dynamic loader finds under that name.  It is switched to its sequential threading layer
and the 32-bit integer (LP64) interface before its first use: one thread per process,
which is what a Dask worker process should use, and which makes repeated factorisations
of one matrix bitwise identical (the threaded solver may sum in another order per run).
Across CPU types MKL picks other kernels (as OpenBLAS does for CHOLMOD); for the same bits
on a mixed cluster set Intel's ``MKL_CBWR=COMPATIBLE`` (or ``AVX2``) on every worker.

What it is for (measured on the 55 k-tet LIDC model, 10,754 unknowns, one core): the
numeric factorisation takes ~50 ms against CHOLMOD's ~130 ms, and with ``schur=k`` the
same call also returns the dense Schur complement of the last ``k`` unknowns, so the
electrode voltages of every current pattern need no solve at all
(:mod:`solver.measure`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import site
import sys
import threading
import weakref
from pathlib import Path

import numpy as np

from solver.errors import SolverError
from solver.sorting import is_permutation

__all__ = ["PardisoSystem", "available", "library_path", "mkl_version"]

# MKL constants (mkl_service.h, mkl_pardiso.h)
_THREADING_SEQUENTIAL = 1
_INTERFACE_LP64 = 0
_MTYPE_REAL_SPD = 2
_PHASE_ANALYSIS = 11
_PHASE_NUMERIC = 22
_PHASE_SOLVE = 33
_PHASE_SOLVE_LOWER = 331  # forward substitution only
_PHASE_RELEASE = -1

_ERRORS = {
    -1: "input inconsistent",
    -2: "not enough memory",
    -3: "reordering problem",
    -4: "zero pivot, numerical factorisation or iterative refinement problem",
    -5: "unclassified (internal) error",
    -6: "reordering failed",
    -7: "diagonal matrix is singular",
    -8: "32-bit integer overflow problem",
    -9: "not enough memory for the out-of-core solver",
    -10: "error opening out-of-core files",
    -11: "read/write error with out-of-core files",
    -12: "pardiso_64 called from a 32-bit library",
    -13: "interrupted by the mkl_progress function",
    -15: "internal error during the reordering or the symbolic factorisation",
}


def library_path() -> Path | None:
    """Where ``libmkl_rt`` is: the ``mkl`` wheel's ``sys.prefix/lib`` (or the user site's
    ``lib`` after ``pip install --user``), else what the dynamic loader finds.

    Returns
    -------
    Path or None
        ``None`` when MKL is not installed.
    """
    # the wheel puts its libraries in <prefix>/lib; ``pip install --user`` in <userbase>/lib
    for base in (Path(sys.prefix), Path(site.getuserbase())):
        lib = base / "lib"
        found = sorted(lib.glob("libmkl_rt.so*")) + sorted(lib.glob("libmkl_rt*.dylib"))
        found += sorted((base / "Library" / "bin").glob("mkl_rt*.dll"))
        if found:
            return found[0]
    name = ctypes.util.find_library("mkl_rt")
    return Path(name) if name else None


@functools.cache
def _library() -> ctypes.CDLL | None:
    path = library_path()
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:
        return None
    # Both must precede any other MKL call of the process to take effect.
    lib.MKL_Set_Threading_Layer(ctypes.c_int(_THREADING_SEQUENTIAL))
    lib.MKL_Set_Interface_Layer(ctypes.c_int(_INTERFACE_LP64))
    lib.pardiso.restype = None
    return lib


def available() -> bool:
    """Whether MKL PARDISO can be loaded (the ``mkl`` wheel is installed).

    ``THORAXMESH_NO_PARDISO=1`` in the environment makes this ``False`` (CHOLMOD is used).
    """
    if os.environ.get("THORAXMESH_NO_PARDISO", "") not in ("", "0"):
        return False
    return _library() is not None


def mkl_version() -> str:
    """MKL's version string (empty when MKL is absent)."""
    lib = _library()
    if lib is None:
        return ""
    buf = ctypes.create_string_buffer(256)
    lib.MKL_Get_Version_String(buf, ctypes.c_int(len(buf)))
    return buf.value.decode(errors="replace").strip()


def _ptr(a: np.ndarray) -> ctypes.c_void_p:
    return a.ctypes.data_as(ctypes.c_void_p)


def _release(
    lib: ctypes.CDLL,
    pt: np.ndarray,
    iparm: np.ndarray,
    ia: np.ndarray,
    ja: np.ndarray,
    perm: np.ndarray,
) -> None:
    """Free PARDISO's memory of handle ``pt`` (a finaliser: must not raise).

    PARDISO reads the handle's own parameters and arrays at release too, so the finaliser
    keeps them alive and passes them, not placeholders.
    """
    if not pt.any():
        return
    n = ia.size - 1
    args = [np.array([v], dtype=np.int32) for v in (1, 1, _MTYPE_REAL_SPD, _PHASE_RELEASE, n)]
    dummy = np.zeros(max(ja.size, 1))
    err = np.zeros(1, dtype=np.int32)
    lib.pardiso(
        _ptr(pt), *(_ptr(a) for a in args), _ptr(dummy), _ptr(ia), _ptr(ja), _ptr(perm),
        _ptr(np.ones(1, np.int32)), _ptr(iparm), _ptr(np.zeros(1, np.int32)), _ptr(dummy),
        _ptr(dummy), _ptr(err),
    )  # fmt: skip
    pt[:] = 0


class PardisoSystem:
    """One sparsity pattern of a real symmetric positive definite matrix, analysed once.

    The fill-reducing ordering (MKL's METIS) and symbolic analysis are made at
    construction; :meth:`factorize` then does the numeric factorisation of any matrix with
    that pattern, and :meth:`solve` the solves.  A lock serialises the calls, since one
    PARDISO handle must not be used by two threads at once.

    Parameters
    ----------
    indptr, indices : ndarray
        The *upper triangle* (diagonal included) of the matrix in CSR form, column indices
        sorted within each row, zero-based.
    schur : int
        With ``schur = k > 0``, :meth:`factorize` also returns the dense Schur complement
        ``S = A_EE - A_EN A_NN^-1 A_NE`` of the last ``k`` unknowns ``E`` (PARDISO
        ``iparm[35] = 1``); :meth:`solve` is then unavailable.
    perm : ndarray of shape (n,), optional
        A fill-reducing ordering to use instead of MKL's METIS (``iparm[4] = 1``): the
        unknowns in elimination order (``perm[i]`` is the unknown eliminated ``i``-th, as
        CHOLMOD's ``P``).  The analysis then skips the reordering, which is most of its
        time (measured 0.17 -> 0.05 s CPU on the 12 k-node extruded thorax).  PARDISO takes
        either a user ordering or a Schur complement, so ``perm`` needs ``schur=0``; with
        the electrode unknowns ordered last, :meth:`solve_lower` gives the same transfer
        impedance.

    Raises
    ------
    SolverError
        MKL is not installed, the pattern is not a sorted upper triangle, ``perm`` is not a
        permutation of the unknowns or comes with ``schur``, or the analysis fails.

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> if available():
    ...     a = sp.csr_matrix(np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]]))
    ...     u = sp.triu(a, format="csr")
    ...     p = PardisoSystem(u.indptr, u.indices, schur=1)
    ...     print(round(float(p.factorize(u.data)[0, 0]), 12))  # 2 - 4/11
    ... else:
    ...     print(1.636363636364)
    1.636363636364
    """

    def __init__(
        self,
        indptr: np.ndarray,
        indices: np.ndarray,
        *,
        schur: int = 0,
        perm: np.ndarray | None = None,
    ) -> None:
        lib = _library()
        if lib is None or not available():
            raise SolverError(
                "MKL PARDISO is not available: pip install 'thoraxmesh[pardiso]' (Intel's mkl "
                "wheel), or use CHOLMOD"
            )
        ia = np.ascontiguousarray(indptr, dtype=np.int64)
        ja = np.ascontiguousarray(indices, dtype=np.int64)
        n = ia.size - 1
        if n < 1 or ia[0] != 0 or ia[-1] != ja.size or np.any(np.diff(ia) < 1):
            raise SolverError("PARDISO pattern: indptr must start at 0, end at nnz, no empty row")
        if ja.size >= 2**31:
            raise SolverError(f"PARDISO pattern: {ja.size} entries exceed 32-bit indices")
        rows = np.repeat(np.arange(n), np.diff(ia))
        if np.any(ja[ia[:-1]] != np.arange(n)) or np.any(ja < rows) or np.any(ja >= n):
            raise SolverError(
                "PARDISO pattern must be the upper triangle in CSR with the diagonal stored "
                "first in each row (scipy.sparse.triu(a, format='csr') with sorted indices)"
            )
        if np.any(np.diff(ja)[np.diff(rows) == 0] <= 0):
            raise SolverError("PARDISO pattern: column indices must be sorted and unique")
        if not 0 <= schur <= n - 1:
            raise SolverError(f"schur={schur} must be between 0 and n - 1 = {n - 1}")
        if perm is not None:
            perm = np.asarray(perm).ravel()
            if schur:
                raise SolverError(
                    "PARDISO takes a user ordering (perm) or a Schur complement, not both"
                )
            if perm.dtype.kind not in "iu" or not is_permutation(perm, n):
                raise SolverError(f"perm must be a permutation of the {n} unknowns 0..{n - 1}")
        self.n = n
        self.nnz = int(ja.size)
        self.schur = int(schur)
        self._lib = lib
        self._ia = ia.astype(np.int32)
        self._ja = ja.astype(np.int32)
        self._pt = np.zeros(64, dtype=np.int64)
        self._iparm = np.zeros(64, dtype=np.int32)
        p = self._iparm
        p[0] = 1  # every value given here, no defaults
        p[1] = 2  # METIS nested dissection
        p[9] = 8  # pivot perturbation 1e-8 (unused for SPD matrices)
        p[17] = -1  # report the entries of the factor
        p[18] = -1  # and the work of the factorisation (Mflop)
        p[23] = 1  # two-level factorisation: ~15 % faster here, also on one thread
        p[34] = 1  # zero-based indices
        p[35] = 1 if schur else 0
        self._perm = np.zeros(n, dtype=np.int32)
        self._perm[n - schur :] = 1 if schur else 0
        if perm is not None:
            p[4] = 1  # the user's ordering: no reordering in the analysis
            # the improved two-level factorisation: ~10 % faster here with a user ordering
            # (measured 0.070 vs 0.080 s CPU, 12 k-node thorax); no gain with the Schur one
            p[23] = 10
            self._perm[:] = perm
        self._lock = threading.Lock()
        self._factored = False
        weakref.finalize(self, _release, lib, self._pt, p, self._ia, self._ja, self._perm)
        dummy = np.zeros(self.nnz)
        self._call(_PHASE_ANALYSIS, dummy, np.zeros(1), np.zeros(1), 1)

    @property
    def factor_nnz(self) -> int:
        """Entries of the factor (PARDISO ``iparm[17]`` after the analysis)."""
        return int(self._iparm[17])

    @property
    def factor_mflop(self) -> int:
        """Millions of floating-point operations of one factorisation (``iparm[18]``; -1
        when PARDISO does not report it, as with a Schur complement)."""
        return int(self._iparm[18])

    def _call(self, phase: int, a: np.ndarray, b: np.ndarray, x: np.ndarray, nrhs: int) -> None:
        args = [np.array([v], dtype=np.int32) for v in (1, 1, _MTYPE_REAL_SPD, phase, self.n)]
        err = np.zeros(1, dtype=np.int32)
        self._lib.pardiso(
            _ptr(self._pt), *(_ptr(v) for v in args), _ptr(a), _ptr(self._ia), _ptr(self._ja),
            _ptr(self._perm), _ptr(np.array([nrhs], np.int32)), _ptr(self._iparm),
            _ptr(np.zeros(1, np.int32)), _ptr(b), _ptr(x), _ptr(err),
        )  # fmt: skip
        code = int(err[0])
        if code == -4 and phase == _PHASE_NUMERIC:
            raise SolverError(
                "system matrix is not positive definite: a conductivity or contact impedance "
                "is not positive, or part of the mesh is not connected to the ground node"
            )
        if code:
            raise SolverError(f"PARDISO phase {phase} failed: {_ERRORS.get(code, code)}")

    def factorize(self, data: np.ndarray) -> np.ndarray | None:
        """Numeric factorisation of the matrix with upper-triangle values ``data``.

        Parameters
        ----------
        data : ndarray of shape (nnz,)
            Real values in the order of the analysed ``indices``.

        Returns
        -------
        ndarray of shape (schur, schur) or None
            The Schur complement of the last ``schur`` unknowns (``None`` without).

        Raises
        ------
        SolverError
            Wrong size, complex or non-finite values, or a matrix that is not positive
            definite.
        """
        a = np.asarray(data)
        if a.shape != (self.nnz,):
            raise SolverError(f"data has shape {a.shape}; the pattern has {self.nnz} entries")
        if a.dtype.kind == "c":
            raise SolverError("PARDISO here factors real matrices only (mtype 2)")
        a = np.ascontiguousarray(a, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise SolverError("system matrix contains NaN or infinite values")
        k = self.schur
        s = np.zeros(max(k * k, 1))
        with self._lock:
            self._factored = False
            self._call(_PHASE_NUMERIC, a, np.zeros(max(k * k, 1)), s, 1)
            self._data = a  # PARDISO's solve phase reads the matrix again
            self._factored = True
        return s.reshape(k, k) if k else None

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve ``A x = b`` with the last factorisation, ``b`` of shape ``(n,)`` or ``(n, k)``.

        Raises
        ------
        SolverError
            Before :meth:`factorize`, with ``schur > 0``, or for a wrong shape.
        """
        if self.schur:
            raise SolverError("a PardisoSystem made with schur > 0 has no full solve")
        b = np.asarray(b, dtype=np.float64)
        if b.shape[0] != self.n or b.ndim > 2:
            raise SolverError(f"right-hand side of shape {b.shape} for {self.n} unknowns")
        nrhs = 1 if b.ndim == 1 else b.shape[1]
        bf = np.asfortranarray(b)
        x = np.zeros_like(bf, order="F")
        with self._lock:
            if not self._factored:
                raise SolverError("call factorize() before solve()")
            self._call(_PHASE_SOLVE, self._data, bf, x, nrhs)
        return x

    def solve_lower(self, b: np.ndarray) -> np.ndarray:
        """The forward half of a solve: ``Y = L^-1 P b`` of the factorisation ``P A P^T = L L^T``.

        ``Y^T Y = b^T A^-1 b`` whatever the ordering, at half the work of :meth:`solve`
        (PARDISO phase 331).  With ``b`` the last ``k`` columns of the identity that is the
        block ``(A^-1)_EE`` of the inverse, the transfer impedance of the electrode unknowns.

        Parameters
        ----------
        b : ndarray of shape (n, k)

        Returns
        -------
        ndarray of shape (n, k)

        Raises
        ------
        SolverError
            Before :meth:`factorize`, with ``schur > 0``, or for a wrong shape.
        """
        if self.schur:
            raise SolverError("a PardisoSystem made with schur > 0 has no solve phases")
        b = np.asarray(b, dtype=np.float64)
        if b.ndim != 2 or b.shape[0] != self.n:
            raise SolverError(f"right-hand sides of shape {b.shape} for {self.n} unknowns")
        bf = np.asfortranarray(b)
        x = np.zeros_like(bf, order="F")
        with self._lock:
            if not self._factored:
                raise SolverError("call factorize() before solve_lower()")
            self._call(_PHASE_SOLVE_LOWER, self._data, bf, x, b.shape[1])
        return x
