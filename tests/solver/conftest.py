"""Fixtures for the solver tests: the EIDORS reference files as solver types.

Uses ``eidors_bridge.read_mat`` when it exists; until then a minimal private converter
(only the fields the solver needs) reads the EIDORS structs.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io as sio
import scipy.sparse as sp

from solver import Electrode, ForwardModel, Stimulation
from tests.conftest import data_file


def _get(rec, name, default=None):
    if name not in (rec.dtype.names or ()):
        return default
    return rec[name]


def _scalar(x) -> float:
    return np.asarray(x).ravel()[0].item()


def _idx(x) -> np.ndarray:
    a = np.asarray(x.toarray() if sp.issparse(x) else x)
    return (a.astype(np.int64) - 1).ravel() if a.size else np.zeros(0, np.int64)


def fwd_from_struct(s) -> ForwardModel:
    """EIDORS fwd_model record (as loaded by scipy) -> ForwardModel."""
    s = s[0, 0] if s.shape == (1, 1) else s
    nodes = np.asarray(s["nodes"], dtype=float)
    elems = np.asarray(s["elems"], dtype=np.int64) - 1
    bdy = _get(s, "boundary")
    boundary = np.asarray(bdy, dtype=np.int64) - 1 if bdy is not None and bdy.size else None
    electrodes = []
    el = _get(s, "electrode")
    if el is not None:
        for e in el.ravel():
            faces = _get(e, "faces")
            faces = np.asarray(faces, np.int64) - 1 if faces is not None and faces.size else None
            nodes_e = _idx(e["nodes"]) if _get(e, "nodes") is not None else np.zeros(0, np.int64)
            electrodes.append(
                Electrode(
                    nodes=nodes_e if faces is None else np.zeros(0, np.int64),
                    faces=faces if faces is not None else np.zeros((0, nodes.shape[1])),
                    z_contact=complex(_scalar(e["z_contact"])),
                )
            )
    stims = []
    st = _get(s, "stimulation")
    if st is not None:
        for p in st.ravel():
            sp_ = p["stim_pattern"]
            sp_ = sp_.toarray() if sp.issparse(sp_) else np.asarray(sp_)
            stims.append(Stimulation(sp_.ravel(), sp.csr_matrix(p["meas_pattern"])))
    regions = {}
    mi = _get(s, "mat_idx")
    if mi is not None and mi.size:
        for k, v in enumerate(mi.ravel()):
            regions[f"mat_idx{k + 1}"] = _idx(v)
    ms = _get(s, "meas_select")
    return ForwardModel(
        nodes=nodes,
        elems=elems,
        electrodes=electrodes,
        stimulation=stims,
        gnd_node=int(_scalar(s["gnd_node"])) - 1 if _get(s, "gnd_node") is not None else 0,
        regions=regions,
        boundary=boundary,
        normalize_measurements=bool(_scalar(s["normalize_measurements"]))
        if _get(s, "normalize_measurements") is not None
        else False,
        meas_select=np.asarray(ms).ravel().astype(bool) if ms is not None and ms.size else None,
        name=str(np.asarray(s["name"]).ravel()[0]) if _get(s, "name") is not None else "",
    )


def _load(path):
    try:
        from eidors_bridge import matfile  # noqa: F401  (switch once it lands)
    except ImportError:
        pass
    return sio.loadmat(path)


@pytest.fixture(scope="session")
def n3r2():
    """dict: fwd (ForwardModel), ref (dict of EIDORS results), inv (raw inv_model record)."""
    m = _load(data_file("eidors", "eidors_n3r2_reference.mat"))
    ref = m["ref"][0, 0]
    out = {k: ref[k] for k in ref.dtype.names}
    return {"fwd": fwd_from_struct(m["fwd_model"]), "ref": out, "inv": m["inv_model"][0, 0]}


@pytest.fixture(scope="session")
def thorax():
    """dict: fwd, coarse (ForwardModel), ref, c2f_approx."""
    m = _load(data_file("eidors", "eidors_extruded_thorax_reference.mat"))
    ref = m["ref"][0, 0]
    return {
        "fwd": fwd_from_struct(m["fwd_model"]),
        "coarse": fwd_from_struct(m["coarse_model"]),
        "ref": {k: ref[k] for k in ref.dtype.names},
        "c2f_approx": sp.csr_matrix(m["c2f_approx"]),
    }
