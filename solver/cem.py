"""Complete electrode model (CEM) system matrix, with EIDORS's electrode semantics.

EIDORS (``fwd_model_parameters``, ``system_mat_fields``, ``find_electrode_bdy``) decides
per electrode:

* non-empty ``faces``: a CEM electrode on exactly those faces;
* a single node: a point electrode (current enters at that node);
* several nodes: the boundary faces whose nodes all belong to the electrode make it a CEM
  electrode; if no face is complete the nodes form a "set of point electrodes" weighted by
  the boundary area around each node (a third of the touching face areas in 3D, half in
  2D); a mix of complete faces and stray nodes is an error.

Each CEM electrode adds one unknown (its voltage) after the FEM nodes, in electrode order.
With face mass matrix ``M_f = |f| (1 + delta_ij) / (k (k + 1))`` (``k`` nodes per face)
the contact term adds ``M_f / z`` to the node block, ``-|f| / (k z)`` between a face node
and the electrode unknown and ``|f| / z`` on the electrode diagonal.  The ground node's row
and column are removed and its potential is zero.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from solver.assembly import StiffnessPattern
from solver.errors import ModelError
from solver.linsolve import SymbolicCache
from solver.model import ForwardModel
from solver.sorting import run_starts, sorted_unique, stable_argsort
from solver.threads import start_thread
from solver.topology import face_keys

log = logging.getLogger(__name__)

__all__ = ["CemSystem", "ResolvedElectrode", "face_areas", "resolve_electrodes"]


@dataclass(frozen=True, eq=False)
class ResolvedElectrode:
    """How the solver treats one electrode.

    Attributes
    ----------
    kind : str
        ``"cem"`` (faces with contact impedance) or ``"point"`` (node weights).
    faces : ndarray of shape (f, dim)
        Faces of a CEM electrode (empty for point electrodes).
    nodes : ndarray of shape (k,)
        Nodes carrying current: face nodes, or the point node(s).
    weights : ndarray of shape (k,)
        For point electrodes the share of the current at each node (sums to one).
    z_contact : complex
        Contact impedance (CEM only), ohm m^2 (ohm m in 2D).
    """

    kind: str
    faces: np.ndarray
    nodes: np.ndarray
    weights: np.ndarray
    z_contact: complex


def face_areas(nodes: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of boundary triangles (3D) or length of boundary segments (2D).

    Examples
    --------
    >>> float(face_areas(np.eye(3), np.array([[0, 1, 2]]))[0])
    0.8660254037844386
    """
    xyz = np.asarray(nodes, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    if xyz.shape[1] == 2:
        return np.linalg.norm(xyz[:, 1] - xyz[:, 0], axis=1)
    if xyz.shape[2] == 2:  # should not happen: a 3-node face in a 2D model
        raise ModelError("3-node faces in a 2D model")
    return 0.5 * np.linalg.norm(np.cross(xyz[:, 1] - xyz[:, 0], xyz[:, 2] - xyz[:, 0]), axis=1)


def resolve_electrodes(model: ForwardModel) -> list[ResolvedElectrode]:
    """Classify every electrode as EIDORS does (see the module docstring).

    Raises
    ------
    ModelError
        For faces not on the boundary, a mix of complete faces and stray nodes, electrode
        nodes no element uses (a floating electrode), or a non-finite / zero contact
        impedance.
    """
    n = model.n_nodes
    bdy = model.boundary
    used = np.zeros(n, dtype=bool)
    used[model.elems.ravel()] = True
    on_bdy = _faces_on_boundary(model)
    out = []
    for i, e in enumerate(model.electrodes):
        label = f"electrode {i + 1}" + (f" ({e.name})" if e.name else "")
        if not np.all(used[e.nodes]):
            bad = e.nodes[~used[e.nodes]]
            raise ModelError(
                f"{label} is floating: node(s) {bad[:5].tolist()} belong to no element; "
                "place electrodes on mesh nodes of the boundary"
            )
        z = complex(e.z_contact)
        if e.faces.size:
            faces = e.faces
            hit = on_bdy[i]
            if not np.all(hit):
                k = np.flatnonzero(~hit)
                raise ModelError(
                    f"{label}: {k.size} of its {len(faces)} faces are not boundary faces "
                    f"(first: nodes {faces[k[0]].tolist()}); electrode faces must lie on "
                    "the model boundary"
                )
            out.append(_cem(label, faces, z))
            continue
        nodes = np.unique(e.nodes)
        if nodes.size == 1:
            out.append(ResolvedElectrode("point", _empty_faces(model), nodes, np.ones(1), 0j))
            continue
        in_elec = np.zeros(n, dtype=bool)
        in_elec[nodes] = True
        complete = np.all(in_elec[bdy], axis=1) if bdy.size else np.zeros(0, bool)
        if np.any(complete):
            faces = bdy[complete]
            stray = np.setdiff1d(nodes, faces.ravel())
            if stray.size:
                raise ModelError(
                    f"{label} mixes {int(complete.sum())} complete boundary faces with "
                    f"{stray.size} stray node(s) (e.g. node {stray[0]}); EIDORS cannot model "
                    "this either: list only nodes of whole boundary faces, or give faces"
                )
            out.append(_cem(label, faces, z))
            continue
        # A set of point electrodes weighted by the boundary area around each node.
        touches = np.isin(bdy, nodes)
        areas = face_areas(model.nodes, bdy)
        rows, cols = np.nonzero(touches)
        node_area = np.zeros(n)
        np.add.at(node_area, bdy[rows, cols], areas[rows])
        w = node_area[nodes] / bdy.shape[1]
        if w.sum() == 0:
            raise ModelError(
                f"{label}: its {nodes.size} nodes touch no boundary face (zero surface "
                "area); is the boundary correct?"
            )
        out.append(ResolvedElectrode("point", _empty_faces(model), nodes, w / w.sum(), 0j))
    return out


def _faces_on_boundary(model: ForwardModel) -> list[np.ndarray]:
    """Per electrode, whether each of its faces is a boundary face (empty without faces).

    One key sort and one ``searchsorted`` for the faces of all electrodes together.
    """
    counts = [len(e.faces) if e.faces.size else 0 for e in model.electrodes]
    if not any(counts):
        return [np.zeros(0, dtype=bool) for _ in counts]
    n = model.n_nodes
    bdy = model.boundary
    faces = np.concatenate([e.faces for e, c in zip(model.electrodes, counts, strict=True) if c])
    if bdy.size:
        sorted_keys = np.sort(face_keys(bdy, n))
        keys = face_keys(faces, n)
        pos = np.minimum(np.searchsorted(sorted_keys, keys), sorted_keys.size - 1)
        hit = sorted_keys[pos] == keys
    else:
        hit = np.zeros(len(faces), dtype=bool)
    return np.split(hit, np.cumsum(counts)[:-1])


def _empty_faces(model: ForwardModel) -> np.ndarray:
    return np.zeros((0, model.dim), dtype=np.int64)


def _cem(label: str, faces: np.ndarray, z: complex) -> ResolvedElectrode:
    # a real part <= 0 makes the system indefinite ("not positive definite" much later)
    if not np.isfinite(z) or z.real <= 0:
        raise ModelError(
            f"{label}: contact impedance z_contact={z} must be finite with a positive real "
            "part, in ohm m^2 (use a single-node point electrode for an ideal contact)"
        )
    return ResolvedElectrode("cem", faces, sorted_unique(faces), np.zeros(0), z)


@dataclass(frozen=True, eq=False)
class CemSystem:
    """Everything about a model's linear system that does not depend on conductivity.

    Unknowns are the FEM nodes followed by one voltage per CEM electrode (``n_total``);
    the ground node is removed in the *reduced* numbering used for the matrix.  The
    matrix is symmetric and assembled as its upper triangle (diagonal included) in CSR
    order, which is what MKL PARDISO takes as it is; the full CSR pattern (for CHOLMOD and
    SuperLU) is made from it when first needed.

    Attributes
    ----------
    pattern : StiffnessPattern
        Element gradients, volumes and local matrices.
    n_nodes, n_cem, n_total : int
        FEM nodes, CEM electrodes, all unknowns.
    keep : ndarray of shape (n_total - 1,)
        Full index of every reduced unknown.
    n2e : csr_matrix of shape (n_elec, n_total)
        Electrode voltage = ``n2e @ v`` (EIDORS ``N2E``); currents are ``n2e.T @ I``.
    v2meas : csr_matrix of shape (n_meas, n_elec * n_stim)
        Stacked measurement patterns acting on the electrode voltages, pattern-major.
    upper_indptr, upper_indices : ndarray
        CSR pattern of the upper triangle of the reduced matrix (sorted columns, the
        diagonal first in each row); its ``n_upper`` entries are the *upper entries*.
    elem_slot : ndarray of shape (pattern.local_upper_t.size,)
        Upper entry each local entry adds to, in the order of ``pattern.local_upper_t``
        (entry-major); ``n_upper`` for those in the ground's row or column (dropped).
    cem_data : ndarray of shape (n_upper,)
        Contact-impedance part of the upper entries for the model's impedances.
    cem_unit : csr_matrix of shape (n_upper, n_cem)
        The same per CEM electrode for unit impedance (``cem_data = cem_unit @ (1/z)``).
    indptr, indices : ndarray
        CSR (= CSC) pattern of the full reduced matrix (made at first use).
    full_from_upper : ndarray of shape (nnz,)
        Upper entry of every full CSR data position (made at first use).
    symbolic : SymbolicCache
        The symbolic factorisation of the pattern, made by the first solve and reused.
    recent : dict
        The latest factorisation made by :func:`solver.forward.forward` (key ``"factor"``),
        kept so that its result can solve its node voltages later without refactorising.
    """

    pattern: StiffnessPattern
    electrodes: tuple[ResolvedElectrode, ...]
    n_nodes: int
    n_cem: int
    n_total: int
    gnd: int
    keep: np.ndarray
    upper_indptr: np.ndarray
    upper_indices: np.ndarray
    elem_slot: np.ndarray
    cem_data: np.ndarray
    n2e: sp.csr_matrix
    v2meas: sp.csr_matrix
    cem_unit: sp.csr_matrix
    symbolic: SymbolicCache = field(default_factory=SymbolicCache, repr=False)
    recent: dict = field(default_factory=dict, repr=False)

    @property
    def n_upper(self) -> int:
        """Stored entries of the upper triangle (diagonal included)."""
        return int(self.upper_indices.size)

    @property
    def n_reduced(self) -> int:
        """Size of the system matrix once the ground node is removed."""
        return self.n_total - 1

    @property
    def local_upper(self) -> np.ndarray:
        """``pattern.local_upper``: unit-conductivity local upper triangles, ``(m, 10)``."""
        return self.pattern.local_upper

    @cached_property
    def _full(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(indptr, indices, full_from_upper)`` of the full matrix, from the upper CSR."""
        nr = self.n_reduced
        ip, ix = self.upper_indptr, self.upper_indices
        rows = np.repeat(np.arange(nr, dtype=np.int64), np.diff(ip))
        ids = np.arange(ix.size, dtype=np.int64)
        off = ix != rows
        # every off-diagonal upper entry (r, c) also stands for its mirror (c, r)
        fr = np.concatenate([rows, ix[off]])
        fc = np.concatenate([ix, rows[off]])
        order = stable_argsort(fr * nr + fc, nr * nr)
        indptr = np.zeros(nr + 1, dtype=np.int64)
        np.cumsum(np.bincount(fr, minlength=nr), out=indptr[1:])
        return indptr, fc[order], np.concatenate([ids, ids[off]])[order]

    @property
    def indptr(self) -> np.ndarray:
        """Full CSR (= CSC) row pointers of the reduced matrix."""
        return self._full[0]

    @property
    def indices(self) -> np.ndarray:
        """Full CSR (= CSC) column indices of the reduced matrix (sorted in each row)."""
        return self._full[1]

    @property
    def full_from_upper(self) -> np.ndarray:
        """Upper entry of every full CSR data position."""
        return self._full[2]

    @classmethod
    def build(
        cls,
        model: ForwardModel,
        *,
        on_pattern: Callable[[int, np.ndarray, np.ndarray], object] | None = None,
        background: bool = False,
    ) -> CemSystem:
        """Resolve electrodes and precompute the sparse structure of ``model``.

        Parameters
        ----------
        model : ForwardModel
        on_pattern : callable, optional
            Called as ``on_pattern(n_cem, upper_indptr, upper_indices)`` as soon as the
            sparsity pattern is known and before the element matrices are computed, e.g.
            to start a symbolic analysis in another thread meanwhile.
        background : bool
            Compute the element gradients and local matrices in a helper thread beside
            the pattern (numpy releases the GIL in their loops): for a one-shot solve on
            two cores.  Same results; the default keeps everything in the calling thread.

        Raises
        ------
        ModelError
            Degenerate elements, unused nodes, a model in unconnected pieces, or bad
            electrodes (see :func:`resolve_electrodes`).
        """
        elems = np.asarray(model.elems, dtype=np.int64)
        # the element matrices need the geometry alone
        local = start_thread(_element_matrices, model.nodes, elems) if background else None
        elecs = tuple(resolve_electrodes(model))
        n = model.n_nodes
        cem = [e for e in elecs if e.kind == "cem"]
        n_cem = len(cem)
        n_total = n + n_cem
        full2red = np.arange(n_total, dtype=np.int64)
        full2red[model.gnd_node] = -1
        full2red[model.gnd_node + 1 :] -= 1
        keep = np.flatnonzero(full2red >= 0)
        nr = n_total - 1

        # Contact triplets of all CEM electrodes at once, for z = 1 (column: which electrode);
        # the matrix entries are these divided by the electrode's contact impedance.
        cr, cc, cv, ccol = _contact_triplets(model, cem, n)

        # Upper entries of the matrix: the diagonal and every node pair (lo < hi) that an
        # element or a contact couples.  Off-diagonal pairs get the key lo * nr + hi, so
        # their sorted unique keys are the upper triangle in CSR order; a pair in the
        # ground's row or column gets the key nr * nr, which sorts last and is dropped.
        k = elems.shape[1]
        iu, ju = np.triu_indices(k)
        on_diag = iu == ju
        offd = np.flatnonzero(~on_diag)
        drop = nr * nr
        # int32 keys when they fit: numpy's SIMD sort is ~3x faster on them than on int64
        kdt = np.int32 if drop < np.iinfo(np.int32).max else np.int64
        red_t = full2red.astype(kdt)[elems.T]  # (k, m): each corner's unknown, -1 the ground
        m = red_t.shape[1]
        keys = np.empty((offd.size * m + cr.size), dtype=kdt)
        key_el = keys[: offd.size * m].reshape(offd.size, m)
        for q, p in enumerate(offd):
            a, b = red_t[iu[p]], red_t[ju[p]]
            lo = np.minimum(a, b)
            np.maximum(a, b, out=key_el[q])
            key_el[q] += lo * nr
            key_el[q, lo < 0] = drop
        rc, cc_ = full2red[cr], full2red[cc]
        clo, chi = np.minimum(rc, cc_), np.maximum(rc, cc_)
        cdiag = clo == chi
        keys[key_el.size :] = np.where(cdiag | (clo < 0), drop, clo * nr + chi)
        # the sorted keys alone give the pattern; the sorting permutation (for the slots
        # of each element entry) is made after the pattern is handed to on_pattern
        sorted_keys = np.sort(keys)
        starts = np.flatnonzero(run_starts(sorted_keys))
        ekeys = sorted_keys[starts].astype(np.int64)
        if ekeys.size and ekeys[-1] == drop:
            ekeys = ekeys[:-1]
        n_edge = ekeys.size
        nu = nr + n_edge
        elo = ekeys // nr
        upper_indptr = np.zeros(nr + 1, dtype=np.int64)
        np.cumsum(np.bincount(elo, minlength=nr) + 1, out=upper_indptr[1:])
        # upper entry of each unique pair (the diagonals of rows <= lo come before it), and
        # the dropped bin nu for the ground's pairs
        edge_entry = np.append(np.arange(n_edge, dtype=np.int64) + elo + 1, nu)
        upper_indices = np.empty(nu, dtype=np.int64)
        upper_indices[upper_indptr[:-1]] = np.arange(nr)
        upper_indices[edge_entry[:-1]] = ekeys - elo * nr
        if on_pattern is not None:
            # every row holds its diagonal, so PARDISO can analyse the pattern even before
            # the checks below
            on_pattern(n_cem, upper_indptr, upper_indices)

        # the upper entry of every key: of its unique pair, nu for the ground's pairs
        order = stable_argsort(keys, drop + 1)
        slots = np.empty(keys.size, dtype=np.int64)
        # the sorted keys come in runs, one per unique key (the last may be the ground's)
        slots[order] = np.repeat(edge_entry[: starts.size], np.diff(starts, append=keys.size))
        diag_entry = upper_indptr.copy()
        diag_entry[-1] = nu  # index -1: the ground's diagonal, dropped
        elem_slot = np.empty((iu.size, m), dtype=np.int64)
        for p in np.flatnonzero(on_diag):
            np.take(diag_entry, red_t[iu[p]], out=elem_slot[p])
        elem_slot[offd] = slots[: key_el.size].reshape(offd.size, m)
        cslot = np.where(cdiag, diag_entry[clo], slots[key_el.size :])
        used = np.zeros(nr + 1, dtype=bool)
        used[red_t.ravel()] = True  # index -1 (the ground) lands on the spare last bin
        used[clo[cdiag]] = True
        if not np.all(used[:nr]):
            raise ModelError(
                "the system matrix has an empty row: a node is used by no element; "
                "remove unused nodes (EIDORS remove_unused_nodes)"
            )
        _check_connected(upper_indptr, upper_indices, nr, keep, n)

        pattern = _element_matrices(model.nodes, elems) if local is None else local.result()
        ok = cslot < nu
        cem_unit = sp.csr_matrix((cv[ok], (cslot[ok], ccol[ok])), shape=(nu, max(n_cem, 1)))
        z = np.array([e.z_contact for e in cem], dtype=np.complex128)
        cem_data = _contact_data(cem_unit, z)
        n2e = _n2e(elecs, n, n_total)
        v2meas = _v2meas(model)
        log.debug("CEM system: %d nodes, %d CEM electrodes, %d upper entries", n, n_cem, nu)
        return cls(
            pattern=pattern,
            electrodes=elecs,
            n_nodes=n,
            n_cem=n_cem,
            n_total=n_total,
            gnd=int(model.gnd_node),
            keep=keep,
            upper_indptr=upper_indptr,
            upper_indices=upper_indices,
            elem_slot=elem_slot.ravel(),
            cem_data=cem_data,
            n2e=n2e,
            v2meas=v2meas,
            cem_unit=cem_unit,
        )

    def contact_data(self, z_contact: complex | np.ndarray) -> np.ndarray:
        """Contact-impedance part of the matrix data for other contact impedances.

        Parameters
        ----------
        z_contact : complex or ndarray of shape (n_elec,) or (n_cem,)
            Ohm m^2; one value for all CEM electrodes, one per electrode (point electrodes'
            entries ignored) or one per CEM electrode.

        Returns
        -------
        ndarray of shape (n_upper,)
            Replaces :attr:`cem_data`; the sparsity pattern (and so a symbolic
            factorisation) stays the same.

        Raises
        ------
        ModelError
            Wrong size, or a value that is not finite with a positive real part.
        """
        z = np.asarray(z_contact)
        if z.dtype.kind not in "biufc":
            raise ModelError(f"z_contact must be numeric, got dtype {z.dtype}")
        z = z.astype(np.complex128).ravel()
        is_cem = np.array([e.kind == "cem" for e in self.electrodes], dtype=bool)
        if z.size == 1:
            z = np.full(self.n_cem, z[0])
        elif z.size == is_cem.size:
            z = z[is_cem]
        elif z.size != self.n_cem:
            raise ModelError(
                f"z_contact has {z.size} values; give one, one per electrode "
                f"({is_cem.size}) or one per CEM electrode ({self.n_cem})"
            )
        bad = ~(np.isfinite(z) & (z.real > 0))
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise ModelError(
                f"z_contact {z[i]} of CEM electrode {i + 1} must be finite with a positive "
                "real part, in ohm m^2"
            )
        return _contact_data(self.cem_unit, z)

    def upper_data(self, sigma: np.ndarray, cem_data: np.ndarray | None = None) -> np.ndarray:
        """Values of the upper entries (:attr:`upper_indices` order) for ``sigma``.

        Parameters
        ----------
        sigma : ndarray of shape (n_elems,)
            Fine-element conductivity, S/m (complex allowed).
        cem_data : ndarray of shape (n_upper,), optional
            Contact part from :meth:`contact_data` (default: the model's impedances).

        Returns
        -------
        ndarray of shape (n_upper,)
            The upper triangle's CSR data, as MKL PARDISO takes it.
        """
        vals = (self.pattern.local_upper_t * np.asarray(sigma)[None, :]).ravel()
        nu = self.n_upper
        if np.iscomplexobj(vals):
            upper = (
                np.bincount(self.elem_slot, vals.real, nu + 1)[:nu]
                + 1j * np.bincount(self.elem_slot, vals.imag, nu + 1)[:nu]
            )
        else:
            upper = np.bincount(self.elem_slot, vals, nu + 1)[:nu]
        cem = self.cem_data if cem_data is None else cem_data
        if np.iscomplexobj(cem) and not np.iscomplexobj(upper):
            return upper + cem
        upper += cem
        return upper

    def matrix(self, sigma: np.ndarray, cem_data: np.ndarray | None = None) -> sp.csc_matrix:
        """Reduced system matrix (ground removed) for element conductivities ``sigma``.

        Parameters
        ----------
        sigma : ndarray of shape (n_elems,)
            Fine-element conductivity, S/m (complex allowed).
        cem_data : ndarray of shape (n_upper,), optional
            Contact part from :meth:`contact_data` (default: the model's impedances).

        Returns
        -------
        csc_matrix of shape (n_reduced, n_reduced)
            Symmetric (complex symmetric, not Hermitian, when complex).
        """
        return self.matrix_from_upper(self.upper_data(sigma, cem_data))

    def matrix_from_upper(self, upper: np.ndarray) -> sp.csc_matrix:
        """The reduced matrix (as :meth:`matrix`) from its upper entries (:meth:`upper_data`)."""
        data = upper[self.full_from_upper]
        nr = self.n_reduced
        # The matrix is symmetric, so its CSR arrays are also valid CSC arrays.
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(nr, nr))

    def rhs(self, currents: np.ndarray) -> np.ndarray:
        """Reduced right-hand sides for electrode currents ``(n_elec, k)`` (EIDORS ``QQ``)."""
        qq = self.n2e.T @ np.asarray(currents)
        return np.asarray(qq)[self.keep]

    def expand(self, v_reduced: np.ndarray) -> np.ndarray:
        """Full unknown vector(s), ground node set to zero."""
        out = np.zeros((self.n_total, *v_reduced.shape[1:]), dtype=v_reduced.dtype)
        out[self.keep] = v_reduced
        return out


def _element_matrices(nodes: np.ndarray, elems: np.ndarray) -> StiffnessPattern:
    """Gradients, volumes and the entry-major local upper triangles of the elements."""
    pattern = StiffnessPattern.build(nodes, elems, csr=False)
    pattern.local_upper_t  # noqa: B018 - computed now, with the rest of the set-up
    return pattern


def _contact_triplets(
    model: ForwardModel, cem: list[ResolvedElectrode], n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns, values (for z = 1) and CEM electrode of the contact entries.

    One triangle of the symmetric block: the face mass matrix
    ``|f| (1 + delta_ij) / (k (k + 1))`` for local pairs ``i <= j``, ``-|f| / k`` between a
    face node and the electrode unknown (node row only) and ``|f|`` on the electrode
    diagonal.
    """
    if not cem:
        z0 = np.zeros(0, dtype=np.int64)
        return z0, z0, np.zeros(0), z0
    faces = np.concatenate([e.faces for e in cem]).astype(np.int64)
    fe = np.repeat(np.arange(len(cem)), [len(e.faces) for e in cem])
    area = face_areas(model.nodes, faces)
    k = faces.shape[1]
    iu, ju = np.triu_indices(k)
    mass = np.where(iu == ju, 2.0, 1.0) / (k * (k + 1))
    ci = n + np.arange(len(cem))
    rows = [faces[:, iu].ravel(), faces.ravel(), ci]
    cols = [faces[:, ju].ravel(), np.repeat(n + fe, k), ci]
    vals = [(area[:, None] * mass).ravel(), np.repeat(-area / k, k), np.bincount(fe, area)]
    which = [np.repeat(fe, iu.size), np.repeat(fe, k), np.arange(len(cem))]
    return (
        np.concatenate(rows),
        np.concatenate(cols),
        np.concatenate(vals),
        np.concatenate(which),
    )


def _contact_data(cem_unit: sp.csr_matrix, z: np.ndarray) -> np.ndarray:
    """``cem_unit @ (1 / z)``, real when every impedance is."""
    if z.size == 0:
        return np.zeros(cem_unit.shape[0])
    inv_z = 1.0 / np.asarray(z, dtype=np.complex128)
    if not np.any(inv_z.imag):
        return cem_unit @ inv_z.real
    return cem_unit @ inv_z


def _n2e(elecs: tuple[ResolvedElectrode, ...], n: int, n_total: int) -> sp.csr_matrix:
    """Electrode voltage from the unknowns: the CEM unknown, or the point weights."""
    rows, cols, vals = [], [], []
    i_cem = 0
    for i, e in enumerate(elecs):
        if e.kind == "point":
            rows.append(np.full(e.nodes.size, i))
            cols.append(e.nodes)
            vals.append(e.weights)
        else:
            rows.append(np.array([i]))
            cols.append(np.array([n + i_cem]))
            vals.append(np.ones(1))
            i_cem += 1
    if not elecs:
        return sp.csr_matrix((0, n_total))
    return sp.csr_matrix(
        (
            np.concatenate(vals).astype(np.float64),
            (np.concatenate(rows).astype(np.int64), np.concatenate(cols).astype(np.int64)),
        ),
        shape=(len(elecs), n_total),
    )


def _check_connected(indptr, indices, nr, keep, n_nodes) -> None:
    """Every unknown must reach the ground through the mesh or an electrode contact.

    ``indptr, indices`` is the upper triangle's pattern: as a directed graph (edges from
    lower to higher unknowns) its weakly connected components are the matrix's connected
    ones.
    """
    graph = sp.csr_matrix((np.ones(indices.size), indices, indptr), shape=(nr, nr))
    n_comp, labels = connected_components(graph, directed=True, connection="weak")
    if n_comp > 1:
        sizes = np.bincount(labels)
        part = np.flatnonzero(labels != np.argmax(sizes))
        first = int(keep[part[0]])
        what = f"node {first}" if first < n_nodes else f"CEM electrode {first - n_nodes + 1}"
        raise ModelError(
            f"the model falls apart into {n_comp} unconnected pieces ({part.size} unknowns, "
            f"e.g. {what}, are not connected to the rest); such a floating part has no "
            "defined potential - remove it or connect it to the mesh"
        )


def _v2meas(model: ForwardModel) -> sp.csr_matrix:
    """Block matrix applying each pattern's ``meas_pattern`` to its electrode voltages."""
    n_elec = model.n_elec
    pats = [s.meas_pattern for s in model.stimulation]
    if not pats:
        return sp.csr_matrix((0, 0))
    # Stack the CSR arrays directly (row blocks one after the other, column block j for
    # pattern j): sp.block_diag or per-pattern tocoo cost more than the solve here.
    nnz = np.array([m.indptr[-1] for m in pats])
    starts = np.concatenate([[0], np.cumsum(nnz)])
    indptr = np.concatenate([[0]] + [m.indptr[1:] + o for m, o in zip(pats, starts, strict=False)])
    shift = np.repeat(np.arange(len(pats)) * n_elec, nnz)
    indices = np.concatenate([m.indices[: m.indptr[-1]] for m in pats]).astype(np.int64) + shift
    data = np.concatenate([m.data[: m.indptr[-1]] for m in pats])
    n_rows = int(sum(m.shape[0] for m in pats))
    return sp.csr_matrix((data, indices, indptr), shape=(n_rows, n_elec * len(pats)))
