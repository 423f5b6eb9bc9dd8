"""Forward solve: conductivity -> node voltages, electrode voltages, measurements.

Matches EIDORS ``fwd_solve_1st_order`` (complete electrode model, ground node at zero,
``meas`` stacked pattern after pattern).  The system is factorised once per conductivity.
When every electrode is a CEM electrode the currents enter only the electrode unknowns, so
the measurements need just the block of the inverse on those unknowns
(:func:`cem_transfer_impedance`, half the work of one solve per pattern) and the node
voltages are solved only when read; otherwise every current pattern is a right-hand side.
"""

from __future__ import annotations

import logging
import time
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from solver import pardiso
from solver.cem import CemSystem
from solver.errors import ConductivityError, ModelError, SolverError
from solver.linsolve import HAVE_CHOLMOD, Factor, SymbolicFactor, analyze, factorize
from solver.model import ForwardModel
from solver.sorting import is_permutation
from solver.stim import check_stimulation
from solver.threads import start_thread

log = logging.getLogger(__name__)

__all__ = [
    "FILL_ORDER_KEY",
    "ForwardResult",
    "cem_system",
    "cem_transfer_impedance",
    "element_conductivity",
    "fill_order",
    "forward",
    "sensitivity",
    "solve_fields",
    "stored_ordering",
    "with_fill_order",
]

#: ``ForwardModel.extra`` key of a stored fill-reducing node ordering (see :func:`fill_order`);
#: written into the EIDORS ``fwd_model`` struct as a field of that name, which EIDORS ignores.
FILL_ORDER_KEY = "thoraxmesh_fill_order"

_SYSTEMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

#: Factorisations kept per system by conductivity (the latest ones): a build solves the
#: same two conductivities (1 S/m, lungs at 0.3 S/m) for the figures, the simulated frames
#: and the Jacobian.
_KEPT_FACTORS = 2


def _same_system(a: ForwardModel, b: ForwardModel) -> bool:
    """Whether two models have the same conductivity-independent system.

    ``ForwardModel.with_`` (a new ``coarse2fine``, name or ``extra``) copies the index
    arrays but keeps the electrode and stimulation objects, so those are compared by
    identity and the arrays by value (0.1 ms against a 0.15 s system build).
    """
    objects_a, objects_b = (*a.electrodes, *a.stimulation), (*b.electrodes, *b.stimulation)
    same_objects = len(objects_a) == len(objects_b) and len(a.electrodes) == len(b.electrodes)
    same_objects = same_objects and all(x is y for x, y in zip(objects_a, objects_b, strict=True))
    return (
        same_objects
        and a.gnd_node == b.gnd_node
        and a.elems.shape == b.elems.shape
        and a.nodes.shape == b.nodes.shape
        and a.boundary.shape == b.boundary.shape
        and np.array_equal(a.nodes, b.nodes)
        and np.array_equal(a.elems, b.elems)
        and np.array_equal(a.boundary, b.boundary)
    )


def cem_system(
    model: ForwardModel,
    *,
    on_pattern: Callable[[int, np.ndarray, np.ndarray], object] | None = None,
) -> CemSystem:
    """The conductivity-independent system of ``model`` (built once, then cached).

    The cache is keyed by the model object (models are immutable); it is dropped when the
    model is garbage collected.  A model derived from a cached one with the same mesh,
    electrodes and stimulation (``model.with_(coarse2fine=...)``) shares its system, and
    so its symbolic analysis and kept factorisations.  ``on_pattern`` is passed to
    :meth:`CemSystem.build` when the system is built by this call (and not called
    otherwise), with ``background``.
    """
    sys = _SYSTEMS.get(model)
    if sys is None:
        sys = next((s for m, s in list(_SYSTEMS.items()) if _same_system(m, model)), None)
        if sys is not None:
            _SYSTEMS[model] = sys
    if sys is None:
        t0 = time.perf_counter()
        # with a hook this is a one-shot solve: the element matrices in a thread too
        sys = CemSystem.build(model, on_pattern=on_pattern, background=on_pattern is not None)
        _SYSTEMS[model] = sys
        log.info(
            "built CEM system for %r: %d nodes, %d elems, %d CEM electrodes in %.3f s",
            model.name,
            model.n_nodes,
            model.n_elems,
            sys.n_cem,
            time.perf_counter() - t0,
        )
    return sys


def element_conductivity(
    model: ForwardModel, conductivity: float | complex | np.ndarray
) -> np.ndarray:
    """Fine-element conductivity from a scalar, per-element or per-coarse-element value.

    Parameters
    ----------
    model : ForwardModel
        With ``coarse2fine`` when ``conductivity`` is per coarse element.
    conductivity : scalar or ndarray of shape (n_elems,) or (n_coarse,)
        S/m; complex admittivity allowed.

    Returns
    -------
    ndarray of shape (n_elems,)

    Raises
    ------
    ConductivityError
        Wrong size, NaN/inf, or a real part that is not positive.

    Examples
    --------
    >>> m = ForwardModel(nodes=np.eye(4, 3), elems=[[3, 0, 1, 2]])
    >>> element_conductivity(m, 2.0).tolist()
    [2.0]
    """
    c = np.asarray(conductivity)
    if c.dtype.kind not in "biufc":
        raise ConductivityError(f"conductivity must be numeric, got dtype {c.dtype}")
    if c.ndim == 2 and 1 in c.shape:
        c = c.ravel()
    m = model.n_elems
    if c.ndim == 0:
        sigma = np.full(m, c.item(), dtype=np.result_type(c, np.float64))
    elif c.ndim == 1 and c.size == m:
        sigma = c.astype(np.result_type(c, np.float64))
    elif c.ndim == 1 and model.coarse2fine is not None and c.size == model.coarse2fine.shape[1]:
        if not np.all(np.isfinite(c)):
            raise ConductivityError("coarse conductivity contains NaN or infinite values")
        sigma = model.coarse2fine @ c.astype(np.result_type(c, np.float64))
        bg = model.extra.get("background") if isinstance(model.extra, dict) else None
        if bg is not None:
            sigma = sigma + np.asarray(bg, dtype=float).ravel()
    else:
        n_c = model.coarse2fine.shape[1] if model.coarse2fine is not None else None
        raise ConductivityError(
            f"conductivity has shape {c.shape}; expected a scalar, ({m},) per element"
            + (f" or ({n_c},) per coarse element" if n_c else "")
        )
    if not np.all(np.isfinite(sigma)):
        raise ConductivityError("conductivity contains NaN or infinite values")
    bad = ~(np.real(sigma) > 0)
    if np.any(bad):
        k = np.flatnonzero(bad)
        raise ConductivityError(
            f"{k.size} element(s) have zero or negative conductivity (first: element {k[0]}, "
            f"value {sigma[k[0]]}); conductivity must be positive"
            + (
                " (with coarse2fine, fine elements outside the coarse mesh get zero)"
                if c.ndim == 1 and c.size != m
                else ""
            )
        )
    return sigma


def _kept_factor(sys: CemSystem, sigma: np.ndarray, cem_data: np.ndarray | None) -> Factor | None:
    """A factorisation of this system made for the same conductivity and contact data."""
    for s, c, f in sys.recent.get("factors", ()):
        same_contact = (c is None) == (cem_data is None) and (
            c is None or np.array_equal(c, cem_data)
        )
        if same_contact and s.shape == sigma.shape and np.array_equal(s, sigma):
            return f
    return None


def _keep_factor(
    sys: CemSystem, sigma: np.ndarray, cem_data: np.ndarray | None, factor: Factor
) -> None:
    """Remember ``factor`` for ``sigma`` (the latest :data:`_KEPT_FACTORS` are kept)."""
    kept = [k for k in sys.recent.get("factors", ()) if k[2] is not factor]
    c = None if cem_data is None else np.array(cem_data)
    sys.recent["factors"] = [(np.array(sigma), c, factor), *kept][:_KEPT_FACTORS]


def _factor(sys: CemSystem, sigma: np.ndarray, cem_data: np.ndarray | None) -> tuple[Factor, bool]:
    """The factorisation of the system at ``sigma`` and whether it was kept (else made
    now, and kept)."""
    f = _kept_factor(sys, sigma, cem_data)
    if f is not None:
        return f, True
    a = sys.matrix(sigma, cem_data)
    metis = sys.recent.pop("metis_first", False) and sys.symbolic.symbolic is None
    if metis and HAVE_CHOLMOD and not np.iscomplexobj(a.data):
        # a model kept for reuse (with_fill_order): its first factorisation is not its
        # last, so the reusable METIS analysis at once (not AMD, then METIS)
        sys.symbolic.symbolic = _metis_analysis(sys, a)
    f = factorize(a, cache=sys.symbolic)
    _keep_factor(sys, sigma, cem_data, f)
    return f, False


def solve_fields(
    model: ForwardModel,
    sigma: np.ndarray,
    currents: np.ndarray,
    *,
    z_contact: complex | np.ndarray | None = None,
) -> tuple[np.ndarray, Factor]:
    """Full unknown vectors (nodes then CEM electrodes) for electrode currents.

    Parameters
    ----------
    model : ForwardModel
    sigma : ndarray of shape (n_elems,)
        Fine-element conductivity (already validated).
    currents : ndarray of shape (n_elec, k)
        Electrode currents, one column per right-hand side.
    z_contact : complex or ndarray, optional
        Contact impedances replacing the model's (see :meth:`CemSystem.contact_data`).

    Returns
    -------
    v : ndarray of shape (n_total, k)
    factor : Factor
        The factorisation, for further solves.
    """
    sys = cem_system(model)
    t0 = time.perf_counter()
    f, kept = _factor(sys, sigma, None if z_contact is None else sys.contact_data(z_contact))
    t1 = time.perf_counter()
    v = sys.expand(f.solve(sys.rhs(currents)))
    log.info(
        "%s %d unknowns (%s) in %.3f s, %d solves in %.3f s",
        "kept the factorisation of" if kept else "factorised",
        sys.n_reduced,
        f.method,
        t1 - t0,
        v.shape[1],
        time.perf_counter() - t1,
    )
    return v, f


def cem_transfer_impedance(factor: Factor, n_cem: int) -> np.ndarray:
    """``(A^-1)_EE``: the block of the inverse on the last ``n_cem`` (electrode) unknowns.

    With the factorisation ``L L^T = P A P^T`` it is ``Y^T Y``, ``Y = L^-1 P E`` (``E`` the
    last ``n_cem`` columns of the identity): the forward half of ``n_cem`` solves.  When
    every electrode is a CEM electrode the currents enter only those unknowns, so the
    electrode voltages of all patterns are this matrix times the currents, and the node
    voltages are not needed for the measurements.

    Parameters
    ----------
    factor : Factor
        CHOLMOD (``L L^T``) or SuperLU factorisation of the reduced system matrix.
    n_cem : int
        Number of trailing electrode unknowns.

    Returns
    -------
    ndarray of shape (n_cem, n_cem)
        Symmetric transfer impedance, ohm.
    """
    n = factor.shape[0]
    e = np.zeros((n, n_cem))
    e[n - n_cem + np.arange(n_cem), np.arange(n_cem)] = 1.0
    chol = factor.cholesky
    if chol is None:
        return factor.solve(e)[n - n_cem :]
    y = chol.solve_L(chol.apply_P(e), use_LDLt_decomposition=False)
    return y.T @ y


def _metis_analysis(sys: CemSystem, a: sp.csc_matrix) -> SymbolicFactor:
    """CHOLMOD's METIS analysis of the system matrix ``a``: the one :func:`fill_order`
    made and kept for the system, if it is of ``a``'s pattern, else a new one."""
    kept = sys.recent.pop("metis_analysis", None)
    if kept is not None and kept.matches(a):
        return kept
    return analyze(a, ordering="metis")


def fill_order(model: ForwardModel) -> np.ndarray:
    """A fill-reducing ordering of the model's nodes, to store with the model.

    The node unknowns in the order of CHOLMOD's METIS analysis of the whole system matrix
    (nodes and CEM electrode unknowns).  The analysis is kept for the system, so the
    model's first CHOLMOD factorisation (:func:`with_fill_order` asks for METIS at once)
    reuses it, and the ordering costs nothing beyond that analysis.  The first forward
    solve of a model that carries the ordering hands it to MKL PARDISO with the electrode
    unknowns ordered last, so the analysis skips the reordering.  Results do not depend on
    it.  Measured (PARDISO factor entries): 1.26 M on the LIDC forward model as with
    CHOLMOD's nesdis of the node block alone (1.48 M against 1.45 M on the extruded thorax),
    where nesdis cost ~0.2 s on top of the METIS analysis.

    Parameters
    ----------
    model : ForwardModel

    Returns
    -------
    ndarray of shape (n_nodes,), int64
        Node indices in elimination order (the ground node last).

    Raises
    ------
    SolverError
        Without scikit-sparse.
    ModelError
        If the model's system cannot be built (see :class:`CemSystem`).
    """
    if not HAVE_CHOLMOD:
        raise SolverError("fill_order needs scikit-sparse (pip install scikit-sparse)")
    sys = cem_system(model)
    n_free = model.n_nodes - 1  # the reduced unknowns: nodes without the ground, then CEM
    sym = sys.symbolic.symbolic
    if sym is None or sym.method != "cholmod" or sym.ordering != "metis":
        # the analysis needs the pattern alone: unit conductivity (real parts if the
        # contact impedances are complex)
        a = sys.matrix(np.ones(model.n_elems))
        real = not np.iscomplexobj(a.data)
        if not real:
            a = sp.csc_matrix((a.data.real, a.indices, a.indptr), shape=a.shape)
        sym = _metis_analysis(sys, a)
        if real and sys.symbolic.symbolic is None:
            sys.recent["metis_analysis"] = sym  # for the first CHOLMOD factorisation
    p = sym.permutation
    return np.append(sys.keep[p[p < n_free]], model.gnd_node)


def with_fill_order(model: ForwardModel) -> ForwardModel:
    """``model`` with its :func:`fill_order` in ``extra[FILL_ORDER_KEY]`` (``model`` itself
    without scikit-sparse, which computes it: the ordering only saves time)."""
    if not HAVE_CHOLMOD:
        return model
    out = model.with_(extra={**model.extra, FILL_ORDER_KEY: fill_order(model)})
    # the same system (built for the ordering), kept when ``model`` itself is dropped
    sys = _SYSTEMS[out] = cem_system(model)
    sys.recent["metis_first"] = True
    return out


def stored_ordering(model: ForwardModel) -> np.ndarray | None:
    """The system's unknowns in elimination order from the model's stored node ordering.

    Parameters
    ----------
    model : ForwardModel
        With ``extra[FILL_ORDER_KEY]`` (:func:`with_fill_order`) or without.

    Returns
    -------
    ndarray of shape (n_reduced,) or None
        Reduced unknowns (ground removed; CEM electrode unknowns last), as PARDISO's
        ``perm``; ``None`` when the model stores no ordering or one that is not a
        permutation of its nodes (logged as a warning).
    """
    return _stored_perm(model, cem_system(model).n_reduced)


def _stored_perm(model: ForwardModel, n_reduced: int) -> np.ndarray | None:
    """:func:`stored_ordering` for a system of ``n_reduced`` unknowns (the nodes without
    the ground, then the CEM electrodes), without building the system."""
    raw = model.extra.get(FILL_ORDER_KEY)
    if raw is None:
        return None
    order = np.asarray(raw).ravel()
    n = model.n_nodes
    if not is_permutation(order, n):
        # e.g. a mesh edited in MATLAB that kept the field: only the speed-up is lost
        log.warning("%s is not a permutation of the %d nodes: ignored", FILL_ORDER_KEY, n)
        return None
    order = order.astype(np.int64)
    full2red = np.arange(n, dtype=np.int64)
    full2red[model.gnd_node + 1 :] -= 1
    nodes = full2red[order[order != model.gnd_node]]
    return np.concatenate([nodes, np.arange(n - 1, n_reduced)])


def _pardiso_analysis(
    indptr: np.ndarray, indices: np.ndarray, n_cem: int, perm: np.ndarray | None
) -> pardiso.PardisoSystem:
    """The PARDISO analysis of a one-shot solve (see :func:`_pardiso_electrode_voltages`)."""
    if perm is None:
        return pardiso.PardisoSystem(indptr, indices, schur=n_cem)
    return pardiso.PardisoSystem(indptr, indices, perm=perm)


def _early_analysis(
    model: ForwardModel,
    sigma: np.ndarray,
    z_contact: complex | np.ndarray | None,
    box: dict,
) -> Callable[[int, np.ndarray, np.ndarray], None] | None:
    """A :meth:`CemSystem.build` ``on_pattern`` hook for the first solve of a model.

    When that solve will be a real PARDISO one-shot (every electrode CEM, real values),
    the hook starts its analysis - it needs the pattern alone - in a thread, stored as
    ``box["analysis"]`` (a future), while this thread computes the element matrices and
    contact terms.  PARDISO runs without the GIL (ctypes) and single-threaded, so this
    uses a second core for ~0.03-0.1 s and gives the same factorisation.
    """
    if np.iscomplexobj(sigma) or not pardiso.available():
        return None
    z = [e.z_contact for e in model.electrodes] if z_contact is None else z_contact
    if np.any(np.imag(np.asarray(z, dtype=np.complex128))):
        return None

    def start(n_cem: int, indptr: np.ndarray, indices: np.ndarray) -> None:
        if n_cem == 0 or n_cem != model.n_elec:
            return
        perm = _stored_perm(model, indptr.size - 1)
        box["analysis"] = start_thread(_pardiso_analysis, indptr, indices, n_cem, perm)

    return start


def _pardiso_electrode_voltages(
    ps: pardiso.PardisoSystem, data: np.ndarray, currents: np.ndarray
) -> np.ndarray:
    """CEM unknowns' voltages ``(A^-1)_EE I`` from one numeric factorisation by ``ps``.

    ``ps`` is the :func:`_pardiso_analysis` of the system's pattern and ``data`` the
    (real) upper entries of the matrix.  With PARDISO's own ordering ``ps`` returns the
    Schur complement ``S`` of the electrode unknowns (``(A^-1)_EE = S^-1``).  With a user
    ordering (electrode unknowns last) ``(A^-1)_EE = Y^T Y`` from the forward half of the
    solves for the electrode columns of the identity (PARDISO cannot combine a user
    ordering with its Schur complement).
    """
    if ps.schur:
        schur = ps.factorize(data)
        # S is SPD and small (one row per electrode)
        return sla.cho_solve(sla.cho_factor(schur, lower=True), np.asarray(currents))
    ps.factorize(data)
    n, k = ps.n, np.asarray(currents).shape[0]
    e = np.zeros((n, k), order="F")  # PARDISO's layout: no copy
    e[n - k + np.arange(k), np.arange(k)] = 1.0
    y = ps.solve_lower(e)
    return (y.T @ y) @ np.asarray(currents)


class _NodeVoltages:
    """Node voltages of one forward result, solved when first read.

    Holds only a weak reference to the factorisation (the model's system keeps the latest
    one): a result read at once reuses it, one read after later solves on the model
    refactorises, so keeping many results does not keep many factors alive.
    """

    def __init__(
        self, model: ForwardModel, sigma: np.ndarray, z_contact: object, factor: Factor | None
    ) -> None:
        self.model, self.sigma, self.z_contact = model, sigma, z_contact
        self.factor: weakref.ref | None = None if factor is None else weakref.ref(factor)

    def __getstate__(self) -> dict:
        # a pickled result (e.g. sent between processes) refactorises when read
        return {**self.__dict__, "factor": None}

    def __call__(self) -> np.ndarray:
        sys = cem_system(self.model)
        f = None if self.factor is None else self.factor()
        currents = self.model.stim_matrix
        if f is None:
            v, _ = solve_fields(self.model, self.sigma, currents, z_contact=self.z_contact)
        else:
            v = sys.expand(f.solve(sys.rhs(currents)))
        return v[: self.model.n_nodes]


@dataclass(frozen=True, eq=False)
class ForwardResult:
    """Result of :func:`forward`.

    Attributes
    ----------
    meas : ndarray of shape (n_meas,)
        Measurements in EIDORS order (pattern after pattern), volts.
    node_voltages : ndarray of shape (n_nodes, n_stim)
        FEM node potentials (EIDORS ``data.volt`` with ``get_all_meas``); solved when first
        read if the measurements did not need them (all electrodes CEM).
    elec_voltages : ndarray of shape (n_elec, n_stim)
        Electrode potentials.
    cem_voltages : ndarray of shape (n_cem, n_stim)
        Voltages of the CEM unknowns (EIDORS ``get_all_nodes`` rows after the nodes).
    sigma : ndarray of shape (n_elems,)
        Fine-element conductivity used.
    model : ForwardModel
    """

    meas: np.ndarray
    elec_voltages: np.ndarray
    cem_voltages: np.ndarray
    sigma: np.ndarray
    model: ForwardModel
    _nodes: np.ndarray | _NodeVoltages = field(repr=False)

    @cached_property
    def node_voltages(self) -> np.ndarray:
        """FEM node potentials ``(n_nodes, n_stim)`` (see the class docstring)."""
        nodes = self._nodes
        if isinstance(nodes, _NodeVoltages):
            nodes = nodes()
            object.__setattr__(self, "_nodes", nodes)  # drop the solver state
        return nodes

    def field_gradients(self) -> np.ndarray:
        """Potential gradient per element, shape ``(n_elems, dim, n_stim)``, V/m."""
        g = cem_system(self.model).pattern.grads  # (m, k, dim)
        u = self.node_voltages[self.model.elems]  # (m, k, n_stim)
        return np.einsum("mkd,mks->mds", g, u)

    def current_density(self) -> np.ndarray:
        """Current density ``-sigma grad u`` per element, ``(n_elems, dim, n_stim)``, A/m^2."""
        return -self.sigma[:, None, None] * self.field_gradients()


def forward(
    model: ForwardModel,
    conductivity: float | complex | np.ndarray,
    *,
    z_contact: complex | np.ndarray | None = None,
    node_voltages: bool = False,
) -> ForwardResult:
    """Solve the complete-electrode-model forward problem for every current pattern.

    Repeated calls on the same model object reuse its conductivity-independent system
    (gradients, sparsity pattern, electrode blocks) and the symbolic analysis, so only the
    numeric factorisation and the solves are paid again; that holds for new real contact
    impedances too (``z_contact``), which keep the sparsity pattern.  Simulating many
    samples on one mesh is a loop of ``forward`` calls on one model object.  With MKL
    PARDISO installed, the first call analyses with PARDISO and later real-valued calls
    refactorise with that analysis (complex values, ``node_voltages=True`` and reading
    ``.node_voltages`` use CHOLMOD); a model that stores a fill-reducing ordering
    (:func:`with_fill_order`; ``thoraxmesh build`` writes one into its model files) skips
    PARDISO's reordering, most of a one-shot solve's analysis.

    Parameters
    ----------
    model : ForwardModel
        Mesh, electrodes and stimulation.
    conductivity : scalar or ndarray of shape (n_elems,) or (n_coarse,)
        S/m. A per-coarse-element vector is mapped through ``model.coarse2fine``.
    z_contact : complex or ndarray of shape (n_elec,) or (n_cem,), optional
        Contact impedances (ohm m^2) used instead of the electrodes' ``z_contact``: one for
        all CEM electrodes, one per electrode (point electrodes' values ignored) or one per
        CEM electrode.
    node_voltages : bool
        Solve the node voltages now, with the same factorisation.  Without, and when every
        electrode is a CEM electrode, the measurements are computed from the electrode
        block of the inverse and ``.node_voltages`` is solved when first read (a second
        factorisation if the first solve of the model used MKL PARDISO, or if the model
        was solved again in between): pass ``True`` when the fields will be used.

    Returns
    -------
    ForwardResult
        ``.meas`` (EIDORS order), ``.node_voltages`` (nodes x patterns), ...

    Raises
    ------
    ModelError
        Inconsistent electrodes or stimulation (net current, floating electrode, ...), or
        a ``z_contact`` of the wrong size or without a positive real part.
    ConductivityError
        Wrong size or non-positive conductivity.

    Examples
    --------
    A 1 x 1 x 1 m cube of 1 S/m between two plate electrodes has 1 ohm plus contact:

    >>> from solver.examples import cube_resistor
    >>> r = forward(cube_resistor(z_contact=0.5), 1.0)
    >>> round(float(r.meas[0]), 9)
    2.0
    """
    sigma = element_conductivity(model, conductivity)
    check_stimulation(model)
    early: dict = {}
    hook = None if node_voltages else _early_analysis(model, sigma, z_contact, early)
    sys = cem_system(model, on_pattern=hook)
    n, k = model.n_nodes, sys.n_cem
    currents = model.stim_matrix
    if k == 0 or k != model.n_elec or node_voltages:
        # point electrodes put current into node rows: the full solve is needed anyway
        v, _ = solve_fields(model, sigma, currents, z_contact=z_contact)
        nodes: np.ndarray | _NodeVoltages = v[:n]
        v_cem = v[n:]
        v_el = np.asarray(sys.n2e @ v)
    else:
        t0 = time.perf_counter()
        cem_data = None if z_contact is None else sys.contact_data(z_contact)
        kept = _kept_factor(sys, sigma, cem_data)
        upper = None if kept is not None else sys.upper_data(sigma, cem_data)
        real = kept is not None or not np.iscomplexobj(upper)
        first = sys.symbolic.symbolic is None and not sys.recent.get("solved")
        sys.recent["solved"] = True
        if kept is not None:
            # the same matrix was factorised already (figures, simulated frames, Jacobian)
            f, method = kept, f"{kept.method}, kept"
            v_cem = cem_transfer_impedance(f, k) @ np.asarray(currents)
        elif first and real and pardiso.available():
            # First solve of this pattern: MKL PARDISO's analysis + factorisation returns
            # the Schur complement of the electrode unknowns, measured cheaper than
            # CHOLMOD's AMD analysis, its larger factor and the half solves.
            analysis = early.get("analysis")
            if analysis is not None:
                ps = analysis.result()
            else:
                ps = _pardiso_analysis(
                    sys.upper_indptr, sys.upper_indices, k, stored_ordering(model)
                )
            v_cem = _pardiso_electrode_voltages(ps, upper, currents)
            f, method = None, "pardiso"
            sys.recent["one_shot"] = True
            sys.recent["pardiso"] = ps
        elif real and (ps := sys.recent.get("pardiso")) is not None and pardiso.available():
            # Later solves of a pattern PARDISO has analysed: its numeric factorisation
            # alone, measured ~2x faster than CHOLMOD's with its METIS analysis kept.
            v_cem = _pardiso_electrode_voltages(ps, upper, currents)
            f, method = None, "pardiso, analysis kept"
        else:
            a = sys.matrix_from_upper(upper)
            if sys.recent.pop("one_shot", False) and real and HAVE_CHOLMOD:
                # refactorised after a one-shot: straight to the reusable METIS analysis
                sys.symbolic.symbolic = _metis_analysis(sys, a)
            f = factorize(a, cache=sys.symbolic)
            _keep_factor(sys, sigma, cem_data, f)
            method = f.method
            # Currents enter the CEM unknowns only: their voltages need the transfer
            # impedance alone (half of k solves); node voltages are solved when read.
            v_cem = cem_transfer_impedance(f, k) @ np.asarray(currents)
        sys.recent["factor"] = f  # what the result's node voltages will reuse
        nodes = _NodeVoltages(model, sigma, z_contact, f)
        log.info(
            "electrode voltages of %d unknowns (%s) in %.3f s",
            sys.n_reduced,
            method,
            time.perf_counter() - t0,
        )
        v_el = np.asarray(sys.n2e[:, n:] @ v_cem)
    meas = sys.v2meas @ v_el.reshape(-1, order="F")
    return ForwardResult(
        meas=np.asarray(meas).ravel(),
        elec_voltages=v_el,
        cem_voltages=v_cem,
        sigma=sigma,
        model=model,
        _nodes=nodes,
    )


def sensitivity(
    model: ForwardModel,
    conductivity: float | complex | np.ndarray,
    drive: Sequence[int],
    pickup: Sequence[int],
    *,
    density: bool = False,
) -> np.ndarray:
    """Sensitivity of one tetrapolar measurement to each element (paper eq. 11).

    ``d(V_m - V_n) / d sigma_k = - integral over element k of grad u_CC . grad u_PU``,
    with ``u_CC`` the field for 1 A driven into electrode ``drive[0]`` and out of
    ``drive[1]``, and ``u_PU`` the reciprocal field for 1 A into ``pickup[0]`` and out of
    ``pickup[1]``.  Equal to the Jacobian row of that measurement.

    Parameters
    ----------
    model : ForwardModel
    conductivity : scalar or ndarray
        As in :func:`forward`.
    drive, pickup : pair of int
        0-based electrode indices (source, sink) and (+, -).
    density : bool
        Divide by element volume (sensitivity per m^3, for plots).

    Returns
    -------
    ndarray of shape (n_elems,)
        V per (S/m), or V m^-3 per (S/m) with ``density``.
    """
    sigma = element_conductivity(model, conductivity)
    n_elec = model.n_elec
    cur = np.zeros((n_elec, 2))
    for col, (p, q) in enumerate((drive, pickup)):
        if not (0 <= p < n_elec and 0 <= q < n_elec) or p == q:
            raise ModelError(f"electrode pair ({p}, {q}) invalid for {n_elec} electrodes")
        cur[p, col], cur[q, col] = 1.0, -1.0
    v, _ = solve_fields(model, sigma, cur)
    pat = cem_system(model).pattern
    u = v[: model.n_nodes][model.elems]  # (m, k, 2)
    g = np.einsum("mkd,mks->mds", pat.grads, u)
    s = -np.einsum("md,md->m", g[:, :, 0], g[:, :, 1])
    return s if density else s * pat.vol
