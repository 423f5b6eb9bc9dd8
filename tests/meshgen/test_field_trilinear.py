"""field.trilinear is scipy's order-1 map_coordinates bit for bit (issue 15: 40 % of its cost)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi

from meshgen.surface.field import trilinear


def _points(shape, rng, n=20000) -> np.ndarray:
    """Random points over and around the grid, with integers, last planes and -0.0."""
    hi = np.asarray(shape, dtype=float)[:, None]
    pts = rng.uniform(-1.5, hi + 0.5, (3, n))
    k = n // 5
    pts[:, :k] = np.round(pts[:, :k])  # on voxel centres
    pts[0, k : 2 * k] = shape[0] - 1  # on the last plane of an axis
    pts[2, 2 * k : 3 * k] = shape[2] - 1
    pts[1, 3 * k : 3 * k + 100] = -0.0
    pts[:, 3 * k + 100 : 3 * k + 110] = np.nan  # outside, as scipy has it
    return pts


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_trilinear_equals_map_coordinates_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    shape = tuple(int(s) for s in rng.integers(1, 30, 3))
    values = rng.random(shape).astype(np.float32)
    values[values < 0.3] = 0.0  # saturated parts, as a smoothed mask has
    values[values > 0.8] = 1.0
    pts = _points(shape, rng)
    ref = ndi.map_coordinates(values, pts, order=1, mode="constant", cval=0.0)
    got = trilinear(values, pts)
    assert got.dtype == ref.dtype and got.shape == ref.shape
    np.testing.assert_array_equal(got.view(np.uint32), ref.view(np.uint32))
    inside = (pts >= 0).all(axis=0) & (pts <= np.array(shape)[:, None] - 1).all(axis=0)
    assert np.count_nonzero(got) > 0.3 * inside.sum()  # the interpolation did something
    # every point inside: the path without the selection of rows
    np.testing.assert_array_equal(
        trilinear(values, pts[:, inside]), ndi.map_coordinates(values, pts[:, inside], order=1)
    )


def test_trilinear_keeps_float64_values():
    rng = np.random.default_rng(7)
    values = rng.random((6, 5, 4))
    pts = _points(values.shape, rng, 5000)
    ref = ndi.map_coordinates(values, pts, order=1, mode="constant", cval=0.0)
    got = trilinear(values, pts)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got.view(np.uint64), ref.view(np.uint64))
