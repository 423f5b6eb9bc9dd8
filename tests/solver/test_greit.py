"""GREIT numerics (solver.greit, solver.greit_merit) on small models; EIDORS agreement is
in tests/eidors_bridge/test_greit_eidors.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from solver.assembly import elem_volumes
from solver.errors import ModelError
from solver.examples import box_ring_model
from solver.greit import (
    GreitOptions,
    belt_z_edges,
    circle_mapping,
    desired_images,
    greit_matrix,
    greit_model,
    noise_figure,
    pixel_grid,
    plane_section,
    simulate_targets,
    training_targets,
)
from solver.greit.noise import fminbnd
from solver.greit_merit import figures_of_merit, greit_figures_of_merit
from solver.model import ForwardModel


@pytest.fixture(scope="module")
def box():
    return box_ring_model().with_(normalize_measurements=True)


@pytest.fixture(scope="module")
def greit(box):
    return greit_model(box, GreitOptions(imgsz=(10, 10), n_sim=80))


def test_plane_section_of_a_tetrahedron_is_the_scaled_face():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    pts, tri = plane_section(nodes, np.array([[0, 1, 2, 3]]), 0.25)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * abs(e1[0, 0] * e2[0, 1] - e1[0, 1] * e2[0, 0])
    assert area == pytest.approx(0.5 * 0.75**2, rel=1e-12)
    assert pts[:, 0].max() == pytest.approx(0.75)


def test_pixel_grid_spans_the_section_x_fastest(box):
    g = pixel_grid(box, 0.25, (4, 3))
    assert g.shape == (4, 3) and g.n_pixels == 12  # the box fills its bounding box
    np.testing.assert_allclose(g.x_edges[[0, -1]], [0, 1], atol=1e-12)
    np.testing.assert_allclose(g.centres[1] - g.centres[0], [0.25, 0], atol=1e-12)
    img = g.image(g.centres[:, 1])
    assert img.shape == (3, 4) and img[0, 0] > img[-1, 0]  # row 0 is the largest y


def test_circle_mapping_represents_the_sphere_volume_exactly(box):
    xyzr = np.array([[0.5, 0.3, 3.0], [0.5, 0.6, 3.0], [0.25, 0.25, 3.0], [0.05, 0.08, 0.05]])
    c2f, failed = circle_mapping(box, xyzr)
    assert failed.tolist() == [False, False, True]
    vol = elem_volumes(box.nodes, box.elems) @ c2f.toarray()
    np.testing.assert_allclose(vol[:2], 4 / 3 * math.pi * xyzr[3, :2] ** 3, rtol=1e-12)
    assert vol[2] == 0
    centres = box.nodes[box.elems].mean(axis=1)
    hit = c2f[:, 0].nonzero()[0]
    assert np.linalg.norm(centres[hit] - xyzr[:3, 0], axis=1).max() < 0.05 + 0.2


def test_training_targets_fill_the_section_and_a_region(box):
    t = training_targets(box, 100, 0.05)
    assert t.shape[0] == 4 and 80 <= t.shape[1] <= 121
    assert np.all((t[:2] >= 0) & (t[:2] <= 1)) and np.allclose(t[2], 0.25)
    assert np.allclose(t[3], 0.05 * 0.5)
    half = box.with_(regions={"left": np.flatnonzero(box.nodes[box.elems][:, :, 0].max(1) <= 0.5)})
    tl = training_targets(half, 100, 0.05, region="left")
    assert 0 < tl.shape[1] < t.shape[1] and tl[0].max() <= 0.5
    with pytest.raises(ModelError, match="region 'lungs'"):
        training_targets(box, 100, region="lungs")


def test_desired_image_is_one_at_the_target_and_zero_far_away(box):
    g = pixel_grid(box, 0.25, (16, 16))
    d = desired_images(g, np.array([[0.5, 0.1], [0.5, 0.1]]), 0.2).toarray()
    assert d.min() >= 0 and d.max() <= 1
    near = np.argmin(np.linalg.norm(g.centres - 0.5, axis=1))
    far = np.argmin(np.linalg.norm(g.centres - [0.95, 0.95], axis=1))
    assert d[near, 0] > 0.95 and d[far, 0] == 0
    # the sigmoid is 1/2 at the radius: 0.2 of the half-width 0.5 is 0.1 in model units
    dist = np.linalg.norm(g.centres - 0.5, axis=1)
    ring = np.abs(dist - 0.1) < 0.01
    assert ring.any() and np.all(np.abs(d[ring, 0] - 0.5) < 0.15)
    assert np.all(d[dist > 0.25, 0] < 0.01)


def test_greit_matrix_is_the_regularised_least_squares_fit():
    rng = np.random.default_rng(1)
    y, d = rng.normal(size=(6, 20)), rng.random((5, 20))
    rm = greit_matrix(y, d, 0.3)
    lam = 0.3 * np.abs(y).mean()
    want = d @ y.T @ np.linalg.inv(y @ y.T + lam**2 * np.eye(6))
    np.testing.assert_allclose(rm, want, rtol=1e-10)


def test_fminbnd_finds_an_interior_minimum_and_stays_in_bounds():
    x, f = fminbnd(lambda t: (t - 0.7) ** 2 + 1, -2, 2)
    assert abs(x - 0.7) < 1e-4 and f == pytest.approx(1)
    x, _ = fminbnd(lambda t: t, -2, 2)
    assert -2 <= x < -1.99


def test_greit_reaches_the_noise_figure_and_images_a_target(box, greit):
    assert greit.noise_figure == pytest.approx(0.5, rel=0.01)
    assert greit.rm.shape == (greit.grid.n_pixels, box.n_meas)
    again = noise_figure(greit.rm, greit.vh, greit.vh * 1.001, True, greit.grid.areas)
    assert np.isfinite(again) and again > 0
    vh, vi, _ = simulate_targets(box, np.array([[0.3], [0.6], [0.25], [0.05]]))
    img = greit.images(vh, vi)[:, :, 0]
    row, col = np.unravel_index(np.nanargmax(img), img.shape)
    x = greit.grid.x_edges[col] + 0.05
    y = greit.grid.y_edges[::-1][row] - 0.05
    assert abs(x - 0.3) <= 0.15 and abs(y - 0.6) <= 0.15
    fixed = greit_model(box, GreitOptions(imgsz=(10, 10), n_sim=80, noise_figure=None, weight=2))
    assert fixed.weight == 2 and not np.allclose(fixed.rm, greit.rm)


def test_figures_of_merit_of_the_model(greit):
    f = greit_figures_of_merit(greit, n_targets=30)
    n = f.xyz.shape[1]
    assert n > 10 and f.amplitude.shape == (n,)
    s = f.summary()
    assert 0 < s["resolution"]["mean"] < 1
    assert 0 <= s["shape_deformation"]["min"] and s["shape_deformation"]["max"] <= 1
    assert s["ringing"]["min"] >= 0
    assert abs(np.median(f.amplitude) - 1) < 0.5


def test_figures_of_merit_of_a_perfect_disc_image():
    u = np.linspace(-1, 1, 21)
    x, y = np.meshgrid(u, u[::-1])
    img = ((x - 0.3) ** 2 + (y + 0.2) ** 2 < 0.1).astype(float)[:, :, None]
    f = figures_of_merit(img, x, y, np.array([[0.3], [-0.2]]))
    assert abs(f["position_error"][0]) < 0.01  # a tenth of a pixel
    assert f["ringing"][0] == 0 and f["shape_deformation"][0] < 0.25  # pixelated rim
    assert f["amplitude"][0] == img.sum()


def test_greit_refuses_a_2d_model():
    m = ForwardModel(nodes=np.eye(3, 2), elems=[[0, 1, 2]])
    with pytest.raises(ModelError, match="3D"):
        greit_model(m, GreitOptions())


def test_voxel_grid_greit_images_in_3d(box):
    m = box_ring_model(n_layers=6).with_(normalize_measurements=True)
    z = belt_z_edges(m, 2)
    assert z.size == 3 and z[0] < 0.25 < z[-1]
    g = greit_model(m, GreitOptions(imgsz=(6, 6), z_edges=z))
    assert g.grid.shape == (6, 6, 2) and g.rm.shape == (72, m.n_meas)
    np.testing.assert_allclose(g.grid.cell_sizes.sum(), (z[-1] - z[0]) * 1.0, rtol=1e-12)
    assert g.noise_figure == pytest.approx(0.5, rel=0.01)
    vh, vi, _ = simulate_targets(m, np.array([[0.25], [0.75], [z[1] + 0.05], [0.04]]))
    img = g.grid.image(g.solve(vh, vi)[:, 0])
    row, col, lay = np.unravel_index(np.nanargmax(img), img.shape)
    assert lay == 1 and col <= 2 and row <= 2  # upper layer, small x, large y (row 0)
    with pytest.raises(ModelError, match="z_edges"):
        greit_model(m, GreitOptions(imgsz=(4, 4), z_edges=[0.3, 0.2]))
