"""thoraxmesh forward / reconstruct / crosscheck on small models and the reference files."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from eidors_bridge import Data, Image, read_mat, write_mat
from eidors_bridge.cli import main
from eidors_bridge.octave.crosscheck import CrosscheckReport, CrosscheckRow, load_models
from tests.conftest import data_file
from tests.eidors_bridge.helpers import cube_model, dual_inverse


def _needs(module: str):
    return pytest.mark.skipif(
        importlib.util.find_spec(module) is None, reason=f"{module} not written yet"
    )


@_needs("solver.forward")
def test_forward_command_writes_eidors_data(tmp_path, capsys):
    m = cube_model()
    write_mat(tmp_path / "m.mat", fwd_model=m)
    assert main(["forward", str(tmp_path / "m.mat"), "--out", str(tmp_path / "d.mat")]) == 0
    d = read_mat(tmp_path / "d.mat")["data"]
    assert isinstance(d, Data) and d.meas.shape == (m.n_meas,)
    # An image file of 2 S/m gives the same answer as the number 2, and lower voltages.
    sig = Image(elem_data=np.full(m.n_elems, 2.0), fwd_model=m)
    write_mat(tmp_path / "img.mat", img=sig)
    main(
        [
            "forward",
            str(tmp_path / "m.mat"),
            "--conductivity",
            "2",
            "--out",
            str(tmp_path / "a.mat"),
        ]
    )
    main(
        [
            "forward",
            str(tmp_path / "m.mat"),
            "--conductivity",
            str(tmp_path / "img.mat"),
            "--out",
            str(tmp_path / "b.mat"),
        ]
    )
    a, b = (read_mat(tmp_path / f)["data"].meas for f in ("a.mat", "b.mat"))
    np.testing.assert_allclose(a, b, rtol=1e-12)
    assert np.abs(a).max() < np.abs(d.meas).max()
    assert "measurements" in capsys.readouterr().out


@pytest.mark.data
@_needs("solver.forward")
def test_forward_command_reproduces_eidors_reference(tmp_path):
    src = data_file("eidors", "eidors_n3r2_reference.mat")
    assert main(["forward", str(src), "--out", str(tmp_path / "vh.mat")]) == 0
    vh = read_mat(tmp_path / "vh.mat")["data"].meas
    ref = read_mat(src)["ref"]["vh"]
    assert np.abs(vh - ref).max() <= 1e-8 * np.abs(ref).max()


def test_forward_command_errors_exit_2(tmp_path, capsys):
    (tmp_path / "x.mat").write_bytes(b"garbage" * 50)
    assert main(["forward", str(tmp_path / "x.mat"), "--out", str(tmp_path / "o.mat")]) == 2
    assert "not a MATLAB .mat file" in capsys.readouterr().err
    m = cube_model().with_(stimulation=())
    write_mat(tmp_path / "m.mat", fwd_model=m)
    assert main(["forward", str(tmp_path / "m.mat"), "--out", str(tmp_path / "o.mat")]) == 2
    assert "no stimulation patterns" in capsys.readouterr().err
    assert not (tmp_path / "o.mat").exists()


@_needs("solver.inverse")
def test_reconstruct_command_writes_image_on_rec_mesh(tmp_path):
    m = cube_model()
    inv = dual_inverse(m)
    write_mat(tmp_path / "inv.mat", inv_model=inv)
    rng = np.random.default_rng(3)
    vh = rng.random(m.n_meas) + 1.0
    vi = vh * (1 + 0.01 * rng.standard_normal(m.n_meas))
    write_mat(tmp_path / "ref.mat", data=Data(vh))
    write_mat(tmp_path / "d.mat", data=Data(vi))
    argv = [
        "reconstruct",
        str(tmp_path / "inv.mat"),
        "--ref",
        str(tmp_path / "ref.mat"),
        "--data",
        str(tmp_path / "d.mat"),
        "--out",
        str(tmp_path / "img.mat"),
    ]
    assert main(argv) == 0
    img = read_mat(tmp_path / "img.mat")["img"]
    assert img.elem_data.shape == (inv.rec_model.n_elems,)
    assert img.fwd_model.n_elems == inv.rec_model.n_elems
    assert np.isfinite(img.elem_data).all() and np.abs(img.elem_data).max() > 0


def test_load_models_from_a_folder(tmp_path):
    m = cube_model()
    write_mat(tmp_path / "fwd_model.mat", fwd_model=m)
    write_mat(tmp_path / "inv_model.mat", inv_model=dual_inverse(m))
    fwd, inv, name = load_models(tmp_path)
    assert fwd.n_elems == m.n_elems and inv.rec_model is not None and name == tmp_path.name


def test_report_table_and_verdict():
    rows = [
        CrosscheckRow("vh", (928,), 3e-13, 1e-8, 0.1, 0.2),
        CrosscheckRow("rec", (828,), 2e-5, 1e-6, 0.5, 0.4),
    ]
    r = CrosscheckReport("n3r2", {"nodes": 252, "elems": 828}, rows, valid=True)
    text = r.table()
    assert "measurements vh" in text and "3.00e-13" in text and "DIFFERS" in text
    assert not r.ok
    r.rows = rows[:1]
    assert r.ok and text.endswith("NOT within tolerance")


@pytest.mark.octave
def test_crosscheck_command_says_what_is_missing(tmp_path, monkeypatch, capsys):
    write_mat(tmp_path / "fwd_model.mat", fwd_model=cube_model())
    monkeypatch.setenv("EIDORS_DIR", str(tmp_path / "no_eidors"))
    assert main(["crosscheck", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds no startup.m" in err and "eidors.org" in err
