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

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from solver.errors import SolverError
from solver.linsolve import factorize

log = logging.getLogger(__name__)

__all__ = ["MeasurementSpace", "ParameterSpace"]


def _hermitian_part(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.conj().T)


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
    """Woodbury form (see the module docstring); everything independent of ``lam``."""

    y0: np.ndarray  # (n, r + k)  R_g^-1 U
    k0: np.ndarray  # (r + k, r + k)  U^H R_g^-1 U
    f2: np.ndarray  # (r, m)
    py0: np.ndarray  # (q, r + k)  P @ y0, for residuals
    f2a: np.ndarray  # (r, q)  F2 @ A, for the trace of the influence matrix
    r: int
    tau: float
    rtr: sp.csr_matrix
    rg_solve: object  # b -> R_g^-1 b

    @classmethod
    def build(cls, p_t: np.ndarray, a: sp.csr_matrix, w: np.ndarray, rtr) -> MeasurementSpace:
        """From the factored Jacobian ``J = a @ p_t.T``, weights ``w`` and prior ``rtr``."""
        rtr = sp.csr_matrix(rtr)
        n = p_t.shape[0]
        gw = np.asarray((a.conj().T @ sp.diags(w) @ a).todense())
        lam_g, v = la.eigh(_hermitian_part(gw))
        keep = lam_g > lam_g.max() * 1e-13 if lam_g.size else np.zeros(0, bool)
        lam_g, v = lam_g[keep], v[:, keep]
        sq = np.sqrt(lam_g)
        u1 = p_t.conj() @ (v * sq[None, :])  # (n, r)
        aw = (a.conj().T @ sp.diags(w)).toarray()  # (q, m)
        f2 = (v.conj().T / sq[:, None]) @ aw
        # prior: diagonal, positive definite sparse, or singular (ground components)
        d = rtr.diagonal()
        off = rtr - sp.diags(d)
        tau = 0.0
        if off.nnz == 0 or not np.any(off.data):
            if np.any(d.real <= 0):
                raise SolverError("diagonal prior has non-positive entries")
            y0 = u1 / d[:, None]
            u = u1

            def rg_solve(b, d=d):
                return b / (d[:, None] if b.ndim == 2 else d)

        else:
            g = _grounding(rtr)
            tau = float(np.mean(np.abs(d)))
            rg = rtr
            if g.shape[1]:
                rg = rtr + tau * sp.csr_matrix(g @ g.T)
            try:
                f = factorize(rg)
            except SolverError as exc:
                raise SolverError(
                    "the prior is singular beyond constants per connected region; use the "
                    "parameter-space form"
                ) from exc
            u = np.concatenate([u1, g.astype(u1.dtype)], axis=1) if g.shape[1] else u1
            y0 = f.solve(u)
            if y0.ndim == 1:
                y0 = y0[:, None]
            rg_solve = f.solve
        k0 = _hermitian_part(u.conj().T @ y0)
        py0 = p_t.T @ y0
        log.info(
            "measurement-space system: n=%d, r=%d, grounded %d",
            n,
            u1.shape[1],
            u.shape[1] - u1.shape[1],
        )
        f2a = np.asarray(a.T @ f2.T).T  # (r, q)
        return cls(y0, k0, f2, py0, f2a, u1.shape[1], tau, rtr, rg_solve)

    def _s(self, lam: float) -> np.ndarray:
        cinv = np.ones(self.k0.shape[0], dtype=self.k0.dtype)
        cinv[self.r :] = -1.0 / (lam * self.tau) if self.tau else 0.0
        return np.diag(cinv) + self.k0 / lam

    def f1(self, lam: float) -> np.ndarray:
        """``F1 = (lam R + U1 U1^H)^-1 U1``, shape (n, r)."""
        s = self._s(lam)
        rhs = np.zeros((s.shape[0], self.r), dtype=s.dtype)
        rhs[: self.r] = np.eye(self.r)
        return self.y0 @ la.solve(s, rhs, assume_a="her" if self.tau else "pos") / lam

    def apply(self, dv: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """Solution ``x`` (n, F) and ``P x`` (q, F) for data ``dv`` (m, F)."""
        s = self._s(lam)
        b = np.zeros((s.shape[0], dv.shape[1]), dtype=np.result_type(s, dv, self.f2))
        b[: self.r] = self.f2 @ dv
        c = la.solve(s, b, assume_a="her" if self.tau else "pos") / lam
        return self.y0 @ c, self.py0 @ c

    def solve(self, b: np.ndarray, lam: float) -> np.ndarray:
        """``(J^H W J + lam RtR)^-1 b`` (Woodbury), for Gauss-Newton steps."""
        s = self._s(lam)
        c = la.solve(s, self.y0.conj().T @ b, assume_a="her" if self.tau else "pos")
        return (self.rg_solve(b) - self.y0 @ c / lam) / lam

    def hat_trace(self, lam: float) -> float:
        """Trace of the influence matrix ``J RM`` (for GCV)."""
        s = self._s(lam)
        rhs = np.zeros((s.shape[0], self.r), dtype=s.dtype)
        rhs[: self.r] = np.eye(self.r)
        sr = la.solve(s, rhs, assume_a="her" if self.tau else "pos")
        return float(np.real(np.trace(self.f2a @ (self.py0 @ sr)))) / lam


def _grounding(rtr: sp.csr_matrix) -> np.ndarray:
    """One indicator column per connected component of the prior's graph."""
    n_comp, labels = connected_components(rtr, directed=False)
    first = np.array([np.flatnonzero(labels == c)[0] for c in range(n_comp)])
    g = np.zeros((rtr.shape[0], n_comp))
    g[first, np.arange(n_comp)] = 1.0
    # a component whose prior block is already definite needs no grounding: keep it
    # anyway - grounding a definite block is harmless (it is undone by the Woodbury term)
    return g
