"""TetGen meshes: regions, markers, volumes, targets, determinism, errors, files, CLI."""

from __future__ import annotations

import json

import meshio
import numpy as np
import pytest
import pyvista as pv

from eidors_bridge.cli import main
from meshgen import labels as L
from meshgen.errors import SurfaceError, TetgenError
from meshgen.io.meshes import write_msh, write_stl, write_tetmesh, write_tetmesh_vtu
from meshgen.quality import quality_report
from meshgen.sizes import PRESETS, MeshSizes, get_sizes
from meshgen.tetra.mesh import (
    build_forward_mesh,
    build_inverse_mesh,
    interior_point,
    mesh_labels,
    tetrahedralize,
    volume_comparison,
)
from meshgen.types import TriSurface
from tests.meshgen.synthetic_labels import ellipsoid_labels


def _sphere(radius, center=(0.0, 0.0, 0.0), nsub=3, name=""):
    s = pv.Icosphere(radius=radius, center=center, nsub=nsub)
    return TriSurface(np.asarray(s.points, float), s.faces.reshape(-1, 4)[:, 1:], name=name)


def _phantom_surfaces():
    outer = _sphere(0.12, name="thorax")
    # Electrode 1: the faces around the +x pole; electrode 2 around -x.
    c = outer.points[outer.faces].mean(axis=1)
    markers = np.where(c[:, 0] > 0.11, 1, np.where(c[:, 0] < -0.11, 2, 0))
    outer = TriSurface(outer.points, outer.faces, markers, name="thorax")
    lungs = [_sphere(0.035, (0.045, 0.0, 0.0), name="right_lung"),
             _sphere(0.03, (-0.045, 0.0, 0.01), name="left_lung")]  # fmt: skip
    return outer, lungs


def _areas(nodes, tri):
    p = nodes[tri]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


@pytest.fixture(scope="module")
def forward():
    outer, lungs = _phantom_surfaces()
    return outer, lungs, build_forward_mesh(outer, lungs, sizes="coarse")


def test_forward_regions_volumes_and_orientation(forward):
    outer, lungs, m = forward
    assert sorted(np.unique(m.elem_regions).tolist()) == [1, 2, 3]
    assert np.all(m.volumes > 0)
    vol = np.abs(m.volumes)
    for lung, region in zip(lungs, (2, 3), strict=True):
        assert vol[m.elem_regions == region].sum() == pytest.approx(lung.enclosed_volume, rel=1e-9)
    assert vol.sum() == pytest.approx(outer.enclosed_volume, rel=1e-9)
    assert m.meta["tetgen_switches"].startswith("pq1.4/8aA")


def test_markers_carried_to_boundary_faces(forward):
    outer, _, m = forward
    assert set(np.unique(m.boundary_markers).tolist()) == {0, 1, 2}
    for k in (1, 2):
        expected = outer.face_areas[outer.markers == k].sum()
        got = _areas(m.nodes, m.boundary[m.boundary_markers == k]).sum()
        assert got == pytest.approx(expected, rel=1e-9)
    assert _areas(m.nodes, m.boundary).sum() == pytest.approx(outer.face_areas.sum(), rel=1e-9)
    # Boundary faces point outwards.
    c = m.nodes[m.boundary].mean(axis=1)
    p = m.nodes[m.boundary]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert np.all(np.einsum("ij,ij->i", n, c) > 0)


def test_forward_mesh_meets_quality_targets(forward):
    r = quality_report(forward[2])
    assert r.dihedral_in_band >= 0.999
    assert r.n_aspect_gt10 <= 0.001 * r.n_tets


def test_inverse_mesh_is_one_region():
    outer, _ = _phantom_surfaces()
    m = build_inverse_mesh(outer, sizes="coarse")
    assert set(np.unique(m.elem_regions).tolist()) == {1}
    r = quality_report(m)
    assert r.n_aspect_gt10 == 0 and r.dihedral_in_band >= 0.999


def test_same_input_same_mesh():
    outer, lungs = _phantom_surfaces()
    a = build_forward_mesh(outer, lungs, sizes="coarse")
    b = build_forward_mesh(outer, lungs, sizes="coarse")
    for key in ("nodes", "elems", "elem_regions", "boundary", "boundary_markers"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key


def test_intersecting_surfaces_are_named_and_tetgen_crash_is_contained():
    outer = _sphere(0.1, name="thorax")
    bad = [_sphere(0.04, (0.03, 0.0, 0.0), name="right_lung"),
           _sphere(0.04, (-0.03, 0.005, 0.002), name="left_lung")]  # fmt: skip
    with pytest.raises(SurfaceError, match=r"right_lung intersects left_lung|near RAS"):
        build_forward_mesh(outer, bad, sizes="coarse")
    # Without the check TetGen itself fails (or aborts in its child process).
    with pytest.raises(TetgenError):
        build_forward_mesh(outer, bad, sizes="coarse", check=False)


def test_sizes_that_cannot_be_met():
    outer, lungs = _phantom_surfaces()
    with pytest.raises(TetgenError, match="more than"):
        tetrahedralize(outer, lungs, max_volume={1: 1e-13})
    with pytest.raises(TetgenError, match="radius_edge"):
        MeshSizes(radius_edge=0.9)
    with pytest.raises(TetgenError, match="min_dihedral"):
        MeshSizes(min_dihedral=35.0)
    with pytest.raises(TetgenError, match="finer than"):
        MeshSizes(lung_edge=2.0)
    with pytest.raises(TetgenError, match="unknown mesh preset"):
        get_sizes("medium")
    with pytest.raises(TetgenError, match="no region id"):
        tetrahedralize(outer, [_sphere(0.03, name="liver")])


def test_interior_point_inside_and_outside():
    outer, lungs = _phantom_surfaces()
    p = interior_point(outer, lungs)
    assert np.linalg.norm(p) < 0.12
    for lung in lungs:
        centre = lung.points.mean(axis=0)
        assert np.linalg.norm(p - centre) > 0.03
    q = interior_point(lungs[0])
    assert np.linalg.norm(q - (0.045, 0, 0)) < 0.035


def test_presets_are_ordered():
    fine, default, coarse = PRESETS["ultra-fine"], PRESETS["default"], PRESETS["coarse"]
    assert fine.thorax_edge < default.thorax_edge < coarse.thorax_edge
    assert default.inverse_edge > default.thorax_edge


@pytest.fixture(scope="module")
def synthetic_meshes():
    return mesh_labels(ellipsoid_labels(4.0, airway=True), "coarse")


def test_labels_to_meshes(synthetic_meshes):
    m = synthetic_meshes
    vols = volume_comparison(m)
    assert abs(vols["thorax"]["relative"]) < 0.02
    assert abs(vols["inverse_thorax"]["relative"]) < 0.02
    assert abs(vols["right_lung"]["relative"]) < 0.03
    assert abs(vols["left_lung"]["relative"]) < 0.03
    for mesh in (m.forward, m.inverse):
        r = quality_report(mesh)
        assert r.dihedral_in_band >= 0.999 and r.n_aspect_gt10 == 0
    # Forward and inverse meshes share no node layout (no inverse crime) but the body.
    assert m.inverse.elems.shape[0] < 0.5 * m.forward.elems.shape[0]
    assert not np.array_equal(np.unique(m.inverse.nodes, axis=0)[:50],
                              np.unique(m.forward.nodes, axis=0)[:50])  # fmt: skip
    assert set(m.timings) == {"surfaces", "forward", "inverse"}


def test_exports_round_trip(synthetic_meshes, tmp_path):
    fwd = synthetic_meshes.forward
    write_tetmesh_vtu(tmp_path / "f.vtu", fwd)
    back = meshio.read(tmp_path / "f.vtu")
    tets = back.cells_dict["tetra"]
    assert np.array_equal(tets, fwd.elems) and np.allclose(back.points, fwd.nodes)
    blocks = [c.type for c in back.cells]
    region = back.cell_data["region"][blocks.index("tetra")]
    assert np.array_equal(region, fwd.elem_regions)
    write_msh(tmp_path / "f.msh", fwd)
    msh = meshio.read(tmp_path / "f.msh")
    phys = msh.cell_data_dict["gmsh:physical"]
    assert np.array_equal(np.sort(np.unique(phys["tetra"])), [1, 2, 3])
    assert np.all(phys["triangle"] == 100)
    write_stl(tmp_path / "t.stl", synthetic_meshes.surfaces.thorax)
    stl = meshio.read(tmp_path / "t.stl")
    assert stl.cells_dict["triangle"].shape[0] == synthetic_meshes.surfaces.thorax.faces.shape[0]
    with pytest.raises(ValueError, match="choose one of"):
        write_tetmesh(tmp_path / "f.xyz", fwd)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.msh", "f.vtu", "t.stl"]


def test_mesh_command(tmp_path, capsys):
    from meshgen.io import write_labels

    labels = tmp_path / "labels.nii.gz"
    write_labels(labels, ellipsoid_labels(6.0))
    out = tmp_path / "out"
    assert main(["mesh", str(labels), "--out", str(out), "--preset", "coarse"]) == 0
    printed = capsys.readouterr().out
    # one summary line per mesh; the 70-line histogram table is in quality.txt (or -v)
    assert "dihedrals in [10.7, 164.8] deg" in printed and "right_lung" in printed
    assert "min/max dihedral" not in printed
    assert "dihedral in [10.7, 164.8]" in (out / "quality.txt").read_text()
    for name in ("fwd_mesh.vtu", "inv_mesh.vtu", "quality.json", "fwd_mesh.msh",
                 "thorax.stl", "right_lung.stl", "left_lung.stl", "inv_thorax.stl"):  # fmt: skip
        assert (out / name).is_file(), name
    q = json.loads((out / "quality.json").read_text())
    assert q["forward"]["n_tets"] > q["inverse"]["n_tets"] > 0
    assert q["source"]["kind"] == "labels" and q["preset"] == "coarse"
    assert set(q["volumes"]) == {"thorax", "inverse_thorax", "right_lung", "left_lung"}
    fwd = meshio.read(out / "fwd_mesh.vtu")
    assert fwd.points.max() < 0.5  # metres


def test_mesh_command_errors(tmp_path, capsys):
    from meshgen.io import write_labels

    vol = ellipsoid_labels(8.0)
    data = vol.data.copy()
    data[data == L.RIGHT_LUNG] = 1
    write_labels(tmp_path / "nolung.nii.gz", vol.with_data(data))
    assert main(["mesh", str(tmp_path / "nolung.nii.gz"), "--out", str(tmp_path / "o"),
                 "--preset", "coarse"]) == 2  # fmt: skip
    assert "right_lung" in capsys.readouterr().err
    data[data == 1] = 42  # another numbering
    write_labels(tmp_path / "other.nii.gz", vol.with_data(data))
    assert main(["mesh", str(tmp_path / "other.nii.gz"), "--out", str(tmp_path / "o")]) == 2
    assert "another numbering" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_phantom_labels_to_meshes():
    from meshgen.phantom import make_phantom

    m = mesh_labels(make_phantom(spacing_mm=6.0).labels, "coarse")
    for mesh in (m.forward, m.inverse):
        r = quality_report(mesh)
        assert r.dihedral_in_band >= 0.999 and r.n_aspect_gt10 <= 0.001 * r.n_tets
    assert sorted(np.unique(m.forward.elem_regions).tolist()) == [1, 2, 3]
    vols = volume_comparison(m)
    assert abs(vols["thorax"]["relative"]) < 0.02
    # 6 mm voxels and a thin lung margin around the heart: a few per cent at this scale.
    assert abs(vols["right_lung"]["relative"]) < 0.06
    assert abs(vols["left_lung"]["relative"]) < 0.06


def test_mesh_command_on_the_builtin_phantom(tmp_path):
    out = tmp_path / "ph"
    argv = ["mesh", "--out", str(out), "--preset", "coarse", "--phantom-spacing", "6"]
    assert main(argv) == 2  # the phantom only when asked for
    assert not out.exists()
    assert main([*argv, "--phantom"]) == 0
    q = json.loads((out / "quality.json").read_text())
    assert q["source"]["kind"] == "ct" and q["source"]["input"].startswith("phantom")
    assert q["forward"]["dihedral_in_band"] >= 0.999


@pytest.mark.data
@pytest.mark.slow
def test_lidc_3mm_ct_meets_targets(shared_data):
    from meshgen.io import read_ct
    from meshgen.segment.pipeline import segment_ct

    ct = read_ct(shared_data("ct", "lidc_chest_ct_3mm.nii.gz"))
    meshes = mesh_labels(segment_ct(ct).labels, "default")
    fwd, inv = quality_report(meshes.forward), quality_report(meshes.inverse)
    assert fwd.dihedral_in_band >= 0.999 and fwd.n_aspect_gt10 <= 0.001 * fwd.n_tets
    assert inv.dihedral_in_band >= 0.999 and inv.n_aspect_gt10 == 0
    vols = volume_comparison(meshes)
    assert abs(vols["thorax"]["relative"]) < 0.02
    assert abs(vols["right_lung"]["relative"]) < 0.03
    assert abs(vols["left_lung"]["relative"]) < 0.03
    assert 35_000 < fwd.n_tets < 70_000 and 5_000 < inv.n_tets < 10_000
    # The crevice at the left hilum (closed in the lung mask) left 9 flat tets here.
    assert fwd.n_aspect_gt10 <= 2


class _CheckFailed(Exception):
    pass


def _failing_check() -> None:
    raise _CheckFailed("the surface check ran and failed")


def test_the_check_beside_tetgen_raises_first():
    # build_*_mesh run the surface check while TetGen works in its child: a failed check
    # wins over TetGen's result and over errors of the input preparation
    outer, lungs = _phantom_surfaces()
    with pytest.raises(_CheckFailed):
        tetrahedralize(outer, lungs, meanwhile=_failing_check)
    with pytest.raises(_CheckFailed):
        tetrahedralize(outer, [_sphere(0.03, name="liver")], meanwhile=_failing_check)
    calls = []
    mesh, _ = tetrahedralize(outer, lungs, meanwhile=lambda: calls.append(1))
    assert calls == [1] and mesh.elems.shape[0] > 0
