"""Measured recordings of the shared data on the LIDC thorax (3 mm CT, coarse preset, one
ring of 16 at ``--ring-z ics56``): the qualitative results the method must reproduce."""

from __future__ import annotations

import numpy as np
import pytest

from eidors_bridge.cli import main
from eidors_bridge.measured.reconstruct import DeviceOptions, reconstruct_measured
from meshgen.segment.landmarks import segmentation_landmarks
from tests.conftest import data_file

pytestmark = [pytest.mark.data, pytest.mark.slow]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    ct = data_file("ct", "lidc_chest_ct_3mm.nii.gz")
    out = tmp_path_factory.mktemp("lidc16") / "model"
    argv = ["build", str(ct), "--preset", "coarse", "--rings", "1", "--electrodes-per-ring",
            "16", "--ring-z", "ics56", "--no-figures", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    return out


def _inspiration(model, tmp_path, ref, data, device):
    r = reconstruct_measured(model, ref, data, device=device, out=tmp_path / "r", figures=False)
    return r.summary["statistics"]["inspiration"]["lungs"]["slab"]


def test_adult_tlc_inspiration_lowers_conductivity_in_both_lungs(model, tmp_path):
    get = str(data_file("eit", "adult_single_plane", "vivo150905_t1_002.get"))
    s = _inspiration(model, tmp_path, f"{get}:auto-min", f"{get}:auto-max",
                     DeviceOptions(frame_rate=13, electrode_order="sternum-right"))  # fmt: skip
    assert s["mean_lungs"] < -0.1
    assert s["mean_lungs"] < s["mean_outside"] - 0.04  # measured -0.34 vs -0.25
    assert s["mean_right_lung"] < -0.1 and s["mean_left_lung"] < -0.1
    assert s["decrease_share_in_lungs"] > s["lung_volume_share"]


def test_montreal_inspiration_lowers_conductivity_in_both_lungs(model, tmp_path):
    mat = str(data_file("eit", "montreal_data_1995.mat")) + "#zc_resp"
    s = _inspiration(model, tmp_path, f"{mat}:auto-min", mat,
                     DeviceOptions(electrode_order="spine-left"))  # fmt: skip
    assert s["mean_lungs"] < s["mean_outside"] - 0.1  # measured -0.21 vs -0.02
    assert s["mean_right_lung"] < -0.1 and s["mean_left_lung"] < -0.1
    assert s["decrease_share_in_lungs"] > 1.3 * s["lung_volume_share"]


def test_pig_injured_left_lung_ventilates_less(model, tmp_path):
    ratios = {}
    for cond in ("control", "injury"):
        raw = str(data_file("eit", "pig_lung_injury", f"1-{cond}.RAW"))
        r = reconstruct_measured(model, f"{raw}:auto-ee", raw, hyperparameter=1e-4,
                                 device=DeviceOptions(electrode_order="spine-left"),
                                 out=tmp_path / cond, figures=False)  # fmt: skip
        st = r.summary["statistics"]
        assert st["tidal"]["breaths"] > 40  # 12 breaths/min over 240 s
        ratios[cond] = (st["tidal"]["sides"]["ratio_left_right"],
                        st["variation"]["sides"]["ratio_left_right"])  # fmt: skip
    (tc, vc), (ti, vi) = ratios["control"], ratios["injury"]
    assert 0.7 < tc < 1.5  # measured 1.08: both sides ventilate before the injury
    assert ti < 0.7 * tc  # measured 0.51
    assert vi < 0.85 * vc  # per-cell std: 1.08 -> 0.63


def test_ics56_rule_lands_on_the_sixth_rib(shared_data):
    import nibabel as nib

    from meshgen.thorax import load_labels

    lm = segmentation_landmarks(load_labels(shared_data("ct", "lidc_chest_ct_3mm.nii.gz")).labels)
    ts = nib.load(shared_data("ct", "lidc_chest_ct_3mm_labels.nii.gz"))
    lab, aff = np.asarray(ts.dataobj), ts.affine

    def ras(mask):
        idx = np.argwhere(mask)
        return np.c_[idx, np.ones(len(idx))] @ aff.T[:, :3]

    lungs, sternum = ras(np.isin(lab, range(10, 15))), ras(lab == 116)
    spine = ras(np.isin(lab, range(32, 44)))
    cx = 0.5 * (lungs[:, 0].min() + lungs[:, 0].max())
    cy = 0.5 * (sternum[:, 1].max() + spine[:, 1].min())
    z6 = []
    for rib, sgn in ((97, -1), (109, 1)):  # 6th rib left, right (TotalSegmentator ids)
        p = ras(lab == rib)
        ang = sgn * np.degrees(np.arctan2(p[:, 0] - cx, p[:, 1] - cy))
        z6.append(p[(ang > 30) & (ang < 70), 2].mean())  # anterior chest
    assert abs(lm["ics56"] - np.mean(z6)) < 10.0  # mm
    assert abs(lm["ics56_lungs"] - np.mean(z6)) < 10.0
    assert -125 < lm["carina"] < -105  # TotalSegmentator's trachea ends at -135 (bronchi)
