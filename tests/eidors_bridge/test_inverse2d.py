"""3D-2D (2½-D) dual models: the belt-plane section mesh, ``build --inverse 2d``, the
EIDORS file (rec_model with z_depth) and EIDORS's ``inv_solve`` and ``mk_*_c2f`` on it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.sparse as sp

from eidors_bridge.cli import main
from eidors_bridge.errors import BridgeError
from eidors_bridge.mat.matfile import read_inverse_model, write_mat
from eidors_bridge.mat.slab_struct import slab_of, with_slab
from eidors_bridge.octave.runner import run_script
from eidors_bridge.pipeline.inverse2d import default_slab_mm, slab_dual
from eidors_bridge.pipeline.models import BuildOptions
from eidors_bridge.pipeline.recovery import lung_recovery
from meshgen.electrodes.tri2d import triangle_min_angles
from meshgen.errors import MeshgenError
from meshgen.tetra.slab2d import belt_plane, section_mesh
from solver.assembly import elem_volumes
from solver.c2f_slab import slab_coarse2fine
from solver.forward import forward
from solver.inverse import reconstruct
from solver.model import ForwardModel, InverseModel
from tests.eidors_bridge.helpers import cube_model

Z0, HALF = 0.5, 0.25


def _dual(n: int = 4, n_elec: int = 8, h: float = 0.2):
    fine = cube_model(n=n, n_elec=n_elec)
    s = section_mesh(fine.nodes, fine.boundary, Z0, h)
    rec = with_slab(ForwardModel(nodes=s.nodes, elems=s.elems, name="rec2d"), Z0, HALF)
    c2f = slab_coarse2fine(fine, rec, Z0, HALF)
    inv = InverseModel(fwd_model=fine.with_(coarse2fine=c2f), rec_model=rec, hyperparameter=0.05)
    return fine, rec, inv


def _blob(fine):
    c = fine.nodes[fine.elems].mean(axis=1)
    sigma = np.ones(fine.n_elems)
    sigma[np.linalg.norm(c[:, :2] - 0.3, axis=1) < 0.2] = 2.0
    return forward(fine, 1.0).meas, forward(fine, sigma).meas


def test_section_mesh_of_a_cube_fills_the_square():
    fine = cube_model(n=3)
    s = section_mesh(fine.nodes, fine.boundary, Z0, 0.1)
    area = elem_volumes(s.nodes, s.elems, signed=True)
    assert np.all(area > 0)  # counter-clockwise
    assert area.sum() == pytest.approx(1.0, rel=1e-12)
    assert triangle_min_angles(s.nodes, s.elems).min() > 25.0
    assert s.outline.shape[0] == 40  # perimeter 4 m at 0.1 m
    assert s.z0 == Z0
    with pytest.raises(MeshgenError, match="misses the mesh"):
        section_mesh(fine.nodes, fine.boundary, 2.0, 0.1)
    with pytest.raises(MeshgenError, match="positive"):
        section_mesh(fine.nodes, fine.boundary, Z0, 0.0)


def test_belt_plane_and_default_slab():
    assert belt_plane(np.array([0.1, 0.1, 0.2, 0.2])) == pytest.approx(0.15)
    with pytest.raises(MeshgenError):
        belt_plane(np.array([]))
    assert default_slab_mm(22.0, np.array([0.1, 0.1])) == 22.0
    assert default_slab_mm(22.0, np.array([0.1, 0.15])) == pytest.approx(72.0)


def test_slab_dual_of_a_cube_model():
    fine = cube_model(n=4, n_elec=8)
    rec, c2f, info = slab_dual(fine, "coarse", slab_mm=200.0)
    assert rec.dim == 2 and c2f.shape == (fine.n_elems, rec.n_elems)
    assert info["z0_mm"] == pytest.approx(500.0) and info["z_depth_mm"] == 100.0
    assert slab_of(rec) == pytest.approx((0.5, 0.1))
    vf = elem_volumes(fine.nodes, fine.elems)
    np.testing.assert_allclose((c2f.T @ vf).sum(), 1.0 * 0.2, rtol=1e-12)


def test_options_refuse_bad_inverse_and_slab():
    with pytest.raises(BridgeError, match="inverse"):
        BuildOptions(inverse="4d")
    with pytest.raises(BridgeError, match="slab"):
        BuildOptions(slab=30.0)  # a slab needs --inverse 2d
    with pytest.raises(BridgeError, match="slab"):
        BuildOptions(inverse="2d", slab=-5.0)
    assert BuildOptions(inverse="2d", slab=30.0).to_json()["slab"] == 30.0


def test_cli_slab_without_2d_is_an_error(capsys):
    assert main(["build", "--phantom", "--out", "unused", "--slab", "30"]) == 2
    assert "slab" in capsys.readouterr().err


def test_dual_2d_file_round_trip_and_reconstruct(tmp_path):
    fine, rec, inv = _dual()
    write_mat(tmp_path / "inv_model.mat", inv_model=inv)
    back = read_inverse_model(tmp_path / "inv_model.mat")
    assert back.rec_model.dim == 2
    assert slab_of(back.rec_model) == pytest.approx((Z0, HALF))
    assert abs(sp.csr_matrix(back.fwd_model.coarse2fine) - inv.fwd_model.coarse2fine).max() == 0
    vh, vi = _blob(fine)
    x = reconstruct(inv, vh, vi)
    # inv shares its CEM system with `fine`, which keeps the factorisations of simulating
    # vh (solver.forward keeps the latest two); the model read back is a new system,
    # analysed and factorised afresh: the two agree to round-off (1.4e-14 of 0.3 here)
    np.testing.assert_allclose(
        reconstruct(back, vh, vi), x, rtol=1e-10, atol=1e-12 * np.abs(x).max()
    )
    # the conducting blob (x, y near 0.3) shows up positive, the far corner does not
    c = rec.nodes[rec.elems].mean(axis=1)
    near = np.linalg.norm(c - 0.3, axis=1) < 0.2
    far = np.linalg.norm(c - 0.8, axis=1) < 0.2
    assert x[near].mean() > 0 > x[far].mean() - 0.5 * x[near].mean()


def test_lung_recovery_on_slab_prisms():
    fine, rec, inv = _dual(n=4, h=0.2)
    c = fine.nodes[fine.elems].mean(axis=1)
    regions = dict(fine.regions)
    regions["right_lung"] = np.flatnonzero(c[:, 0] > 0.75)
    regions["left_lung"] = np.flatnonzero(c[:, 0] < 0.25)
    fine = fine.with_(regions=regions)
    c2f = inv.fwd_model.coarse2fine
    cc = rec.nodes[rec.elems].mean(axis=1)
    x = -((cc[:, 0] > 0.75) | (cc[:, 0] < 0.25)).astype(float)
    r = lung_recovery(x, fine, rec, c2f, threshold=0.5)
    # the true lungs counted are those inside the slab (2 x 0.25 x 1 x 0.5 m^3)
    assert r.true_volume_ml == pytest.approx(0.25e6, rel=1e-9)
    assert r.dice > 0.8
    assert r.com_error_right_mm < 60 and r.com_error_left_mm < 60


@pytest.mark.slow
def test_build_inverse_2d_phantom(tmp_path):
    out = tmp_path / "b2d"
    argv = ["-q", "build", "--phantom", "--preset", "coarse", "--rings", "1",
            "--electrodes-per-ring", "16", "--inverse", "2d", "--slab", "40",
            "--hyperparameter", "0.01", "--no-figures", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    imdl = read_inverse_model(out / "inv_model.mat")
    assert imdl.rec_model.dim == 2 and imdl.fwd_model.dim == 3
    z0, d = slab_of(imdl.rec_model)
    assert d == pytest.approx(0.02)
    record = json.loads((out / "build.json").read_text())
    assert record["options"]["inverse"] == "2d"
    assert record["source"]["inverse_2d"]["z0_mm"] == pytest.approx(1000 * z0, abs=1e-3)
    assert "2D inverse (3D-2D)" in record["summary"]
    # fine elements wholly outside the slab keep the background
    fm = imdl.fwd_model
    z = fm.nodes[fm.elems][..., 2]
    rows = np.asarray(sp.csr_matrix(fm.coarse2fine).sum(axis=1)).ravel()
    assert np.all(rows[(z.min(axis=1) > z0 + d) | (z.max(axis=1) < z0 - d)] == 0)
    assert rows.max() <= 1 + 1e-9 and rows.max() > 1 - 1e-9
    assert main(["-q", "simulate", str(out)]) == 0
    assert main(["-q", "reconstruct", str(out), "--no-figures"]) == 0
    rec = json.loads((out / "reconstruction" / "recovery.json").read_text())
    assert rec  # lung recovery defined on the slab prisms


@pytest.mark.octave
@pytest.mark.eidors
@pytest.mark.slow
def test_eidors_inv_solve_and_c2f_of_the_2d_dual_model():
    """EIDORS runs the written 3D-2D dual model: inv_solve equals thoraxmesh's reconstruct;
    its exact mk_analytic_c2f equals the slab map, its sampled mk_approx_c2f roughly."""
    fine, _, inv = _dual()
    vh, vi = _blob(fine)
    x = reconstruct(inv, vh, vi)
    task = {"vh": vh, "vi": vi, "z0": Z0, "z_depth": HALF, "c2f": 1.0}
    res = run_script(
        "thoraxmesh_slab2d", {"inv_model": inv, "task": task}, eidors=True, timeout=900
    ).result["res"]
    scale = np.abs(x).max()
    assert scale > 0
    np.testing.assert_allclose(np.ravel(res["rec"]), x, rtol=0, atol=1e-6 * scale)
    ours = inv.fwd_model.coarse2fine.toarray()
    analytic = sp.csr_matrix(res["c2f_analytic"]).toarray()
    approx = sp.csr_matrix(res["c2f_approx"]).toarray()
    assert analytic.shape == approx.shape == ours.shape
    assert np.abs(analytic - ours).max() <= 1e-9
    # mk_approx_c2f samples points (and counts fine elements whose shrunk vertices lie in
    # one triangle and within z_depth as wholly inside): agreement to its sampling only
    rel = np.linalg.norm(approx - ours) / np.linalg.norm(ours)
    assert rel < 0.35
    assert np.abs(approx.sum(axis=0) - ours.sum(axis=0)).max() <= 0.5 * ours.sum(axis=0).max()
    np.testing.assert_allclose(np.ravel(res["rec_eidors_c2f"]), x, rtol=0, atol=1e-6 * scale)
