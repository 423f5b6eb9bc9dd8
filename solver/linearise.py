"""The linearisation shared by one-step imaging, hyperparameter selection and absolute
Gauss-Newton: measurement selection, difference data, the prior matrix and the cached
hyperparameter-independent part of ``RM = (J^H W J + hp^2 RtR)^-1 J^H W``.

:mod:`solver.inverse`, :mod:`solver.hyperparameter` and :mod:`solver.absolute` import it;
it imports none of them.
"""

from __future__ import annotations

import logging
import time
import weakref
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from solver.checks import check_finite_array
from solver.errors import ModelError
from solver.forward import cem_system, forward
from solver.jacobian import PairJacobian, n_parameters, pair_jacobian, pair_patterns
from solver.model import ForwardModel, InverseModel
from solver.priors import active_parameters, laplace_prior, noser_prior, tikhonov_prior
from solver.regularised import MeasurementSpace, ParameterSpace, pattern_basis

log = logging.getLogger(__name__)

__all__ = [
    "Linearisation",
    "difference_data",
    "linearise",
    "prepare_linearisation",
    "prior_matrix",
    "select_measurements",
]

_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _as_frames(v: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(v)
    if v.ndim == 1:
        return v[:, None]
    if v.ndim != 2:
        raise ModelError(f"{name} must be a vector or a (n_meas, n_frames) array, got {v.shape}")
    return v


def select_measurements(model: ForwardModel, v: np.ndarray, name: str) -> np.ndarray:
    """Rows of ``v`` (n, n_frames) that ``model`` measures.

    ``v`` holds either the model's ``n_meas`` measurements (returned as is) or the full set
    before ``meas_select`` (reduced by it).

    Parameters
    ----------
    model : ForwardModel
    v : ndarray of shape (n, n_frames)
    name : str
        What ``v`` is, for the error message.

    Returns
    -------
    ndarray of shape (n_meas, n_frames)

    Raises
    ------
    ModelError
        If ``v`` has neither length.

    Examples
    --------
    >>> from solver.examples import cube_resistor
    >>> m = cube_resistor(n=1)
    >>> select_measurements(m, np.zeros((m.n_meas, 2)), "v").shape == (m.n_meas, 2)
    True
    """
    n = model.n_meas
    sel = model.meas_select
    if v.shape[0] == n:
        return v
    if sel is not None and v.shape[0] == sel.size and int(sel.sum()) == n:
        return v[sel]
    raise ModelError(
        f"{name} has {v.shape[0]} measurements; the model makes {n}"
        + (f" (or {sel.size} before meas_select)" if sel is not None else "")
    )


def difference_data(inv_model: InverseModel, v_ref, v_data) -> np.ndarray:
    """EIDORS ``calc_difference_data``: shape (n_meas, n_frames).

    ``v_ref`` and ``v_data`` are vectors or ``(n_meas, n_frames)`` arrays (a single reference
    is used for every frame), of the model's measurements or of the full set before
    ``meas_select``.

    Examples
    --------
    >>> from solver.examples import cube_resistor
    >>> from solver.model import InverseModel
    >>> imdl = InverseModel(cube_resistor(n=1))
    >>> v = np.ones(imdl.fwd_model.n_meas)
    >>> difference_data(imdl, v, 3 * v).tolist()
    [[2.0]]
    """
    fm = inv_model.fwd_model
    ref = select_measurements(fm, _as_frames(v_ref, "v_ref"), "v_ref")
    dat = select_measurements(fm, _as_frames(v_data, "v_data"), "v_data")
    if ref.shape[1] not in (1, dat.shape[1]):
        raise ModelError(f"v_ref has {ref.shape[1]} frames but v_data has {dat.shape[1]}")
    # one NaN would spread to every image value: name it instead
    check_finite_array(ref, "v_ref (reference data)")
    check_finite_array(dat, "v_data (data)")
    if fm.normalize_measurements:
        zero = np.flatnonzero((ref == 0).any(axis=1))
        if zero.size:
            raise ModelError(
                f"v_ref is 0 at measurement {int(zero[0]) + 1} ({zero.size} in all): "
                "normalised differences v_data / v_ref - 1 are undefined there"
            )
        return dat / ref - 1.0
    return dat - ref


def prior_matrix(inv_model: InverseModel, pj: PairJacobian, active: np.ndarray) -> sp.csr_matrix:
    """``RtR`` on the active parameters for ``inv_model.prior`` (see :mod:`solver.priors`).

    Parameters
    ----------
    inv_model : InverseModel
        ``prior`` is ``"tikhonov"``, ``"noser"``, ``"laplace"`` or a matrix (fine-element
        matrices of a dual model are mapped by ``coarse2fine``).
    pj : PairJacobian
        The Jacobian (NOSER uses its column norms).
    active : ndarray of bool, shape (n_params,)

    Returns
    -------
    csr_matrix of shape (n_active, n_active)

    Examples
    --------
    >>> from solver.examples import cube_resistor
    >>> from solver.model import InverseModel
    >>> from solver.priors import active_parameters
    >>> imdl = InverseModel(cube_resistor(n=1), prior="tikhonov")
    >>> act = active_parameters(imdl.fwd_model)
    >>> prior_matrix(imdl, pair_jacobian(imdl.fwd_model, 1.0), act).shape
    (6, 6)
    """
    fm = inv_model.fwd_model
    prior = inv_model.prior
    n_act = int(active.sum())
    if isinstance(prior, str):
        name = prior.lower()
        if name == "tikhonov":
            return tikhonov_prior(n_act)
        if name == "noser":
            return noser_prior(pj.dense()[:, active])
        rec = inv_model.reconstruction_model
        if rec.n_elems != n_parameters(fm):
            raise ModelError(
                f"rec_model has {rec.n_elems} elements but the Jacobian has "
                f"{n_parameters(fm)} parameters; set fwd_model.coarse2fine (solver.coarse2fine)"
            )
        return laplace_prior(rec, active)
    r = sp.csr_matrix(prior)
    n_par = n_parameters(fm)
    if fm.coarse2fine is not None and r.shape == (fm.n_elems, fm.n_elems):
        c2f = sp.csr_matrix(fm.coarse2fine)
        r = sp.csr_matrix(c2f.T @ r @ c2f)  # EIDORS c2f_RtR_prior
    if r.shape != (n_par, n_par):
        raise ModelError(f"prior matrix has shape {r.shape}; expected ({n_par}, {n_par})")
    return r[active][:, active]


@dataclass(frozen=True, eq=False)
class Linearisation:
    """Everything about an inverse model that does not depend on the hyperparameter.

    Attributes
    ----------
    pj : PairJacobian
        Jacobian at ``inv_model.jacobian_bkgnd`` in factored form.
    active : ndarray of bool, shape (n_params,)
        Parameters solved for (:func:`solver.priors.active_parameters`).
    rtr : csr_matrix of shape (n_active, n_active)
        The prior ``RtR`` on the active parameters.
    w : ndarray of shape (n_meas,)
        Measurement weights ``W`` (ones, or ``|vh|^2`` with normalised measurements).
    systems : dict
        Regularised systems built so far, by form.
    """

    pj: PairJacobian
    active: np.ndarray
    rtr: sp.csr_matrix
    w: np.ndarray
    systems: dict = field(default_factory=dict)

    def system(self, form: str) -> ParameterSpace | MeasurementSpace:
        """The ``"parameter"`` or ``"measurement"`` space system (built once, cached)."""
        sysm = self.systems.get(form)
        if sysm is None:
            cls = ParameterSpace if form == "parameter" else MeasurementSpace
            t0 = time.perf_counter()
            sysm = cls.build(self.pj.p_t[self.active], self.pj.a, self.w, self.rtr)
            log.info("%s-space system in %.3f s", form, time.perf_counter() - t0)
            self.systems[form] = sysm
        return sysm


def linearise(inv_model: InverseModel) -> Linearisation:
    """The hyperparameter-independent part of a one-step reconstruction, cached per model.

    Parameters
    ----------
    inv_model : InverseModel

    Returns
    -------
    Linearisation
        The same object for the same ``inv_model`` (weakly cached).

    Examples
    --------
    >>> from solver.examples import cube_resistor
    >>> from solver.model import InverseModel
    >>> imdl = InverseModel(cube_resistor(n=1), prior="tikhonov")
    >>> lin = linearise(imdl)
    >>> lin is linearise(imdl), lin.rtr.shape == (lin.active.sum(),) * 2
    (True, True)
    """
    lin = _CACHE.get(inv_model)
    if lin is not None:
        return lin
    fm = inv_model.fwd_model
    bg = inv_model.jacobian_bkgnd
    pj = pair_jacobian(fm, bg)
    active = active_parameters(fm)
    rtr = prior_matrix(inv_model, pj, active)
    if fm.normalize_measurements:
        vh1 = pj.vh if np.isscalar(bg) and bg == 1 else forward(fm, 1.0).meas
        w = np.abs(vh1) ** 2
    else:
        w = np.ones(fm.n_meas)
    lin = Linearisation(pj, active, rtr, w)
    _CACHE[inv_model] = lin
    return lin


def prepare_linearisation(fwd_model: ForwardModel, jacobian_bkgnd=1.0) -> None:
    """Do the parts of :func:`linearise` that need no ``coarse2fine`` ahead, into caches.

    The factorisation at ``jacobian_bkgnd`` and the unit-conductivity local stiffness
    matrices (both kept by the CEM system that every model derived with
    ``fwd_model.with_()`` shares) and the measurement-pattern basis of the
    measurement-space system (:func:`solver.regularised.pattern_basis`). A build calls it
    while the coarse-to-fine map is made in a child, so that the later
    :func:`linearise` of the dual model finds both.

    Parameters
    ----------
    fwd_model : ForwardModel
        The fine model (without ``coarse2fine``; a scalar background is the same on both).
    jacobian_bkgnd : float
        As :attr:`solver.model.InverseModel.jacobian_bkgnd` (a scalar).

    Examples
    --------
    >>> from solver.examples import cube_resistor
    >>> prepare_linearisation(cube_resistor())
    """
    a, vh = pair_patterns(fwd_model, jacobian_bkgnd)
    _ = cem_system(fwd_model).pattern.local  # the unit stiffness a dual Jacobian lifts
    if not fwd_model.normalize_measurements:
        pattern_basis(a, np.ones(fwd_model.n_meas))
    elif np.isscalar(jacobian_bkgnd) and jacobian_bkgnd == 1:
        pattern_basis(a, np.abs(vh) ** 2)  # the weights of linearise
