"""meshgen.childproc.ForkedCall, and the meshes it makes in parallel (issue 15)."""

from __future__ import annotations

import gc
import os
import signal
import time

import numpy as np
import pytest

from meshgen import childproc
from meshgen.childproc import ForkedCall, can_fork
from meshgen.electrodes.layout import default_layout
from meshgen.errors import ElectrodeError, MeshgenError
from meshgen.phantom import make_phantom
from meshgen.thorax import mesh_thorax

needs_fork = pytest.mark.skipif(not can_fork(), reason="no fork on this platform")


def _pid_and_sum(values):
    return os.getpid(), float(np.sum(values))


def _refuse(message):
    raise ElectrodeError(message)


def _die():
    os.kill(os.getpid(), signal.SIGKILL)


def _sleep_and_return(seconds, path):
    time.sleep(seconds)
    path.write_text("finished")
    return 1


@needs_fork
def test_result_comes_from_a_child_and_equals_the_call():
    x = np.random.default_rng(0).normal(size=1000)
    with ForkedCall(_pid_and_sum, x) as job:
        pid, total = job.result()
    assert pid != os.getpid()
    assert total == float(np.sum(x))  # bit for bit


def test_the_call_runs_here_where_forking_is_not_possible(monkeypatch):
    monkeypatch.setattr(childproc, "can_fork", lambda: False)
    with ForkedCall(_pid_and_sum, [1.0, 2.0]) as job:
        assert job.result() == (os.getpid(), 3.0)


@needs_fork
def test_the_calls_exception_is_raised_with_its_type_and_message():
    with ForkedCall(_refuse, "electrode 3 overlaps electrode 4") as job:
        with pytest.raises(ElectrodeError, match="electrode 3 overlaps electrode 4"):
            job.result()


@needs_fork
def test_a_child_that_dies_is_a_clear_error_and_the_result_is_collected_once():
    with ForkedCall(_die) as job:
        with pytest.raises(MeshgenError, match=r"_die died \(exit code -9\)"):
            job.result()
        with pytest.raises(MeshgenError, match="collected"):
            job.result()


@needs_fork
def test_leaving_the_block_kills_an_uncollected_child(tmp_path):
    flag = tmp_path / "flag"
    with ForkedCall(_sleep_and_return, 3.0, flag) as job:
        proc = job._proc
        assert proc.is_alive()
    assert not proc.is_alive() and proc.exitcode == -signal.SIGKILL
    assert not flag.exists()


@pytest.mark.slow
@needs_fork
def test_meshes_and_electrodes_made_in_parallel_equal_the_sequential_ones(monkeypatch):
    # the inverse skin is imprinted, and the inverse mesh made, in forked children
    labels = make_phantom(spacing_mm=6.0).labels
    layout = default_layout(n_rings=1, n_per_ring=8)
    par = mesh_thorax(labels, "coarse", layout=layout)
    monkeypatch.setattr(childproc, "can_fork", lambda: False)
    seq = mesh_thorax(labels, "coarse", layout=layout)
    pairs = [(par.meshes.forward, seq.meshes.forward), (par.meshes.inverse, seq.meshes.inverse)]
    for a, b in pairs:
        assert np.array_equal(a.nodes, b.nodes) and np.array_equal(a.elems, b.elems)
        assert np.array_equal(a.boundary_markers, b.boundary_markers)
    assert len(par.inv_electrodes) == len(seq.inv_electrodes) == 8
    for a, b in zip(par.inv_electrodes, seq.inv_electrodes, strict=True):
        assert np.array_equal(a.centre, b.centre) and a.area == b.area


@needs_fork
def test_dropping_an_uncollected_call_kills_its_child(tmp_path):
    flag = tmp_path / "flag"
    job = ForkedCall(_sleep_and_return, 3.0, flag)
    proc = job._proc
    del job
    gc.collect()
    assert not proc.is_alive() and proc.exitcode == -signal.SIGKILL
    assert not flag.exists()
