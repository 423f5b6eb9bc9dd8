"""Device readers on small synthetic files: layouts, frame selections and clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io

from eidors_bridge.devices import (
    EITRecording,
    adjacent_meas_select,
    detect_format,
    formats,
    frame_indices,
    parse_data_spec,
    read_eit,
    read_eit_spec,
)
from eidors_bridge.devices._protocol import reciprocal_rotated, rotated_positions
from eidors_bridge.devices.sheffield_raw import GAIN_BY_DISTANCE, stored_positions
from eidors_bridge.errors import FormatError

PNG_HEAD = b"\x89PNG\r\n\x1a\n" + b"\x00" * 1016


def _coded_get(n_frames: int) -> np.ndarray:
    """Frames whose slot k of frame f holds 1000 f + k + 1 (so every number is traceable)."""
    f = np.arange(n_frames)[:, None]
    return (1000.0 * f + np.arange(256)[None, :] + 1).astype("<f4")


def test_meas_select_is_the_non_driven_208():
    sel = adjacent_meas_select(16).reshape(16, 16)  # [stim, pair]
    assert sel.sum() == 208
    for s in range(16):
        driven = {s, (s + 1) % 16}
        for m in range(16):
            assert sel[s, m] == (not ({m, (m + 1) % 16} & driven))


def test_rotated_positions_start_after_the_drive():
    pos = rotated_positions(16)
    s, m = pos // 16, pos % 16
    assert np.array_equal(s, np.repeat(np.arange(16), 13))
    assert np.array_equal(m[:13], np.arange(2, 15))
    assert np.array_equal(m[13:26], range(3, 16))
    assert np.array_equal(m[26:39], [*range(4, 16), 0])
    assert adjacent_meas_select(16)[pos].all() and len(set(pos.tolist())) == 208


def test_reciprocal_swaps_stim_and_pair():
    pos = rotated_positions(16)
    r = reciprocal_rotated(16)
    s, m = pos // 16, pos % 16
    assert np.array_equal(pos[r], 16 * m + s)
    assert np.array_equal(r[r], np.arange(208))


def test_get_layout_from_coded_file(tmp_path):
    p = tmp_path / "coded.get"
    _coded_get(3).tofile(p)
    rec = read_eit(p)
    assert rec.format == "get" and rec.frames.shape == (256, 3)
    # Stimulation 2 on pair 0 is stored in slot 26 + 12 = 38 (1-based number 39).
    assert rec.frames[16 * 2 + 0, 1] == 1000 + 38 + 1
    assert rec.frames[16 * 0 + 2, 0] == 1
    assert np.all(rec.frames[~rec.meas_select] == 0)
    np.testing.assert_allclose(rec.meta["current_A"][:, 2], 0.00512 * (2000 + np.arange(209, 225)))
    np.testing.assert_allclose(rec.meta["drive_voltage_Vrms"][0, 0], 12 * 225)
    assert rec.meta["aux"].shape == (16, 3)
    raw = read_eit(p, format="get-raw", frames=[2, 0])
    assert raw.frames.shape == (208, 2) and raw.rotate_meas and raw.meas_select is None
    np.testing.assert_array_equal(raw.frames[:, 0], np.arange(1, 209) + 2000)
    assert raw.frame_index.tolist() == [2, 0]


def test_get_reduced_file_is_filled_from_reciprocals(tmp_path):
    d = _coded_get(2)
    r = reciprocal_rotated(16)
    later = np.nonzero(r < np.arange(208))[0]
    d[:, later] = 0
    p = tmp_path / "reduced.get"
    d.tofile(p)
    rec = read_eit(p)
    assert rec.meta["reduced"]
    full = rec.frames.reshape(16, 16, 2)
    assert np.array_equal(full, full.transpose(1, 0, 2))
    assert np.all(rec.selected > 0)


def test_get_frame_rate_from_prl_sidecar(tmp_path):
    p = tmp_path / "baby.get"
    _coded_get(2).tofile(p)
    assert read_eit(p).frame_rate is None
    (tmp_path / "baby.prl").write_text("Number of frames = 2\r\nFramerate = 13 per second\r\n")
    rec = read_eit(p)
    assert rec.frame_rate == 13.0
    np.testing.assert_allclose(rec.times, [0, 1 / 13])
    assert read_eit(p, frame_rate=44).frame_rate == 44.0


def test_sheffield_layout_gains_and_reciprocity(tmp_path):
    stored = np.arange(1, 105, dtype="<f4")[None, :].repeat(2, 0)
    stored[1] *= 2
    p = tmp_path / "pig.RAW"
    stored.tofile(p)
    rec = read_eit(p)
    assert rec.format == "sheffield" and rec.frames.shape == (256, 2)
    s, m = stored_positions(16)
    assert len(s) == 104 and np.all(m - s >= 2) and np.all(m - s <= 14)
    k = 50
    expect = (k + 1) * GAIN_BY_DISTANCE[m[k] - s[k] - 2]
    assert rec.frames[16 * s[k] + m[k], 0] == expect == rec.frames[16 * m[k] + s[k], 0]
    assert rec.frames[16 * s[k] + m[k], 1] == 2 * expect
    full = rec.frames.reshape(16, 16, 2)
    assert np.array_equal(full, full.transpose(1, 0, 2))
    assert np.array_equal(rec.frames[:, 0] != 0, rec.meas_select)


@pytest.mark.parametrize(
    ("text", "n", "expect"),
    [
        ("5", 10, [5]),
        ("0,5,9", 10, [0, 5, 9]),
        ("2-4", 10, [2, 3, 4]),
        (" 8 - ", 10, [8, 9]),
        ("1-2,1", 10, [1, 2, 1]),
    ],
)
def test_frame_syntax(text, n, expect):
    assert frame_indices(text, n).tolist() == expect


@pytest.mark.parametrize(
    ("sel", "match"),
    [
        ("10", "out of range.*10 frames, numbered 0-9"),
        ("5-12", "frame 10 is out of range"),
        ("4-2", "runs backwards"),
        ("1;2", "not N, A-B or A-"),
        ("-3", "not N, A-B or A-"),
        ([1, -1], "frame -1 is out of range"),
        ([], "selects no frames"),
        (1.5, "must be None"),
        ([0.5], "flat list of integers"),
    ],
)
def test_frame_selection_errors(sel, match):
    with pytest.raises(FormatError, match=match):
        frame_indices(sel, 10, "x.get")


def test_out_of_range_frames_on_a_file(tmp_path):
    p = tmp_path / "a.get"
    _coded_get(4).tofile(p)
    with pytest.raises(FormatError, match=r"frame 4 is out of range: a\.get has 4 frames"):
        read_eit(p, frames="2-4")
    assert read_eit_spec(f"{p}:1-").frame_index.tolist() == [1, 2, 3]


def test_parse_data_spec(tmp_path):
    s = parse_data_spec("dir/vivo.get:100-200")
    assert str(s.path) == "dir/vivo.get" and s.frames == "100-200" and s.variable is None
    s = parse_data_spec("m.mat#zc_resp")
    assert str(s.path) == "m.mat" and s.variable == "zc_resp" and s.frames is None
    odd = tmp_path / "odd:1"
    odd.write_bytes(b"")
    assert parse_data_spec(str(odd)).path == odd  # an existing name is taken whole
    with pytest.raises(FormatError, match="nothing after ':'"):
        parse_data_spec("vivo.get:")


def test_truncated_files_are_refused(tmp_path):
    good = tmp_path / "good.get"
    _coded_get(5).tofile(good)
    cut = tmp_path / "cut.get"
    cut.write_bytes(good.read_bytes()[:-100])
    with pytest.raises(FormatError, match=r"truncated.*allow_truncated=True"):
        read_eit(cut)
    assert read_eit(cut, allow_truncated=True).n_frames == 4
    tiny = tmp_path / "tiny.RAW"
    tiny.write_bytes(b"\x00" * 100)
    with pytest.raises(FormatError, match=r"less than one Sheffield Mk 1 \.RAW frame"):
        read_eit(tiny)
    empty = tmp_path / "empty.get"
    empty.write_bytes(b"")
    with pytest.raises(FormatError, match="empty or truncated"):
        read_eit(empty)


@pytest.mark.parametrize("ext", [".get", ".RAW"])
def test_foreign_files_are_refused(tmp_path, ext):
    png = tmp_path / f"picture{ext}"
    png.write_bytes(PNG_HEAD * 2)
    with pytest.raises(FormatError, match="is a PNG image, not a"):
        read_eit(png)
    noise = tmp_path / f"noise{ext}"
    noise.write_bytes(np.random.default_rng(3).bytes(1024 * 13))
    with pytest.raises(FormatError, match="NaN, infinite or beyond"):
        read_eit(noise)


def test_draeger_get_is_named_and_refused(tmp_path):
    p = tmp_path / "old.get"
    p.write_bytes(b"---Draeger EIT-Software---\r\n---Protocol Data-----\r\n" + b"\0" * 2000)
    with pytest.raises(FormatError, match=r"pre-2007 Draeger \.get"):
        read_eit(p)


def test_unknown_extension_and_format_list_the_choices(tmp_path):
    p = tmp_path / "scan.xyz"
    p.write_bytes(PNG_HEAD)
    with pytest.raises(FormatError, match=r"extension '\.xyz' \(it looks like a PNG image\).*get"):
        read_eit(p)
    with pytest.raises(FormatError, match=r"unknown EIT data format 'foo'.*sheffield"):
        read_eit(p, format="foo")
    with pytest.raises(FormatError, match="no such file"):
        read_eit(tmp_path / "missing.get")
    with pytest.raises(FormatError, match="is a folder"):
        read_eit(tmp_path)


def test_renamed_file_reads_with_explicit_format(tmp_path):
    p = tmp_path / "scan.bin"
    _coded_get(2).tofile(p)
    assert read_eit(p, format="GET").n_frames == 2
    with pytest.raises(FormatError, match=r"variable='x' only applies to \.mat"):
        read_eit(p, format="get", variable="x")


def test_registry_lists_every_format_once():
    names = [f.name for f in formats()]
    assert len(names) == len(set(names))
    assert {"get", "get-raw", "sheffield"} <= set(names)


def test_detect_format_by_extension(tmp_path):
    p = tmp_path / "x.Get"
    _coded_get(1).tofile(p)
    assert detect_format(p).name == "get"


def test_recording_select_and_stim_call():
    rec = EITRecording(np.arange(512.0).reshape(256, 2), adjacent_meas_select(), 16, 2.0, "d", "f")
    sub = rec.select("1")
    assert sub.frames.shape == (256, 1) and sub.frame_index.tolist() == [1]
    assert sub.times.tolist() == [0.5]
    assert rec.selected.shape == (208, 2)
    iirc = EITRecording(np.zeros((256, 1)), None, 16, None, "d", "f", inj=(1, 0), meas_current=True)
    assert iirc.stim_patterns_call().startswith("mk_stim_patterns(16,1,[1,0],[0,1],{'meas_current'")
    with pytest.raises(FormatError, match="meas_select has 3 entries"):
        EITRecording(np.zeros((256, 1)), np.ones(3, bool), 16, None, "d", "f")


def _montreal_like(path, **extra):
    sel = adjacent_meas_select(16)
    a = np.zeros((256, 3), np.int16)
    a[sel] = np.arange(1, 209)[:, None] * [1, 2, 3]
    scipy.io.savemat(path, {"zc_resp": a, "zc_h_demo4": a[:, :1], **extra})


def test_montreal_layout_and_variable_choice(tmp_path):
    p = tmp_path / "m.mat"
    _montreal_like(p)
    rec = read_eit(p, variable="zc_resp", frames="1-2")
    assert rec.format == "montreal" and rec.frames.shape == (256, 2)
    assert rec.selected[:, 0].tolist() == (2 * np.arange(1, 209)).tolist()
    assert read_eit_spec(f"{p}#zc_h_demo4").n_frames == 1
    with pytest.raises(FormatError, match=r"several recordings.*zc_resp \(3 frames\)"):
        read_eit(p)
    with pytest.raises(FormatError, match="has no recording 'zc_x'"):
        read_eit(p, variable="zc_x")


def test_iirc_layout(tmp_path):
    p = tmp_path / "i.mat"
    v = (np.arange(256) - 1j * np.arange(256)).astype(np.complex64)[:, None]
    scipy.io.savemat(p, {"v_reference": v, "v_rotate": np.repeat(v, 4, axis=1)})
    rec = read_eit(p, variable="v_rotate", frames=[3])
    assert rec.format == "iirc" and rec.frames.dtype == np.complex128
    assert rec.frames[17, 0] == 17 - 17j and rec.inj == (1, 0)


def test_mat_files_that_are_no_recording(tmp_path):
    p = tmp_path / "other.mat"
    scipy.io.savemat(p, {"a": np.eye(3)})
    with pytest.raises(FormatError, match=r"none of the \.mat formats.*it holds: a \(3x3 double\)"):
        read_eit(p)
    with pytest.raises(FormatError, match="holds no Montreal-layout recording"):
        read_eit(p, format="montreal")
    png = tmp_path / "pic.mat"
    png.write_bytes(PNG_HEAD)
    with pytest.raises(FormatError, match=r"pic\.mat is a PNG image, not EIT data"):
        read_eit(png)
    cut = tmp_path / "cut.mat"
    _montreal_like(tmp_path / "full.mat")
    cut.write_bytes((tmp_path / "full.mat").read_bytes()[:300])
    with pytest.raises(FormatError, match="truncated or corrupt"):
        read_eit(cut, variable="zc_resp")


def test_eidors_data_structs(tmp_path):
    from eidors_bridge.mat.matfile import write_mat
    from eidors_bridge.types import Data, StructArray

    p = tmp_path / "d.mat"
    meas = np.arange(12.0).reshape(4, 3)
    frames = StructArray(
        ["type", "name", "meas"],
        [{"type": "data", "name": f"f{i}", "meas": meas[:, i]} for i in range(3)],
    )
    write_mat(
        p,
        vi=Data(meas, name="sim", extra={"time": np.array([0.0, 0.1, 0.2])}),
        series=frames,
        ref={"vh": Data(meas[:, :1], name="homog"), "note": "x"},
        other=np.eye(2),
    )
    with pytest.raises(FormatError, match=r"several EIDORS data structs: vi, series, ref\.vh"):
        read_eit(p)
    rec = read_eit(p, variable="vi", frames="1-")
    assert rec.format == "eidors-data" and rec.n_elec is None and rec.meas_select is None
    assert np.array_equal(rec.frames, meas[:, 1:]) and rec.frame_rate == pytest.approx(10)
    assert np.array_equal(read_eit(p, variable="series").frames, meas)
    assert read_eit_spec(f"{p}#ref.vh").meta["name"] == "homog"
    with pytest.raises(FormatError, match="no EIDORS data struct 'vx'"):
        read_eit(p, variable="vx")
    with pytest.raises(FormatError, match="number of electrodes is unknown"):
        rec.stim_patterns_call()
    none = tmp_path / "none.mat"
    write_mat(none, s={"a": 1.0})
    with pytest.raises(FormatError, match=r"holds no EIDORS data struct.*s \(1x1 struct\)"):
        read_eit(none)


def write_draeger(path, n_frames, code=51, rate=b"20", seed=0, cut=0):
    """A .eit in the layout EIDORS reads: 12-byte preamble, text header ending in an 8-byte
    separator at byte h, frames of FRAME_BYTES[code] from h + 8; EIDORS reads each frame's
    600 float64 from h + 16 + k * size. Returns the (600, n) numbers EIDORS will see."""
    from eidors_bridge.devices.draeger_eit import FRAME_BYTES

    spc = FRAME_BYTES[code]
    text = b"---Draeger EIT-Software V1.10---\r\nFramerate [Hz]: " + rate + b"\r\n"
    text += b"Format: 51\r\n**\r\n\r\n\r\n"
    h = 12 + len(text) - 8
    pre = np.array([code, h, 0], "<u4").tobytes()
    rng = np.random.default_rng(seed)
    body = bytearray(rng.integers(0, 256, n_frames * spc, dtype=np.uint8).tobytes())
    seen = np.empty((600, n_frames))
    for k in range(n_frames):
        vals = rng.uniform(100, 1000, 600)
        at = 8 + k * spc  # relative to h + 8
        body[at : at + 4800] = vals.astype("<f8").tobytes()
        seen[:, k] = vals
    data = pre + text + bytes(body)
    path.write_bytes(data[: len(data) - cut] if cut else data)
    return seen


@pytest.mark.parametrize("code", [51, 32])
def test_draeger_eit_layout(tmp_path, code):
    p = tmp_path / "pv.eit"
    seen = write_draeger(p, 4, code=code)
    rec = read_eit(p)
    assert rec.format == "draeger-eit" and rec.frames.shape == (208, 4)
    assert rec.rotate_meas and rec.meas_select is None and rec.frame_rate == 20.0
    np.testing.assert_array_equal(rec.frames, 0.00098242 * seen[:208] - 0.00019607 * seen[322:530])
    assert rec.amplitude == 0.005 and "rotate_meas" in rec.stim_patterns_call()
    assert read_eit(p, frames="3").frames[:, 0].tolist() == rec.frames[:, 3].tolist()


def test_draeger_eit_errors(tmp_path):
    p = tmp_path / "cut.eit"
    write_draeger(p, 3, cut=1000)
    with pytest.raises(FormatError, match=r"ends inside frame 2.*truncated"):
        read_eit(p)
    assert read_eit(p, allow_truncated=True).n_frames == 2
    tiny = tmp_path / "tiny.eit"
    write_draeger(tiny, 1, cut=3000)
    with pytest.raises(FormatError, match="no whole Draeger frame"):
        read_eit(tiny)
    swiss = tmp_path / "swiss.eit"
    swiss.write_bytes(b"\0\0\0\3" + b"\0" * 4000)
    with pytest.raises(FormatError, match="Swisstom"):
        read_eit(swiss)
    goe = tmp_path / "goe.eit"
    goe.write_bytes(b"\xff\xfe" + '<?xml version="1.0" ?><EIT_File>'.encode("utf-16-le") * 3)
    with pytest.raises(FormatError, match="CareFusion"):
        read_eit(goe)
    odd = tmp_path / "odd.eit"
    write_draeger(odd, 2)
    odd.write_bytes(b"\x07" + odd.read_bytes()[1:])
    with pytest.raises(FormatError, match="format code 7 is unknown"):
        read_eit(odd)
    png = tmp_path / "pic.eit"
    png.write_bytes(PNG_HEAD)
    with pytest.raises(FormatError, match="is a PNG image"):
        read_eit(png)
