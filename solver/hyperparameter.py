"""Hyperparameter selection for one-step difference imaging: L-curve and GCV.

Both scan ``hp`` on a log grid using the measurement-space system of
:mod:`solver.regularised` (one precomputation; each ``hp`` costs only small solves).

* L-curve (the paper's Fig. 9b): the corner of ``log ||R x||`` against
  ``log ||J x - dv||``, i.e. the point of maximum curvature of that parametric curve.
* GCV: the minimum of ``m ||J x - dv||^2 / trace(I - J RM)^2``.

Norms are weighted by ``W`` (the identity unless the model normalises measurements);
``||R x|| = sqrt(x^H RtR x)``.  Several frames are treated as one stacked data set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.errors import ModelError
from solver.linearise import difference_data, linearise
from solver.model import InverseModel

__all__ = ["HyperparameterChoice", "lcurve_corner", "select_hyperparameter"]


@dataclass(frozen=True)
class HyperparameterChoice:
    """Result of :func:`select_hyperparameter`.

    Attributes
    ----------
    hp : float
        Selected hyperparameter (EIDORS ``hyperparameter.value``; ``hp**2`` weights RtR).
    method : str
        ``"lcurve"`` or ``"gcv"``.
    hps : ndarray
        Scanned values.
    residual, seminorm : ndarray
        ``||J x - dv||_W`` and ``||R x||`` per scanned value.
    gcv : ndarray
        GCV function per scanned value.
    curvature : ndarray
        Signed curvature of the log-log L-curve per scanned value.
    """

    hp: float
    method: str
    hps: np.ndarray
    residual: np.ndarray
    seminorm: np.ndarray
    gcv: np.ndarray
    curvature: np.ndarray


def lcurve_corner(hps: np.ndarray, residual: np.ndarray, seminorm: np.ndarray):
    """Index of maximum curvature of ``(log residual, log seminorm)`` and the curvature.

    Derivatives are taken with respect to ``log hp`` on the (log-spaced) grid; the two
    end points are never chosen.

    Examples
    --------
    >>> t = np.linspace(-3, 3, 61)
    >>> i, _ = lcurve_corner(10**t, 10**np.maximum(t, 0) + 1, 10**np.maximum(-t, 0) + 1)
    >>> bool(abs(t[i]) <= 0.2)
    True
    """
    s = np.log(np.asarray(hps, dtype=float))
    x = np.log(np.asarray(residual, dtype=float))
    y = np.log(np.asarray(seminorm, dtype=float))
    dx, dy = np.gradient(x, s), np.gradient(y, s)
    ddx, ddy = np.gradient(dx, s), np.gradient(dy, s)
    kappa = (dx * ddy - dy * ddx) / np.maximum((dx * dx + dy * dy) ** 1.5, 1e-300)
    inner = kappa[1:-1]
    return int(np.argmax(inner)) + 1, kappa


def select_hyperparameter(
    inv_model: InverseModel,
    v_ref,
    v_data,
    *,
    method: str = "lcurve",
    hp_range: tuple[float, float] = (1e-5, 10.0),
    n: int = 61,
) -> HyperparameterChoice:
    """Choose ``hp`` for :func:`solver.reconstruct` from the data.

    Parameters
    ----------
    inv_model : InverseModel
    v_ref, v_data : ndarray
        As for :func:`solver.reconstruct`.
    method : {"lcurve", "gcv"}
    hp_range : (float, float)
        Scanned interval of ``hp`` (log-spaced).
    n : int
        Number of scanned values.

    Returns
    -------
    HyperparameterChoice
    """
    if method not in ("lcurve", "gcv"):
        raise ModelError(f"method must be 'lcurve' or 'gcv', got {method!r}")
    lo, hi = hp_range
    if not 0 < lo < hi:
        raise ModelError(f"hp_range must satisfy 0 < low < high, got {hp_range}")
    lin = linearise(inv_model)
    sysm = lin.system("measurement")
    dv = difference_data(inv_model, v_ref, v_data)
    w = lin.w[:, None]
    a = lin.pj.a
    hps = np.logspace(np.log10(lo), np.log10(hi), n)
    res = np.empty(n)
    semi = np.empty(n)
    gcv = np.empty(n)
    m = dv.shape[0]
    for i, hp in enumerate(hps):
        lam = hp * hp
        x, px = sysm.apply(dv, lam)
        r = a @ px - dv
        res[i] = np.sqrt(np.sum(w * np.abs(r) ** 2))
        semi[i] = np.sqrt(max(np.real(np.sum(x.conj() * (lin.rtr @ x))), 0.0))
        tr = m - sysm.hat_trace(lam)
        gcv[i] = m * res[i] ** 2 / max(tr * tr, 1e-300)
    k, kappa = lcurve_corner(hps, np.maximum(res, 1e-300), np.maximum(semi, 1e-300))
    if method == "gcv":
        k = int(np.argmin(gcv))
    return HyperparameterChoice(float(hps[k]), method, hps, res, semi, gcv, kappa)
