"""Read and segment with the idle core and less CPU: the two-thread tiled copy, the block
means beside the thresholds, the one-pass finiteness check, the lung split on the mask's box,
disk and cross morphology by shifted ANDs/ORs; the same voxels and errors as before."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi

from meshgen.errors import SegmentationError
from meshgen.io._orient import _copy_tiles, c_order
from meshgen.phantom import make_phantom
from meshgen.segment import pipeline
from meshgen.segment.body import coarse_grid, validate_ct
from meshgen.segment.lungs import _erode_apart
from meshgen.segment.morph import CONN6, CROSS_XY, cross_morph, disk_morph_xy, disk_xy


@pytest.mark.parametrize("rows", [128, 150, 257])
def test_c_order_in_two_threads_is_the_serial_copy(rows):
    rng = np.random.default_rng(rows)
    data = np.asfortranarray(rng.integers(-2000, 3000, (rows, 45, 7)).astype(np.int16))[::-1]
    out = c_order(data)
    serial = np.empty(data.shape, data.dtype)
    _copy_tiles(serial, data, 0, rows)
    assert out.flags.c_contiguous
    np.testing.assert_array_equal(out, data)
    np.testing.assert_array_equal(out, serial)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_validate_ct_counts_every_non_finite_voxel(bad):
    ct = make_phantom(spacing_mm=8.0).ct
    a = np.array(ct.data, dtype=np.float32)
    a[1, 2, 3] = bad
    a[4, 5, 1] = np.nan
    with pytest.raises(SegmentationError, match="CT has 2 NaN/infinite voxels"):
        validate_ct(ct.with_data(a))


def test_threaded_coarse_grid_is_the_serial_one(monkeypatch):
    ct = make_phantom(spacing_mm=3.0).ct
    calls = []

    def counted(*args):
        calls.append(1)
        return coarse_grid(*args)

    monkeypatch.setattr(pipeline, "coarse_grid", counted)
    res = pipeline.segment_ct(ct)
    assert calls == [1]
    monkeypatch.setattr(pipeline, "start_thread", _in_caller)
    again = pipeline.segment_ct(ct)
    np.testing.assert_array_equal(res.labels.data, again.labels.data)


class _Done:
    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


def _in_caller(fn, *args):
    return _Done(fn(*args))


def _erode_apart_whole_grid(mask, voxel_ml, min_lung_ml, max_erosions, x_of_i, gap=40.0):
    """The erosion split on the whole grid (before it worked on the mask's box)."""
    cur = mask
    for it in range(1, max_erosions + 1):
        cur = ndi.binary_erosion(cur, structure=CONN6)
        lab, n = ndi.label(cur, structure=CONN6)
        if n < 2:
            if n == 0:
                return None
            continue
        sizes = np.bincount(lab.ravel(), minlength=n + 1).astype(np.float64)
        sizes[0] = 0
        o = np.argsort(sizes)[::-1]
        if sizes[o[1]] * voxel_ml >= 0.2 * min_lung_ml and sizes[o[1]] >= 0.1 * sizes[o[0]]:
            xa, xb = (np.average(x_of_i, weights=(lab == c).sum(axis=(1, 2))) for c in o[:2])
            if abs(xa - xb) < gap:
                continue
            markers = np.zeros(mask.shape, dtype=np.int32)
            markers[lab == o[0]] = 1
            markers[lab == o[1]] = 2
            return markers, it
    return None


def test_erode_apart_on_the_box_is_the_whole_grid_split():
    # two blobs joined by a bridge (split after a few erosions), then a single blob (None)
    mask = np.zeros((60, 40, 30), dtype=bool)
    mask[8:26, 6:30, 4:24] = True
    mask[34:55, 8:32, 6:26] = True
    mask[26:34, 15:19, 12:16] = True
    x_of_i = 200.0 - 3.0 * np.arange(60)
    args = (0.027, 1.0, 12, x_of_i)
    got, want = _erode_apart(mask, *args), _erode_apart_whole_grid(mask, *args)
    assert want is not None and want[1] >= 2
    assert got[1] == want[1]
    np.testing.assert_array_equal(got[0], want[0])
    mask[30:, :, :] = False
    assert _erode_apart(mask, *args) is None and _erode_apart_whole_grid(mask, *args) is None


@pytest.mark.parametrize("radius", [0.5, 1.0, 1.42, 1.896, 2.0, 2.85, 3.3, 4.7, 9.5])
@pytest.mark.parametrize("fill", [0.1, 0.5, 0.95])
def test_disk_morph_xy_is_ndimage_with_the_disk(radius, fill):
    rng = np.random.default_rng(int(radius * 10) + int(fill * 100))
    for shape in ((37, 29, 5), (3, 4, 2), (12, 7, 1)):
        m = rng.random(shape) < fill
        disk = disk_xy(radius)
        np.testing.assert_array_equal(
            disk_morph_xy(m, radius, erode=True), ndi.binary_erosion(m, structure=disk)
        )
        np.testing.assert_array_equal(
            disk_morph_xy(m, radius, erode=False), ndi.binary_dilation(m, structure=disk)
        )


@pytest.mark.parametrize("fill", [0.1, 0.5, 0.95])
def test_cross_morph_is_ndimage_with_the_cross(fill):
    rng = np.random.default_rng(int(fill * 100))
    for shape in ((37, 29, 5), (3, 4, 2), (1, 1, 1), (12, 7, 1)):
        m = rng.random(shape) < fill
        for structure, axes in ((CONN6, (0, 1, 2)), (CROSS_XY, (0, 1))):
            for erode, op in ((True, ndi.binary_erosion), (False, ndi.binary_dilation)):
                np.testing.assert_array_equal(
                    cross_morph(m, erode=erode, axes=axes), op(m, structure=structure)
                )


def test_label_volume_on_boxes_is_the_masked_writes_in_order():
    rng = np.random.default_rng(5)
    shape = (40, 36, 12)
    body, bone, right, left, airway = (rng.random(shape) < p for p in (0.8, 0.2, 0.3, 0.3, 0.1))
    right[:, :10] = False  # classes on boxes smaller than the grid, one of them empty
    left[25:] = False
    want = np.zeros(shape, dtype=np.uint8)
    want[body] = 1
    for mask, value in ((bone, 4), (right, 2), (left, 3), (airway, 5)):
        want[mask & body] = value
    ct = make_phantom(spacing_mm=8.0).ct
    fine = pipeline._FineMasks(body, right, left, airway)
    got = pipeline._label_volume(ct, fine, bone).data
    np.testing.assert_array_equal(got, want)
    no_airway = pipeline._FineMasks(body, right, left, np.zeros(shape, dtype=bool))
    want = np.zeros(shape, dtype=np.uint8)
    want[body] = 1
    for mask, value in ((bone, 4), (right, 2), (left, 3)):
        want[mask & body] = value
    np.testing.assert_array_equal(pipeline._label_volume(ct, no_airway, bone).data, want)
