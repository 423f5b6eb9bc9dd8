"""The quality report reproduces TetGen's own -V statistics bin by bin."""

from __future__ import annotations

import json

import numpy as np
import pytest
import pyvista as pv

from meshgen.quality import (
    ASPECT_LABELS,
    DIHEDRAL_LABELS,
    FACE_LABELS,
    dihedral_angles,
    face_angles,
    mesh_faces,
    parse_tetgen_report,
    quality_report,
    quality_table,
    radius_edge_ratios,
    tet_aspect_ratios,
    write_quality_json,
)
from meshgen.tetra.mesh import tetrahedralize
from meshgen.types import TetMesh, TriSurface
from solver.topology import TET_FACES


def _sphere(radius, center=(0.0, 0.0, 0.0), nsub=3, name="", seed=0):
    """An icosphere with jittered vertices: no exactly equal angles (an angle of exactly
    60 degrees falls in either bin depending on rounding, in TetGen as here)."""
    s = pv.Icosphere(radius=radius, center=center, nsub=nsub)
    p = np.asarray(s.points, float)
    p += np.random.default_rng(seed).normal(scale=0.02 * radius / 2**nsub, size=p.shape)
    return TriSurface(p, s.faces.reshape(-1, 4)[:, 1:], name=name)


@pytest.fixture(scope="module")
def tetgen_run():
    """A two-region mesh and TetGen's own report on it (no improvement afterwards)."""
    outer = _sphere(0.12, name="thorax")
    inner = _sphere(0.05, center=(0.031, -0.007, 0.013), name="right_lung", seed=1)
    mesh, text = tetrahedralize(outer, [inner], max_volume={1: 2e-6, 2: 1e-6}, verbose_report=True)
    return mesh, text


def test_histograms_equal_tetgen_bin_by_bin(tetgen_run):
    mesh, text = tetgen_run
    ref = parse_tetgen_report(text)
    mine = quality_report(mesh)
    assert mine.n_tets > 1000
    assert mine.aspect_hist == ref["aspect_hist"]
    assert mine.face_angle_hist == ref["face_angle_hist"]
    assert mine.dihedral_hist == ref["dihedral_hist"]
    # Counting conventions: 6 dihedrals per tet, 3 angles per mesh face (each face once).
    assert sum(ref["dihedral_hist"]) == 6 * mine.n_tets
    assert sum(ref["aspect_hist"]) == mine.n_tets
    n_faces = (4 * mine.n_tets + mine.n_boundary_faces) // 2
    assert sum(ref["face_angle_hist"]) == 3 * n_faces


def test_extremes_equal_tetgen(tetgen_run):
    mesh, text = tetgen_run
    ref = parse_tetgen_report(text)
    mine = quality_report(mesh)
    for key in ("volume", "edge", "aspect_ratio", "face_angle", "dihedral"):
        # TetGen prints 5 significant digits (the largest angles truncated to 8 characters).
        assert np.allclose(getattr(mine, key), ref[key], rtol=2e-4), key


def test_single_tet_values():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    elems = np.array([[0, 1, 2, 3]])
    d = np.sort(dihedral_angles(nodes, elems)[0])
    assert np.allclose(d, [54.7356, 54.7356, 54.7356, 90, 90, 90], atol=1e-4)
    # Longest edge sqrt(2) over the smallest height (onto the slanted face, 1/sqrt(3)).
    assert tet_aspect_ratios(nodes, elems)[0] == pytest.approx(np.sqrt(6.0))
    fa = face_angles(nodes, np.array([[0, 1, 2], [1, 2, 3]]))
    assert np.allclose(np.sort(fa[0]), [45, 45, 90]) and np.allclose(fa[1], 60.0)
    # Orientation does not matter.
    assert np.allclose(
        dihedral_angles(nodes, elems[:, [0, 2, 1, 3]]), dihedral_angles(nodes, elems)
    )


def test_report_bins_shares_and_files(tetgen_run, tmp_path):
    mesh, _ = tetgen_run
    r = quality_report(mesh)
    assert len(r.aspect_hist) == len(ASPECT_LABELS) == 12
    assert len(r.face_angle_hist) == len(FACE_LABELS) == 18
    assert len(r.dihedral_hist) == len(DIHEDRAL_LABELS) == 18
    d = dihedral_angles(mesh.nodes, mesh.elems)
    assert r.dihedral_in_band == pytest.approx(np.mean((d >= 10.7) & (d <= 164.8)))
    assert r.n_aspect_gt10 == int((tet_aspect_ratios(mesh.nodes, mesh.elems) > 10).sum())
    assert set(r.region_volumes) == {1, 2}
    assert r.region_volumes[2] == pytest.approx(4 / 3 * np.pi * 0.05**3, rel=0.02)
    table = quality_table({"forward": r, "again": r})
    assert "dihedral in [10.7, 164.8]" in table and "forward" in table.splitlines()[0]
    path = tmp_path / "q" / "quality.json"
    write_quality_json(path, {"forward": r}, note="x")
    back = json.loads(path.read_text())
    assert back["forward"]["dihedral_hist"] == r.dihedral_hist
    assert back["forward"]["dihedral_bins"][9] == "80 - 110" and back["note"] == "x"
    assert [p.name for p in path.parent.iterdir()] == ["quality.json"]  # no temp file left


def test_parse_needs_the_quality_block():
    with pytest.raises(ValueError, match="V switch"):
        parse_tetgen_report("Delaunizing vertices...\n")


def test_degenerate_single_face_mesh_report():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 1e-3]], float)
    m = TetMesh(nodes, [[0, 1, 2, 3]], [1], [[0, 2, 1]], [0])
    r = quality_report(m)
    assert r.n_aspect_gt10 == 1 and r.dihedral_in_band < 1.0


def test_mesh_faces_are_every_triangle_once_in_key_order(tetgen_run):
    mesh, _ = tetgen_run
    tri = np.sort(mesh.elems[:, TET_FACES].reshape(-1, 3), axis=1)
    # np.unique over rows sorts them lexicographically: the order of the face keys
    assert np.array_equal(mesh_faces(mesh.elems), np.unique(tri, axis=0))


def test_report_measures_equal_the_public_functions(tetgen_run):
    mesh, _ = tetgen_run
    r = quality_report(mesh)
    aspect = tet_aspect_ratios(mesh.nodes, mesh.elems)
    dihed = dihedral_angles(mesh.nodes, mesh.elems)
    # the report shares one set of corners, areas and edges: the same numbers bit for bit
    assert r.aspect_ratio == (float(aspect.min()), float(aspect.max()))
    assert r.dihedral == (float(dihed.min()), float(dihed.max()))
    assert r.radius_edge_max == float(radius_edge_ratios(mesh.nodes, mesh.elems).max())
    fang = face_angles(mesh.nodes, mesh_faces(mesh.elems))
    assert r.face_angle == (float(fang.min()), float(fang.max()))
