"""Measured outputs beyond one-step GN on a 3D mesh: ``reconstruct --method greit`` on a
device recording (TREND measures per GREIT plane in ``measured.json``, ``clinical.png``,
the report section) and ``reconstruct`` on a 3D-2D slab model folder (the same outputs
for the slab's plane)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from eidors_bridge.cli import main
from eidors_bridge.mat.matfile import write_mat
from eidors_bridge.mat.slab_struct import with_slab
from eidors_bridge.measured.greit import greit_planes, pixel_lung_fractions
from eidors_bridge.report.measured import measured_results
from meshgen.tetra.slab2d import section_mesh
from solver import InverseModel
from solver.c2f_slab import slab_coarse2fine
from solver.examples import box_ring_model
from solver.greit import GreitOptions, belt_z_edges, greit_model
from solver.model import ForwardModel
from tests.eidors_bridge.test_measured_cli import (
    _lungs,
    folder,  # noqa: F401  (the box recording)
)

#: The TREND measures every plane scope reports (a value or null with a reason).
MEASURES = ("tiv", "eeli", "cov", "gi", "rvd", "silent_spaces", "ventilation_shares")


def _finite(v) -> bool:
    """Every number in ``v`` (nested dicts / lists) is finite."""
    if isinstance(v, dict):
        return all(_finite(x) for x in v.values())
    if isinstance(v, list):
        return all(_finite(x) for x in v)
    if isinstance(v, float):
        return math.isfinite(v)
    return True


def _check_scope(scope: dict) -> None:
    why = scope["undefined"]
    for key in MEASURES:
        assert key in scope, key
        assert scope[key] is not None or key in why, f"{key} is null without a reason"
        assert _finite(scope[key]), key


def _box_fine():
    box = box_ring_model(amplitude=1.0)
    right, left = _lungs(box)
    return box.with_(regions={"right_lung": right, "left_lung": left})


def test_greit_on_a_recording_writes_trend_measures_per_plane(folder, capsys):  # noqa: F811
    get = folder / "breaths.get"
    out = folder / "greit_rec"
    argv = ["reconstruct", str(folder), "--method", "greit", "--ref", f"{get}:auto-min",
            "--data", str(get), "--frame-rate", "13", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "TREND, GREIT plane" in capsys.readouterr().out
    s = json.loads((out / "measured.json").read_text())
    assert s["method"].startswith("GREIT") and s["data"]["count"] == 40
    assert s["protocol"]["n_meas"] == 208
    clin = s["clinical"]
    assert clin["breaths"] == 4 and clin["tiv_unit"] == "image unit x cm^2"
    assert list(clin["scopes"]) == ["plane"]
    plane = clin["scopes"]["plane"]
    _check_scope(plane)
    assert plane["plane_z_mm"] == pytest.approx(250.0, abs=1e-6)
    # the right lung (RAS +x, so towards 0 of right->left) ventilates twice as much
    assert plane["cov"]["x_right_to_left"] < 0.48
    shares = plane["ventilation_shares"]
    assert shares["right_lung"] > shares["left_lung"] > 0
    assert plane["tiv"]["mean"] > 0 and plane["gi"] > 0
    for name in ("clinical.png", "global_signal.png", "greit_images.png"):
        assert (out / name).stat().st_size > 1000, name
    tables, figures = measured_results(out, label="GREIT: ")
    assert "GREIT: Clinical measures (TREND)" in tables
    assert {t for t, _, _ in figures} == {"GREIT: Global signal", "GREIT: Clinical measures"}


def test_greit_planes_of_a_voxel_grid_and_pixel_lungs():
    fine = _box_fine()
    g = greit_model(fine, GreitOptions(imgsz=(8, 8), z_edges=belt_z_edges(fine, 3), n_sim=50))
    (p,) = greit_planes([g])
    assert p.name == "plane" and p.z == pytest.approx(0.25)
    nx, ny, _ = g.grid.shape
    layer = np.flatnonzero(g.grid.inside)[p.rows] // (nx * ny)
    assert np.all(layer == g.grid.layer_of(0.25)) and p.rows.size == 64
    np.testing.assert_allclose(p.areas.sum(), 1.0, rtol=1e-12)  # the unit square
    right, left = pixel_lung_fractions(fine, p.bounds, p.z)
    # pixel centres at x in the lungs' bands are lung, the middle column is not
    c = p.centres
    band = (c[:, 1] > 0.35) & (c[:, 1] < 0.65)
    assert right[band & (c[:, 0] > 0.6) & (c[:, 0] < 0.8)].min() > 0.5
    assert left[band & (c[:, 0] > 0.2) & (c[:, 0] < 0.4)].min() > 0.5
    assert right[c[:, 0] < 0.5].max() == 0 and left[c[:, 0] > 0.5].max() == 0
    assert pixel_lung_fractions(box_ring_model(), p.bounds, p.z) is None


@pytest.fixture(scope="module")
def slab_folder(folder, tmp_path_factory):  # noqa: F811
    """The box recording on a 3D-2D dual model: the belt-plane section, slab +-0.1 m."""
    d = tmp_path_factory.mktemp("slab")
    fine = _box_fine()
    s = section_mesh(fine.nodes, fine.boundary, 0.25, 0.08)
    rec = with_slab(ForwardModel(nodes=s.nodes, elems=s.elems, name="rec2d"), 0.25, 0.1)
    c2f = slab_coarse2fine(fine, rec, 0.25, 0.1)
    inv = InverseModel(fine.with_(coarse2fine=c2f), rec_model=rec, hyperparameter=1e-3)
    write_mat(d / "inv_model.mat", inv_model=inv)
    (d / "breaths.get").write_bytes((folder / "breaths.get").read_bytes())
    return d


def test_reconstruct_on_a_slab_model_writes_the_measured_outputs(slab_folder, capsys):
    get = slab_folder / "breaths.get"
    out = slab_folder / "rec"
    argv = ["reconstruct", str(slab_folder), "--ref", f"{get}:auto-min", "--data", str(get),
            "--frame-rate", "13", "--hyperparameter", "0.001", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "TREND, plane" in capsys.readouterr().out
    s = json.loads((out / "measured.json").read_text())
    clin = s["clinical"]
    # the cells are slab prisms: volumes, so TIV in mL as on a 3D mesh
    assert clin["tiv_unit"] == "image unit x mL" and list(clin["scopes"]) == ["plane"]
    plane = clin["scopes"]["plane"]
    _check_scope(plane)
    assert plane["plane_z_mm"] == pytest.approx(250.0, abs=1e-6)
    assert plane["cov"]["x_right_to_left"] < 0.48
    assert plane["ventilation_shares"]["right_lung"] > plane["ventilation_shares"]["left_lung"]
    assert s["statistics"]["tidal"]["sides"]["ratio_left_right"] < 0.85
    for name in ("ring_images.png", "clinical.png", "global_signal.png"):
        assert (out / name).stat().st_size > 1000, name
    assert "ring_images.png" in s["files"] and "clinical.png" in s["files"]
    tables, figures = measured_results(out)
    assert "Clinical measures (TREND)" in tables
    assert "Measured images" in {t for t, _, _ in figures}
