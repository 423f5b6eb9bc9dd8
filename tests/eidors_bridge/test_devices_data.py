"""Device readers on the real recordings in ../shared/data/eit: shapes, pinned values and
physical sanity (positive magnitudes, reciprocity, the U-shaped adjacent profile)."""

from __future__ import annotations

import numpy as np
import pytest

from eidors_bridge.devices import read_eit, read_eit_spec
from eidors_bridge.errors import FormatError
from tests.conftest import data_file

pytestmark = pytest.mark.data

ADULT = [f"vivo150905_t1_00{i}.get" for i in range(1, 7)]
PIGS = [f"{i}-{kind}.RAW" for i in range(1, 6) for kind in ("control", "injury")]


def _distance() -> np.ndarray:
    """(m - s) mod 16 of each [stim, pair] cell."""
    return (np.arange(16)[None, :] - np.arange(16)[:, None]) % 16


def _check_adjacent_frames(rec, n_frames: int) -> None:
    assert rec.frames.shape == (256, n_frames)
    assert rec.meas_select.sum() == 208
    assert np.isfinite(rec.frames).all()
    assert np.all(rec.frames[~rec.meas_select] == 0)
    # Positive magnitudes: the sign EIDORS' model gives for injection [0,1].
    assert np.all(rec.selected > 0)
    mean = rec.frames.mean(axis=1).reshape(16, 16)
    d = _distance()
    # Voltages fall away from the drive and rise again towards it (the "U").
    far = np.median(mean[d == 8])
    assert np.median(mean[d == 2]) > 5 * far and np.median(mean[d == 14]) > 5 * far


@pytest.mark.parametrize("name", ADULT)
def test_adult_get(name):
    rec = read_eit(data_file("eit", "adult_single_plane", name))
    _check_adjacent_frames(rec, 750)
    assert rec.format == "get" and rec.n_elec == 16 and rec.frame_rate is None
    assert not rec.meta["reduced"]
    # Reciprocal measurements agree to about 1 % (median), as they should on a body.
    v = rec.frames.reshape(16, 16, -1)
    sel = rec.meas_select.reshape(16, 16)
    rel = np.abs(v - v.transpose(1, 0, 2))[sel] / v[sel]
    assert np.median(rel) < 0.03
    cur = rec.meta["current_A"]
    assert cur.shape == (16, 750) and 4e-3 < np.median(cur) < 6e-3


def test_adult_pinned_values():
    rec = read_eit(data_file("eit", "adult_single_plane", "vivo150905_t1_002.get"))
    # Stimulation 0 on pair 2 is the first number of the file; stim 5 on pair 9, frame 10.
    assert rec.frames[2, 0] == pytest.approx(1.3050353527069092, rel=1e-15)
    assert rec.frames[16 * 5 + 9, 10] == pytest.approx(0.040015727281570435, rel=1e-15)
    raw = read_eit(rec.source, format="get-raw", frames="0")
    assert raw.frames.shape == (208, 1)
    assert raw.frames[38, 0] == rec.frames[16 * 2 + 0, 0]


def test_tlc_manoeuvre_swings_more_than_tidal_breathing():
    def swing(name):
        g = read_eit(data_file("eit", "adult_single_plane", name)).selected.sum(axis=0)
        return (g.max() - g.min()) / g.mean()

    tidal, tlc = swing("vivo150905_t1_001.get"), swing("vivo150905_t1_002.get")
    assert tlc > 3 * tidal and tlc > 0.1


def test_neonate_get_with_prl_frame_rate():
    rec = read_eit(data_file("eit", "neonate_spontaneous", "P04P-1016.get"))
    _check_adjacent_frames(rec, 220)
    assert rec.frame_rate == 13.0
    assert rec.times[-1] == pytest.approx(219 / 13)


@pytest.mark.parametrize("name", PIGS)
def test_pig_sheffield(name):
    rec = read_eit(data_file("eit", "pig_lung_injury", name))
    _check_adjacent_frames(rec, 241)
    assert rec.format == "sheffield" and rec.frame_rate is None
    v = rec.frames.reshape(16, 16, -1)
    assert np.array_equal(v, v.transpose(1, 0, 2))
    assert rec.meta["stored"].shape == (104, 241)


def test_pig_pinned_values_and_frame_rate_override():
    rec = read_eit(data_file("eit", "pig_lung_injury", "1-control.RAW"), frame_rate=1.0)
    assert rec.frame_rate == 1.0 and rec.times[-1] == 240.0
    # First stored number 1013.6887 times the gain 849 of the pair next to the drive.
    assert rec.frames[2, 0] == pytest.approx(860621.7238769531, rel=1e-15)
    assert rec.frames[16 * 5 + 9, 10] == pytest.approx(115640.39575195312, rel=1e-15)


def test_frame_subset_of_real_file_equals_columns_of_full_read():
    path = data_file("eit", "adult_single_plane", "vivo150905_t1_003.get")
    full = read_eit(path)
    sub = read_eit(path, frames="740-,3")
    assert np.array_equal(sub.frames, full.frames[:, [*range(740, 750), 3]])
    assert np.array_equal(sub.meta["aux"], full.meta["aux"][:, [*range(740, 750), 3]])


MONTREAL_FRAMES = {
    "zc_h_demo3": 1, "zc_demo3": 99, "zc_demo4": 33, "zc_h_demo4": 1, "zc_resp": 34,
    "zc_h_stomach_pre": 1, "zc_respsc2": 19, "zc_breathhold": 34, "zc_stomach_0_5_60min": 13,
}  # fmt: skip


@pytest.mark.parametrize(("var", "n"), MONTREAL_FRAMES.items())
def test_montreal_recordings(var, n):
    rec = read_eit(data_file("eit", "montreal_data_1995.mat"), variable=var)
    assert rec.frames.shape == (256, n) and rec.meas_select.sum() == 208
    assert rec.format == "montreal" and np.isfinite(rec.frames).all()
    assert np.all(rec.selected > 0)
    assert rec.meta["driven_rows_zero"] == ("stomach" not in var)


def test_montreal_resp_values_breathing_and_ecg():
    path = data_file("eit", "montreal_data_1995.mat")
    rec = read_eit(path, variable="zc_resp")
    assert rec.frame_rate == 7.0
    assert rec.frames[2:5, 0].tolist() == [5499.0, 9299.0, 22301.0]
    g = rec.selected.sum(axis=0)
    assert (g.max() - g.min()) / g.mean() > 0.01  # one breath moves the global signal
    hold = read_eit(path, variable="zc_breathhold", frames="0-4")
    assert hold.meta["ecg"].shape == (16, 5)
    with pytest.raises(FormatError, match=r"several recordings: zc_h_demo3 \(1 frames\)"):
        read_eit(path)
    with pytest.raises(FormatError, match="frame 34 is out of range"):
        read_eit(path, variable="zc_resp", frames="30-34")


def test_iirc_tank():
    path = data_file("eit", "iirc_data_2006.mat")
    rot = read_eit(path, variable="v_rotate")
    ref = read_eit_spec(f"{path}#v_reference")
    assert rot.frames.shape == (256, 100) and ref.frames.shape == (256, 1)
    assert np.iscomplexobj(rot.frames) and rot.inj == (1, 0) and rot.meas_current
    # Reversed drive: every non-driven real part is negative; the rod changes them a little.
    assert np.all(rot.selected.real < 0) and np.all(ref.selected.real < 0)
    change = np.abs(rot.selected - ref.selected).max() / np.abs(ref.selected).max()
    assert 1e-3 < change < 1.0
    assert "saline" in rot.meta["description"]
