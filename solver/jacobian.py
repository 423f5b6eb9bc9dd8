"""Adjoint Jacobian of the measurements with respect to element conductivity.

EIDORS ``jacobian_adjoint``: ``J[r, k] = -u_r^T (dE/dsigma_k) v_s``, where ``v_s`` is the
field of current pattern ``s`` and ``u_r`` the adjoint field of measurement ``r`` (its
measurement pattern driven as a current).  Both are combinations of the ``n_elec``
electrode fields ``Z = E^-1 N2E^T`` (one factorisation, ``n_elec`` solves), so

    J[r, c] = - M_r^T  H_c  S_s,     H_c = Z^T K_c Z   (n_elec x n_elec),

with ``K_c = sum_k c2f[k, c] K_k`` the unit-conductivity stiffness of parameter ``c``
(a fine element, or a coarse element of a dual model).  ``H_c`` is computed for all
parameters by batched dense products: from the P1 gradients when parameters are fine
elements, else from each coarse element's dense local stiffness on the fine nodes it
touches (precomputed once per model).  ``S`` (current patterns) and ``M_r`` (measurement
patterns) enter through two matrix products per block of parameters.
"""

from __future__ import annotations

import logging
import time
import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from solver.forward import cem_system, element_conductivity, solve_fields
from solver.model import ForwardModel
from solver.sorting import stable_argsort, unique_inverse
from solver.stim import check_stimulation

log = logging.getLogger(__name__)

__all__ = [
    "CoarsePlan",
    "PairJacobian",
    "electrode_fields",
    "jacobian",
    "n_parameters",
    "pair_jacobian",
    "pair_patterns",
]

_PLANS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_BLOCK_BYTES = 64 * 2**20  # working memory per parameter block


@dataclass(frozen=True, eq=False)
class CoarsePlan:
    """Dense per-parameter stiffness blocks of a dual model (conductivity independent).

    Parameters are grouped in buckets of equal padded node count ``n``; bucket ``b`` holds
    ``params[b]`` (coarse indices), ``nodes[b]`` (``(B, n)`` fine node indices, padding
    points at node 0 with zero stiffness) and ``k[b]`` (``(B, n, n)`` local matrices).
    """

    params: tuple[np.ndarray, ...]
    nodes: tuple[np.ndarray, ...]
    k: tuple[np.ndarray, ...]
    n_params: int

    @classmethod
    def build(cls, model: ForwardModel) -> CoarsePlan:
        """Lift every fine element's stiffness onto the coarse elements it overlaps."""
        t0 = time.perf_counter()
        c2f = sp.coo_matrix(model.coarse2fine)
        local = cem_system(model).pattern.local  # (m, k, k), unit conductivity
        kk = local.shape[1]
        n = model.n_nodes
        fine, coarse, w = c2f.row, c2f.col.astype(np.int64), c2f.data
        # lifted nodes (coarse, fine node), sorted by coarse element
        nodes = model.elems[fine]  # (nnz, kk)
        key = (np.repeat(coarse, kk) * n + nodes.ravel()).astype(np.int64)
        uniq, inv = unique_inverse(key, c2f.shape[1] * n)
        inv = inv.reshape(-1, kk)
        pc, pn = uniq // n, uniq % n
        counts = np.bincount(pc, minlength=c2f.shape[1])
        start = np.cumsum(counts) - counts
        loc = inv - start[coarse][:, None]  # local index of each lifted node
        pad = np.maximum(4, -(-counts // 4) * 4)  # pad to a multiple of 4 nodes
        pad[counts == 0] = 0
        sizes = np.unique(pad[pad > 0])
        bucket = np.searchsorted(sizes, pad)  # bucket of every coarse element
        # slot of every coarse element within its bucket
        order_c = stable_argsort(bucket, sizes.size)
        first = np.searchsorted(bucket[order_c], np.arange(sizes.size))
        slot = np.empty(c2f.shape[1], dtype=np.int64)
        slot[order_c] = np.arange(order_c.size) - first[bucket[order_c]]
        # lifted nodes -> (bucket, slot, position); entries (nnz, kk) likewise
        lb = bucket[pc]
        lpos = np.arange(pc.size) - start[pc]
        eb = bucket[coarse]
        e_order = stable_argsort(eb, sizes.size)
        e_first = np.searchsorted(eb[e_order], np.arange(sizes.size + 1))
        l_order = stable_argsort(lb, sizes.size)
        l_first = np.searchsorted(lb[l_order], np.arange(sizes.size + 1))
        params, node_b, k_b = [], [], []
        for bi, size in enumerate(sizes):
            members = order_c[first[bi] : first[bi] + int(np.sum(bucket == bi))]
            bn = np.zeros((members.size, size), dtype=np.int64)
            li = l_order[l_first[bi] : l_first[bi + 1]]
            bn[slot[pc[li]], lpos[li]] = pn[li]
            ei = e_order[e_first[bi] : e_first[bi + 1]]
            sl = slot[coarse[ei]]
            lo = loc[ei]
            vals = (w[ei, None, None] * local[fine[ei]]).ravel()
            flat = (sl[:, None, None] * size + lo[:, :, None]) * size + lo[:, None, :]
            kb = np.bincount(flat.ravel(), vals, minlength=members.size * size * size)
            params.append(members)
            node_b.append(bn)
            k_b.append(kb.reshape(members.size, size, size))
        log.info(
            "coarse Jacobian plan: %d parameters, %d lifted nodes, %d buckets in %.3f s",
            c2f.shape[1],
            uniq.size,
            len(params),
            time.perf_counter() - t0,
        )
        return cls(tuple(params), tuple(node_b), tuple(k_b), int(c2f.shape[1]))


def _plan(model: ForwardModel) -> CoarsePlan:
    plan = _PLANS.get(model)
    if plan is None:
        plan = CoarsePlan.build(model)
        _PLANS[model] = plan
    return plan


def electrode_fields(model: ForwardModel, sigma: np.ndarray) -> np.ndarray:
    """Node fields for 1 A into each electrode, ``(n_total, n_elec)`` (ground at zero)."""
    v, _ = solve_fields(model, sigma, np.eye(model.n_elec))
    return v


def _pair_index(ne: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unordered electrode pairs ``(iu, ju)`` with ``iu <= ju`` and the lookup table."""
    iu, ju = np.triu_indices(ne)
    table = np.empty((ne, ne), dtype=np.int64)
    table[iu, ju] = np.arange(iu.size)
    table[ju, iu] = np.arange(iu.size)
    return iu, ju, table


def _pair_combination(model: ForwardModel, full: bool = False) -> sp.csr_matrix:
    """Sparse ``A`` with ``J = A @ P.T``: measurement rows from electrode-pair blocks.

    ``J[r, c] = -M_r^T H_c S_s`` and ``H_c`` is symmetric, so each term
    ``M_r[e] S_s[e'] H_c[e, e']`` lands on the unordered pair ``(e, e')``; with ``full``
    the columns are all ``n_elec**2`` ordered pairs ``e * n_elec + e'`` instead.
    """
    ne = model.n_elec
    if full:
        table = np.arange(ne * ne).reshape(ne, ne)
    else:
        _, _, table = _pair_index(ne)
    s_mat = model.stim_matrix
    rows, cols, vals = [], [], []
    r0 = 0
    for j, st in enumerate(model.stimulation):
        m = st.meas_pattern.tocoo()
        nz = np.flatnonzero(s_mat[:, j])
        for e2 in nz:
            rows.append(m.row + r0)
            cols.append(table[m.col, e2])
            vals.append(-m.data * s_mat[e2, j])
        r0 += m.shape[0]
    cat = np.concatenate
    data = cat(vals) if vals else np.zeros(0)
    return sp.csr_matrix(
        (data, (cat(rows) if rows else [], cat(cols) if cols else [])),
        shape=(model.n_meas, ne * ne if full else ne * (ne + 1) // 2),
    )


@dataclass(frozen=True, eq=False)
class PairJacobian:
    """The Jacobian in factored form ``J = a @ p_t.T``.

    Attributes
    ----------
    p_t : ndarray of shape (n_params, n_pairs)
        ``H_c[e, e'] = Z_e^T K_c Z_e'`` for every unordered electrode pair (``e <= e'``):
        the sensitivity of the transfer impedances, which all measurements combine.
    a : csr_matrix of shape (n_meas, n_pairs)
        Measurement and current patterns (EIDORS sign; divided by ``vh`` when the model
        normalises measurements).
    vh : ndarray of shape (n_meas,)
        Measurements at the linearisation point.
    """

    p_t: np.ndarray
    a: sp.csr_matrix
    vh: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_meas, n_params)`` of the Jacobian."""
        return (self.a.shape[0], self.p_t.shape[0])

    def dense(self) -> np.ndarray:
        """The Jacobian as an array of shape (n_meas, n_params)."""
        return np.asarray(self.a @ self.p_t.T)


def _blocks(model: ForwardModel, zn: np.ndarray):
    """Yield (params, H block flattened to shape (B, n_elec**2)) over all parameters."""
    ne = model.n_elec
    if model.coarse2fine is None:
        pat = cem_system(model).pattern
        gt = np.swapaxes(pat.grads, 1, 2)  # (m, d, k)
        step = max(1, _BLOCK_BYTES // (8 * 3 * ne * ne))
        for lo in range(0, model.n_elems, step):
            hi = min(model.n_elems, lo + step)
            gz = np.matmul(gt[lo:hi], zn[model.elems[lo:hi]])  # (B, d, e)
            h = np.matmul(np.swapaxes(gz, 1, 2) * pat.vol[lo:hi, None, None], gz)
            yield slice(lo, hi), h.reshape(hi - lo, ne * ne)
        return
    plan = _plan(model)
    for params, nodes, kb in zip(plan.params, plan.nodes, plan.k, strict=True):
        size = nodes.shape[1]
        step = max(1, _BLOCK_BYTES // (8 * (2 * ne * ne + 2 * size * ne)))
        for lo in range(0, params.size, step):
            hi = min(params.size, lo + step)
            zc = zn[nodes[lo:hi]]  # (B, n, e)
            h = np.matmul(np.swapaxes(zc, 1, 2), np.matmul(kb[lo:hi], zc))  # (B, e, e)
            yield params[lo:hi], h.reshape(hi - lo, ne * ne)


def _setup(model: ForwardModel, conductivity, full: bool = False, normalize: bool | None = None):
    sigma = element_conductivity(model, conductivity)
    check_stimulation(model)
    sys = cem_system(model)
    z = electrode_fields(model, sigma)
    v_el = np.asarray(sys.n2e @ (z @ model.stim_matrix))
    vh = np.asarray(sys.v2meas @ v_el.reshape(-1, order="F")).ravel()
    a = _pair_combination(model, full)
    if model.normalize_measurements if normalize is None else normalize:
        a = sp.csr_matrix(sp.diags(1.0 / vh) @ a)
    return z[: model.n_nodes], a, vh


def pair_patterns(
    model: ForwardModel,
    conductivity: float | complex | np.ndarray = 1.0,
    *,
    normalize: bool | None = None,
) -> tuple[sp.csr_matrix, np.ndarray]:
    """``a`` and ``vh`` of :func:`pair_jacobian` without the sensitivities.

    They need no ``coarse2fine``: a build calls this on the forward model while the map is
    still being made, which leaves the factorisation at ``conductivity`` in the model's
    CEM system for the Jacobian of the dual model (:func:`solver.forward.cem_system`).

    Parameters
    ----------
    model, conductivity, normalize
        As for :func:`pair_jacobian`.

    Returns
    -------
    a : csr_matrix of shape (n_meas, n_pairs)
    vh : ndarray of shape (n_meas,)

    Examples
    --------
    >>> from solver.examples import cube_resistor
    >>> a, vh = pair_patterns(cube_resistor())
    >>> a.shape == (1, 3), vh.shape
    (True, (1,))
    """
    _, a, vh = _setup(model, conductivity, normalize=normalize)
    return a, vh


def n_parameters(model: ForwardModel) -> int:
    """Number of Jacobian columns: coarse elements of a dual model, else elements."""
    return model.n_elems if model.coarse2fine is None else int(model.coarse2fine.shape[1])


def pair_jacobian(
    model: ForwardModel,
    conductivity: float | complex | np.ndarray = 1.0,
    *,
    normalize: bool | None = None,
) -> PairJacobian:
    """The Jacobian in factored form (see :class:`PairJacobian`), for reconstruction.

    Parameters and conventions as :func:`jacobian`; ``normalize`` overrides
    ``model.normalize_measurements`` (absolute imaging uses raw voltages).
    """
    t0 = time.perf_counter()
    zn, a, vh = _setup(model, conductivity, normalize=normalize)
    t1 = time.perf_counter()
    iu, ju, _ = _pair_index(model.n_elec)
    upper = iu * model.n_elec + ju
    p_t = np.zeros((n_parameters(model), upper.size), dtype=zn.dtype)
    for cols, blk in _blocks(model, zn):
        p_t[cols] = np.take(blk, upper, axis=1)
    log.info(
        "pair Jacobian %s: solves %.3f s, products %.3f s",
        p_t.shape,
        t1 - t0,
        time.perf_counter() - t1,
    )
    return PairJacobian(p_t, a, vh)


def jacobian(model: ForwardModel, conductivity: float | complex | np.ndarray = 1.0) -> np.ndarray:
    """Sensitivity of every measurement to every element conductivity (EIDORS sign).

    Parameters
    ----------
    model : ForwardModel
        With ``coarse2fine`` for a dual model: columns are then coarse elements.
    conductivity : scalar or ndarray of shape (n_elems,) or (n_coarse,)
        Linearisation point, S/m (as in :func:`solver.forward`).

    Returns
    -------
    ndarray of shape (n_meas, n_elems) or (n_meas, n_coarse)
        ``dV / dsigma`` in V per S/m, rows in EIDORS measurement order; divided by the
        background measurements when ``model.normalize_measurements``.

    Examples
    --------
    >>> from solver.examples import cube_resistor
    >>> J = jacobian(cube_resistor(), 1.0)
    >>> J.shape, round(float(J.sum()), 9)   # d(1/sigma)/d sigma = -1 for the whole cube
    ((1, 48), -1.0)
    """
    t0 = time.perf_counter()
    zn, a, _ = _setup(model, conductivity)
    t1 = time.perf_counter()
    iu, ju, _ = _pair_index(model.n_elec)
    upper = iu * model.n_elec + ju
    out_t = None
    for cols, blk in _blocks(model, zn):
        pb = np.take(blk, upper, axis=1)  # symmetric blocks: unordered pairs suffice
        if out_t is None:
            dt = np.result_type(pb, a.dtype)
            out_t = np.empty((n_parameters(model), model.n_meas), dtype=dt)
        out_t[cols] = (a @ pb.T).T
    log.info(
        "Jacobian %d x %d: solves %.3f s, products %.3f s",
        model.n_meas,
        out_t.shape[0],
        t1 - t0,
        time.perf_counter() - t1,
    )
    return out_t.T
