"""Reconstruction: one-step Gauss-Newton difference imaging and absolute Gauss-Newton.

Difference imaging follows EIDORS ``inv_solve_diff_GN_one_step``:
``x = RM dv`` with ``RM = (J^H W J + hp^2 RtR)^-1 J^H W`` (the hyperparameter is squared),
``dv = v_data - v_ref`` (``v_data / v_ref - 1`` when the model normalises measurements),
``W`` the identity (``diag(vh^2)`` with normalisation, ``vh`` at conductivity 1), ``J`` at
``inv_model.jacobian_bkgnd``.  Data of the full measurement set are reduced by the model's
``meas_select``.  ``RM`` is built in parameter space when there are fewer parameters than
measurements, else in measurement space (Woodbury, kept factored); the two agree to
rounding.  Parameters are the elements of the reconstruction mesh (coarse elements of a
dual model); coarse cells that no fine element touches are left out and reported as 0.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from solver.errors import ModelError
from solver.hyperparameter import select_hyperparameter
from solver.linearise import Linearisation, difference_data, linearise
from solver.model import InverseModel

log = logging.getLogger(__name__)

__all__ = [
    "ReconstructionMatrix",
    "reconstruct",
    "reconstruction_matrix",
]


@dataclass(frozen=True, eq=False)
class ReconstructionMatrix:
    """A precomputed one-step reconstruction, ``x = RM @ dv``, for real-time frames.

    Attributes
    ----------
    f1, f2 : ndarray
        ``RM = f1 @ f2`` (measurement-space form: ``(n_active, r)`` and ``(r, n_meas)``, ``r``
        the rank of the measurement patterns);
        in parameter-space form ``f1`` is the whole matrix and ``f2`` is ``None``.
    active : ndarray of bool, shape (n_params,)
        Parameters solved for; the others are reported as 0.
    hyperparameter : float
        ``hp`` (EIDORS squares it).
    form : str
        ``"parameter"`` or ``"measurement"``.
    """

    f1: np.ndarray
    f2: np.ndarray | None
    active: np.ndarray
    hyperparameter: float
    form: str
    inv_model: InverseModel = field(repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_params, n_meas)``."""
        m = self.f1.shape[1] if self.f2 is None else self.f2.shape[1]
        return (self.active.size, m)

    @property
    def matrix(self) -> np.ndarray:
        """The explicit matrix ``(n_params, n_meas)`` (rows of inactive parameters 0)."""
        rm = self.f1 if self.f2 is None else self.f1 @ self.f2
        out = np.zeros((self.active.size, rm.shape[1]), dtype=rm.dtype)
        out[self.active] = rm
        return out

    def astype(self, dtype) -> ReconstructionMatrix:
        """A copy whose factors are stored as ``dtype``, e.g. ``np.float32`` for real-time
        use: half the memory traffic per frame, relative error ~1e-6 (far below EIT
        measurement noise)."""
        f2 = None if self.f2 is None else self.f2.astype(dtype)
        return replace(self, f1=self.f1.astype(dtype), f2=f2)

    def solve(self, dv: np.ndarray) -> np.ndarray:
        """Image(s) from difference data ``dv`` (n_meas,) or (n_meas, n_frames)."""
        d = np.asarray(dv, dtype=np.result_type(self.f1.dtype, np.float32))
        if np.iscomplexobj(dv) and not np.iscomplexobj(d):
            d = np.asarray(dv)
        x = self.f1 @ d if self.f2 is None else self.f1 @ (self.f2 @ d)
        out = np.zeros((self.active.size, *d.shape[1:]), dtype=x.dtype)
        out[self.active] = x
        return out

    def __call__(self, v_ref, v_data) -> np.ndarray:
        """Image(s) from reference and data measurements (see :func:`difference_data`)."""
        dv = difference_data(self.inv_model, v_ref, v_data)
        x = self.solve(dv)
        return x[:, 0] if np.asarray(v_data).ndim == 1 else x


def _choose_form(lin: Linearisation, form: str) -> str:
    if form == "auto":
        return "parameter" if int(lin.active.sum()) <= lin.pj.a.shape[0] else "measurement"
    if form not in ("parameter", "measurement"):
        raise ModelError(f"form must be 'auto', 'parameter' or 'measurement', got {form!r}")
    return form


def _check_hp(inv_model: InverseModel, hyperparameter) -> float:
    hp = float(inv_model.hyperparameter if hyperparameter is None else hyperparameter)
    if not hp > 0:
        raise ModelError(f"hyperparameter must be positive, got {hp}")
    if inv_model.reconst_type != "difference":
        raise ModelError(
            f"reconst_type is {inv_model.reconst_type!r}; one-step reconstruction is for "
            "difference imaging (use solver.gauss_newton for absolute imaging)"
        )
    return hp


def reconstruction_matrix(
    inv_model: InverseModel,
    *,
    hyperparameter: float | None = None,
    form: str = "auto",
) -> ReconstructionMatrix:
    """Precompute the one-step Gauss-Newton reconstruction matrix.

    Parameters
    ----------
    inv_model : InverseModel
        Forward model (dual with ``coarse2fine``), prior, background, hyperparameter.
    hyperparameter : float, optional
        Overrides ``inv_model.hyperparameter`` (``hp``; ``hp**2`` multiplies ``RtR``).
    form : {"auto", "parameter", "measurement"}
        ``"auto"``: parameter space when there are no more parameters than measurements.

    Returns
    -------
    ReconstructionMatrix
        Call it with ``(v_ref, v_data)`` or use ``.solve(dv)``.
    """
    hp = _check_hp(inv_model, hyperparameter)
    lin = linearise(inv_model)
    kind = _choose_form(lin, form)
    sysm = lin.system(kind)
    lam = hp * hp
    if kind == "parameter":
        return ReconstructionMatrix(sysm.matrix(lam), None, lin.active, hp, kind, inv_model)
    f1, f2 = sysm.factors(lam)
    return ReconstructionMatrix(f1, f2, lin.active, hp, kind, inv_model)


def reconstruct(
    inv_model: InverseModel,
    v_ref,
    v_data,
    *,
    hyperparameter: float | str | None = None,
    form: str = "auto",
) -> np.ndarray:
    """One-step Gauss-Newton difference image(s), as EIDORS ``inv_solve``.

    Parameters
    ----------
    inv_model : InverseModel
    v_ref, v_data : ndarray of shape (n_meas,) or (n_meas, n_frames)
        Reference and data measurements (full sets are reduced by ``meas_select``).
    hyperparameter : float or {"lcurve", "gcv"}, optional
        A value overriding ``inv_model.hyperparameter``, or a selection rule applied to
        these data (:func:`solver.hyperparameter.select_hyperparameter`).
    form : {"auto", "parameter", "measurement"}

    Returns
    -------
    ndarray of shape (n_params,) or (n_params, n_frames)
        Conductivity change per element of the reconstruction mesh (S/m).

    Examples
    --------
    >>> from solver.examples import box_ring_model
    >>> from solver import InverseModel, forward
    >>> m = box_ring_model()
    >>> sig = np.ones(m.n_elems); sig[:40] = 1.5
    >>> imdl = InverseModel(m, hyperparameter=0.05, prior="noser")
    >>> x = reconstruct(imdl, forward(m, 1.0).meas, forward(m, sig).meas)
    >>> x.shape, bool(x[:40].mean() > x[40:].mean())
    ((1458,), True)
    """
    if isinstance(hyperparameter, str):
        hyperparameter = select_hyperparameter(inv_model, v_ref, v_data, method=hyperparameter).hp
    lin = linearise(inv_model)
    kind = _choose_form(lin, form)
    if kind == "parameter":
        rm = reconstruction_matrix(inv_model, hyperparameter=hyperparameter, form=form)
        return rm(v_ref, v_data)
    # one-off measurement-space solve: no need to form the reconstruction matrix
    hp = _check_hp(inv_model, hyperparameter)
    dv = difference_data(inv_model, v_ref, v_data)
    x, _ = lin.system(kind).apply(dv, hp * hp)
    out = np.zeros((lin.active.size, dv.shape[1]), dtype=x.dtype)
    out[lin.active] = x
    return out[:, 0] if np.asarray(v_data).ndim == 1 else out
