"""Plane cuts, loop ordering, equal arc-length centres and clinical numbering."""

from __future__ import annotations

import math

import numpy as np
import pytest

from meshgen.electrodes import Layout, RingSpec, perimeter_at, place_electrodes, ring_centres
from meshgen.electrodes.perimeter import plane_loops
from meshgen.errors import ElectrodeError
from meshgen.types import TriSurface
from tests.meshgen.electrode_surfaces import (
    ellipsoid_surface,
    elliptic_cylinder_surface,
    two_ellipsoids,
)


def _ellipse_perimeter(a: float, b: float) -> float:
    h = ((a - b) / (a + b)) ** 2  # Ramanujan's second approximation
    return math.pi * (a + b) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))


def test_cut_of_elliptic_cylinder_is_the_ellipse():
    s = elliptic_cylinder_surface(0.15, 0.10, n_theta=720)
    per = perimeter_at(s.points, s.faces, 0.0123)
    assert per.length == pytest.approx(_ellipse_perimeter(0.15, 0.10), rel=2e-5)
    r = (per.points[:, 0] / 0.15) ** 2 + (per.points[:, 1] / 0.10) ** 2
    np.testing.assert_allclose(r, 1.0, atol=1e-3)
    np.testing.assert_allclose(per.points[:, 2], 0.0123)


def test_plane_through_vertices_gives_one_clean_loop():
    s = elliptic_cylinder_surface(n_z=10)
    z_row = s.points[0, 2] + 0.03  # exactly a row of vertices
    loops = plane_loops(s.points, s.faces, z_row)
    assert len(loops) == 1
    steps = np.linalg.norm(np.diff(loops[0], axis=0), axis=1)
    assert steps.min() > 1e-9  # duplicate points removed


def test_numbering_starts_anterior_and_runs_to_the_right():
    s = elliptic_cylinder_surface(0.15, 0.10)
    per = perimeter_at(s.points, s.faces, 0.0)
    c = ring_centres(per, 16)
    assert c[0, 0] == pytest.approx(0.0, abs=1e-9) and c[0, 1] > 0.09  # anterior midline
    assert c[1, 0] > 0  # next one towards the patient's right (+x)
    assert c[4, 0] > 0.14  # a quarter of the way round: the right side
    left = ring_centres(perimeter_at(s.points, s.faces, 0.0, "left"), 16)
    assert left[1, 0] < 0
    np.testing.assert_allclose(left[1:], c[1:][::-1], atol=1e-6)  # same points, reversed


def test_centres_equally_spaced_along_the_cut():
    s = elliptic_cylinder_surface(0.15, 0.10)
    per = perimeter_at(s.points, s.faces, 0.05)
    c = ring_centres(per, 13, start_angle_deg=33.0)
    arc = per.arc_position(c)
    gaps = np.mod(np.diff(arc, append=arc[:1]), per.length)
    np.testing.assert_allclose(gaps, per.length / 13, rtol=2e-3)
    np.testing.assert_allclose(c[:, 2], 0.05)


def test_start_angle_is_clinical_angle_of_the_first_centre():
    s = elliptic_cylinder_surface(0.12, 0.12, n_theta=360)  # circular section
    per = perimeter_at(s.points, s.faces, 0.0)
    c = ring_centres(per, 8, start_angle_deg=90.0)
    assert c[0, 0] == pytest.approx(0.12, abs=1e-4) and abs(c[0, 1]) < 1e-3


def test_plane_outside_the_body_says_so():
    s = ellipsoid_surface(subdiv=3)
    with pytest.raises(ElectrodeError, match=r"outside the body.*spans z = -220\.0 \.\. 220\.0"):
        perimeter_at(s.points, s.faces, 0.3)


def test_plane_cutting_two_loops_says_so():
    s = two_ellipsoids()
    with pytest.raises(ElectrodeError, match="into 2 separate loops"):
        perimeter_at(s.points, s.faces, 0.0)
    with pytest.raises(ElectrodeError, match="2 separate loops"):
        place_electrodes(s, Layout(rings=(RingSpec(8, z_fraction=0.5),)))


def test_open_surface_is_reported():
    s = elliptic_cylinder_surface()
    side_only = TriSurface(s.points, s.faces[: s.faces.shape[0] // 2])
    with pytest.raises(ElectrodeError, match="open or non-manifold"):
        perimeter_at(side_only.points, side_only.faces, 0.0)
