"""Segmentation of the real LIDC chest CT against TotalSegmentator labels.

TotalSegmentator numbering (``lidc_chest_ct_labels.csv``): lung lobes 10, 11 (left) and
12, 13, 14 (right), trachea 16. The scan is feet-first supine and stored LAS; after
reading, ``i`` runs towards the patient's right, so label 2 must sit on the right lobes.

Body reference: :func:`meshgen.segment.evaluate.reference_body` (fixed -500 HU threshold,
3 mm in-plane opening, largest component, scipy's slice-by-slice hole filling), made
independently of the segmenter; it contains every TotalSegmentator label (checked).
"""

from __future__ import annotations

import numpy as np
import pytest

from meshgen import labels as L
from meshgen.io import read_ct, read_labels
from meshgen.segment.evaluate import dice, from_totalsegmentator, reference_body
from meshgen.segment.pipeline import segment_ct

pytestmark = pytest.mark.data

RIGHT_LOBES = (12, 13, 14)
LEFT_LOBES = (10, 11)
TRACHEA = 16


def check(ct, ref, res, *, lungs_min, side_min):
    s = res.labels.data
    right, left = np.isin(ref, RIGHT_LOBES), np.isin(ref, LEFT_LOBES)
    d_lungs = dice(np.isin(s, [L.RIGHT_LUNG, L.LEFT_LUNG]), right | left)
    d_right = dice(s == L.RIGHT_LUNG, right)
    d_left = dice(s == L.LEFT_LUNG, left)
    assert d_lungs >= lungs_min
    assert d_right >= side_min and d_left >= side_min
    # orientation: our right lung is TotalSegmentator's right lobes, at RAS x > 0
    assert dice(s == L.RIGHT_LUNG, left) < 0.05
    x_right = res.labels.index_to_ras(np.argwhere(s == L.RIGHT_LUNG).mean(axis=0))[0]
    assert x_right > 20.0
    # the airway is not lung: almost no trachea voxel is labelled lung, most are airway
    trachea = ref == TRACHEA
    assert np.isin(s[trachea], [L.RIGHT_LUNG, L.LEFT_LUNG]).mean() < 0.01
    assert (s[trachea] == L.AIRWAY).mean() > 0.8
    body = reference_body(ct)
    assert (body[ref > 0]).mean() > 0.995  # the reference holds every labelled organ
    d_body = dice(s > 0, body)
    assert d_body >= 0.98
    return d_lungs, d_right, d_left, d_body


def test_lidc_3mm(shared_data):
    ct = read_ct(shared_data("ct", "lidc_chest_ct_3mm.nii.gz"))
    ref = read_labels(shared_data("ct", "lidc_chest_ct_3mm_labels.nii.gz")).data
    res = segment_ct(ct)
    check(ct, ref, res, lungs_min=0.97, side_min=0.95)
    assert 3000 < res.volumes_ml["right_lung"] + res.volumes_ml["left_lung"] < 4400


@pytest.mark.slow
def test_lidc_full_resolution(shared_data):
    ct = read_ct(shared_data("ct", "lidc_chest_ct.nii.gz"))
    assert ct.shape == (512, 512, 133) and ct.meta["orientation"] == "LAS"
    ref = read_labels(shared_data("ct", "lidc_chest_ct_labels.nii.gz")).data
    res = segment_ct(ct)
    check(ct, ref, res, lungs_min=0.97, side_min=0.95)
    # the table (behind the back, j small; dense, > 100 HU) is outside
    table = ct.data[:, :65, :] > 100.0
    assert table.sum() > 10_000
    assert not (res.labels.data[:, :65, :][table] > 0).any()


def test_totalsegmentator_mapping(shared_data):
    ts = read_labels(shared_data("ct", "lidc_chest_ct_3mm_labels.nii.gz"))
    ours = from_totalsegmentator(ts).data
    assert set(np.unique(ours)) == set(L.NAMES)  # heart 6 and great vessels 7 too
    np.testing.assert_array_equal(ours == L.RIGHT_LUNG, np.isin(ts.data, RIGHT_LOBES))
    np.testing.assert_array_equal(ours == L.AIRWAY, ts.data == TRACHEA)


@pytest.mark.parametrize("k0,k1", [(30, 80), (60, 100), (0, 60)])
def test_lidc_3mm_cut_inside_the_lungs(shared_data, k0, k1):
    """A CT that starts and/or ends inside the lungs (and near the carina)."""
    from meshgen.types import Volume

    ct = read_ct(shared_data("ct", "lidc_chest_ct_3mm.nii.gz"))
    ref = read_labels(shared_data("ct", "lidc_chest_ct_3mm_labels.nii.gz")).data[:, :, k0:k1]
    aff = ct.affine.copy()
    aff[:3, 3] = ct.index_to_ras([0, 0, k0])
    s = segment_ct(Volume(ct.data[:, :, k0:k1].copy(), aff)).labels.data
    assert np.isin(ref[:, :, [0, -1]], LEFT_LOBES + RIGHT_LOBES).any()  # lungs cut
    assert (
        dice(np.isin(s, [L.RIGHT_LUNG, L.LEFT_LUNG]), np.isin(ref, LEFT_LOBES + RIGHT_LOBES))
        >= 0.97
    )
    assert dice(s == L.RIGHT_LUNG, np.isin(ref, RIGHT_LOBES)) >= 0.95
    trachea = ref == TRACHEA
    if trachea.any():
        assert np.isin(s[trachea], [L.RIGHT_LUNG, L.LEFT_LUNG]).mean() < 0.05
