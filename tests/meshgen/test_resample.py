"""Cropping and resampling keep world coordinates; labels keep their values."""

from __future__ import annotations

import numpy as np
import pytest

from meshgen.errors import SegmentationError
from meshgen.phantom import make_phantom
from meshgen.resample import crop_to_body, crop_to_mask, keep_every, resample
from meshgen.types import Volume


@pytest.fixture(scope="module")
def ph():
    return make_phantom(spacing_mm=4.0, table=True)


def test_crop_to_body_keeps_body_and_world_positions(ph):
    cropped = crop_to_body(ph.ct, margin_mm=8.0)
    assert all(c < o for c, o in zip(cropped.shape[:2], ph.ct.shape[:2], strict=True))
    i0 = cropped.meta["crop_origin_ijk"]
    np.testing.assert_allclose(cropped.index_to_ras([0, 0, 0]), ph.ct.index_to_ras(i0))
    sl = tuple(slice(a, a + n) for a, n in zip(i0, cropped.shape, strict=True))
    np.testing.assert_array_equal(cropped.data, ph.ct.data[sl])
    # all of the body is inside, the table (posterior, y low) is cut off
    body = ph.labels.data > 0
    assert body[sl].sum() == body.sum()
    assert cropped.index_to_ras([0, 0, 0])[1] > ph.ct.index_to_ras([0, 0, 0])[1]


def test_crop_to_mask_errors(ph):
    with pytest.raises(SegmentationError, match="empty"):
        crop_to_mask(ph.ct, np.zeros(ph.ct.shape, bool))
    with pytest.raises(SegmentationError, match="shape"):
        crop_to_mask(ph.ct, np.ones((2, 2, 2), bool))


def test_keep_every_is_the_papers_subsampling(ph):
    sub = keep_every(ph.labels, 3)
    np.testing.assert_array_equal(sub.data, ph.labels.data[::3, ::3, :])
    np.testing.assert_allclose(sub.spacing, [12.0, 12.0, 4.0])
    np.testing.assert_allclose(sub.index_to_ras([2, 5, 7]), ph.labels.index_to_ras([6, 15, 7]))
    with pytest.raises(ValueError):
        keep_every(ph.labels, 0)


def test_resample_ct_linear_is_exact_on_a_linear_field():
    ii, jj, kk = np.meshgrid(np.arange(10), np.arange(9), np.arange(8), indexing="ij")
    field = (2.0 * ii - 3.0 * jj + 0.5 * kk).astype(np.float32)
    aff = np.diag([1.0, 1.0, 2.0, 1.0])
    aff[:3, 3] = [5.0, -3.0, 7.0]
    vol = Volume(field, aff)
    out = resample(vol, (1.5, 0.75, 3.0))
    np.testing.assert_allclose(out.spacing, [1.5, 0.75, 3.0])
    pts = out.index_to_ras(np.argwhere(np.ones(out.shape, bool)))
    old_ijk = (pts - aff[:3, 3]) / [1.0, 1.0, 2.0]
    expect = 2.0 * old_ijk[:, 0] - 3.0 * old_ijk[:, 1] + 0.5 * old_ijk[:, 2]
    np.testing.assert_allclose(out.data.ravel(), expect, atol=1e-4)
    # never extrapolates beyond the old grid
    assert np.all(old_ijk <= np.array(vol.shape) - 1 + 1e-9)


@pytest.mark.parametrize("method", ["nearest", "majority"])
def test_resample_labels_keep_values_and_volumes(ph, method):
    out = resample(ph.labels, 8.0, kind="labels", method=method)
    assert out.data.dtype == ph.labels.data.dtype
    assert set(np.unique(out.data)) <= set(np.unique(ph.labels.data))
    for k in (2, 3):  # lung volumes survive to a few percent
        v0 = np.count_nonzero(ph.labels.data == k) * ph.labels.voxel_volume_ml
        v1 = np.count_nonzero(out.data == k) * out.voxel_volume_ml
        assert v1 == pytest.approx(v0, rel=0.08)


def test_majority_keeps_a_thin_layer_better_than_nearest():
    lab = np.zeros((12, 12, 12), np.uint8)
    lab[:, :, 5:7] = 1  # a 2-voxel slab, off the nearest-neighbour sample points at 4x
    vol = Volume(lab, np.eye(4))
    near = resample(vol, 4.0, kind="labels", method="nearest")
    maj = resample(vol, (4.0, 4.0, 1.0), kind="labels", method="majority")
    assert near.data.sum() == 0
    assert maj.data.sum() > 0


def test_resample_bad_arguments(ph):
    with pytest.raises(ValueError, match="positive"):
        resample(ph.ct, 0.0)
    with pytest.raises(ValueError, match="kind"):
        resample(ph.ct, 2.0, kind="mesh")
