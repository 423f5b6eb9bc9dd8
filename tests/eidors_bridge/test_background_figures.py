"""Build figures in a child process: results, a crashing or failing child, stopping it."""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import time
from types import SimpleNamespace

import pytest

from eidors_bridge.errors import BridgeError
from eidors_bridge.figures import background
from eidors_bridge.figures.build import MODEL_FIGURES, build_figures


def _rows(b, work, **parts):
    return [("Title", "x.png", f"{b.name} {sorted(parts.items())}")]


def _crash(b, work, **parts):
    os._exit(3)


def _hang(b, work, **parts):
    time.sleep(120)


@pytest.fixture
def fake(monkeypatch):
    """Replace the renderer the child calls (the fork copies the patched module)."""

    def use(fn):
        monkeypatch.setattr(background, "build_figures", fn)

    return use


def test_the_child_returns_the_rows_of_the_parts_asked_for(fake, tmp_path):
    fake(_rows)
    job = background.start_build_figures(SimpleNamespace(name="b"), tmp_path, models=False)
    assert job is not None
    assert job.result() == [("Title", "x.png", "b [('models', False)]")]
    assert job.seconds is not None and job.seconds >= 0
    assert job.cpu_seconds is not None and job.cpu_seconds >= 0


def test_a_failing_or_dying_child_costs_only_the_pictures(fake, tmp_path, caplog):
    caplog.set_level(logging.WARNING)
    job = background.start_build_figures(SimpleNamespace(source=None), tmp_path)
    assert job.result() == []  # the real renderer fails on this stand-in model
    assert "figures skipped: AttributeError" in caplog.text
    fake(_crash)
    assert background.start_build_figures(SimpleNamespace(), tmp_path).result() == []
    assert "rendering process died (exit code 3)" in caplog.text


def test_close_stops_a_running_child(fake, tmp_path):
    fake(_hang)
    job = background.start_build_figures(SimpleNamespace(), tmp_path)
    job.close()
    job.close()  # twice is fine
    assert not job._proc.is_alive()
    assert job._proc.exitcode == -9  # killed, and reaped by the join


def _in_daemon(conn, work):
    conn.send(background.start_build_figures(SimpleNamespace(), work) is None)


def test_no_child_in_a_daemonic_process(tmp_path):
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_in_daemon, args=(child, tmp_path), daemon=True)
    proc.start()
    assert parent.recv() is True
    proc.join()


def test_model_figures_split_between_children_with_the_fields_solved_once(
    fake, tmp_path, monkeypatch
):
    fake(_rows)
    solved = []
    monkeypatch.setattr(background, "figure_fields", lambda b: solved.append(b) or "F")
    jobs = background.start_model_figures(
        SimpleNamespace(name="b"), tmp_path, groups=(("forward_mesh",), ("sensitivity", "current"))
    )
    rows = [job.result() for job in jobs]
    assert len(solved) == 1  # in the parent, once for both children
    assert rows == [
        [("Title", "x.png", f"b [('fields', 'F'), ('only', {g!r}), ('segmentation', False)]")]
        for g in (("forward_mesh",), ("sensitivity", "current"))
    ]


def test_every_model_figure_is_in_one_group_and_unknown_names_are_refused(tmp_path):
    names = [n for g in background.FIGURE_GROUPS for n in g]
    assert sorted(names) == sorted(MODEL_FIGURES)
    with pytest.raises(BridgeError, match=r"unknown build figure.*lcurve"):
        build_figures(SimpleNamespace(source=SimpleNamespace(ct=None)), tmp_path, only=["lcurve"])
