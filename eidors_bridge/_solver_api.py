"""The thoraxmesh solver calls the bridge needs, in one place.

:mod:`solver` is pure numerics and knows nothing of files; the bridge calls it through
these three functions (forward data, Jacobian, one-step difference reconstruction), so the
command line and the cross-check share one path. Missing solver parts raise
:class:`~solver.errors.SolverError` naming what is missing.
"""

from __future__ import annotations

import importlib

import numpy as np

from solver.errors import SolverError
from solver.model import ForwardModel, InverseModel

__all__ = ["python_forward", "python_jacobian", "python_reconstruct"]


def _solver_function(module: str, *names: str):
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise SolverError(f"{module} is not available in this thoraxmesh ({exc})") from None
    for name in names:
        if hasattr(mod, name):
            return getattr(mod, name)
    raise SolverError(f"{module} has none of {', '.join(names)}")


def python_forward(model: ForwardModel, sigma: float | np.ndarray) -> np.ndarray:
    """Measurements (EIDORS order, volts) for conductivity ``sigma`` (S/m, per element or
    per coarse element)."""
    forward = _solver_function("solver.forward", "forward")
    return np.asarray(forward(model, sigma).meas)


def python_jacobian(model: ForwardModel, sigma: float | np.ndarray) -> np.ndarray:
    """Jacobian d meas / d sigma at ``sigma``, shape ``(n_meas, n_elems)`` or
    ``(n_meas, n_coarse)`` with ``model.coarse2fine`` (EIDORS ``calc_jacobian``)."""
    jacobian = _solver_function("solver.jacobian", "jacobian")
    return np.asarray(_dense(jacobian(model, sigma)))


def python_reconstruct(imdl: InverseModel, vh: np.ndarray, vi: np.ndarray) -> np.ndarray:
    """One-step Gauss-Newton difference image (EIDORS ``inv_solve_diff_GN_one_step``),
    elem_data on the reconstruction mesh; ``vi`` may hold frames as columns."""
    reconstruct = _solver_function("solver.inverse", "reconstruct", "inv_solve")
    out = reconstruct(imdl, vh, vi)
    return np.asarray(getattr(out, "elem_data", out))


def _dense(a):
    return a.toarray() if hasattr(a, "toarray") else a
