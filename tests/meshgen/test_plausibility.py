"""Valid but implausible inputs: voxel size, body volume, left/right, crop faces."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from meshgen import labels as L
from meshgen.electrodes.placement import (
    check_crop_faces,
    crop_face_electrodes,
    crop_free_heights,
)
from meshgen.errors import ElectrodeError, SegmentationError
from meshgen.phantom import make_phantom
from meshgen.segment.pipeline import segment_ct
from meshgen.segment.plausibility import (
    check_body_volume,
    check_plausibility,
    check_spacing_plausible,
    left_right_check,
)
from meshgen.types import Volume
from tests.meshgen.synthetic_labels import THORAX, ellipsoid_labels, ellipsoid_volume_ml


def _scaled(vol: Volume, spacing: float) -> Volume:
    aff = vol.affine.copy()
    aff[:3, :3] = np.diag([spacing] * 3)
    return Volume(vol.data, aff)


def test_body_volume_of_the_synthetic_thorax_is_its_ellipsoid():
    v = ellipsoid_labels(4.0)
    litres = check_body_volume(v, "synthetic")
    assert litres == pytest.approx(ellipsoid_volume_ml(THORAX) / 1000.0, rel=0.03)


@pytest.mark.parametrize(("spacing", "word"), [(19.0, "219"), (0.5, "0.00")])
def test_implausible_body_volume_is_refused_with_the_override_named(spacing, word):
    v = _scaled(ellipsoid_labels(6.0), spacing)
    with pytest.raises(SegmentationError, match="--allow-implausible") as info:
        check_body_volume(v, "x.nii.gz")
    msg = str(info.value)
    assert "x.nii.gz" in msg and "0.2-200 L" in msg and word in msg


def test_allow_implausible_turns_the_refusal_into_a_warning(caplog):
    v = _scaled(ellipsoid_labels(6.0), 19.0)
    with caplog.at_level(logging.WARNING):
        litres = check_body_volume(v, "x", allow_implausible=True)
        check_spacing_plausible(_scaled(v, 100.0), "x", allow_implausible=True)
    assert litres > 200
    assert "going on: allow_implausible" in caplog.text and "voxel size 100" in caplog.text


def test_spacing_outside_the_range_is_refused_before_segmentation():
    v = ellipsoid_labels(6.0)
    check_spacing_plausible(v, "ok")
    for s in (100.0, 0.01):
        with pytest.raises(SegmentationError, match="pixdim"):
            check_spacing_plausible(_scaled(v, s), "ct.nii")


def test_left_right_is_quiet_on_the_phantom_and_warns_when_flipped():
    ct = make_phantom(spacing_mm=4.0).ct
    normal = check_plausibility(segment_ct(ct).labels, "phantom")
    assert normal["warnings"] == [] and normal["mediastinum_right_mm"] < 0
    flipped = ct.with_data(np.ascontiguousarray(np.asarray(ct.data)[::-1]))
    rec = check_plausibility(segment_ct(flipped).labels, "flipped")
    assert rec["mediastinum_right_mm"] > 2.0 and rec["right_left_ratio"] < 1.0
    assert len(rec["warnings"]) == 1
    assert rec["warnings"][0].startswith("left/right may be swapped: check the header")


def test_left_right_warns_for_a_label_file_with_the_lungs_on_the_wrong_sides():
    v = ellipsoid_labels(6.0)
    assert left_right_check(v)["warning"] is None
    swapped = left_right_check(v.with_data(np.ascontiguousarray(v.data[::-1])))
    assert "on the patient's left" in swapped["warning"]
    only_one = v.with_data(np.where(v.data == L.LEFT_LUNG, L.SOFT_TISSUE, v.data))
    assert left_right_check(only_one)["warning"] is None


def _mediastinum_offset(v: Volume) -> float:
    """Brute force: per row (j, k) with both lungs, the body voxels strictly between them."""
    d = np.asarray(v.data)
    x = v.affine[0, 0] * np.arange(d.shape[0]) + v.affine[0, 3]
    num = den = 0.0
    for j, k in np.ndindex(d.shape[1:]):
        row = d[:, j, k]
        r, lf = x[row == L.RIGHT_LUNG], x[row == L.LEFT_LUNG]
        if r.size and lf.size:
            sel = (row != L.OUTSIDE) & (row != L.RIGHT_LUNG) & (row != L.LEFT_LUNG)
            sel &= (x > lf.max()) & (x < r.min())
            num, den = num + x[sel].sum(), den + sel.sum()
    body = x[(d != L.OUTSIDE).any(axis=(1, 2))]
    return num / den - 0.5 * (body.min() + body.max())


def test_left_right_mediastinum_is_the_same_whichever_way_the_rows_are_stored():
    v = ellipsoid_labels(6.0)
    d = np.asarray(v.data).copy()
    d[d.shape[0] // 2 + 2 : d.shape[0] // 2 + 5, 8:14, :] = L.SOFT_TISSUE  # off-centre tissue
    v = v.with_data(d)
    rec = left_right_check(v)
    assert rec["mediastinum_right_mm"] == pytest.approx(_mediastinum_offset(v), abs=0.01)
    # the same patient with the i axis stored the other way round (x falling with i)
    aff = v.affine.copy()
    aff[0, 3] += aff[0, 0] * (d.shape[0] - 1)
    aff[0, 0] = -aff[0, 0]
    back = Volume(np.ascontiguousarray(d[::-1]), aff)
    assert left_right_check(back) == rec


def _cropped(half_width_mm: float) -> Volume:
    v = ellipsoid_labels(6.0)
    x = v.affine[0, 3] + 6.0 * np.arange(v.data.shape[0])
    keep = np.abs(x) <= half_width_mm
    aff = v.affine.copy()
    aff[0, 3] = x[keep][0]
    return Volume(np.ascontiguousarray(v.data[keep]), aff)


def _ring(n: int, a: float, b: float) -> np.ndarray:
    t = 2 * np.pi * np.arange(n) / n
    # mm -> metres, in the plane z = 0; |x| clipped to the crop like the skin would be
    return np.column_stack([a * np.sin(t), b * np.cos(t), np.zeros(n)]) * 1e-3


def test_electrodes_on_crop_faces_are_named_by_side():
    v = _cropped(121.0)
    c = _ring(16, 150.0, 110.0)
    c[:, 0] = np.clip(c[:, 0], -0.120, 0.120)
    hits = crop_face_electrodes(v, range(1, 17), c)
    sides = {s for _, s in hits}
    assert sides == {"patient's right", "patient's left"}
    assert [n for n, s in hits if s == "patient's right"] == [4, 5, 6]
    with pytest.raises(ElectrodeError, match="wider field of view") as info:
        check_crop_faces(v, list(range(1, 17)), c)
    assert "6 of 16 electrodes" in str(info.value)
    assert "patient's right: 4, 5, 6" in str(info.value)
    # the whole body inside the image: nothing on a crop face
    assert crop_face_electrodes(ellipsoid_labels(6.0), range(1, 17), _ring(16, 150, 110)) == []


def test_crop_face_refusal_names_the_heights_that_are_clear():
    # a body inside the image above slice 12 and cut by both side faces below it
    d = np.zeros((30, 30, 40), np.uint8)
    d[5:25, 5:25, 2:38] = 1
    d[:, 5:25, 2:12] = 1
    aff = np.diag([2.0, 2.0, 3.0, 1.0])
    aff[2, 3] = -100.0
    v = Volume(d, aff)
    lo, hi, f_lo, f_hi = crop_free_heights(v)
    assert (lo, hi) == (-100.0 + 3 * 12, -100.0 + 3 * 37)
    assert (f_lo, f_hi) == (round(10 / 35, 2), 1.0)
    # a ring at slice 5 touches the i faces; the message says where to put it instead
    c = np.array([[0.0, 30.0, -85.0], [58.0, 30.0, -85.0], [30.0, 30.0, -85.0]]) * 1e-3
    with pytest.raises(ElectrodeError, match=r"--ring-z between -64mm and 11mm") as info:
        check_crop_faces(v, [1, 2, 3], c)
    assert "about 0.29 to 1.00 of the thorax length" in str(info.value)
    # cut on every slice: no height to suggest, the refusal stands without a hint
    d[:, :, :] = 0
    d[:, 5:25, 2:38] = 1
    assert crop_free_heights(Volume(d, aff)) is None
    assert crop_free_heights(Volume(np.zeros_like(d), aff)) is None
