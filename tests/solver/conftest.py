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


def _read(path) -> dict:
    """All variables of an EIDORS file, structs converted to solver types."""
    try:
        from eidors_bridge.mat.matfile import read_mat
    except ImportError:  # the bridge is optional for the solver tests
        read_mat = None
    if read_mat is not None:
        return read_mat(path)
    m = sio.loadmat(path)
    out = {}
    for k, v in m.items():
        if k.startswith("__"):
            continue
        if k in ("fwd_model", "coarse_model"):
            out[k] = fwd_from_struct(v)
        elif k == "ref":
            out[k] = {n: v[0, 0][n] for n in v.dtype.names}
        elif k == "inv_model":
            out[k] = v[0, 0]
        else:
            out[k] = v
    return out


@pytest.fixture(scope="session")
def n3r2():
    """dict: fwd (ForwardModel), ref (dict of EIDORS results, flattened vectors)."""
    m = _read(data_file("eidors", "eidors_n3r2_reference.mat"))
    ref = {
        k: (np.asarray(v).ravel() if np.asarray(v).ndim == 2 and 1 in np.shape(v) else v)
        for k, v in m["ref"].items()
    }
    return {"fwd": m["fwd_model"], "ref": ref}


@pytest.fixture(scope="session")
def thorax():
    """dict: fwd, coarse (ForwardModel), ref, c2f_approx, lungs (element indices)."""
    m = _read(data_file("eidors", "eidors_extruded_thorax_reference.mat"))
    fwd = m["fwd_model"]
    regions = list(fwd.regions.values())
    return {
        "fwd": fwd,
        "coarse": m["coarse_model"],
        "ref": {k: np.asarray(v).ravel() for k, v in m["ref"].items()},
        "c2f_approx": sp.csr_matrix(m["c2f_approx"]),
        "lungs": np.concatenate(regions[1:3]),
    }
