"""Segmentation on the synthetic phantom, thresholds, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.filters import threshold_isodata

from meshgen import labels as L
from meshgen.errors import SegmentationError
from meshgen.phantom import make_phantom
from meshgen.segment.bone import bone_from_pieces, bone_pieces
from meshgen.segment.pipeline import label_volumes_ml, segment_ct
from meshgen.segment.threshold import isodata_threshold, slice_thresholds
from meshgen.types import Volume


def dice(a, b):
    return 2.0 * np.count_nonzero(a & b) / max(np.count_nonzero(a) + np.count_nonzero(b), 1)


@pytest.fixture(scope="module")
def ph():
    return make_phantom()


@pytest.fixture(scope="module")
def seg(ph):
    return segment_ct(ph.ct)


# ---- thresholds ----------------------------------------------------------------------


def test_isodata_is_a_fixed_point_and_matches_skimage():
    rng = np.random.default_rng(3)
    v = np.rint(np.r_[rng.normal(-850, 40, 20000), rng.normal(30, 60, 30000)])
    t = isodata_threshold(v)
    assert t == pytest.approx((v[v <= t].mean() + v[v > t].mean()) / 2, abs=1e-6)
    # skimage's isodata on 1-HU bins lands on the same fixed point (within a bin)
    assert t == pytest.approx(threshold_isodata(v, nbins=int(v.max() - v.min()) + 1), abs=1.0)


def test_isodata_constant_is_nan_and_slices_are_independent():
    assert np.isnan(isodata_threshold(np.full(50, 12.0)))
    a = np.full((20, 20, 3), -1000.0, np.float32)
    a[5:15, 5:15, 0] = 0.0
    a[5:15, 5:15, 1] = 400.0
    t = slice_thresholds(a, step=1)
    assert t[0] == pytest.approx(-500.0, abs=1) and t[1] == pytest.approx(-300.0, abs=1)
    assert np.isnan(t[2])


# ---- the phantom ---------------------------------------------------------------------


def test_phantom_lungs_dice(ph, seg):
    gt, s = ph.labels.data, seg.labels.data
    assert dice(s == L.RIGHT_LUNG, gt == L.RIGHT_LUNG) >= 0.98
    assert dice(s == L.LEFT_LUNG, gt == L.LEFT_LUNG) >= 0.98
    assert dice(s > 0, gt > 0) >= 0.99
    assert dice(s == L.AIRWAY, gt == L.AIRWAY) >= 0.85
    assert dice(s == L.BONE, gt == L.BONE) >= 0.9


def test_result_fields(ph, seg):
    assert seg.labels.shape == ph.ct.shape and seg.labels.data.dtype == np.uint8
    np.testing.assert_allclose(seg.labels.affine, ph.ct.affine)
    vox = ph.ct.voxel_volume_ml
    for k, name in L.NAMES.items():
        assert seg.volumes_ml[name] == pytest.approx(np.sum(seg.labels.data == k) * vox, abs=1e-2)
    th = seg.thresholds
    assert len(th["isodata_slice_hu"]) == ph.ct.shape[2]
    assert -700 < th["isodata_global_hu"] < -250
    assert th["bone_quantile_of"] == "body voxels" and th["bone_hu"] > 0
    assert th["airway_hu"] is not None and th["airway_hu"] < -600
    assert set(seg.timings) >= {"thresholds", "body", "lungs", "bone"}


def test_stomach_gas_is_not_lung(ph, seg):
    gas = (ph.ct.data < -900) & (ph.labels.data == L.SOFT_TISSUE)
    assert gas.sum() > 100
    assert np.isin(seg.labels.data[gas], [L.RIGHT_LUNG, L.LEFT_LUNG]).mean() < 0.01


def test_table_is_not_body():
    ph = make_phantom(spacing_mm=4.0, table=True)
    s = segment_ct(ph.ct).labels.data
    table = (ph.ct.data > 100) & (ph.labels.data == L.OUTSIDE)
    assert table.sum() > 100 and np.all(s[table] == L.OUTSIDE)
    assert dice(s > 0, ph.labels.data > 0) > 0.99


def test_joined_lungs_are_split():
    ph = make_phantom(spacing_mm=3.0, junction=True)
    res = segment_ct(ph.ct)
    assert res.info["lung_split"]["method"] == "erosion+watershed"
    for k in (L.RIGHT_LUNG, L.LEFT_LUNG):
        assert dice(res.labels.data == k, ph.labels.data == k) >= 0.97


@pytest.mark.parametrize("z_range", [(-60.0, 80.0), (-165.0, 40.0), (0.0, 150.0)])
def test_ct_starting_or_ending_inside_the_lungs(z_range):
    ph = make_phantom(spacing_mm=4.0, z_range_mm=z_range)
    s = segment_ct(ph.ct).labels.data
    for k in (L.RIGHT_LUNG, L.LEFT_LUNG):
        assert dice(s == k, ph.labels.data == k) >= 0.97


def test_no_slice_to_slice_flicker(ph, seg):
    """Lung area changes smoothly along k (the phantom's lungs do)."""
    area = np.isin(seg.labels.data, [2, 3]).sum(axis=(0, 1)).astype(float)
    gt = np.isin(ph.labels.data, [2, 3]).sum(axis=(0, 1)).astype(float)
    assert np.max(np.abs(area - gt)) <= 0.05 * gt.max()


def test_without_airways_the_trachea_is_not_a_label(ph):
    s = segment_ct(ph.ct, airways=False).labels.data
    assert not (s == L.AIRWAY).any()


def test_right_is_patient_right_whatever_the_storage(ph, seg):
    """Flip the grid (x towards the left, as LPS storage would be): labels follow."""
    flipped_aff = ph.ct.affine @ np.array(
        [[-1, 0, 0, ph.ct.shape[0] - 1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]
    )
    vol = Volume(ph.ct.data[::-1].copy(), flipped_aff)
    s = segment_ct(vol).labels.data[::-1]
    assert dice(s == L.RIGHT_LUNG, seg.labels.data == L.RIGHT_LUNG) > 0.99


# ---- bad input -----------------------------------------------------------------------


def _vol(a):
    return Volume(np.asarray(a, dtype=np.float32), np.diag([3.0, 3.0, 3.0, 1.0]))


def test_constant_volume():
    with pytest.raises(SegmentationError, match="constant"):
        segment_ct(_vol(np.full((20, 20, 10), -1000.0)))


def test_nan_voxels(ph):
    a = ph.ct.data.copy()
    a[3, 3, 3] = np.nan
    with pytest.raises(SegmentationError, match="NaN"):
        segment_ct(_vol(a))


def test_not_3d():
    with pytest.raises(SegmentationError, match="3D"):
        segment_ct(Volume(np.zeros((10, 10)), np.eye(4)))


def test_no_body():
    noise = np.random.default_rng(0).normal(-1000.0, 20.0, (40, 40, 10))
    with pytest.raises(SegmentationError, match="no body found"):
        segment_ct(_vol(noise))


def test_no_lungs():
    a = np.full((40, 40, 12), -1000.0)
    a[5:35, 5:35, :] = 40.0  # a block of soft tissue, nothing inside
    with pytest.raises(SegmentationError, match="no lungs found"):
        segment_ct(_vol(a))


def test_lung_cut_in_two_keeps_both_pieces(ph):
    """A band of consolidation (soft tissue) across the right lung splits it in two."""
    z = ph.ct.index_to_ras(
        np.c_[np.zeros(ph.ct.shape[2]), np.zeros(ph.ct.shape[2]), np.arange(ph.ct.shape[2])]
    )[:, 2]
    band = (ph.labels.data == L.RIGHT_LUNG) & ((z > 20) & (z < 35))[None, None, :]
    ct = ph.ct.with_data(np.where(band, np.float32(40.0), ph.ct.data))
    res = segment_ct(ct)
    gt_right = (ph.labels.data == L.RIGHT_LUNG) & ~band
    assert res.info["lung_split"].get("extra_pieces", 0) >= 1
    assert dice(res.labels.data == L.RIGHT_LUNG, gt_right) >= 0.97
    assert dice(res.labels.data == L.LEFT_LUNG, ph.labels.data == L.LEFT_LUNG) >= 0.98


def test_single_lung_is_sided_by_the_body_midline(ph):
    """A collapsed (white-out) left lung: only the right one is found, and called right."""
    gone = ph.labels.data == L.LEFT_LUNG
    ct = ph.ct.with_data(np.where(gone, np.float32(40.0), ph.ct.data))
    res = segment_ct(ct)
    assert res.info["lung_split"]["method"] == "single"
    assert not (res.labels.data == L.LEFT_LUNG).any()
    assert dice(res.labels.data == L.RIGHT_LUNG, ph.labels.data == L.RIGHT_LUNG) >= 0.98


def test_bone_from_pieces_clears_exactly_the_dropped_pieces():
    # two bone blobs on a 2x coarse grid: a big one and a small one
    hu = np.zeros((40, 40, 12), dtype=np.float32)
    hu[4:16, 4:16, 2:10] = 900.0  # 1152 voxels
    hu[28:31, 28:31, 5:7] = 900.0  # 18 voxels
    hu[8:10, 8:10, 5] = 0.0  # a hole of one coarse block in the big blob: filled in-slice
    body = np.ones(hu.shape, dtype=bool)
    body_c = np.ones((20, 20, 12), dtype=bool)
    sp_c = np.array([2.0, 2.0, 1.0])  # coarse blocks of 4 uL
    kw = {"quantile": 0.9, "cortex_hu": None, "low_hu": None}
    pieces = bone_pieces(hu, body, body_c, 2, sp_c, **kw)
    assert pieces.n_pieces == 2
    everything = pieces.bone.copy()
    assert everything[9, 9, 5] and everything[29, 29, 5]
    kept, _ = bone_from_pieces(pieces, 2, sp_c, min_ml=0.0)
    np.testing.assert_array_equal(kept, everything)
    # 0.05 mL drops the small blob's blocks (36 uL) only, in place
    pieces = bone_pieces(hu, body, body_c, 2, sp_c, **kw)
    big, _ = bone_from_pieces(pieces, 2, sp_c, min_ml=0.05)
    want = everything.copy()
    want[24:, 24:] = False
    np.testing.assert_array_equal(big, want)
    assert big.sum() == 12 * 12 * 8
    pieces = bone_pieces(hu, body, body_c, 2, sp_c, **kw)
    none, _ = bone_from_pieces(pieces, 2, sp_c, min_ml=10.0)
    assert not none.any()
    # on the CT grid itself (f = 1) the same pieces go
    one = bone_pieces(hu, body, body, 1, np.array([1.0, 1.0, 1.0]), **kw)
    small_gone, _ = bone_from_pieces(one, 1, np.array([1.0, 1.0, 1.0]), min_ml=0.05)
    assert small_gone[10, 10, 5] and not small_gone[29, 29, 5]


def test_label_volumes_count_every_label_in_any_integer_type():
    rng = np.random.default_rng(3)
    data = rng.integers(0, max(L.NAMES) + 1, size=(70, 60, 50)).astype(np.uint8)
    aff = np.diag([0.5, 0.5, 2.0, 1.0])  # 0.5 uL voxels
    vol = Volume(data, aff)
    got = label_volumes_ml(vol)
    vml = vol.voxel_volume_ml
    want = {n: round(float(np.count_nonzero(data == v)) * vml, 3) for v, n in L.NAMES.items()}
    assert got == want and sum(got.values()) == pytest.approx(data.size * 0.5e-3, abs=0.01)
    assert label_volumes_ml(Volume(data.astype(np.int16), aff)) == want
