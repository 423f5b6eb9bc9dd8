"""EIDORS ``electrode(i)`` structs ↔ :class:`solver.model.Electrode`, and the checks that
keep EIDORS from stopping at a ``keyboard`` prompt.

EIDORS semantics (``fwd_model_parameters``, ``find_electrode_bdy``): non-empty ``faces``
define the electrode; otherwise several ``nodes`` are the boundary faces all of whose
nodes they list (complete electrode model) or, when they cover no whole face, a set of
point contacts; a single node is a point electrode. A mix of covered faces and stray
nodes makes EIDORS stop at ``keyboard``: it is refused here, naming the electrode.

Writing (:func:`nodes_give_faces`): an electrode with both non-empty ``faces`` and
``nodes`` makes EIDORS print "Warning: electrode N has both faces and nodes" at every
solve, so an electrode is written as ``nodes`` only (the form of EIDORS's own models,
which ``mk_GREIT_model`` and the other node-based EIDORS tools need) when EIDORS finds
exactly its faces from those nodes, and as ``faces`` with ``nodes = []`` otherwise.
"""

from __future__ import annotations

import logging

import numpy as np

from eidors_bridge.errors import FormatError
from eidors_bridge.mat.index import from_one_based, row_keys
from eidors_bridge.mat.values import dense_array, mat_string
from solver.model import Electrode, ForwardModel

__all__ = ["check_electrodes", "electrode_from_record", "faces_of_nodes", "nodes_give_faces"]

log = logging.getLogger(__name__)


def electrode_from_record(
    rec: dict, i: int, boundary: np.ndarray, n_nodes: int, where: str
) -> Electrode:
    """One ``electrode(i)`` struct element as an :class:`Electrode` (0-based).

    Raises
    ------
    FormatError
        Missing ``z_contact``, bad indices, faces off the boundary, or a node set EIDORS
        cannot model (face-covering and stray nodes mixed: EIDORS stops at ``keyboard``).
    """
    here = f"{where}.electrode({i + 1})"
    if "z_contact" not in rec:
        raise FormatError(f"{here} has no z_contact (contact impedance, ohm m^2); add it")
    z = np.asarray(dense_array(rec["z_contact"])).ravel()
    if z.size != 1:
        raise FormatError(f"{here}.z_contact must be one number, got {z.size} values")
    z_contact = complex(z[0]) if np.iscomplexobj(z) else float(z[0])
    name = rec.get("name", "")
    name = mat_string(name, f"{here}.name") if not isinstance(name, np.ndarray) else ""
    dim = boundary.shape[1]
    faces_raw = rec.get("faces")
    if faces_raw is not None and np.size(dense_array(faces_raw)) > 0:
        faces = from_one_based(dense_array(faces_raw), f"{here}.faces", n_nodes, dim)
        _check_faces_on_boundary(faces, boundary, n_nodes, here)
        nodes = from_one_based(dense_array(rec.get("nodes", np.zeros(0))), f"{here}.nodes", n_nodes)
        if nodes.size and not np.array_equal(np.unique(nodes), np.unique(faces)):
            log.warning("%s: nodes differ from its faces; using faces, as EIDORS does", here)
        return Electrode(nodes=np.unique(faces), faces=faces, z_contact=z_contact, name=name)
    if "nodes" not in rec:
        raise FormatError(f"{here} has neither nodes nor faces; give its node indices")
    nodes = from_one_based(dense_array(rec["nodes"]), f"{here}.nodes", n_nodes)
    if nodes.size == 0:
        raise FormatError(f"{here} has no nodes (EIDORS: 'zero length electrode')")
    faces = faces_of_nodes(nodes, boundary, n_nodes, here)
    return Electrode(nodes=np.unique(nodes), faces=faces, z_contact=z_contact, name=name)


def faces_of_nodes(nodes: np.ndarray, boundary: np.ndarray, n_nodes: int, here: str) -> np.ndarray:
    """The boundary faces an electrode node list covers, EIDORS-style (0-based).

    One node is a point electrode (no faces). Several nodes must either all lie in whole
    covered boundary faces (complete electrode model) or cover no whole face and all lie on
    the boundary (a set of point nodes).

    Raises
    ------
    FormatError
        Stray nodes beside covered faces (EIDORS would stop at ``keyboard``), or point
        nodes off the boundary.
    """
    uniq = np.unique(nodes)
    if uniq.size == 1:
        return np.zeros((0, boundary.shape[1]), dtype=np.int64)
    covered = np.isin(boundary, uniq).all(axis=1)
    faces = boundary[covered]
    stray = np.setdiff1d(uniq, faces)
    if faces.shape[0] and stray.size:
        raise FormatError(
            f"{here}: {stray.size} of its {uniq.size} nodes (e.g. node {stray[0] + 1}, "
            f"1-based) are not part of any whole boundary face it covers, beside "
            f"{faces.shape[0]} covered faces; EIDORS cannot model this mix and stops at a "
            "'keyboard' prompt. Give the electrode as whole boundary faces."
        )
    if not faces.shape[0]:
        off = np.setdiff1d(uniq, boundary)
        if off.size:
            raise FormatError(
                f"{here}: nodes {(off[:5] + 1).tolist()} (1-based) are off the boundary; "
                "electrodes must lie on the surface"
            )
    return faces


def nodes_give_faces(electrode: Electrode, boundary: np.ndarray, n_nodes: int) -> bool:
    """Whether EIDORS, given only ``electrode.nodes``, models exactly ``electrode.faces``.

    EIDORS (``find_electrode_bdy``) takes for a node-listed electrode every boundary face
    all of whose nodes are listed. That set can be larger than the electrode's own faces
    (a boundary face whose corners all lie on the electrode's rim without being part of
    it); then only ``faces`` describe the electrode exactly.

    Parameters
    ----------
    electrode : Electrode
        0-based electrode of a model with this ``boundary``.
    boundary : ndarray of shape (b, dim)
        The model's boundary faces (0-based), as written to the file.
    n_nodes : int
        Number of model nodes.

    Returns
    -------
    bool
        True for point electrodes and for CEM electrodes whose node list covers exactly
        their faces (in any order and orientation).

    Examples
    --------
    >>> bdy = np.array([[0, 1, 2], [1, 2, 3], [0, 2, 3]])
    >>> e = Electrode(nodes=[0, 1, 2, 3], faces=bdy[:2])
    >>> nodes_give_faces(e, bdy, 4), nodes_give_faces(e, bdy[:2], 4)
    (False, True)
    """
    if not electrode.faces.shape[0]:
        return True
    covered = boundary[np.isin(boundary, electrode.nodes).all(axis=1)]
    return np.array_equal(
        np.unique(row_keys(covered, n_nodes)), np.unique(row_keys(electrode.faces, n_nodes))
    )


def _check_faces_on_boundary(
    faces: np.ndarray,
    boundary: np.ndarray,
    n: int,
    here: str,
    boundary_keys: np.ndarray | None = None,
) -> None:
    """Refuse faces that are not boundary faces; ``boundary_keys``: the sorted
    :func:`row_keys` of ``boundary``, when checking many electrodes of one model (sorting
    them once instead of per electrode was 0.25 s per LIDC model)."""
    if boundary_keys is None:
        boundary_keys = np.sort(row_keys(boundary, n))
    keys = row_keys(faces, n)
    pos = np.minimum(np.searchsorted(boundary_keys, keys), boundary_keys.size - 1)
    bad = boundary_keys[pos] != keys if boundary_keys.size else np.ones(keys.size, bool)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise FormatError(
            f"{here}: {int(bad.sum())} of its {faces.shape[0]} faces are not boundary faces "
            f"(e.g. face {(faces[k] + 1).tolist()}, 1-based); electrodes must lie on the "
            "surface"
        )


def check_electrodes(model: ForwardModel, where: str = "fwd_model") -> None:
    """Refuse electrodes EIDORS cannot model, with the electrode and the reason.

    A CEM electrode's faces must be boundary faces; a multi-node point electrode must lie
    on the boundary and cover no whole boundary face (EIDORS would take such a node set
    for a partial CEM electrode and stop at ``keyboard``).

    Raises
    ------
    FormatError
        Naming the electrode (1-based) and why.
    """
    n = model.n_nodes
    keys = None
    for i, e in enumerate(model.electrodes):
        here = f"{where}.electrode({i + 1})"
        if e.faces.shape[0]:
            if e.faces.shape[1] != model.boundary.shape[1]:
                raise FormatError(f"{here}: faces have {e.faces.shape[1]} columns")
            if keys is None:
                keys = np.sort(row_keys(model.boundary, n))
            _check_faces_on_boundary(e.faces, model.boundary, n, here, keys)
        elif e.nodes.size > 1:
            faces_of_nodes(e.nodes, model.boundary, n, here)
            if np.isin(model.boundary, e.nodes).all(axis=1).any():
                raise FormatError(
                    f"{here}: its point nodes cover a whole boundary face, so EIDORS would "
                    "take it for a partial complete-electrode-model electrode and stop at "
                    "'keyboard'; give it as faces"
                )
