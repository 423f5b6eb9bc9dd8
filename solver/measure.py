"""Measurements only: electrode voltages through the Schur complement, no node voltages.

A simulated data set needs the measurements of each conductivity, not the potential at
every node.  With the complete electrode model the electrode unknowns ``E`` are the last
rows of the system (:class:`solver.cem.CemSystem`) and every current pattern injects
current only there, so the electrode voltages are ``Z @ I`` with the transfer impedance
``Z = (A^-1)_EE = S^-1``, ``S = A_EE - A_EN A_NN^-1 A_NE`` the Schur complement of the node
block.  Per sample that is one numeric factorisation plus a 32 x 32 inverse:

* MKL PARDISO (:mod:`solver.pardiso`, opt-in extra) returns ``S`` from its numeric
  factorisation itself, so there is no triangular solve at all;
* CHOLMOD (``L L^T = P A P^T``): ``Z = Y^T Y`` with ``Y = L^-1 P E``, the forward half of
  32 solves (:func:`solver.forward.cem_transfer_impedance`, which ``forward`` uses too);
  CHOLMOD's factorisation costs ~2.5x PARDISO's on the LIDC model.

Per sample, on top of that, only the matrix: with PARDISO from a precomputed sparse map
from element conductivity to the upper-triangle entries.  Measured on the 55 k-tet LIDC
model (one core, load ~9): 68 ms CPU per sample with PARDISO, 194 ms with CHOLMOD
(``benchmarks/bench_dataset.py --sample-only``).

Models with point electrodes (current into nodes) fall back to a full solve, and complex
systems (complex contact impedance or admittivity) to :func:`solver.forward.forward`.
"""

from __future__ import annotations

import threading
import weakref

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from solver import pardiso
from solver.cem import CemSystem
from solver.errors import SolverError
from solver.forward import cem_system, cem_transfer_impedance, element_conductivity, forward
from solver.linsolve import HAVE_CHOLMOD, SymbolicFactor, analyze, factorize
from solver.model import ForwardModel
from solver.stim import check_stimulation

__all__ = ["BACKENDS", "MeasurementSolver", "measure"]

#: Backends of :class:`MeasurementSolver` (``"auto"`` picks the first one installed).
BACKENDS = ("pardiso", "cholmod", "superlu")

_ENGINES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _pick_backend(backend: str) -> str:
    if backend == "auto":
        if pardiso.available():
            return "pardiso"
        return "cholmod" if HAVE_CHOLMOD else "superlu"
    if backend not in BACKENDS:
        raise SolverError(f"unknown backend {backend!r}; use 'auto' or one of {BACKENDS}")
    if backend == "pardiso" and not pardiso.available():
        raise SolverError(
            "backend 'pardiso' needs Intel MKL: pip install 'thoraxmesh[pardiso]' (or use "
            "'cholmod')"
        )
    if backend == "cholmod" and not HAVE_CHOLMOD:
        raise SolverError("backend 'cholmod' needs scikit-sparse (pip install scikit-sparse)")
    return backend


def _upper_map(system: CemSystem) -> sp.csr_matrix:
    """Sparse map from element conductivity to the stiffness part of the upper entries
    (the contact part is added separately).

    The same sums as :meth:`CemSystem.upper_data` (``local_upper`` entries into their
    matrix entry), written once as a matrix: one sparse product per sample instead of a
    scatter, ~2.5x faster on the LIDC model (4.5 against 11 ms).
    """
    nu = system.n_upper
    local = system.pattern.local_upper_t  # (k, m), the order of elem_slot
    rows = system.elem_slot
    keep = rows < nu  # nu: entries the ground dropped
    cols = np.tile(np.arange(local.shape[1], dtype=np.int64), local.shape[0])
    return sp.csr_matrix(
        (local.ravel()[keep], (rows[keep], cols[keep])), shape=(nu, local.shape[1])
    )


class MeasurementSolver:
    """Measurements of one model for many conductivities, its analysis made once.

    Parameters
    ----------
    model : ForwardModel
        Mesh, electrodes and stimulation (checked as :func:`solver.forward.forward` does).
    backend : {"auto", "pardiso", "cholmod", "superlu"}
        ``"auto"``: MKL PARDISO when the ``mkl`` wheel is installed, else CHOLMOD, else
        SuperLU.  The fill-reducing ordering is METIS (PARDISO's own, or CHOLMOD's) and is
        made at construction, so every sample of a process is factorised with the same
        analysis and repeated calls give bitwise identical results.

    Attributes
    ----------
    model : ForwardModel
    backend : str
        The backend used.
    schur : bool
        Whether the electrode voltages come from the Schur complement (every electrode a
        complete-electrode-model one); otherwise a full solve per sample.

    Examples
    --------
    >>> from solver.examples import box_ring_model
    >>> m = box_ring_model()
    >>> ms = MeasurementSolver(m)
    >>> v = ms.measure(1.0)
    >>> bool(np.allclose(v, forward(m, 1.0).meas, rtol=1e-10, atol=0))
    True
    """

    def __init__(self, model: ForwardModel, *, backend: str = "auto") -> None:
        self.model = model
        self._engine = _engine(model, _pick_backend(backend), cached=False)

    @property
    def backend(self) -> str:
        """The backend used."""
        return self._engine.backend

    @property
    def schur(self) -> bool:
        """Whether the electrode voltages come from the Schur complement."""
        return self._engine.schur

    def measure(
        self,
        conductivity: float | complex | np.ndarray,
        *,
        z_contact: complex | np.ndarray | None = None,
    ) -> np.ndarray:
        """Measurements (EIDORS order, V) for one conductivity.

        Parameters
        ----------
        conductivity : scalar or ndarray of shape (n_elems,) or (n_coarse,)
            S/m, as in :func:`solver.forward.forward`.
        z_contact : complex or ndarray, optional
            Contact impedances replacing the model's (ohm m^2), as in
            :func:`solver.forward.forward`; they keep the sparsity pattern, so the analysis
            is reused.

        Returns
        -------
        ndarray of shape (n_meas,)
            Equal to ``forward(model, conductivity, z_contact=z_contact).meas`` up to
            rounding (1e-10 relative).

        Raises
        ------
        ConductivityError
            Wrong size or non-positive conductivity.
        ModelError
            A ``z_contact`` of the wrong size or without a positive real part.
        SolverError
            The system is not positive definite.
        """
        sigma = element_conductivity(self.model, conductivity)
        s = self._engine.system
        cem = None if z_contact is None else s.contact_data(z_contact)
        if np.iscomplexobj(sigma) or (cem is not None and np.iscomplexobj(cem)):
            return forward(self.model, sigma, z_contact=z_contact).meas
        v_el = self._engine.electrode_voltages(sigma, cem)
        return np.asarray(s.v2meas @ v_el.reshape(-1, order="F")).ravel()

    def transfer_impedance(
        self,
        conductivity: float | np.ndarray,
        *,
        z_contact: complex | np.ndarray | None = None,
    ) -> np.ndarray:
        """Transfer impedance ``Z`` (ohm): electrode voltages ``Z @ I`` for currents ``I``.

        Parameters
        ----------
        conductivity, z_contact
            As in :meth:`measure` (real values only).

        Returns
        -------
        ndarray of shape (n_elec, n_elec)
            Symmetric; the ground node is the reference of every voltage.

        Raises
        ------
        SolverError
            The model has point electrodes (no Schur form), or complex values were given.
        """
        if not self.schur:
            raise SolverError(
                "transfer_impedance needs complete-electrode-model electrodes only; this "
                "model has point electrodes"
            )
        sigma = element_conductivity(self.model, conductivity)
        s = self._engine.system
        cem = None if z_contact is None else s.contact_data(z_contact)
        if np.iscomplexobj(sigma) or (cem is not None and np.iscomplexobj(cem)):
            raise SolverError("transfer_impedance is for real conductivity and impedances")
        return self._engine.impedance(sigma, cem)


class _Engine:
    """The model-independent state of a :class:`MeasurementSolver` (system, analysis),
    kept apart so that :func:`measure`'s per-model cache holds no reference to its key."""

    def __init__(self, model: ForwardModel, backend: str) -> None:
        check_stimulation(model)
        self.system = s = cem_system(model)
        self.backend = backend
        self.schur = s.n_cem > 0 and s.n_cem == model.n_elec
        self._lock = threading.Lock()
        self._currents = np.asarray(model.stim_matrix, dtype=np.float64)
        self._pardiso: pardiso.PardisoSystem | None = None
        self._symbolic: SymbolicFactor | None = None
        if backend == "pardiso":
            self._assemble = _upper_map(s)
            self._pardiso = pardiso.PardisoSystem(
                s.upper_indptr, s.upper_indices, schur=s.n_cem if self.schur else 0
            )
        elif backend == "cholmod":
            self._symbolic = analyze(s.matrix(np.ones(model.n_elems)), ordering="metis")

    def _upper_data(self, sigma: np.ndarray, cem: np.ndarray | None) -> np.ndarray:
        """PARDISO's upper-triangle values of the matrix for ``sigma`` (and contacts)."""
        return self._assemble @ sigma + (self.system.cem_data if cem is None else cem)

    def impedance(self, sigma: np.ndarray, cem: np.ndarray | None) -> np.ndarray:
        """``(A^-1)_EE`` of the reduced matrix (all electrodes CEM)."""
        k = self.system.n_cem
        if self.backend == "pardiso":
            data = self._upper_data(sigma, cem)
            with self._lock:
                schur = self._pardiso.factorize(data)
            # S is SPD and tiny: its Cholesky inverse; symmetrised against rounding
            z = sla.cho_solve(sla.cho_factor(schur, lower=True), np.eye(k))
            return 0.5 * (z + z.T)
        a = self.system.matrix(sigma, cem)
        if self.backend == "cholmod":
            with self._lock:
                f = self._symbolic.factorize(a)
        else:
            f = factorize(a, method="superlu")
        return cem_transfer_impedance(f, k)

    def electrode_voltages(self, sigma: np.ndarray, cem: np.ndarray | None) -> np.ndarray:
        """Electrode voltages ``(n_elec, n_stim)`` for conductivity ``sigma`` (real) and
        contact data ``cem`` (:meth:`CemSystem.contact_data`; ``None``: the model's)."""
        if self.schur:
            return self.impedance(sigma, cem) @ self._currents
        s = self.system
        rhs = s.rhs(self._currents)
        if self.backend == "pardiso":
            data = self._upper_data(sigma, cem)
            with self._lock:
                self._pardiso.factorize(data)
                x = self._pardiso.solve(rhs)
            return np.asarray(s.n2e @ s.expand(x))
        a = s.matrix(sigma, cem)
        with self._lock:
            if self.backend == "cholmod":
                x = self._symbolic.factorize(a).solve(rhs)
            else:
                x = factorize(a, method="superlu").solve(rhs)
        return np.asarray(s.n2e @ s.expand(x))


def measure(
    model: ForwardModel,
    conductivity: float | complex | np.ndarray,
    *,
    z_contact: complex | np.ndarray | None = None,
    backend: str = "auto",
) -> np.ndarray:
    """Measurements only (EIDORS order, V): :meth:`MeasurementSolver.measure` of ``model``.

    The solver (and so its analysis) is kept per model object and backend while the model
    lives, so a loop of ``measure`` calls on one model pays the analysis once.

    Parameters
    ----------
    model : ForwardModel
    conductivity : scalar or ndarray of shape (n_elems,) or (n_coarse,)
        S/m.
    z_contact : complex or ndarray, optional
        Contact impedances replacing the model's (ohm m^2).
    backend : {"auto", "pardiso", "cholmod", "superlu"}
        See :class:`MeasurementSolver`.

    Returns
    -------
    ndarray of shape (n_meas,)
        ``forward(model, conductivity, z_contact=z_contact).meas`` to 1e-10 relative.

    Examples
    --------
    >>> from solver.examples import cube_resistor
    >>> round(float(measure(cube_resistor(z_contact=0.5), 1.0)[0]), 9)
    2.0
    """
    ms = MeasurementSolver.__new__(MeasurementSolver)
    ms.model = model
    ms._engine = _engine(model, _pick_backend(backend), cached=True)
    return ms.measure(conductivity, z_contact=z_contact)


def _engine(model: ForwardModel, backend: str, *, cached: bool) -> _Engine:
    """A new engine, or with ``cached`` the one kept for ``model`` and ``backend``."""
    if not cached:
        return _Engine(model, backend)
    per_model = _ENGINES.setdefault(model, {})
    eng = per_model.get(backend)
    if eng is None:
        eng = per_model[backend] = _Engine(model, backend)
    return eng
