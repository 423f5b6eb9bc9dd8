"""The figure server of a build: its jobs and their arrays, a crashing or failing server,
stopping it."""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import time

import numpy as np
import pytest

from eidors_bridge.errors import BridgeError
from eidors_bridge.figures import background
from eidors_bridge.figures.build import FigureInputs, build_figures
from meshgen.types import Volume


def _volume(seed: int, dtype=np.float32) -> Volume:
    data = np.random.default_rng(seed).integers(-1000, 1000, (7, 6, 5)).astype(dtype)
    return Volume(data, np.diag([0.7, 0.7, 2.5, 1.0]))


def _digest(v: Volume | None) -> str:
    return "none" if v is None else f"{v.data.dtype} {v.data.shape} {float(v.data.sum()):.1f}"


def _rows(inputs, work, *, fields=None, only=None):
    """What the fake renderer saw: the arrays' digests, the fields and the figures asked."""
    what = f"ct {_digest(inputs.ct)}, labels {_digest(inputs.labels)}, fields {fields}"
    return [("Title", "x.png", f"{what}, only {only}")]


@pytest.fixture
def fake(monkeypatch):
    """Replace what the server calls (the fork copies the patched module)."""
    monkeypatch.setattr(background, "warm_up", lambda failed="": "matplotlib" if failed else "gl")

    def use(**fns):
        for name, fn in fns.items():
            monkeypatch.setattr(background, name, fn)

    return use


def test_the_jobs_arrive_whole_and_the_models_use_the_segmentation_ct(fake, tmp_path):
    fake(render_figures=_rows)
    server = background.start_figure_server(tmp_path)
    assert server is not None
    ct, labels = _volume(1), _volume(2, np.uint8)
    server.segmentation(ct, labels)
    ct.data[...] = 0  # sent already: the picture keeps what was sent
    server.models(FigureInputs(fwd_model="model", n_ring=16), "F16")
    rows = server.result()
    want_ct = _digest(_volume(1))
    assert rows == [
        ("Title", "x.png", f"ct {want_ct}, labels {_digest(labels)}, fields None, only None"),
        ("Title", "x.png", f"ct {want_ct}, labels none, fields F16, only None"),
    ]
    assert server.backend == "gl"
    assert server.seconds is not None and server.seconds >= 0
    assert server.cpu_seconds is not None and server.cpu_seconds >= 0
    assert not server._proc.is_alive()


def test_missing_fields_cost_only_their_two_figures(fake, tmp_path):
    fake(render_figures=_rows)
    server = background.start_figure_server(tmp_path)
    server.models(FigureInputs(fwd_model="model", n_ring=16), None)
    (row,) = server.result()
    assert row[2].endswith("only ('forward_mesh', 'electrodes', 'quality')")


def _crash_in_warm_up(failed=""):
    if not failed:
        os._exit(3)
    return "matplotlib"


@pytest.mark.parametrize("when", ["before the first job", "after the last job"])
def test_a_server_dying_before_its_first_picture_is_started_again_with_matplotlib(
    fake, tmp_path, caplog, when
):
    caplog.set_level(logging.WARNING)
    fake(render_figures=_rows, warm_up=_crash_in_warm_up)
    server = background.start_figure_server(tmp_path)
    if when == "before the first job":
        server._proc.join()  # dead when the job is sent
    server.segmentation(_volume(1), _volume(2, np.uint8))
    server.models(FigureInputs(fwd_model="model", n_ring=8), "F8")
    rows = server.result()
    assert [r[2].split(", ")[-2] for r in rows] == ["fields None", "fields F8"]
    assert server.backend == "matplotlib"
    assert "died before its first picture (exit code 3)" in caplog.text


def _crash_on_models(inputs, work, *, fields=None, only=None):
    if inputs.fwd_model is not None:
        os._exit(4)
    return _rows(inputs, work, fields=fields, only=only)


def test_a_server_dying_later_costs_only_the_pictures_not_yet_drawn(fake, tmp_path, caplog):
    caplog.set_level(logging.WARNING)
    fake(render_figures=_crash_on_models)
    server = background.start_figure_server(tmp_path)
    server.segmentation(_volume(1), _volume(2, np.uint8))
    server.models(FigureInputs(fwd_model="model", n_ring=8), "F8")
    rows = server.result()
    assert len(rows) == 1 and "labels uint8" in rows[0][2]
    assert "rendering process died (exit code 4)" in caplog.text


def _raise(inputs, work, *, fields=None, only=None):
    raise RuntimeError("no display")


def test_a_failing_job_is_a_warning(fake, tmp_path, caplog):
    caplog.set_level(logging.WARNING)
    fake(render_figures=_raise)
    server = background.start_figure_server(tmp_path)
    server.segmentation(_volume(1), _volume(2, np.uint8))
    assert server.result() == []
    assert "segmentation figures skipped: RuntimeError: no display" in caplog.text


def _hang(inputs, work, *, fields=None, only=None):
    time.sleep(120)


def test_close_stops_a_running_server(fake, tmp_path):
    fake(render_figures=_hang)
    server = background.start_figure_server(tmp_path)
    server.segmentation(_volume(1), _volume(2, np.uint8))
    server.close()
    server.close()  # twice is fine
    assert not server._proc.is_alive()
    assert server._proc.exitcode == -9  # killed, and reaped by the join


def _in_daemon(conn, work):
    conn.send(background.start_figure_server(work) is None)


def test_no_server_in_a_daemonic_process(tmp_path):
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_in_daemon, args=(child, tmp_path), daemon=True)
    proc.start()
    assert parent.recv() is True
    proc.join()


def test_unknown_figure_names_are_refused(tmp_path):
    with pytest.raises(BridgeError, match=r"unknown build figure.*lcurve"):
        build_figures(None, tmp_path, only=["lcurve"])
