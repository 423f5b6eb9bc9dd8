"""Imprinting electrodes as whole triangles: areas, topology, quality, errors."""

from __future__ import annotations

import numpy as np
import pytest

from meshgen.electrodes import (
    ElectrodeShape,
    Layout,
    PointSpec,
    RingSpec,
    add_electrodes,
    default_layout,
    electrode_report,
    place_electrodes,
)
from meshgen.electrodes.tri2d import triangle_min_angles
from meshgen.errors import ElectrodeError
from tests.meshgen.electrode_surfaces import (
    ellipsoid_surface,
    elliptic_cylinder_surface,
    is_closed_oriented,
)


@pytest.fixture(scope="module")
def ellipsoid():
    return ellipsoid_surface(subdiv=5)


@pytest.fixture(scope="module")
def two_rings(ellipsoid):
    return add_electrodes(ellipsoid, default_layout(2, 16))


def test_areas_exact_and_equal(two_rings):
    out, infos = two_rings
    rep = electrode_report(out, infos)
    assert rep.n_electrodes == 32
    assert rep.area_max_rel_error < 2e-4  # target: 2 %
    assert rep.area_cv < 1e-4  # target: 1 %
    np.testing.assert_allclose(rep.areas, [i.area for i in infos], rtol=1e-12)
    # Default triangle size: half the radius, so each circle's outline is a 13-gon.
    assert all(n >= 20 for n in rep.n_faces)
    for i in infos:
        assert _outline_edges(out.faces[out.markers == i.number]) >= 12


def _outline_edges(tri: np.ndarray) -> int:
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum())


def test_skin_around_electrodes_is_graded_not_over_refined(ellipsoid, two_rings):
    out, infos = two_rings
    plain, plain_infos = add_electrodes(ellipsoid, default_layout(2, 16), grading=None)
    # The same electrodes (points, triangles, areas) with and without the coarsening ...
    for a, b in zip(infos, plain_infos, strict=True):
        assert a.area == pytest.approx(b.area, rel=1e-12) and a.n_faces == b.n_faces
        fa = np.sort(out.points[out.faces[out.markers == a.number]].reshape(-1, 3), axis=0)
        fb = np.sort(plain.points[plain.faces[plain.markers == b.number]].reshape(-1, 3), axis=0)
        np.testing.assert_allclose(fa, fb, atol=1e-15)
    # ... but far fewer extra triangles than the imprint alone leaves (the skin edge here is
    # about the electrode triangle size), still of good shape and on the surface.
    n0 = ellipsoid.faces.shape[0]
    assert plain.faces.shape[0] - n0 > 300
    assert out.faces.shape[0] - n0 < 0.3 * (plain.faces.shape[0] - n0)
    assert triangle_min_angles(out.points, out.faces).min() > 15.0
    assert is_closed_oriented(out)
    assert out.enclosed_volume == pytest.approx(ellipsoid.enclosed_volume, rel=1e-4)


def test_markers_topology_and_geometry_kept(ellipsoid, two_rings):
    out, _infos = two_rings
    assert set(np.unique(out.markers)) == set(range(33))
    assert is_closed_oriented(out)
    assert out.enclosed_volume == pytest.approx(ellipsoid.enclosed_volume, rel=1e-4)
    assert out.face_areas.sum() == pytest.approx(ellipsoid.face_areas.sum(), rel=1e-4)
    # Every new vertex lies on the original surface (the ellipsoid's facets): check a
    # loose bound against the analytic ellipsoid.
    r = np.sum((out.points / np.array([0.16, 0.11, 0.22])) ** 2, axis=1)
    assert np.abs(r - 1).max() < 5e-3


def test_centres_are_vertices_and_spacing_equal(two_rings):
    out, infos = two_rings
    rep = electrode_report(out, infos)
    assert rep.centre_max_distance < 1e-12  # centres are mesh vertices
    assert rep.spacing_max_rel_dev < 0.01
    assert len(rep.spacing) == 2 and all(len(v) == 16 for v in rep.spacing.values())
    d = np.linalg.norm(out.points[:, None] - np.array([i.centre for i in infos])[None], axis=2)
    assert d.min(axis=0).max() < 1e-12


def test_no_overlap_simple_patches_and_outline(two_rings):
    out, infos = two_rings
    rep = electrode_report(out, infos)
    assert rep.shared_vertices == 0 and rep.min_gap > 0.01
    assert rep.all_simply_connected
    assert rep.outline_max_error < 3e-4  # within 0.3 mm of the requested circle
    # Electrode triangles lie inside the requested circle (chord distance), up to the
    # outline polygon's tolerance.
    for i in infos[:4]:
        tri = out.faces[out.markers == i.number]
        d = np.linalg.norm(out.points[np.unique(tri)] - i.centre, axis=1)
        assert d.max() < i.shape.radius + 3e-4


def test_triangle_quality_not_worse_than_a_bound(ellipsoid, two_rings):
    out, _ = two_rings
    ang = triangle_min_angles(out.points, out.faces)
    assert ang[out.markers > 0].min() > 30.0
    assert ang.min() > 20.0


def test_deterministic(ellipsoid, two_rings):
    out, _ = two_rings
    again, _ = add_electrodes(ellipsoid, default_layout(2, 16))
    assert np.array_equal(again.points, out.points)
    assert np.array_equal(again.faces, out.faces)
    assert np.array_equal(again.markers, out.markers)


def test_rect_zigzag_belt_on_cylinder():
    s = elliptic_cylinder_surface(0.15, 0.10, n_theta=180, n_z=60)
    lay = Layout(
        rings=(RingSpec(16, z_fraction=0.5, z_offsets_mm=(-25, 25)),),
        shape=ElectrodeShape.rect_mm(20, 30),
    )
    out, infos = add_electrodes(s, lay)
    rep = electrode_report(out, infos)
    assert rep.area_max_rel_error < 2e-4 and rep.area_cv < 1e-4
    assert len(rep.spacing) == 2 and rep.spacing_max_rel_dev < 0.01
    pz = np.array([i.plane_z for i in infos])
    np.testing.assert_allclose(pz[0::2], -0.025)
    np.testing.assert_allclose(pz[1::2], 0.025)
    z = np.array([i.centre[2] for i in infos])
    np.testing.assert_allclose(z, pz, atol=1e-12)  # centres stay in their ring plane
    # The rectangle is aligned: its vertices span 20 mm around the ring, 30 mm in z.
    tri = out.faces[out.markers == 1]
    p = out.points[np.unique(tri)]
    assert np.ptp(p[:, 2]) == pytest.approx(0.03, rel=0.01)
    assert np.ptp(p[:, 0]) == pytest.approx(0.02, rel=0.01)


def test_second_surface_gets_the_same_layout(ellipsoid, two_rings):
    _, infos = two_rings
    coarse = ellipsoid_surface(subdiv=3)
    out, inv = add_electrodes(coarse, infos)
    assert [i.number for i in inv] == [i.number for i in infos]
    moved = np.linalg.norm([a.centre - b.centre for a, b in zip(inv, infos, strict=True)], axis=1)
    assert moved.max() < 3e-3  # the coarse facets lie up to a few mm inside
    rep = electrode_report(out, inv)
    assert rep.area_max_rel_error < 2e-4 and rep.shared_vertices == 0
    # Ring electrodes keep their ring heights, hence equal spacing on the coarse cut too.
    assert [i.plane_z for i in inv] == [i.plane_z for i in infos]
    np.testing.assert_allclose([i.centre[2] for i in inv], [i.plane_z for i in infos], atol=1e-12)
    assert len(rep.spacing) == 2 and rep.spacing_max_rel_dev < 0.01


def test_explicit_points_and_per_electrode_impedance(ellipsoid):
    lay = Layout(
        points=(
            PointSpec(xyz_mm=(0.0, 112.0, 0.0), z_contact=0.05),
            PointSpec(angle_deg=180.0, z_fraction=0.5),
        )
    )
    _out, infos = add_electrodes(ellipsoid, lay)
    assert infos[0].centre[1] == pytest.approx(0.11, abs=1e-3)
    assert infos[1].centre[1] == pytest.approx(-0.11, abs=1e-3)  # posterior
    assert [i.z_contact for i in infos] == [0.05, 0.01]
    assert [i.ring for i in infos] == [0, 0]


def test_explicit_point_far_from_surface(ellipsoid):
    lay = Layout(points=(PointSpec(xyz_mm=(0.0, 150.0, 0.0)),))
    with pytest.raises(ElectrodeError, match=r"explicit electrode 1 .* is 40\.0 mm from"):
        place_electrodes(ellipsoid, lay)


def test_too_many_or_too_large_for_the_perimeter(ellipsoid):
    with pytest.raises(ElectrodeError, match=r"do not fit .*at most 40 fit.*radius 8\.\d mm"):
        place_electrodes(ellipsoid, Layout(rings=(RingSpec(48, z_fraction=0.5),)))
    with pytest.raises(ElectrodeError, match="at most"):
        place_electrodes(
            ellipsoid,
            Layout(rings=(RingSpec(16, z_fraction=0.5),), shape=ElectrodeShape.circle_mm(30)),
        )


def test_overlapping_electrodes(ellipsoid):
    lay = Layout(
        points=(PointSpec(angle_deg=0.0, z_fraction=0.5), PointSpec(angle_deg=5.0, z_fraction=0.5))
    )
    with pytest.raises(ElectrodeError, match="electrodes 1 and 2 overlap"):
        place_electrodes(ellipsoid, lay)
    lay = Layout(rings=(RingSpec(8, z_fraction=0.5), RingSpec(8, z_fraction=0.53)))
    with pytest.raises(ElectrodeError, match="overlap"):
        place_electrodes(ellipsoid, lay)


def test_mesh_size_option_controls_electrode_triangles(ellipsoid):
    lay = Layout(rings=(RingSpec(4, z_fraction=0.5),))
    _fine, a = add_electrodes(ellipsoid, lay, mesh_size=0.0015)
    _coarse, b = add_electrodes(ellipsoid, lay, mesh_size=0.005)
    assert a[0].n_faces > 3 * b[0].n_faces
    for info in (*a, *b):
        assert info.area == pytest.approx(info.shape.area, rel=2e-4)


def test_electrode_over_a_fold_is_refused():
    pv = pytest.importorskip("pyvista")
    from meshgen.types import TriSurface

    # A 15 mm thin slab: a 20 mm electrode on its narrow face would wrap over 90-degree
    # edges onto the side faces.
    box = pv.Box(bounds=(-0.0075, 0.0075, -0.1, 0.1, -0.15, 0.15), level=12, quads=False)
    box = box.clean()
    f = box.faces.reshape(-1, 4)[:, 1:]
    s = TriSurface(box.points, f)
    if s.enclosed_volume < 0:
        s = TriSurface(box.points, f[:, ::-1])
    assert is_closed_oriented(s)
    with pytest.raises(ElectrodeError, match="the surface folds"):
        add_electrodes(s, Layout(points=(PointSpec(xyz_mm=(0.0, 100.0, 0.0)),)))
    # A smaller electrode fits on the face.
    out, infos = add_electrodes(
        s, Layout(points=(PointSpec(xyz_mm=(0.0, 100.0, 0.0)),), shape=ElectrodeShape.circle_mm(5))
    )
    assert infos[0].area == pytest.approx(np.pi * 25e-6, rel=2e-4)
    assert is_closed_oriented(out)
