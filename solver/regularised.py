"""Regularised normal equations ``(J^H W J + lam R) x = b`` in two forms.

* Parameter space: the dense ``n x n`` matrix (EIDORS ``inv_solve_diff_GN_one_step``
  builds exactly this), for models with few parameters.
* Measurement space (Woodbury): with the factored Jacobian ``J = A P`` (measurements are
  combinations of the ``q`` electrode-pair transfer impedances, see
  :class:`solver.jacobian.PairJacobian`) and ``A^H W A = V L V^H`` (rank ``r <= q``),
  ``J^H W J = U1 U1^H`` with ``U1 = P^H V L^(1/2)``, and

      (lam R + U1 U1^H)^-1 U1 = Y S^-1 C^-1,   Y = (lam R_g)^-1 U,  S = C^-1 + U^H Y,

  where ``U = [U1, G]``, ``C = diag(I_r, -lam tau I_k)``.  ``R_g = R + tau G G^T`` makes a
  singular prior (Laplace: constants per connected component) invertible with one
  grounded element per component; ``G`` is empty for a positive definite prior.  All
  ``lam``-dependence is in ``(r + k) x (r + k)`` matrices, so one precomputation serves
  every hyperparameter (L-curve, GCV) and the reconstruction matrix stays factored:
  ``RM = F1 @ F2`` with ``F1`` of shape ``(n, r)`` and ``F2`` of shape ``(r, m)``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from threadpoolctl import ThreadpoolController

from solver.errors import SolverError
from solver.linsolve import factorize

log = logging.getLogger(__name__)

__all__ = ["MeasurementSpace", "ParameterSpace", "pattern_basis"]


def _hermitian_part(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.conj().T)


def _eigh(a: np.ndarray, driver: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.linalg.eigh`` on one BLAS thread.

    OpenBLAS's threaded tridiagonalisation collapses when the cores are busy (the build
    draws its figures in parallel): n = 928 took 20 s on 2 threads at load 5, 1.1 s on one.
    """
    with _blas_controller().limit(limits=1, user_api="blas"):
        return la.eigh(a, driver=driver)


@cache
def _blas_controller() -> ThreadpoolController:
    """One scan of the loaded libraries per process: ``threadpool_limits`` rescans them at
    every call (0.06 s each in a build process with its hundreds of shared objects); the
    BLAS is loaded with numpy, before any call here."""
    return ThreadpoolController()


@dataclass(frozen=True, eq=False)
class ParameterSpace:
    """Dense normal equations: ``jwj = J^H W J`` and ``jw = J^H W``."""

    jwj: np.ndarray
    jw: np.ndarray
    rtr: np.ndarray

    @classmethod
    def build(cls, p_t: np.ndarray, a: sp.csr_matrix, w: np.ndarray, rtr) -> ParameterSpace:
        """From the factored Jacobian ``J = a @ p_t.T`` and measurement weights ``w``."""
        jac = np.asarray(a @ p_t.T)
        jw = jac.conj().T * w[None, :]
        return cls(_hermitian_part(jw @ jac), jw, np.asarray(sp.csr_matrix(rtr).todense()))

    def _factor(self, lam: float):
        m = self.jwj + lam * self.rtr
        try:
            return ("chol", la.cho_factor(m, lower=False, check_finite=False))
        except la.LinAlgError:
            return ("lu", la.lu_factor(m, check_finite=False))

    def matrix(self, lam: float) -> np.ndarray:
        """``(J^H W J + lam RtR)^-1 J^H W``, shape (n, m)."""
        kind, f = self._factor(lam)
        return la.cho_solve(f, self.jw) if kind == "chol" else la.lu_solve(f, self.jw)

    def solve(self, b: np.ndarray, lam: float) -> np.ndarray:
        """``(J^H W J + lam RtR)^-1 b``."""
        kind, f = self._factor(lam)
        return la.cho_solve(f, b) if kind == "chol" else la.lu_solve(f, b)


@dataclass(frozen=True, eq=False)
class MeasurementSpace:
    """Woodbury form (see the module docstring); everything independent of ``lam``.

    With ``Z = R_g^-1 [P^H, G]`` (``n x (q + k)``) and ``T = blockdiag(V L^(1/2), I_k)``,
    ``Y = Z T`` is never formed: the reconstruction matrix is ``Z @ small``.
    """

    z: np.ndarray  # (n, q + k)  R_g^-1 [P^H, G]
    t: np.ndarray  # (q + k, r + k)
    k0: np.ndarray  # (r + k, r + k)  U^H R_g^-1 U
    f2: np.ndarray  # (r, m)
    py0: np.ndarray  # (q, r + k)  P R_g^-1 U, for residuals
    f2a: np.ndarray  # (r, q)  F2 @ A, for the trace of the influence matrix
    r: int
    tau: float
    rtr: sp.csr_matrix
    rg_solve: object  # b -> R_g^-1 b

    @classmethod
    def build(cls, p_t: np.ndarray, a: sp.csr_matrix, w: np.ndarray, rtr) -> MeasurementSpace:
        """From the factored Jacobian ``J = a @ p_t.T``, weights ``w`` and prior ``rtr``."""
        rtr = sp.csr_matrix(rtr)
        n, q = p_t.shape
        v, sq = pattern_basis(a, w)
        r = sq.size
        aw = (a.conj().T @ sp.diags(w)).toarray()  # (q, m)
        f2 = (v.conj().T / sq[:, None]) @ aw
        d = rtr.diagonal()
        off = rtr - sp.diags(d)
        tau = 0.0
        if off.nnz == 0 or not np.any(off.data):  # diagonal prior: no solves at all
            if np.any(np.real(d) <= 0):
                raise SolverError("diagonal prior has non-positive entries")
            xs = p_t / np.sqrt(d)[:, None]
            kq = _hermitian_part(xs.T @ xs.conj())  # P D^-1 P^H, (q, q)
            z = p_t.conj() / d[:, None]
            t = v * sq[None, :]

            def rg_solve(b, d=d):
                return b / (d[:, None] if b.ndim == 2 else d)

            kfull = kq
        else:
            g = _grounding(rtr)
            tau = float(np.mean(np.abs(d)))
            # G has one 1 per column: G G^T is sparse (dense it was n^2, 0.5 GB at n = 8000)
            gs = sp.csr_matrix(g)
            rg = rtr + tau * sp.csr_matrix(gs @ gs.T) if g.shape[1] else rtr
            try:
                f = factorize(rg)
            except SolverError as exc:
                raise SolverError(
                    "the prior is singular beyond constants per connected region; use the "
                    "parameter-space form"
                ) from exc
            ufull = np.concatenate([p_t.conj(), g.astype(p_t.dtype)], axis=1)
            z = _solve_columns(f, ufull)
            kfull = _hermitian_part(ufull.conj().T @ z)
            k = g.shape[1]
            t = np.zeros((q + k, r + k), dtype=v.dtype)
            t[:q, :r] = v * sq[None, :]
            t[q:, r:] = np.eye(k)
            rg_solve = f.solve
        k0 = _hermitian_part(t.conj().T @ kfull @ t)
        py0 = kfull[:q] @ t
        f2a = np.asarray(a.T @ f2.T).T  # (r, q)
        log.info("measurement-space system: n=%d, q=%d, r=%d, grounded %d", n, q, r, t.shape[1] - r)
        return cls(z, t, k0, f2, py0, f2a, r, tau, rtr, rg_solve)

    @cached_property
    def _spectral(self) -> _Spectral:
        return _Spectral.of(self.k0, self.r, self.tau)

    def _solve_s(self, lam: float, rhs: np.ndarray) -> np.ndarray:
        """``S(lam)^-1 rhs`` with ``S = diag(I_r, -1/(lam tau) I_k) + K0 / lam``."""
        return self._spectral.solve(lam, rhs)

    def _first_r(self) -> np.ndarray:
        e = np.zeros((self.k0.shape[0], self.r), dtype=self.k0.dtype)
        e[: self.r] = np.eye(self.r)
        return e

    def factors(self, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """``RM = f1 @ f2`` with ``f1`` of shape (n, r) and ``f2`` of shape (r, m).

        ``r`` (the rank of the measurement patterns) is the smallest inner size, so this
        is the cheapest form to apply frame after frame.
        """
        small = self.t @ self._solve_s(lam, self._first_r()) / lam  # (q + k, r)
        return self.z @ small, self.f2

    def apply(self, dv: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """Solution ``x`` (n, F) and ``P x`` (q, F) for data ``dv`` (m, F)."""
        b = np.zeros((self.k0.shape[0], dv.shape[1]), dtype=np.result_type(self.k0, dv, self.f2))
        b[: self.r] = self.f2 @ dv
        c = self._solve_s(lam, b) / lam
        return self.z @ (self.t @ c), self.py0 @ c

    def solve(self, b: np.ndarray, lam: float) -> np.ndarray:
        """``(J^H W J + lam RtR)^-1 b`` (Woodbury), for Gauss-Newton steps."""
        yb = self.t.conj().T @ (self.z.conj().T @ b)
        c = self._solve_s(lam, yb)
        return (self.rg_solve(b) - self.z @ (self.t @ c) / lam) / lam

    @cached_property
    def _seminorm_forms(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Z T)^H RtR Z T`` and ``(RtR Z T)^H R_g^-1 RtR Z T``, both (r + k) square.

        Formed once with ``RtR`` itself (not as ``K0`` minus the grounding terms: at small
        ``lam`` the solution is huge and that difference loses the semi-norm to rounding),
        so each ``lam`` of a scan costs no work of size ``n``. ``R_g^-1 RtR = I - tau R_g^-1
        G G^T`` spares a solve.
        """
        zt = self.z @ self.t
        rzt = self.rtr @ zt
        e1 = zt.conj().T @ rzt
        k = self.k0.shape[0] - self.r
        # R_g^-1 RtR Z T = Z T - tau R_g^-1 G (G^T Z T), and G^T Z T = K0[r:, :]
        gzt = zt - self.tau * (self.z[:, self.z.shape[1] - k :] @ self.k0[self.r :]) if k else zt
        e2 = rzt.conj().T @ gzt
        return _hermitian_part(e1), _hermitian_part(e2)

    def lcurve_terms(self, dv: np.ndarray, lam: float) -> tuple[np.ndarray, float, float]:
        """``P x``, ``eta = x^H RtR x`` and ``d eta / d lam`` for data ``dv`` (m, F).

        ``x`` as from :meth:`apply`, never formed: each ``lam`` of an L-curve scan costs
        ``(r + k)``-sized work only. ``d eta / d lam = -2 Re((RtR x)^H (J^H W J + lam
        RtR)^-1 RtR x)`` (summed over the frames).
        """
        e1, e2 = self._seminorm_forms
        b = np.zeros((self.k0.shape[0], dv.shape[1]), dtype=np.result_type(self.k0, dv, self.f2))
        b[: self.r] = self.f2 @ dv
        c = self._solve_s(lam, b) / lam
        yb = e1 @ c  # T^H Z^H RtR x
        eta = float(np.real(np.sum(c.conj() * yb)))
        quad = np.sum(c.conj() * (e2 @ c)) - np.sum(yb.conj() * self._solve_s(lam, yb)) / lam
        return self.py0 @ c, max(eta, 0.0), -2.0 * float(np.real(quad)) / lam

    @cached_property
    def _trace_terms(self):
        return self._spectral.trace_terms(self.f2a @ self.py0)

    def hat_trace(self, lam: float) -> float:
        """Trace of the influence matrix ``J RM`` (for GCV), in O(r k) per ``lam``."""
        return float(np.real(self._spectral.trace(lam, self._trace_terms))) / lam


@dataclass(frozen=True, eq=False)
class _Spectral:
    """``K0`` split as ``[[A, B], [B^H, C]]`` (``A``: r x r, ``C``: k x k) with ``A = Q L Q^H``.

    ``S(lam) = M(lam) / lam`` with ``M = K0 + diag(lam I_r, -I_k / tau)``; ``A + lam I`` is
    diagonal in the eigenbasis and the grounding block is closed by a ``k x k`` Schur
    complement, so each ``lam`` costs matrix-vector work only (no factorisation).
    """

    q: np.ndarray  # (r, r)
    ev: np.ndarray  # (r,)
    bh: np.ndarray  # (r, k)  Q^H B
    c: np.ndarray  # (k, k)  C - I / tau
    r: int

    @classmethod
    def of(cls, k0: np.ndarray, r: int, tau: float) -> _Spectral:
        ev, q = _eigh(k0[:r, :r])
        k = k0.shape[0] - r
        c = k0[r:, r:] - (np.eye(k) / tau if k else 0.0)
        return cls(q, ev, q.conj().T @ k0[:r, r:], c, r)

    def _schur(self, d: np.ndarray) -> np.ndarray:
        return self.c - self.bh.conj().T @ (d[:, None] * self.bh)

    def solve(self, lam: float, rhs: np.ndarray) -> np.ndarray:
        d = 1.0 / (self.ev + lam)
        fh = self.q.conj().T @ rhs[: self.r]
        if self.bh.shape[1] == 0:
            return lam * (self.q @ (d[:, None] * fh))
        y = la.solve(self._schur(d), rhs[self.r :] - self.bh.conj().T @ (d[:, None] * fh))
        x = self.q @ (d[:, None] * (fh - self.bh @ y))
        return lam * np.concatenate([x, y], axis=0)

    def trace_terms(self, g: np.ndarray):
        """``Q^H G_r Q`` (its diagonal and the parts the grounding needs) for ``trace``."""
        q, qh = self.q, self.q.conj().T
        gr = qh @ g[:, : self.r] @ q  # (r, r)
        return np.diag(gr).copy(), gr, qh @ g[:, self.r :]

    def trace(self, lam: float, terms) -> complex:
        """``trace(G S(lam)^-1 E_r)``: the influence-matrix trace without forming it."""
        diag_g, gr, gk = terms
        d = 1.0 / (self.ev + lam)
        t = np.sum(diag_g * d)
        if self.bh.shape[1]:
            sc_inv = la.inv(self._schur(d))
            db = d[:, None] * self.bh  # D B^
            t = (
                t
                + np.trace(sc_inv @ (db.conj().T @ gr @ db))
                - np.trace(sc_inv @ (db.conj().T @ gk))
            )
        return lam * t


_BASES: dict = {}

#: Right-hand sides per CHOLMOD solve: blocks of 64 columns stay in cache; all 529 of the
#: LIDC prior at once took 0.8 s against 0.5 s in blocks (same factor, same load).
_SOLVE_BLOCK = 64


def _solve_columns(f, b: np.ndarray) -> np.ndarray:
    """``f.solve(b)`` for a wide ``b`` (n, k), block of columns by block of columns."""
    out = np.empty(b.shape, dtype=np.result_type(b.dtype, np.float64))
    for lo in range(0, b.shape[1], _SOLVE_BLOCK):
        x = f.solve(np.asfortranarray(b[:, lo : lo + _SOLVE_BLOCK]))
        out[:, lo : lo + _SOLVE_BLOCK] = x.reshape(b.shape[0], -1)
    return out


def pattern_basis(a: sp.csr_matrix, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``V`` and ``L^(1/2)`` of ``A^H W A = V L V^H`` (positive part), cached.

    It depends only on the stimulation / measurement patterns and the weights (with
    normalised measurements ``A`` carries ``1 / vh`` and ``W = vh^2``, which cancel), so
    reconstructions on the same model reuse it, and it can be made before the Jacobian
    (:func:`solver.linearise.prepare_linearisation`).

    Parameters
    ----------
    a : csr_matrix of shape (m, q)
        Measurement rows from electrode pairs (:attr:`solver.jacobian.PairJacobian.a`).
    w : ndarray of shape (m,)
        Measurement weights.

    Returns
    -------
    v : ndarray of shape (q, r)
    sqrt_l : ndarray of shape (r,)

    Examples
    --------
    >>> v, sq = pattern_basis(sp.csr_matrix(np.array([[1.0, -1.0]])), np.ones(1))
    >>> v.shape, sq.round(6).tolist()
    ((2, 1), [1.414214])
    """
    gw = _hermitian_part((a.conj().T @ sp.diags(w) @ a).toarray())
    key = (gw.shape, hash(np.round(gw, 12).tobytes()))
    hit = _BASES.get(key)
    if hit is not None:
        return hit
    lam_g, v = _eigh(gw, driver="evd")
    keep = lam_g > lam_g.max() * 1e-13 if lam_g.size else np.zeros(0, bool)
    out = (v[:, keep], np.sqrt(lam_g[keep]))
    if len(_BASES) > 16:
        _BASES.clear()
    _BASES[key] = out
    return out


def _grounding(rtr: sp.csr_matrix) -> np.ndarray:
    """One indicator column per connected component of the prior's graph."""
    n_comp, labels = connected_components(rtr, directed=False)
    first = np.array([np.flatnonzero(labels == c)[0] for c in range(n_comp)])
    g = np.zeros((rtr.shape[0], n_comp))
    g[first, np.arange(n_comp)] = 1.0
    # a component whose prior block is already definite needs no grounding: keep it
    # anyway - grounding a definite block is harmless (it is undone by the Woodbury term)
    return g
