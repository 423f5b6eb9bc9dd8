"""Surfaces from labels: closed, manifold, outward, smooth, nested, sized; and the checks."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv

from meshgen import childproc
from meshgen import labels as L
from meshgen.errors import SurfaceError
from meshgen.surface.check import (
    closest_distance,
    intersecting_pairs,
    point_triangle_distance,
    winding_number,
)
from meshgen.surface.extract import (
    _FORK_CHECK_FACES,
    _changed_faces,
    check_surfaces,
    extract_surfaces,
)
from meshgen.surface.remesh import remesh
from meshgen.surface.topology import edge_table, face_components, manifold_problems
from meshgen.types import TriSurface
from tests.meshgen.synthetic_labels import LEFT, RIGHT, THORAX, ellipsoid_labels


def _sphere(radius=1.0, center=(0.0, 0.0, 0.0), nsub=3, name="s") -> TriSurface:
    s = pv.Icosphere(radius=radius, center=center, nsub=nsub)
    return TriSurface(np.asarray(s.points, float), s.faces.reshape(-1, 4)[:, 1:], name=name)


@pytest.fixture(scope="module")
def surfaces():
    return extract_surfaces(ellipsoid_labels(4.0, airway=True), "coarse")


def _ellipsoid_residual(points_m, spec):
    (a, b, c), centre = spec
    x = (points_m * 1e3 - np.asarray(centre)) / np.asarray([a, b, c])
    # Radial distance to the ellipsoid, in mm, to first order.
    return (np.linalg.norm(x, axis=1) - 1.0) * min(a, b, c)


def test_surfaces_are_closed_oriented_manifolds(surfaces):
    for s in [surfaces.thorax, surfaces.inverse_thorax, *surfaces.organs]:
        assert manifold_problems(s.faces, s.points.shape[0]) == []
        assert s.enclosed_volume > 0
        assert face_components(s.faces).max() == 0  # one piece
        assert intersecting_pairs(s.points, s.faces).shape[0] == 0
        assert np.all(s.markers == 0)


def test_surfaces_follow_the_organ_without_staircase(surfaces):
    # In metres, on the ellipsoids to well under a voxel (4 mm): smooth, not blocky.
    for s, spec in [(surfaces.thorax, THORAX), (surfaces.organs[0], RIGHT),
                    (surfaces.organs[1], LEFT)]:  # fmt: skip
        r = _ellipsoid_residual(s.points, spec)
        assert np.abs(r).max() < 2.5
        assert np.abs(np.median(r)) < 1.0
    # Neighbouring faces meet at small angles (no 90-degree voxel steps).
    s = surfaces.organs[0]
    t = edge_table(s.faces)
    ef = t.edge_faces()
    p = s.points[s.faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", n[ef[:, 0]], n[ef[:, 1]])
    assert np.degrees(np.arccos(cos.min())) < 45.0


def test_organ_names_regions_and_airway_is_not_lung(surfaces):
    assert [s.name for s in surfaces.organs] == ["right_lung", "left_lung"]
    assert surfaces.organ_regions == (L.RIGHT_LUNG, L.LEFT_LUNG)
    assert surfaces.lungs == surfaces.organs
    # The airway tube (label 5, x^2 + y^2 < 8 mm, z > 0) lies between the lungs: neither
    # lung surface may enclose it.
    probe = np.array([[0.0, 0.0, 0.05]])
    for lung in surfaces.organs:
        assert winding_number(probe, lung.points, lung.faces)[0] < 0.5


def test_lungs_nested_with_clearance(surfaces):
    t = surfaces.thorax
    for lung in surfaces.organs:
        assert np.all(winding_number(lung.points[::20], t.points, t.faces) > 0.5)
        gap = closest_distance(lung.points, t.points, t.faces)
        assert gap.min() > 0.5 * 5.0e-3  # the coarse preset's clearance is 5 mm
    r, left = surfaces.organs
    assert closest_distance(r.points, left.points, left.faces).min() > 2.5e-3


def test_volumes_and_edge_lengths(surfaces):
    vol = surfaces.segmented_volumes
    assert vol["right_lung"] == pytest.approx(1038.08, rel=1e-3)  # voxel count of label 2
    for s in [surfaces.thorax, *surfaces.organs]:
        key = "thorax" if s.name == "thorax" else s.name
        assert s.enclosed_volume * 1e6 == pytest.approx(vol[key], rel=0.02)
    edges = lambda s: np.linalg.norm(  # noqa: E731
        s.points[s.faces] - s.points[np.roll(s.faces, 1, axis=1)], axis=2
    )
    assert np.median(edges(surfaces.thorax)) * 1e3 == pytest.approx(20.0, rel=0.2)
    assert np.median(edges(surfaces.organs[0])) * 1e3 == pytest.approx(15.0, rel=0.2)
    assert np.median(edges(surfaces.inverse_thorax)) * 1e3 == pytest.approx(30.0, rel=0.2)
    # Inverse skin: same body, different triangulation.
    assert surfaces.inverse_thorax.faces.shape[0] < 0.6 * surfaces.thorax.faces.shape[0]
    assert surfaces.inverse_thorax.enclosed_volume == pytest.approx(
        surfaces.thorax.enclosed_volume, rel=0.01
    )


def test_extraction_is_deterministic():
    a = extract_surfaces(ellipsoid_labels(6.0), "coarse")
    b = extract_surfaces(ellipsoid_labels(6.0), "coarse")
    for sa, sb in zip([a.thorax, *a.organs, a.inverse_thorax],
                      [b.thorax, *b.organs, b.inverse_thorax], strict=True):  # fmt: skip
        assert np.array_equal(sa.faces, sb.faces)
        assert np.array_equal(sa.points, sb.points)


def test_labels_without_lungs_are_refused():
    vol = ellipsoid_labels(8.0)
    data = vol.data.copy()
    data[data == L.LEFT_LUNG] = L.SOFT_TISSUE
    with pytest.raises(SurfaceError, match="left_lung"):
        extract_surfaces(vol.with_data(data), "coarse")
    with pytest.raises(SurfaceError, match="no body"):
        extract_surfaces(vol.with_data(np.zeros_like(data)), "coarse")


def test_lung_touching_the_skin_is_shrunk_to_the_clearance():
    vol = ellipsoid_labels(4.0)
    data = vol.data.copy()
    x = vol.index_to_ras(np.argwhere(np.ones(data.shape, bool)))[:, 0].reshape(data.shape)
    # Push the right lung out to the skin on the right side.
    data[
        (data == L.SOFT_TISSUE)
        & (x > 60)
        & (x < 150)
        & (
            np.abs(
                vol.index_to_ras(np.argwhere(np.ones(data.shape, bool)))[:, 1].reshape(data.shape)
            )
            < 20
        )
    ] = L.RIGHT_LUNG
    s = extract_surfaces(vol.with_data(data), "coarse")
    gap = closest_distance(s.organs[0].points, s.thorax.points, s.thorax.faces)
    assert gap.min() > 2.5e-3


def test_remesh_sphere_to_target_edge():
    s = pv.Icosphere(radius=1.0, nsub=4)
    faces = s.faces.reshape(-1, 4)[:, 1:]

    def unit(x):
        return x / np.linalg.norm(x, axis=1, keepdims=True)

    p, f = remesh(np.asarray(s.points, float), faces, 0.2, unit)
    assert manifold_problems(f, p.shape[0]) == []
    e = np.linalg.norm(p[f] - p[np.roll(f, 1, axis=1)], axis=2)
    assert np.median(e) == pytest.approx(0.2, rel=0.15)
    assert np.allclose(np.linalg.norm(p, axis=1), 1.0, atol=1e-9)


def test_manifold_problems_named():
    s = _sphere(nsub=1)
    assert manifold_problems(s.faces) == []
    assert "open" in manifold_problems(s.faces[1:])[0]
    flipped = s.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert any("orient" in p for p in manifold_problems(flipped))
    # Two spheres glued at one vertex: a pinched vertex.
    a, b = _sphere(nsub=1), _sphere(center=(2.0, 0, 0), nsub=1)
    fb = b.faces + a.points.shape[0]
    fb[fb == a.points.shape[0]] = 0  # share vertex 0
    problems = manifold_problems(np.vstack([a.faces, fb]))
    assert any("pinched" in p for p in problems)


def test_intersection_checks():
    a = _sphere(name="a")
    b = _sphere(center=(0.5, 0.13, 0.07), name="b")
    pts = np.vstack([a.points, b.points])
    tri = np.vstack([a.faces, b.faces + a.points.shape[0]])
    pairs = intersecting_pairs(pts, tri)
    assert pairs.shape[0] > 50
    assert np.all((pairs[:, 0] < a.faces.shape[0]) != (pairs[:, 1] < a.faces.shape[0]))
    assert intersecting_pairs(a.points, a.faces).shape[0] == 0
    # A vertex pulled through the far side of the sphere makes its fan cross the surface.
    p = a.points.copy()
    p[0] = -1.5 * p[0]
    assert intersecting_pairs(p, a.faces).shape[0] > 0
    with pytest.raises(SurfaceError, match=r"b intersects a|a intersects b|near RAS"):
        check_surfaces(a, [b])


def test_check_surfaces_messages():
    outer = _sphere(1.0, name="thorax")
    with pytest.raises(SurfaceError, match="not inside"):
        check_surfaces(outer, [_sphere(0.2, center=(3.0, 0, 0), name="right_lung")])
    with pytest.raises(SurfaceError, match="within"):
        check_surfaces(
            outer, [_sphere(0.5, center=(0.495, 0, 0), name="right_lung")], clearance=20.0
        )
    inside_out = TriSurface(outer.points, outer.faces[:, ::-1], name="thorax")
    with pytest.raises(SurfaceError, match="inwards"):
        check_surfaces(inside_out, [])


def test_point_triangle_distance_regions():
    a, b, c = (np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]]))
    pts = np.array([[0.2, 0.2, 1.0], [-1.0, -1.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.5, -2.0],
                    [1.0, 1.0, 0.0]])  # fmt: skip
    d = point_triangle_distance(pts, *(np.repeat(v, len(pts), axis=0) for v in (a, b, c)))
    assert np.allclose(d, [1.0, np.sqrt(2.0), 1.0, 2.0, np.sqrt(0.5)])


@pytest.mark.parametrize("forks", [True, False])
def test_check_surfaces_of_large_surfaces_keeps_its_error_order(monkeypatch, forks):
    # above _FORK_CHECK_FACES the intersections are tested in a forked child beside the
    # inside and clearance tests; its error still comes first, with or without a fork
    if not forks:
        monkeypatch.setattr(childproc, "can_fork", lambda: False)
    outer = _sphere(1.0, nsub=4, name="thorax")
    assert outer.faces.shape[0] + 5120 >= _FORK_CHECK_FACES
    check_surfaces(outer, [_sphere(0.4, center=(0.3, 0, 0), nsub=4, name="right_lung")], fork=True)
    # half out of the thorax: intersecting it and not inside it; the intersection is named
    poking = _sphere(0.4, center=(0.9, 0, 0), nsub=4, name="right_lung")
    with pytest.raises(SurfaceError, match=r"right_lung intersects thorax|thorax intersects"):
        check_surfaces(outer, [poking], clearance=5.0, fork=True)
    # wholly outside: no intersection, the inside test's error
    away = _sphere(0.4, center=(3.0, 0, 0), nsub=4, name="right_lung")
    with pytest.raises(SurfaceError, match="not inside"):
        check_surfaces(outer, [away], fork=True)
    # inside but too near the skin: the clearance error
    near = _sphere(0.4, center=(0.598, 0, 0), nsub=4, name="right_lung")
    with pytest.raises(SurfaceError, match="within"):
        check_surfaces(outer, [near], clearance=10.0, fork=True)


def test_check_surfaces_after_a_local_change_tests_what_changed():
    outer = _sphere(1.0, nsub=3, name="thorax")
    inner = _sphere(0.5, center=(0.2, 0, 0), nsub=3, name="right_lung")
    check_surfaces(outer, [inner])
    before = (outer, [inner])
    # nothing changed, or a vertex moved a little: accepted
    check_surfaces(outer, [inner], unchanged_from=before)
    p = outer.points.copy()
    p[0] *= 0.99
    check_surfaces(TriSurface(p, outer.faces, name="thorax"), [inner], unchanged_from=before)
    # the skin pushed through the lung by a local change: its changed faces are tested
    # against the unchanged lung
    tip = int(np.argmax(outer.points[:, 0]))
    p = outer.points.copy()
    p[tip] = [0.3, 0.0, 0.0]
    dented = TriSurface(p, outer.faces, name="thorax")
    with pytest.raises(SurfaceError, match="intersects"):
        check_surfaces(dented, [inner], unchanged_from=before)
    # and against the unchanged rest of the skin (a fold through itself)
    p = outer.points.copy()
    p[tip] = [-1.3, 0.05, 0.03]
    folded = TriSurface(p, outer.faces, name="thorax")
    with pytest.raises(SurfaceError, match="self-intersects"):
        check_surfaces(folded, [], unchanged_from=(outer, []))
    # faces re-indexed (points shuffled): still recognised as unchanged, same verdicts
    perm = np.random.default_rng(0).permutation(outer.points.shape[0])
    inv = np.argsort(perm)
    shuffled = TriSurface(outer.points[perm], inv[outer.faces], name="thorax")
    pts = np.concatenate([shuffled.points, inner.points])
    tri = np.concatenate([shuffled.faces, inner.faces + shuffled.points.shape[0]])
    assert not _changed_faces(pts, tri, before).any()
    check_surfaces(shuffled, [inner], unchanged_from=before)
