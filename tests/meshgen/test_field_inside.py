"""ImplicitSurface.inside_voxels: the same voxels as evaluating f everywhere (issue 15)."""

from __future__ import annotations

import numpy as np
import pytest

from meshgen.surface.field import ImplicitSurface, smoothed_mask
from meshgen.surface.genus import cut_handles
from meshgen.types import Volume, affine_rows


def _oblique(spacing=(0.7, 0.7, 2.5), angle=0.3) -> np.ndarray:
    """A rotated, shifted voxel-to-mm affine: the round trip through mm is not exact."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    a = np.eye(4)
    a[:3, :3] = rot @ np.diag(spacing)
    a[:3, 3] = [-101.3, 37.9, -250.1]
    return a


def _two_lungs() -> tuple[Volume, list]:
    d = np.zeros((80, 70, 24), np.uint8)
    d[8:74, 6:64, 2:22] = 1  # body
    d[10:39, 14:56, 5:19] = 2  # 1.4 mm from the skin, 0.7 mm from the other lung
    d[40:66, 14:56, 5:19] = 3
    lab = Volume(d, _oblique())
    kw = dict(sigma=2.0, work_spacing=1.5)
    body = smoothed_mask(lab, None, **kw)
    right = smoothed_mask(lab, [2], name="right_lung", **kw)
    left = smoothed_mask(lab, [3], name="left_lung", **kw)
    return lab, [body, right, left]


def _reference(implicit: ImplicitSurface) -> tuple[np.ndarray, np.ndarray]:
    """What volume() and cut_handles computed before: f interpolated at every voxel."""
    m = implicit.primary
    idx = np.argwhere(m.values > implicit.primary_level)
    pts = idx.astype(np.float64) @ m.affine[:3, :3].T + m.affine[:3, 3]
    return idx, implicit.value(pts) > 0


@pytest.mark.parametrize("clearance", [2.5, 6.0])
def test_inside_voxels_match_f_at_every_voxel(clearance):
    _, (body, right, left) = _two_lungs()
    implicit = ImplicitSurface(
        [(right, 1.0, 0.0), (body, 1.0, clearance), (left, -1.0, 0.5 * clearance)], "right_lung"
    )
    idx, inside = implicit.inside_voxels()
    ref_idx, ref = _reference(implicit)
    assert np.array_equal(idx, ref_idx)
    assert np.array_equal(inside, ref)
    # the clearance really cuts something, so the test can see a wrong term
    assert 0 < np.count_nonzero(inside) < inside.size
    assert implicit.inside_voxels()[1] is inside  # computed once
    voxel = abs(np.linalg.det(right.affine[:3, :3]))
    assert implicit.volume() == pytest.approx(np.count_nonzero(ref) * voxel, rel=0, abs=0)


def test_primary_term_at_voxel_centres_is_the_stored_value():
    _, (_, right, _) = _two_lungs()
    idx = np.argwhere(right.values > 0.01)
    pts = idx @ right.affine[:3, :3].T + right.affine[:3, 3]
    direct = right.from_fractions(right.values[tuple(idx.T)])
    assert np.array_equal(right.distance(pts), direct)


def test_grown_primary_level_counts_the_grown_voxels():
    _, (body, right, _) = _two_lungs()
    grown = ImplicitSurface([(right, 1.0, -1.5), (body, 1.0, 2.0)], "right_lung")
    assert grown.primary_level < 0.5
    idx, inside = grown.inside_voxels()
    ref_idx, ref = _reference(grown)
    assert np.array_equal(idx, ref_idx) and np.array_equal(inside, ref)


def test_cut_handles_leaves_a_clean_surface_alone_and_reuses_its_voxels():
    _, (body, right, _) = _two_lungs()
    implicit = ImplicitSurface([(right, 1.0, 0.0), (body, 1.0, 2.0)], "right_lung")
    out, repairs = cut_handles(implicit)
    assert out is implicit and repairs == []
    assert "_inside_voxels" in implicit.__dict__


def test_affine_rows_is_the_matrix_product():
    rng = np.random.default_rng(7)
    pts = rng.normal(scale=200.0, size=(5000, 3))
    a = _oblique()
    got = affine_rows(pts, a[:3, :3], a[:3, 3])
    assert got.shape == (3, 5000) and got.flags.c_contiguous
    np.testing.assert_allclose(got, (pts @ a[:3, :3].T + a[:3, 3]).T, rtol=1e-15, atol=1e-12)
    idx = rng.integers(0, 300, size=(100, 3))  # integer voxel indices are taken as floats
    np.testing.assert_allclose(
        affine_rows(idx, a[:3, :3], a[:3, 3]).T, idx @ a[:3, :3].T + a[:3, 3]
    )
