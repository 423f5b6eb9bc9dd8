"""GREIT training data: linearised data of the targets (EIDORS ``simulate_movement``)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from solver.forward import element_conductivity
from solver.greit.targets import circle_mapping
from solver.jacobian import pair_jacobian
from solver.model import ForwardModel

__all__ = ["difference_data", "simulate_kept", "simulate_targets"]


def simulate_targets(
    model: ForwardModel, xyzr: np.ndarray, background: float | np.ndarray = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linearised data of unit conductivity increases in spheres (``simulate_movement``).

    Parameters
    ----------
    model : ForwardModel
    xyzr : ndarray of shape (4, n)
    background : float or ndarray of shape (n_elems,)
        Conductivity of the reference, S/m.

    Returns
    -------
    vh : ndarray of shape (n_meas,)
        Reference measurements.
    vi : ndarray of shape (n_meas, k)
        ``vh + J c2f`` for the ``k`` spheres that fall inside the mesh.
    xyzr : ndarray of shape (4, k)
        Those spheres.
    """
    vh, vi, keep = simulate_kept(model, xyzr, background)
    return vh, vi, np.asarray(xyzr)[:, keep]


def simulate_kept(
    model: ForwardModel, xyzr: np.ndarray, background: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`simulate_targets` returning which spheres were kept (one factorisation).

    Returns
    -------
    vh : ndarray of shape (n_meas,)
    vi : ndarray of shape (n_meas, k)
    keep : ndarray of bool, shape (n,)
        Spheres inside the mesh.
    """
    c2f, failed = circle_mapping(model, xyzr)
    keep = ~failed
    c2f = c2f[:, keep]
    # raw voltages: EIDORS switches normalisation off for this Jacobian
    fm = model.with_(coarse2fine=sp.csr_matrix(c2f), normalize_measurements=False)
    sigma = element_conductivity(model, background)
    pj = pair_jacobian(fm, sigma, normalize=False)
    jt = np.asarray(pj.a @ pj.p_t.T)
    if not np.iscomplexobj(model.electrodes[0].z_contact if model.n_elec else 0.0):
        jt = np.real(jt)
    vh = np.real(pj.vh) if np.isrealobj(jt) else pj.vh
    return vh, vh[:, None] + jt, keep


def difference_data(vh: np.ndarray, vi: np.ndarray, normalize: bool) -> np.ndarray:
    """Difference data of columns ``vi`` against ``vh``: ``vi / vh - 1`` or ``vi - vh``."""
    return vi / vh[:, None] - 1.0 if normalize else vi - vh[:, None]
