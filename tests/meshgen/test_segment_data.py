"""Segmentation of the real LIDC chest CT against TotalSegmentator labels.

TotalSegmentator numbering (``lidc_chest_ct_labels.csv``): lung lobes 10, 11 (left) and
12, 13, 14 (right), trachea 16. The scan is feet-first supine and stored LAS; after
reading, ``i`` runs towards the patient's right, so label 2 must sit on the right lobes.

Body reference: TotalSegmentator labels organs, muscles and bones but not skin and
subcutaneous fat, so their union is not the body. The reference here is derived
independently of :mod:`meshgen.segment`: a fixed -500 HU threshold (halfway between air
and water), an in-plane opening of 3 mm radius (cuts the thin mattress sheet that touches
the back), the largest 3D component (drops the table) and scipy's 2D hole filling slice
by slice. It contains the TotalSegmentator union (checked).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi

from meshgen import labels as L
from meshgen.io import read_ct, read_labels
from meshgen.segment import segment_ct

pytestmark = pytest.mark.data

RIGHT_LOBES = (12, 13, 14)
LEFT_LOBES = (10, 11)
TRACHEA = 16


def dice(a, b):
    return 2.0 * np.count_nonzero(a & b) / max(np.count_nonzero(a) + np.count_nonzero(b), 1)


def reference_body(ct) -> np.ndarray:
    dense = ct.data > -500.0
    r = 3.0 / ct.spacing[0]
    n = int(np.ceil(r))
    ii, jj = np.mgrid[-n : n + 1, -n : n + 1]
    disk = (ii**2 + jj**2 <= r * r)[:, :, None]
    opened = ndi.binary_opening(dense, structure=disk)
    lab, _ = ndi.label(opened)
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    body = lab == np.argmax(sizes)
    for k in range(body.shape[2]):  # the paper's 2D filling, slice by slice
        body[:, :, k] = ndi.binary_fill_holes(body[:, :, k])
    return body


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
    # the table (behind the back, j small) is outside
    assert not (res.labels.data[:, :60, :] > 0).any()
