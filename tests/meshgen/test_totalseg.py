"""TotalSegmentator input (:mod:`meshgen.segment.totalseg`): mapping, mask folders, errors."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from meshgen import labels as L
from meshgen.errors import SegmentationError
from meshgen.io import read_ct, read_labels, write_volume
from meshgen.phantom import make_phantom
from meshgen.segment.evaluate import dice, from_totalsegmentator, reference_body
from meshgen.segment.totalseg import (
    TOTALSEG,
    TOTALSEG_V2_NAMES,
    looks_like_totalseg,
    read_totalseg,
    totalseg_to_labels,
)
from meshgen.thorax import load_labels

#: phantom label -> a TotalSegmentator v2 id standing for it
AS_TS = {L.RIGHT_LUNG: 13, L.LEFT_LUNG: 11, L.BONE: 36, L.AIRWAY: 16, L.HEART: 51}
AS_TS[L.GREAT_VESSELS] = 52


@pytest.fixture(scope="module")
def phantom_ts():
    """The phantom and its truth written as TotalSegmentator would (no skin, no soft tissue)."""
    ph = make_phantom(6.0)
    lut = np.zeros(256, np.uint8)
    for ours, ts_id in AS_TS.items():
        lut[ours] = ts_id
    return ph, ph.labels.with_data(lut[ph.labels.data])


def test_mapping_table():
    ids = [i for ids in TOTALSEG.values() for i in ids]
    assert len(ids) == len(set(ids))  # every id in one class only
    assert set(ids) <= set(TOTALSEG_V2_NAMES)
    assert TOTALSEG_V2_NAMES[51] == "heart" and TOTALSEG_V2_NAMES[116] == "sternum"
    assert 118 not in ids  # costal cartilage is soft tissue, not bone


def test_phantom_with_its_ct(phantom_ts):
    ph, ts = phantom_ts
    out = totalseg_to_labels(ts, ct=ph.ct).data
    truth = ph.labels.data
    for k in AS_TS:
        np.testing.assert_array_equal(out == k, truth == k)
    assert dice(out > 0, truth > 0) > 0.98


def test_phantom_without_ct_warns(phantom_ts, caplog):
    ph, ts = phantom_ts
    with caplog.at_level(logging.WARNING):
        out = totalseg_to_labels(ts).data
    assert "approximation of the skin" in caplog.text
    assert np.all(out[ts.data > 0] == ph.labels.data[ts.data > 0])
    # the widened hull is a body, not the union of the organs
    assert (out == L.SOFT_TISSUE).sum() > 0.3 * (out > 0).sum()
    assert dice(out > 0, ph.labels.data > 0) > 0.85


def test_folder_round_trip(phantom_ts, tmp_path):
    ph, ts = phantom_ts
    for ts_id in AS_TS.values():
        m = (ts.data == ts_id).astype(np.uint8)
        write_volume(tmp_path / f"{TOTALSEG_V2_NAMES[ts_id]}.nii.gz", ts.with_data(m))
    # TotalSegmentator writes empty masks for what the CT does not show
    write_volume(tmp_path / "brain.nii.gz", ts.with_data(np.zeros(ts.shape, np.uint8)))
    labels, info = read_totalseg(tmp_path, ct=ph.ct)
    np.testing.assert_array_equal(labels.data, totalseg_to_labels(ts, ct=ph.ct).data)
    assert info["totalseg_voxels"]["heart"] == int((ts.data == 51).sum())
    assert "brain" not in info["totalseg_voxels"]
    # auto-detected as a TotalSegmentator folder by load_labels
    src = load_labels(tmp_path, ct_path=None, allow_implausible=True)
    assert src.info["kind"] == "totalseg" and src.ct is None
    assert (src.labels.data == L.HEART).sum() == (ts.data == 51).sum()


def test_folder_errors(phantom_ts, tmp_path):
    _, ts = phantom_ts
    write_volume(tmp_path / "heart.nii.gz", ts.with_data((ts.data == 51).astype(np.uint8)))
    bad = tmp_path / "lung_upper_lobe_right.nii.gz"
    write_volume(bad, ts.with_data(np.zeros((4, 4, 4), np.uint8)))
    with pytest.raises(SegmentationError, match=r"lung_upper_lobe_right\.nii\.gz: grid"):
        read_totalseg(tmp_path)
    bad.unlink()
    write_volume(tmp_path / "my_tumour.nii.gz", ts.with_data(np.zeros(ts.shape, np.uint8)))
    with pytest.raises(SegmentationError, match=r"my_tumour\.nii\.gz: 'my_tumour' is not"):
        read_totalseg(tmp_path)


def test_file_auto_detection_and_ct(phantom_ts, tmp_path):
    ph, ts = phantom_ts
    write_volume(tmp_path / "ts.nii.gz", ts)
    write_volume(tmp_path / "ct.nii.gz", ph.ct)
    assert looks_like_totalseg(ts.data) and not looks_like_totalseg(ph.labels.data)
    src = load_labels(tmp_path / "ts.nii.gz", ct_path=tmp_path / "ct.nii.gz")
    assert src.info["kind"] == "totalseg" and src.ct is not None
    np.testing.assert_array_equal(src.labels.data, totalseg_to_labels(ts, ct=ph.ct).data)
    forced = load_labels(tmp_path / "ts.nii.gz", kind="totalseg", allow_implausible=True)
    assert forced.info["kind"] == "totalseg"
    # a CT on another grid is refused, named
    write_volume(tmp_path / "ct2.nii.gz", ph.ct.with_data(ph.ct.data[:, :, 1:].copy()))
    with pytest.raises(SegmentationError, match="--ct: the CT grid"):
        load_labels(tmp_path / "ts.nii.gz", ct_path=tmp_path / "ct2.nii.gz")


def test_value_errors(phantom_ts):
    _, ts = phantom_ts
    with pytest.raises(SegmentationError, match="outside its v2 ids"):
        totalseg_to_labels(ts.with_data(np.full(ts.shape, 200, np.uint8)))
    with pytest.raises(SegmentationError, match="no lung lobe"):
        totalseg_to_labels(ts.with_data(np.where(ts.data == 51, 51, 0).astype(np.uint8)))


@pytest.mark.data
def test_lidc_labels_volumes(shared_data):
    """Every mapped class keeps TotalSegmentator's voxels (within 1 %)."""
    ct = read_ct(shared_data("ct", "lidc_chest_ct_3mm.nii.gz"))
    path = shared_data("ct", "lidc_chest_ct_3mm_labels.nii.gz")
    ts = read_labels(path).data
    labels, info = read_totalseg(path, ct=ct)
    out = labels.data
    for ours, ids in TOTALSEG.items():
        n_ts = int(np.isin(ts, ids).sum())
        assert n_ts > 0
        assert abs(int((out == ours).sum()) - n_ts) <= 0.01 * n_ts, L.NAMES[ours]
    others = (ts > 0) & ~np.isin(ts, [i for ids in TOTALSEG.values() for i in ids])
    assert np.all(out[others] == L.SOFT_TISSUE)  # liver, stomach, muscles, cartilage...
    assert sum(info["totalseg_voxels"].values()) == int((ts > 0).sum())
    # the body is the CT's: close to an independent reference body
    assert dice(out > 0, reference_body(ct)) > 0.97
    # the evaluation helper is the same mapping
    np.testing.assert_array_equal(
        from_totalsegmentator(read_labels(path)).data == L.HEART, out == L.HEART
    )
