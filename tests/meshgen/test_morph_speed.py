"""Issue 15 speed-ups that must not change a voxel: tiled C-order copy, shelled ball morphology."""

from __future__ import annotations

import nibabel as nib
import numpy as np
import pytest
from scipy import ndimage as ndi
from scipy.special import ndtri

from meshgen.io import nifti
from meshgen.io._orient import c_order
from meshgen.surface.field import SmoothedMask, _ball, _ball_morph, _closing, _opening


@pytest.mark.parametrize("flip", [(slice(None, None, -1), slice(None), slice(None)), (...,)])
def test_c_order_of_a_fortran_view_is_the_same_array_in_c_order(flip):
    rng = np.random.default_rng(3)
    # sizes not multiples of the 32-voxel tile, so the partial tiles at the ends count
    data = np.asfortranarray(rng.normal(size=(70, 45, 9)).astype(np.float32))[flip]
    out = c_order(data)
    assert out.flags.c_contiguous
    assert out.dtype == data.dtype
    np.testing.assert_array_equal(out, data)


def test_c_order_keeps_a_c_contiguous_array():
    data = np.arange(24, dtype=np.int16).reshape(2, 3, 4)
    assert c_order(data) is data


def _mask(shape=(30, 34, 26), seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return ndi.gaussian_filter(rng.random(shape), 2) > 0.5


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("erode", [True, False])
def test_ball_morph_equals_scipy_on_the_whole_array(seed, erode):
    rng = np.random.default_rng(seed)
    spacing = rng.uniform(0.5, 1.6, 3)
    ball = _ball(float(rng.uniform(1.0, 3.0)), spacing)
    mask = _mask(seed=seed)  # touches the array border: outside must count as empty
    ref = (ndi.binary_erosion if erode else ndi.binary_dilation)(mask, structure=ball)
    got = _ball_morph(mask, ball, erode=erode)
    np.testing.assert_array_equal(got, ref)
    assert got.sum() != mask.sum()  # the operation did change something


@pytest.mark.parametrize("fill", [False, True])
@pytest.mark.parametrize("erode", [True, False])
def test_ball_morph_of_an_empty_or_full_array_equals_scipy(fill, erode):
    # no boundary voxel inside: only the border (outside empty) can erode a full mask
    mask = np.full((9, 11, 7), fill)
    ball = _ball(2.0, np.array([0.7, 0.7, 2.5]))
    ref = (ndi.binary_erosion if erode else ndi.binary_dilation)(mask, structure=ball)
    got = _ball_morph(mask, ball, erode=erode)
    np.testing.assert_array_equal(got, ref)
    assert got.dtype == bool and got.shape == mask.shape


def test_closing_and_opening_match_scipy_with_padding():
    spacing = np.array([0.703125, 0.703125, 2.5])
    mask = _mask(seed=4)
    for radius in (2.0, 4.0):
        ball = _ball(radius, spacing)
        pad = [(k + 1, k + 1) for k in np.asarray(ball.shape) // 2]
        crop = tuple(slice(a, -b) for a, b in pad)
        closed = ndi.binary_closing(np.pad(mask, pad), structure=ball)[crop] | mask
        np.testing.assert_array_equal(_closing(mask, radius, spacing), closed)
        opened = ndi.binary_opening(np.pad(mask, pad), structure=ball)[crop] & mask
        np.testing.assert_array_equal(_opening(mask, radius, spacing), opened)


def test_distance_skips_ndtri_where_saturated_with_the_clipped_values():
    values = np.zeros((12, 12, 12), np.float32)
    values[3:9, 3:9, 3:9] = 1.0
    values[2, 2:10, 2:10] = 0.3  # partial values and saturated ones side by side
    values[9, 2:10, 2:10] = np.float32(1.0 - 1e-7)
    mask = SmoothedMask(values=values, affine=np.eye(4), sigma=2.0, volume_ml=0.0)
    pts = np.random.default_rng(5).uniform(-1.0, 13.0, size=(4000, 3))
    v = ndi.map_coordinates(values, pts.T, order=1, mode="constant", cval=0.0)
    ref = 2.0 * ndtri(np.clip(v.astype(np.float64), 1e-6, 1.0 - 1e-6))
    got = mask.distance(pts)
    np.testing.assert_array_equal(got, ref)
    assert (got == got.max()).sum() > 10 and (got == got.min()).sum() > 10
    assert np.unique(got).size > 100


def test_nifti_scaled_after_reorientation_gives_the_old_values(tmp_path):
    raw = np.random.default_rng(6).integers(-1000, 2000, size=(40, 37, 5)).astype(np.int16)
    img = nib.Nifti1Image(raw, np.diag([-0.7, 0.7, 2.5, 1.0]))  # stored LAS
    img.header.set_slope_inter(0.5, -1024.0)
    path = tmp_path / "ct.nii.gz"
    nib.save(img, str(path))
    vol = nifti.read(path)
    # the old order: scale the stored array, then flip x (L -> R) and copy
    old = raw.astype(np.float32)
    old *= np.float32(0.5)
    old += np.float32(-1024.0)
    old = np.ascontiguousarray(old[::-1])
    assert vol.data.dtype == np.float32 and vol.data.flags.c_contiguous
    np.testing.assert_array_equal(vol.data, old)
    assert vol.meta["orientation"] == "LAS"
