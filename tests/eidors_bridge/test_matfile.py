"""read_mat / write_mat: EIDORS files into the solver types, exact round trips, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io as sio
import scipy.sparse as sp

from eidors_bridge import (
    Data,
    FormatError,
    Image,
    read_forward_model,
    read_inverse_model,
    read_mat,
    write_mat,
)
from eidors_bridge.mat import v7
from eidors_bridge.mat.matfile import read_plain, write_plain
from eidors_bridge.types import StructArray
from solver.model import Electrode, ForwardModel, InverseModel
from tests.conftest import data_file
from tests.eidors_bridge.helpers import EIDORS_FILES, assert_same, cube_model, dual_inverse


# ------------------------------------------------------------------ the real EIDORS files
@pytest.mark.data
def test_read_n3r2_reference():
    v = read_mat(data_file("eidors", "eidors_n3r2_reference.mat"))
    assert list(v) == ["fwd_model", "inv_model", "ref"]
    f = v["fwd_model"]
    assert isinstance(f, ForwardModel)
    assert (f.n_nodes, f.n_elems, f.n_elec, len(f.stimulation), f.n_meas) == (252, 828, 32, 32, 928)
    assert f.gnd_node == 251  # 252 in the file, 1-based
    assert f.elems.min() == 0 and f.elems.max() == 251
    # n3r2 electrodes are 4 nodes each: two whole boundary triangles.
    assert all(e.faces.shape == (2, 3) and e.nodes.size == 4 for e in f.electrodes)
    assert f.electrodes[0].z_contact == 100.0
    assert "solve" not in f.extra  # the default name is not kept as an extra field
    assert "demo_targ_elems" in f.extra
    inv = v["inv_model"]
    assert isinstance(inv, InverseModel)
    assert (inv.prior, inv.hyperparameter, inv.jacobian_bkgnd, inv.reconst_type) == (
        "noser",
        0.03,
        1.0,
        "difference",
    )
    ref = v["ref"]
    assert ref["vh"].shape == (928,) and ref["J"].shape == (928, 828)
    assert sp.issparse(ref["RtR_laplace"]) and ref["hyperparameter"] == 0.03


@pytest.mark.data
def test_read_extruded_thorax_regions_and_coarse_model():
    v = read_mat(data_file("eidors", "eidors_extruded_thorax_reference.mat"))
    f = v["fwd_model"]
    assert (f.n_nodes, f.n_elems, f.n_elec) == (12248, 58474, 32)
    assert list(f.regions) == ["region_1", "region_2", "region_3"]
    assert sum(r.size for r in f.regions.values()) == f.n_elems
    assert all(not e.is_point and e.faces.shape[0] > 10 for e in f.electrodes)
    coarse = v["coarse_model"]
    assert (coarse.n_nodes, coarse.n_elems, coarse.n_elec) == (1805, 8196, 0)
    assert coarse.extra["solve"] == "eidors_default"
    assert v["c2f_approx"].shape == (58474, 8196)


@pytest.mark.data
def test_read_visible_human_uint_indices_and_no_stimulation():
    f = read_forward_model(data_file("eidors", "visible_human_male_thorax_fmdl.mat"))
    assert (f.n_nodes, f.n_elems, f.n_elec, len(f.stimulation)) == (5548, 27170, 16, 0)
    assert f.elems.dtype == np.int64 and f.gnd_node == 0
    # 9-node electrodes that cover whole boundary triangles.
    assert all(e.faces.shape[0] >= 4 for e in f.electrodes)


@pytest.mark.data
@pytest.mark.parametrize("name", EIDORS_FILES)
@pytest.mark.parametrize("fmt", ["7", "7.3"])
def test_round_trip_of_every_eidors_file(tmp_path, name, fmt):
    first = read_mat(data_file("eidors", name))
    out = tmp_path / name
    assert write_mat(out, format=fmt, **first) == fmt
    second = read_mat(out)
    # HDF5 lists variables by name, v7 in file order.
    order = sorted if fmt == "7.3" else list
    assert order(second) == order(first)
    for key in first:
        assert_same(first[key], second[key], key)
    # Plain (non-EIDORS) variables come back bit-identical to the original file.
    raw = read_plain(data_file("eidors", name))
    again = read_plain(out)
    for key, value in raw.items():
        if not isinstance(value, dict) or "type" not in value:
            assert_same(value, again[key], key)


@pytest.mark.data
def test_written_struct_matches_original_values(tmp_path):
    src = data_file("eidors", "eidors_n3r2_reference.mat")
    write_mat(tmp_path / "a.mat", **read_mat(src))
    orig = sio.loadmat(src, simplify_cells=True)["fwd_model"]
    new = sio.loadmat(tmp_path / "a.mat", simplify_cells=True)["fwd_model"]
    np.testing.assert_array_equal(orig["elems"], new["elems"])
    np.testing.assert_array_equal(orig["boundary"], new["boundary"])
    assert orig["gnd_node"] == new["gnd_node"]
    for eo, en in zip(orig["electrode"], new["electrode"], strict=True):
        np.testing.assert_array_equal(np.sort(eo["nodes"]), en["nodes"])
        assert eo["z_contact"] == en["z_contact"]
    for so, sn in zip(orig["stimulation"], new["stimulation"], strict=True):
        assert (so["meas_pattern"] != sn["meas_pattern"]).nnz == 0
        np.testing.assert_array_equal(so["stim_pattern"].toarray(), sn["stim_pattern"].toarray())


# ------------------------------------------------------------------ writing what EIDORS needs
def test_fwd_model_struct_layout(tmp_path):
    m = cube_model()
    write_mat(tmp_path / "m.mat", fwd_model=m.with_(meas_select=np.ones(m.n_meas, bool)))
    s = sio.loadmat(tmp_path / "m.mat", squeeze_me=False)["fwd_model"][0, 0]
    assert s["type"][0] == "fwd_model" and s["name"][0] == "cube"
    assert s["elems"].dtype == np.float64 and s["elems"].min() == 1
    assert s["boundary"].min() == 1 and s["gnd_node"].shape == (1, 1) and s["gnd_node"][0, 0] == 1
    elec = s["electrode"]
    # Nodes only, EIDORS's own form (faces beside nodes make EIDORS warn at every solve).
    assert elec.dtype.names == ("nodes", "z_contact") and elec.shape == (1, 4)
    e0 = elec[0, 0]
    np.testing.assert_array_equal(np.sort(e0["nodes"].ravel()), m.electrodes[0].nodes + 1)
    st = s["stimulation"]
    assert st.shape == (1, 4) and st[0, 0]["stimulation"][0] == "Amp"
    assert st[0, 0]["stim_pattern"].shape == (4, 1) and sp.issparse(st[0, 0]["meas_pattern"])
    for key in ("solve", "system_mat", "jacobian"):
        assert s[key].dtype.kind == "U"
    assert s["normalize_measurements"].dtype == np.float64
    assert s["mat_idx"].dtype == object and s["mat_idx"].shape == (1, 2)
    assert s["mat_idx"][0, 0].shape[1] == 1 and s["mat_idx"][0, 0].min() >= 1
    assert [x[0] for x in s["mat_names"][0]] == ["background", "top"]


def test_dual_inverse_model_round_trip(tmp_path):
    inv = dual_inverse(cube_model())
    write_mat(tmp_path / "inv.mat", inv_model=inv)
    s = sio.loadmat(tmp_path / "inv.mat", simplify_cells=True)["inv_model"]
    assert s["solve"] == "inv_solve_diff_GN_one_step" and s["RtR_prior"] == "prior_laplace"
    assert s["hyperparameter"]["value"] == 0.05 and s["jacobian_bkgnd"]["value"] == 1.0
    assert s["rec_model"]["type"] == "fwd_model" and s["reconst_type"] == "difference"
    assert sp.issparse(s["fwd_model"]["coarse2fine"])
    back = read_inverse_model(tmp_path / "inv.mat")
    assert_same(inv, back)


def test_image_and_data_round_trip(tmp_path):
    m = cube_model()
    rng = np.random.default_rng(0)
    img = Image(elem_data=rng.random(m.n_elems), fwd_model=m, name="sigma")
    data = Data(rng.random(m.n_meas), name="vh", extra={"time": np.float64(0.5)})
    write_mat(tmp_path / "x.mat", img=img, vh=data, note="hello", sizes=[1, 2, 3])
    back = read_mat(tmp_path / "x.mat")
    assert_same(img, back["img"])
    assert_same(data, back["vh"])
    assert back["note"] == "hello"
    np.testing.assert_array_equal(back["sizes"], [1.0, 2.0, 3.0])
    s = sio.loadmat(tmp_path / "x.mat", simplify_cells=True)
    assert s["img"]["type"] == "image" and s["img"]["elem_data"].shape == (m.n_elems,)
    assert s["vh"]["type"] == "data"


def test_plain_values_round_trip_both_formats(tmp_path):
    value = {
        "a": np.arange(6.0).reshape(2, 3),
        "b": np.int32(7),
        "c": np.array([1 + 2j, 3]),
        "flag": np.array([True, False, True]),
        "s": "text",
        "empty": np.zeros((0, 0)),
        "sp": sp.csc_matrix(np.array([[0, 1.5], [2.0, 0]])),
        "cell": np.array([[np.float64(1), "x"]], dtype=object),
        "arr": StructArray(["p", "q"], [{"p": 1.0, "q": "u"}, {"p": 2.0, "q": "v"}]),
        "nested": {"deep": {"x": np.ones((2, 2), dtype=np.uint16)}},
    }
    for fmt in ("7", "7.3"):
        write_plain(tmp_path / f"p{fmt}.mat", {"v": value}, format=fmt)
        back = read_plain(tmp_path / f"p{fmt}.mat")["v"]
        flag = back.pop("flag")
        np.testing.assert_array_equal(flag.astype(bool), value["flag"])  # uint8 in v7
        assert_same({k: v for k, v in value.items() if k != "flag"}, back, fmt)


def test_write_is_atomic_and_refuses_bad_electrodes(tmp_path):
    m = cube_model()
    out = tmp_path / "m.mat"
    write_mat(out, fwd_model=m)
    before = out.read_bytes()
    # A "point" electrode whose nodes cover a whole boundary face: EIDORS would stop at
    # keyboard (face-covering and stray nodes mixed).
    face = m.boundary[0]
    stray = np.setdiff1d(m.boundary[5], face)[:1]
    bad = Electrode(nodes=np.concatenate([face, stray]), faces=np.zeros((0, 3)))
    with pytest.raises(FormatError, match=r"electrode\(5\).*keyboard"):
        write_mat(out, fwd_model=m.with_(electrodes=(*m.electrodes, bad), stimulation=()))
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.mat"]  # no temp file left


def test_refuses_electrode_faces_off_the_boundary(tmp_path):
    m = cube_model()
    inner = m.elems[np.argmax(np.abs(m.nodes[m.elems].mean(axis=1) - 0.5).sum(axis=1) < 0.3)]
    e = Electrode(nodes=np.unique(inner[:3]), faces=inner[None, :3])
    with pytest.raises(FormatError, match=r"electrode\(5\).*not boundary faces"):
        write_mat(
            tmp_path / "m.mat", fwd_model=m.with_(electrodes=(*m.electrodes, e), stimulation=())
        )
    assert not (tmp_path / "m.mat").exists()


# ------------------------------------------------------------------ bad files
def _save(tmp_path, **vars):
    path = tmp_path / "bad.mat"
    sio.savemat(path, vars, oned_as="column")
    return path


def _fwd_struct(m: ForwardModel) -> dict:
    from eidors_bridge.mat.fwd_struct import fwd_model_to_struct

    return fwd_model_to_struct(m)


def test_not_a_mat_file(tmp_path):
    p = tmp_path / "x.mat"
    p.write_text("hello, I am text\n" * 20)
    with pytest.raises(FormatError, match=r"not a MATLAB \.mat file"):
        read_mat(p)
    with pytest.raises(FormatError, match="no such file"):
        read_mat(tmp_path / "missing.mat")


def test_no_fwd_model_inside(tmp_path):
    p = _save(tmp_path, x=np.ones(3), info={"a": 1.0})
    with pytest.raises(FormatError, match=r"no EIDORS fwd_model.*variables: x, info"):
        read_forward_model(p)
    with pytest.raises(FormatError, match="no EIDORS inv_model"):
        read_inverse_model(p)


def test_missing_required_fields_are_named(tmp_path):
    s = _fwd_struct(cube_model())
    del s["elems"]
    with pytest.raises(FormatError, match=r"fwd_model is missing required field\(s\) elems"):
        read_mat(_save(tmp_path, fwd_model=_to_scipy(s)))
    s = _fwd_struct(cube_model())
    s["stimulation"] = StructArray(
        ["stim_pattern"], [{"stim_pattern": np.ones(4)}], (1, 1)
    ).records[0]
    with pytest.raises(FormatError, match=r"stimulation\(1\) is missing .*meas_pattern"):
        read_mat(_save(tmp_path, fwd_model=_to_scipy(s)))


def test_zero_based_indices(tmp_path):
    s = _fwd_struct(cube_model())
    s["elems"] = s["elems"] - 1
    with pytest.raises(FormatError, match=r"fwd_model.elems contains index 0.*0-based"):
        read_mat(_save(tmp_path, fwd_model=_to_scipy(s)))


def test_electrodes_off_the_boundary_or_mixed_nodes(tmp_path):
    m = cube_model()
    s = _fwd_struct(m)
    interior = np.setdiff1d(np.arange(m.n_nodes), m.boundary)[:3] + 1.0
    recs = [dict(r) for r in s["electrode"].records]
    recs[1] = {"nodes": interior.reshape(1, -1), "z_contact": 0.01}
    s["electrode"] = StructArray(s["electrode"].fields, recs)
    with pytest.raises(FormatError, match=r"electrode\(2\): nodes .* off the boundary"):
        read_mat(_save(tmp_path, fwd_model=_to_scipy(s)))
    # Whole faces plus one stray boundary node: the EIDORS keyboard case.
    e = m.electrodes[0]
    stray = np.setdiff1d(m.boundary.ravel(), e.nodes)[:1]
    recs[1] = {
        "nodes": (np.concatenate([e.nodes, stray]) + 1.0).reshape(1, -1),
        "z_contact": 0.01,
    }
    s["electrode"] = StructArray(s["electrode"].fields, recs)
    with pytest.raises(FormatError, match=r"electrode\(2\).*keyboard"):
        read_mat(_save(tmp_path, fwd_model=_to_scipy(s)))


def _to_scipy(s):
    """A plain struct as scipy.io.savemat input (struct arrays as record arrays)."""
    from eidors_bridge.mat.v7 import _to_scipy as conv

    return conv(s, "fwd_model")


def test_v73_chosen_automatically_above_the_v7_limit(tmp_path, monkeypatch):
    import eidors_bridge.mat.matfile as mf

    monkeypatch.setattr(mf, "V7_LIMIT_BYTES", 10_000)
    m = cube_model()
    assert write_mat(tmp_path / "small.mat", x=np.ones(10)) == "7"
    assert write_mat(tmp_path / "big.mat", fwd_model=m) == "7.3"
    assert (tmp_path / "big.mat").read_bytes()[:19] == b"MATLAB 7.3 MAT-file"
    assert_same(m, read_mat(tmp_path / "big.mat")["fwd_model"])
    with pytest.raises(FormatError, match=r"2 GB per-variable limit.*format='7\.3'"):
        write_mat(tmp_path / "forced.mat", format="7", fwd_model=m)


def test_v73_layout_is_what_matlab_readers_expect(tmp_path):
    """An independent MATLAB v7.3 reader (mat73, if installed) sees struct arrays."""
    mat73 = pytest.importorskip("mat73")
    m = cube_model()
    write_mat(tmp_path / "m.mat", format="7.3", fwd_model=m, inv_model=dual_inverse(m))
    d = mat73.loadmat(str(tmp_path / "m.mat"))
    f = d["fwd_model"]
    assert f["type"] == "fwd_model" and f["name"] == "cube"
    assert isinstance(f["electrode"], list) and len(f["electrode"]) == m.n_elec
    np.testing.assert_array_equal(np.ravel(f["electrode"][0]["nodes"]), m.electrodes[0].nodes + 1)
    assert f["mat_names"] == ["background", "top"]
    assert sp.issparse(d["inv_model"]["fwd_model"]["coarse2fine"])


@pytest.mark.parametrize("fmt", ["7", "7.3"])
def test_fwd_model_options_round_trip(tmp_path, fmt):
    m = cube_model()
    e = [x for x in m.electrodes]
    e[0] = Electrode(nodes=e[0].nodes, faces=e[0].faces, z_contact=0.02 + 0.005j, name="E1")
    point = Electrode(nodes=[int(m.boundary[0, 0])], faces=np.zeros((0, 3)), z_contact=0.0)
    m2 = m.with_(
        electrodes=(*e, point),
        stimulation=(),
        meas_select=np.arange(16) % 4 != 1,
        normalize_measurements=True,
        extra={"solve": "eidors_default", "np_fwd_solve": {"perm_sym": "{n}"}},
    )
    write_mat(tmp_path / "m.mat", format=fmt, fwd_model=m2)
    back = read_mat(tmp_path / "m.mat")["fwd_model"]
    assert_same(m2, back)
    assert back.electrodes[0].z_contact == 0.02 + 0.005j and back.electrodes[0].name == "E1"
    assert back.electrodes[-1].is_point and back.meas_select.dtype == bool


def test_v7_zlib_level_writes_what_savemat_compressed_writes(tmp_path):
    # eidors_bridge.mat.v7 compresses each variable itself (scipy has no level option):
    # the file must hold the same values as scipy's own compressed file, one
    # miCOMPRESSED element per variable, and a higher level must pack smaller
    rng = np.random.default_rng(3)
    values = {
        "a": np.round(rng.random((300, 4)), 3),
        "s": sp.random(200, 50, density=0.05, random_state=1, format="csc"),
        "st": {"name": "x", "v": np.arange(7.0), "c": np.array([[1.0, 2.0]])},
        "t": "text",
    }
    for level in (0, 1, 9):
        v7.save(str(tmp_path / f"l{level}.mat"), values, level=level)
    sio.savemat(tmp_path / "ref.mat", values, do_compression=True, oned_as="column")
    ref = sio.loadmat(tmp_path / "ref.mat")
    for level in (0, 1, 9):
        raw = (tmp_path / f"l{level}.mat").read_bytes()
        assert int.from_bytes(raw[128:132], "little") == 15  # miCOMPRESSED
        got = sio.loadmat(tmp_path / f"l{level}.mat")
        assert sorted(k for k in got if not k.startswith("__")) == ["a", "s", "st", "t"]
        np.testing.assert_array_equal(got["a"], ref["a"])
        assert (got["s"] != ref["s"]).nnz == 0
        assert got["t"][0] == "text"
        np.testing.assert_array_equal(got["st"]["v"][0, 0], ref["st"]["v"][0, 0])
    sizes = [(tmp_path / f"l{level}.mat").stat().st_size for level in (0, 1, 9)]
    assert sizes[0] > sizes[1] > sizes[2]
