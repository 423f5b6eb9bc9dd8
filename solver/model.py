"""The forward- and inverse-model types that every part of thoraxmesh exchanges.

Conventions, fixed for the whole project:

* indices are 0-based ``int64``; only :mod:`eidors_bridge` sees 1-based EIDORS indices;
* lengths are metres, conductivity S/m, contact impedance ohm m^2 (ohm m in 2D),
  currents ampere;
* ``nodes`` has shape ``(n_nodes, dim)`` with ``dim`` 2 or 3 and ``elems`` has shape
  ``(n_elems, dim + 1)`` (triangles or tetrahedra);
* an electrode is either a set of whole boundary faces (complete electrode model) or a
  single node (point electrode);
* stimulation follows EIDORS: one :class:`Stimulation` per current pattern, each with its own
  measurement matrix; measurements are stacked pattern after pattern.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from solver.errors import ModelError
from solver.topology import face_keys

__all__ = [
    "Electrode",
    "ForwardModel",
    "InverseModel",
    "Stimulation",
    "boundary_faces",
]


def boundary_faces(elems: np.ndarray) -> np.ndarray:
    """Faces that belong to exactly one element.

    Parameters
    ----------
    elems : ndarray of shape (n_elems, dim + 1)
        Simplices, 0-based.

    Returns
    -------
    ndarray of shape (n_faces, dim)
        Boundary faces, each row sorted ascending, rows in lexicographic order.

    Examples
    --------
    >>> boundary_faces(np.array([[0, 1, 2, 3]])).tolist()
    [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]
    """
    elems = np.asarray(elems, dtype=np.int64)
    k = elems.shape[1]
    # Every face of a simplex omits exactly one of its vertices.
    faces = np.concatenate([np.delete(elems, i, axis=1) for i in range(k)], axis=0)
    faces.sort(axis=1)
    n = int(elems.max()) + 1 if elems.size else 1
    # Sorting keys is ~20x faster than np.unique(axis=0); keys sort like the rows.
    key = face_keys(faces, n)
    order = np.argsort(key, kind="stable")
    key = key[order]
    first = np.ones(key.size, dtype=bool)
    first[1:] = key[1:] != key[:-1]
    last = np.ones(key.size, dtype=bool)
    last[:-1] = key[1:] != key[:-1]
    return faces[order[first & last]]


def _as_index_array(a: Any, name: str, ncols: int | None = None) -> np.ndarray:
    arr = np.asarray(a)
    if arr.size == 0:
        return np.zeros((0, ncols) if ncols else (0,), dtype=np.int64)
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ModelError(f"{name} must hold whole-number indices, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    if ncols is not None and (arr.ndim != 2 or arr.shape[1] != ncols):
        raise ModelError(f"{name} must have shape (k, {ncols}), got {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class Electrode:
    """One electrode.

    Parameters
    ----------
    nodes : ndarray of shape (k,)
        Node indices (0-based). For a complete-electrode-model electrode this is exactly
        the union of ``faces``; for a point electrode a single node.
    faces : ndarray of shape (f, dim)
        Boundary faces (0-based node indices) covered by the electrode; empty for a point
        electrode.
    z_contact : complex
        Contact impedance in ohm m^2 (3D) or ohm m (2D).
    name : str
        Optional label, e.g. ``"ring 1 electrode 3"``.
    """

    nodes: np.ndarray
    faces: np.ndarray
    z_contact: complex = 0.01
    name: str = ""

    def __post_init__(self) -> None:
        faces = np.asarray(self.faces)
        dim = faces.shape[1] if faces.ndim == 2 and faces.size else None
        faces = _as_index_array(faces, "electrode faces", dim)
        if faces.size == 0:
            faces = np.zeros((0, faces.shape[1] if faces.ndim == 2 else 3), dtype=np.int64)
        nodes = _as_index_array(np.ravel(self.nodes), "electrode nodes")
        if faces.size:
            union = np.unique(faces)
            if nodes.size and not np.array_equal(np.unique(nodes), union):
                raise ModelError(
                    f"electrode {self.name!r}: nodes must be exactly the union of its faces' "
                    f"nodes ({union.size} nodes), got {nodes.size}; pass faces only"
                )
            nodes = union
        if nodes.size == 0:
            raise ModelError(f"electrode {self.name!r} has neither nodes nor faces")
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "faces", faces)

    @property
    def is_point(self) -> bool:
        """True for a point electrode: a single node and no faces.

        Several nodes without faces are resolved against the model boundary by the solver
        (EIDORS semantics, :func:`solver.cem.resolve_electrodes`): complete boundary faces
        make a CEM electrode, otherwise a weighted set of point contacts.
        """
        return self.faces.shape[0] == 0 and self.nodes.size == 1


@dataclass(frozen=True, eq=False)
class Stimulation:
    """One current pattern and the measurements taken while it is applied.

    Parameters
    ----------
    stim_pattern : ndarray of shape (n_elec,)
        Current injected into each electrode, in ampere; must sum to zero.
    meas_pattern : sparse matrix of shape (n_meas, n_elec)
        Each row weights the electrode voltages into one measurement.
    """

    stim_pattern: np.ndarray
    meas_pattern: sp.csr_matrix

    def __post_init__(self) -> None:
        stim = np.asarray(self.stim_pattern)
        if stim.ndim == 2 and 1 in stim.shape:
            stim = stim.ravel()
        if stim.ndim != 1:
            raise ModelError(f"stim_pattern must be a vector (n_elec,), got shape {stim.shape}")
        if not np.iscomplexobj(stim):
            stim = stim.astype(np.float64)
        meas = sp.csr_matrix(self.meas_pattern)
        if meas.shape[1] != stim.shape[0]:
            raise ModelError(
                f"meas_pattern has {meas.shape[1]} columns but stim_pattern has "
                f"{stim.shape[0]} electrodes"
            )
        object.__setattr__(self, "stim_pattern", stim)
        object.__setattr__(self, "meas_pattern", meas)


@dataclass(frozen=True, eq=False)
class ForwardModel:
    """A finite-element forward model (the EIDORS ``fwd_model``).

    Parameters
    ----------
    nodes : ndarray of shape (n_nodes, dim)
        Node coordinates in metres, ``dim`` 2 or 3.
    elems : ndarray of shape (n_elems, dim + 1)
        Simplices, 0-based node indices.
    electrodes : sequence of Electrode
        Electrodes in device order.
    stimulation : sequence of Stimulation
        Current patterns in order.
    gnd_node : int
        Node held at zero potential (0-based).
    regions : mapping of str to ndarray
        Element indices of each named region (EIDORS ``mat_idx``), in order.
    boundary : ndarray of shape (n_bdy, dim), optional
        Boundary faces; computed from ``elems`` when omitted.
    normalize_measurements : bool
        EIDORS semantics: difference data ``vi / vh - 1`` and Jacobian ``J / vh``.
    meas_select : ndarray of bool, optional
        Which of the full measurement set a device reports (e.g. 208 of 256).
    coarse2fine : sparse matrix of shape (n_elems, n_coarse), optional
        Fraction of each fine element inside each coarse element.
    name : str
        Model name.
    extra : mapping
        EIDORS fields thoraxmesh does not interpret, kept so that files round-trip.
    """

    nodes: np.ndarray
    elems: np.ndarray
    electrodes: Sequence[Electrode] = ()
    stimulation: Sequence[Stimulation] = ()
    gnd_node: int = 0
    regions: Mapping[str, np.ndarray] = field(default_factory=dict)
    boundary: np.ndarray | None = None
    normalize_measurements: bool = False
    meas_select: np.ndarray | None = None
    coarse2fine: sp.spmatrix | None = None
    name: str = "thoraxmesh"
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        nodes = np.asarray(self.nodes, dtype=np.float64)
        if nodes.ndim != 2 or nodes.shape[1] not in (2, 3):
            raise ModelError(f"nodes must have shape (n_nodes, 2 or 3), got {nodes.shape}")
        if not np.all(np.isfinite(nodes)):
            raise ModelError("nodes contain NaN or infinite coordinates")
        dim = nodes.shape[1]
        elems = _as_index_array(self.elems, "elems", dim + 1)
        if elems.shape[0] == 0:
            raise ModelError("elems is empty: a model needs at least one element")
        if elems.min() < 0 or elems.max() >= nodes.shape[0]:
            raise ModelError(
                f"elems index nodes {elems.min()}..{elems.max()} but there are "
                f"{nodes.shape[0]} nodes (indices are 0-based here; EIDORS files are "
                "1-based and are converted by eidors_bridge)"
            )
        boundary = (
            boundary_faces(elems)
            if self.boundary is None
            else _as_index_array(self.boundary, "boundary", dim)
        )
        n_nodes = nodes.shape[0]
        if not 0 <= int(self.gnd_node) < n_nodes:
            raise ModelError(f"gnd_node {self.gnd_node} is not a node index (0..{n_nodes - 1})")
        electrodes = tuple(self.electrodes)
        for i, e in enumerate(electrodes):
            if not isinstance(e, Electrode):
                raise ModelError(f"electrode {i} is {type(e).__name__}, not Electrode")
            if e.nodes.max() >= n_nodes:
                raise ModelError(f"electrode {i} uses node {e.nodes.max()} >= {n_nodes} nodes")
            if e.faces.size and e.faces.shape[1] != dim:
                raise ModelError(f"electrode {i} faces have {e.faces.shape[1]} columns, need {dim}")
        stimulation = tuple(self.stimulation)
        for j, s in enumerate(stimulation):
            if s.stim_pattern.shape[0] != len(electrodes):
                raise ModelError(
                    f"stimulation {j} drives {s.stim_pattern.shape[0]} electrodes but the "
                    f"model has {len(electrodes)}"
                )
        regions = {
            str(k): _as_index_array(np.ravel(v), f"region {k!r}")
            for k, v in dict(self.regions).items()
        }
        for k, v in regions.items():
            if v.size and (v.min() < 0 or v.max() >= elems.shape[0]):
                raise ModelError(f"region {k!r} indexes elements outside 0..{elems.shape[0] - 1}")
        meas_select = None
        if self.meas_select is not None:
            meas_select = np.asarray(self.meas_select).astype(bool).ravel()
        c2f = None
        if self.coarse2fine is not None:
            c2f = sp.csr_matrix(self.coarse2fine)
            if c2f.shape[0] != elems.shape[0]:
                raise ModelError(
                    f"coarse2fine has {c2f.shape[0]} rows but the model has "
                    f"{elems.shape[0]} elements"
                )
        for name, value in (
            ("nodes", nodes),
            ("elems", elems),
            ("boundary", boundary),
            ("electrodes", electrodes),
            ("stimulation", stimulation),
            ("regions", regions),
            ("meas_select", meas_select),
            ("coarse2fine", c2f),
            ("gnd_node", int(self.gnd_node)),
            ("normalize_measurements", bool(self.normalize_measurements)),
            ("extra", dict(self.extra)),
        ):
            object.__setattr__(self, name, value)

    @property
    def dim(self) -> int:
        """Spatial dimension, 2 or 3."""
        return int(self.nodes.shape[1])

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return int(self.nodes.shape[0])

    @property
    def n_elems(self) -> int:
        """Number of elements."""
        return int(self.elems.shape[0])

    @property
    def n_elec(self) -> int:
        """Number of electrodes."""
        return len(self.electrodes)

    @property
    def stim_matrix(self) -> np.ndarray:
        """All current patterns as columns, shape ``(n_elec, n_stim)``."""
        if not self.stimulation:
            return np.zeros((self.n_elec, 0))
        return np.column_stack([s.stim_pattern for s in self.stimulation])

    @property
    def n_meas(self) -> int:
        """Total number of measurements over all patterns."""
        return int(sum(s.meas_pattern.shape[0] for s in self.stimulation))

    def elem_regions(self, default: int = 0) -> np.ndarray:
        """Region number of every element: the position of its region in ``regions``.

        Elements not listed in any region get ``default``.
        """
        out = np.full(self.n_elems, default, dtype=np.int64)
        for i, idx in enumerate(self.regions.values()):
            out[idx] = i
        return out

    def with_(self, **changes: Any) -> ForwardModel:
        """A copy with some fields replaced (the model itself is immutable)."""
        return replace(self, **changes)


@dataclass(frozen=True, eq=False)
class InverseModel:
    """A reconstruction set-up (the EIDORS ``inv_model``).

    Parameters
    ----------
    fwd_model : ForwardModel
        The model data are simulated / linearised on (carries ``coarse2fine`` for a dual
        model).
    rec_model : ForwardModel, optional
        The mesh the image lives on (dual model); ``None`` means ``fwd_model`` itself.
    hyperparameter : float
        Regularisation weight ``hp``; EIDORS squares it: ``(J'WJ + hp^2 RtR)``.
    prior : str or sparse matrix
        ``"laplace"``, ``"noser"``, ``"tikhonov"`` or an explicit ``RtR`` matrix.
    jacobian_bkgnd : float or ndarray
        Conductivity about which the problem is linearised.
    reconst_type : str
        ``"difference"`` or ``"absolute"``.
    solve : str
        EIDORS solver name, kept for the file.
    name : str
        Model name.
    extra : mapping
        Uninterpreted EIDORS fields, kept for round trips.
    """

    fwd_model: ForwardModel
    rec_model: ForwardModel | None = None
    hyperparameter: float = 0.03
    prior: str | sp.spmatrix = "laplace"
    jacobian_bkgnd: float | np.ndarray = 1.0
    reconst_type: str = "difference"
    solve: str = "inv_solve_diff_GN_one_step"
    name: str = "thoraxmesh inverse model"
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.fwd_model, ForwardModel):
            raise ModelError(f"fwd_model must be a ForwardModel, got {type(self.fwd_model)}")
        if self.rec_model is not None and not isinstance(self.rec_model, ForwardModel):
            raise ModelError(f"rec_model must be a ForwardModel, got {type(self.rec_model)}")
        if self.reconst_type not in ("difference", "absolute", "static"):
            raise ModelError(
                f"reconst_type must be 'difference' or 'absolute', got {self.reconst_type!r}"
            )
        if isinstance(self.prior, str) and self.prior.lower() not in (
            "laplace",
            "noser",
            "tikhonov",
        ):
            raise ModelError(
                f"prior {self.prior!r} is unknown; use 'laplace', 'noser', 'tikhonov' or a matrix"
            )
        object.__setattr__(self, "extra", dict(self.extra))

    @property
    def reconstruction_model(self) -> ForwardModel:
        """The model whose elements the image values belong to."""
        return self.rec_model if self.rec_model is not None else self.fwd_model

    def with_(self, **changes: Any) -> InverseModel:
        """A copy with some fields replaced."""
        return replace(self, **changes)
