"""Bone groups and rib numbering on the 3 mm LIDC CT, against TotalSegmentator's labels."""

from __future__ import annotations

import numpy as np
import pytest

from meshgen.errors import SegmentationError
from meshgen.io import read_volume
from meshgen.segment.evaluate import dice
from meshgen.segment.landmarks import anatomy_landmarks
from meshgen.segment.skeleton import RibNumbering, bone_groups, number_ribs, skeleton_bone
from meshgen.thorax import load_labels
from tests.conftest import data_file

pytestmark = pytest.mark.data


@pytest.fixture(scope="module")
def lidc3():
    src = load_labels(data_file("ct", "lidc_chest_ct_3mm.nii.gz"))
    ts = np.asarray(read_volume(data_file("ct", "lidc_chest_ct_3mm_labels.nii.gz")).data)
    return src, ts


def test_bone_groups_dice_against_totalsegmentator(lidc3):
    src, ts = lidc3
    bone = skeleton_bone(src.labels, src.ct)
    assert bone.sum() > (np.asarray(src.labels.data) == 4).sum()  # the CT adds thin ribs
    g = bone_groups(src.labels, bone)
    # measured: ribs 0.67, vertebrae 0.59, sternum 0.35 (the sternum is thin, low in HU)
    assert dice(g["ribs"], (ts >= 92) & (ts <= 115)) > 0.62
    assert dice(g["vertebrae"], (ts >= 25) & (ts <= 50)) > 0.5
    assert dice(g["sternum"], ts == 116) > 0.3


def test_ribs_hold_no_scapula_clavicle_or_contrast(lidc3):
    """The scapulae (outside the innermost bone layer), the clavicles (never behind the
    spine) and contrast in the heart and veins (inside the lungs' hull) stay off the ribs."""
    src, ts = lidc3
    ribs = bone_groups(src.labels, skeleton_bone(src.labels, src.ct))["ribs"]
    t = ts[ribs]
    # measured: 0.2 % scapula, no clavicle, 0.4 % heart and vessels (20 % before)
    assert np.isin(t, (71, 72, 73, 74)).mean() < 0.02
    assert ((t >= 51) & (t <= 68)).mean() < 0.02


def test_rib_numbering_is_right_or_refused(lidc3):
    """Never a wrong number: either each rib matches TotalSegmentator's, or a clear refusal."""
    src, ts = lidc3
    try:
        ribs = number_ribs(src.labels, skeleton_bone(src.labels, src.ct))
    except SegmentationError as exc:
        assert "rib 1" in str(exc) or "ambiguous" in str(exc)
        return
    for v in np.unique(ribs.labels[ribs.labels > 0]):
        t = ts[ribs.labels == v]
        t = t[(t >= 92) & (t <= 115)]
        want = v - 100 + 91 if v > 100 else v + 103
        assert np.bincount(t).argmax() == want


def test_named_heights_from_totalsegmentator_ribs(lidc3):
    """The height rules on TotalSegmentator's own ribs: ordered, spaces between ribs."""
    src, ts = lidc3
    rib = np.zeros(ts.shape, np.int16)
    right, left = (ts >= 104) & (ts <= 115), (ts >= 92) & (ts <= 103)
    rib[right] = ts[right] - 103
    rib[left] = ts[left].astype(np.int16) + 9  # left rib n (label 91 + n) -> 100 + n
    z = src.labels.affine[2, 2] * np.arange(ts.shape[2]) + src.labels.affine[2, 3]
    num = RibNumbering(rib, {"right": [], "left": []}, {"sternum": ts == 116}, (z.min(), z.max()))
    names = ["rib3", "rib4", "rib5", "rib6", "ics4", "xiphoid", "sternal-angle"]
    h = anatomy_landmarks(src.labels, names, None, num)
    assert h["rib3"] > h["rib4"] > h["rib5"] > h["rib6"]
    assert h["ics4"] == pytest.approx(0.5 * (h["rib4"] + h["rib5"]), abs=0.01)
    assert h["xiphoid"] == pytest.approx(-193.0, abs=3.0)  # TS sternum's lowest slice
    # the 2nd rib's front end: below the sternum's top (-46 mm), above the 3rd rib's
    assert h["rib3"] < h["sternal-angle"] < -46.0
