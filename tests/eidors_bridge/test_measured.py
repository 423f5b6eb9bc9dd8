"""Measured data on a model: protocol matching, electrode maps, frame specs, breathing
frames, the VTU series and clear errors, on the small box model of ``solver.examples``."""

from __future__ import annotations

import numpy as np
import pytest

from eidors_bridge.devices import EITRecording, adjacent_meas_select
from eidors_bridge.devices._protocol import rotated_positions
from eidors_bridge.errors import FormatError
from eidors_bridge.measured.breathing import breath_extrema, global_signal, select_auto
from eidors_bridge.measured.protocol import (
    electrode_angles,
    electrode_map,
    match_inverse_model,
    match_protocol,
    parse_frame_spec,
)
from solver import InverseModel, forward, reconstruction_matrix
from solver.examples import box_ring_model

N = 16


@pytest.fixture(scope="module")
def box():
    return box_ring_model(amplitude=1.0)


@pytest.fixture(scope="module")
def sigma(box):
    c = box.nodes[box.elems].mean(axis=1)
    s = np.ones(box.n_elems)
    s[np.linalg.norm(c[:, :2] - [0.3, 0.65], axis=1) < 0.2] = 0.6  # off-centre target
    return s


def _transfer(model, sigma) -> np.ndarray:
    """Electrode voltages per unit current pattern: ``V = Z @ I`` on zero-sum currents."""
    r = forward(model, sigma)
    return r.elec_voltages @ np.linalg.pinv(model.stim_matrix)


def _device_frame(z, order, inj=(0, 1), rotate=False) -> tuple[np.ndarray, np.ndarray | None]:
    """What a device whose electrode k sits on model electrode ``order[k]`` reads, built
    from the definitions (not from the code under test): full 256 layout with zeros on
    the driven pairs and its selection, or the 208 rotated numbers."""
    full = np.zeros(N * N)
    for s in range(N):
        cur = np.zeros(N)
        cur[order[(s + inj[0]) % N]] -= 1.0
        cur[order[(s + inj[1]) % N]] += 1.0
        v = z @ cur
        for m in range(N):
            full[N * s + m] = v[order[m]] - v[order[(m + 1) % N]]
    sel = adjacent_meas_select(N)
    if rotate:
        return full[rotated_positions(N)], None
    return np.where(sel, full, 0.0), sel


def _recording(frames, sel, **kw) -> EITRecording:
    return EITRecording(np.atleast_2d(np.asarray(frames).T).T, sel, N, 13.0, "test", "test", **kw)


@pytest.mark.parametrize("rotate", [False, True])
@pytest.mark.parametrize("inj", [(0, 1), (1, 0)])
def test_matched_model_reads_what_the_device_reads(box, sigma, rotate, inj):
    order = np.random.default_rng(3).permutation(N)  # any placement, not only rotations
    z = _transfer(box, sigma)
    frame, sel = _device_frame(z, order, inj, rotate)
    rec = _recording(frame, sel, inj=inj, rotate_meas=rotate)
    emap = electrode_map(N, ",".join(str(k + 1) for k in order))
    proto = match_protocol(box, rec, emap)
    assert proto.n_meas == 208
    got = forward(box.with_(stimulation=proto.stimulation), sigma).meas
    np.testing.assert_allclose(got, rec.selected[:, 0], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize(
    "first, reverse, inj",
    [(1, False, (0, 1)), (5, False, (0, 1)), (1, True, (0, 1)), (11, True, (1, 0))],
)
def test_reconstruction_is_the_direct_one_for_any_relabelling(
    box, sigma, first, reverse, inj, normalize
):
    emap = electrode_map(N, first=first, reverse=reverse)
    zh, zi = _transfer(box, 1.0), _transfer(box, sigma)
    (vh, sel), (vi, _) = (_device_frame(z, emap.model_of_device, inj) for z in (zh, zi))
    rec = _recording(np.column_stack([vh, vi]), sel, inj=inj)
    imdl = InverseModel(box, hyperparameter=0.05, prior="noser")
    matched = match_inverse_model(imdl, match_protocol(box, rec, emap), normalize=normalize)
    x = reconstruction_matrix(matched)(rec.selected[:, 0], rec.selected[:, 1])
    direct = imdl.with_(fwd_model=box.with_(normalize_measurements=normalize))
    x0 = reconstruction_matrix(direct)(forward(box, 1.0).meas, forward(box, sigma).meas)
    np.testing.assert_allclose(x, x0, rtol=1e-7, atol=1e-9 * np.abs(x0).max())
    if first != 1 or reverse:  # the wrong placement gives another image
        wrong = match_inverse_model(imdl, match_protocol(box, rec), normalize=normalize)
        xw = reconstruction_matrix(wrong)(rec.selected[:, 0], rec.selected[:, 1])
        assert np.linalg.norm(xw - x0) > 0.2 * np.linalg.norm(x0)


def test_named_placements_follow_the_model_geometry(box):
    ang = electrode_angles(box)
    m = electrode_map(N, "sternum-right", model=box)
    # device electrode 1 nearest the +y midline, electrode 5 on the +x (patient's right)
    gap = lambda a, t: min(abs(a - t), 360 - abs(a - t))  # noqa: E731
    assert gap(ang[m.model_of_device[0]], 0.0) <= 360 / N
    assert gap(ang[m.model_of_device[4]], 90.0) <= 360 / N
    spine = electrode_map(N, "spine-left", model=box)
    assert gap(ang[spine.model_of_device[0]], 180.0) <= 360 / N
    assert gap(ang[spine.model_of_device[4]], 270.0) <= 360 / N
    # without a model: the thoraxmesh numbering (1 anterior, towards the right)
    assert electrode_map(N, "spine-left").model_electrodes[:2].tolist() == [9, 10]
    assert electrode_map(N, "sternum-left").model_electrodes[:2].tolist() == [1, 16]
    assert electrode_map(N, "spine-right").model_electrodes[:2].tolist() == [9, 8]


def test_electrode_map_errors():
    with pytest.raises(FormatError, match="not a permutation"):
        electrode_map(4, "1,2,2,3")
    with pytest.raises(FormatError, match="lists 3 electrodes but the ring has 4"):
        electrode_map(4, "1,2,3")
    with pytest.raises(FormatError, match=r"1..16"):
        electrode_map(16, first=17)
    with pytest.raises(FormatError, match="not both"):
        electrode_map(16, "spine-left", first=3)
    with pytest.raises(FormatError, match="sternum-right"):
        electrode_map(16, "backwards")


def test_protocol_errors_state_the_expected_numbers(box):
    with pytest.raises(FormatError, match=r"8 electrodes but the model has 16.*--electrodes-per"):
        match_protocol(box, EITRecording(np.ones((64, 2)), None, 8, None, "t", "t"))
    with pytest.raises(FormatError, match=r"200 measurements.*208.*256"):
        match_protocol(box, EITRecording(np.ones((200, 2)), None, 16, None, "t", "t"))
    bad = adjacent_meas_select(N).copy()
    bad[2] = False
    with pytest.raises(FormatError, match=r"207 of 256.*keeps 208"):
        match_protocol(box, EITRecording(np.ones((256, 1)), bad, 16, None, "t", "t"))
    # data structs without a protocol: the model's own rows, no relabelling
    own = EITRecording(np.ones((208, 1)), None, None, None, "t", "t")
    assert match_protocol(box, own).stimulation == list(box.stimulation)
    with pytest.raises(FormatError, match="cannot be applied"):
        match_protocol(box, own, electrode_map(N, first=2))
    with pytest.raises(FormatError, match="100 measurements per frame, the model makes 208"):
        match_protocol(box, EITRecording(np.ones((100, 1)), None, None, None, "t", "t"))


def test_frame_specs():
    s = parse_frame_spec("run.get:auto-min=7")
    assert (str(s.path), s.auto, s.count, s.frames) == ("run.get", "auto-min", 7, None)
    assert parse_frame_spec("run.get:auto-ee").auto == "auto-ee"
    s = parse_frame_spec("m.mat#zc_resp:2-4")
    assert (s.variable, s.frames, s.auto) == ("zc_resp", "2-4", None)
    assert str(parse_frame_spec("m.mat#zc_resp:auto-max")) == "m.mat#zc_resp:auto-max"
    assert parse_frame_spec("plain.RAW").frames is None
    with pytest.raises(FormatError, match="auto-min\\[=N\\]"):
        parse_frame_spec("run.get:auto-mean")
    with pytest.raises(FormatError, match="takes no count"):
        parse_frame_spec("run.get:auto-ee=3")


def _breathing(n=400, period=40.0, noise=0.02, seed=0):
    t = np.arange(n)
    rng = np.random.default_rng(seed)
    return -np.cos(2 * np.pi * t / period) + noise * rng.standard_normal(n), t


def test_end_expiration_frames_are_the_troughs():
    g, _ = _breathing()
    tr, pk = breath_extrema(g)
    expected_tr = np.arange(0, 400, 40)[1:]  # troughs of -cos at multiples of the period
    assert tr.size == expected_tr.size
    assert np.abs(tr - expected_tr).max() <= 3
    assert np.abs(pk - np.arange(20, 400, 40)).max() <= 3
    assert np.all(np.diff(np.sort(np.r_[tr, pk])) > 0)
    assert np.array_equal(select_auto(g, "auto-ee"), tr)
    low = select_auto(g, "auto-min")  # 5 % of the frames, all near troughs
    assert low.size == 20 and np.all(g[low] < -0.9)
    assert select_auto(g, "auto-max", 3).size == 3
    with pytest.raises(FormatError, match="only 400 frames"):
        select_auto(g, "auto-min", 401)
    with pytest.raises(FormatError, match="no breath found"):
        select_auto(np.zeros(50), "auto-ee")


def test_global_signal_weighs_channels_alike():
    rng = np.random.default_rng(1)
    g, _ = _breathing(100)
    frames = (1.0 + 0.05 * g)[None, :] * rng.uniform(1e-3, 1e3, size=(208, 1))
    np.testing.assert_allclose(global_signal(frames), 0.05 * (g - g.mean()) / (1 + 0.05 * g.mean()))
    with pytest.raises(FormatError, match="every measurement is zero"):
        global_signal(np.zeros((4, 3)))
