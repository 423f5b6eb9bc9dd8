"""``thoraxmesh build-many``: inputs, summary tables, a failing input, resume, Dask workers."""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import os
import signal
import time
from pathlib import Path

import dask
import pytest

from eidors_bridge.cli import main
from eidors_bridge.pipeline.build_many import (
    RECORD,
    BuildManyError,
    BuildRow,
    build_many,
    build_one,
    find_inputs,
    rows_csv,
    rows_html,
)
from eidors_bridge.pipeline.cluster import dask_client
from eidors_bridge.pipeline.models import BuildOptions
from meshgen.childproc import die_with_parent
from meshgen.io.atomic import read_marker


def _touch(path: Path, data: bytes = b"x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


# ------------------------------------------------------------------ inputs
def test_a_folder_gives_its_volume_files_and_dicom_series(tmp_path):
    _touch(tmp_path / "cts" / "b_case.nii.gz")
    _touch(tmp_path / "cts" / "a_case.nrrd")
    _touch(tmp_path / "cts" / "notes.txt")
    _touch(tmp_path / "cts" / ".hidden.nii")
    _touch(tmp_path / "cts" / "series" / "img0001", b"\0" * 128 + b"DICM" + b"\0" * 16)
    _touch(tmp_path / "cts" / "junk" / "readme.md")
    single = _touch(tmp_path / "one.mha")
    found = find_inputs([tmp_path / "cts", single])
    assert [n for n, _ in found] == ["a_case", "b_case", "series", "one"]
    assert found[2][1] == tmp_path / "cts" / "series"


def test_a_dicom_folder_given_directly_is_one_input(tmp_path):
    _touch(tmp_path / "s1" / "x.dcm")
    assert find_inputs([tmp_path / "s1"]) == [("s1", tmp_path / "s1")]


def test_totalsegmentator_mask_folders_are_one_input_each(tmp_path):
    for case in ("p1", "p2"):
        for mask in ("lung_upper_lobe_left", "heart"):
            _touch(tmp_path / "ts" / case / f"{mask}.nii.gz")
    assert [n for n, _ in find_inputs([tmp_path / "ts"])] == ["p1", "p2"]
    assert find_inputs([tmp_path / "ts" / "p1"], "totalseg") == [("p1", tmp_path / "ts" / "p1")]


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda p: [p / "missing.nii.gz"], "does not exist"),
        (lambda p: [_touch(p / "e" / "notes.txt").parent], "holds no inputs"),
        (
            lambda p: [_touch(p / "a" / "x.nii.gz"), _touch(p / "b" / "x.nrrd")],
            "same name x",
        ),
    ],
)
def test_bad_inputs_are_refused(tmp_path, make, match):
    with pytest.raises(BuildManyError, match=match):
        find_inputs(make(tmp_path))


# ------------------------------------------------------------------ output folder, tables
def test_a_foreign_or_earlier_folder_is_refused(tmp_path):
    foreign = tmp_path / "foreign"
    _touch(foreign / "mine.txt")
    with pytest.raises(BuildManyError, match="not a build-many folder"):
        build_many([("x", tmp_path / "x.nii.gz")], foreign, BuildOptions())
    earlier = tmp_path / "earlier"
    _touch(earlier / RECORD, b"{}")
    with pytest.raises(BuildManyError, match="--resume"):
        build_many([("x", tmp_path / "x.nii.gz")], earlier, BuildOptions())
    with pytest.raises(BuildManyError, match="no inputs"):
        build_many([], tmp_path / "new", BuildOptions())
    assert sorted(p.name for p in foreign.iterdir()) == ["mine.txt"]


def test_summary_tables_hold_every_row():
    rows = [
        BuildRow("ok1", "a.nii.gz", "ok", fwd_tets=1000, inv_tets=100, n_elec=16, time_s=1.5),
        BuildRow("bad", "b.nii.gz", "failed", error='not a "CT", <sorry>'),
    ]
    table = list(csv.DictReader(rows_csv(rows).splitlines()))
    assert [r["name"] for r in table] == ["ok1", "bad"]
    assert table[0]["fwd_tets"] == "1000" and table[0]["time_s"] == "1.500"
    assert table[1]["status"] == "failed" and table[1]["error"] == 'not a "CT", <sorry>'
    page = rows_html(rows)
    assert "1 of 2 inputs built" in page and "&lt;sorry&gt;" in page and "<sorry>" not in page


# ------------------------------------------------------------------ workers
def _daemon_child(conn, out):
    conn.send(build_one("x", None, out, BuildOptions()))


def test_a_daemonic_worker_fails_the_input_with_the_fix(tmp_path):
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_daemon_child, args=(child, str(tmp_path / "x")), daemon=True)
    proc.start()
    row = parent.recv()
    proc.join()
    assert row.status == "failed"
    assert "DASK_DISTRIBUTED__WORKER__DAEMON=False" in row.error
    assert not (tmp_path / "x").exists()


def _sleeper():
    die_with_parent(os.getppid())
    time.sleep(120)


def _fork_a_child() -> tuple[int, int]:
    """In a worker: start a child as TetGen's is started; return (worker pid, child pid)."""
    proc = mp.get_context("fork").Process(target=_sleeper)
    proc.start()
    return os.getpid(), proc.pid


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
def test_a_worker_can_fork_and_its_child_dies_with_it():
    with dask.config.set({"distributed.worker.daemon": False}):
        with dask_client(1) as client:
            worker, child = client.submit(_fork_a_child, pure=False).result()
            assert worker != os.getpid() and _alive(child)
            os.kill(worker, signal.SIGKILL)
            for _ in range(200):
                if not _alive(child):
                    break
                time.sleep(0.1)
            assert not _alive(child)


# ------------------------------------------------------------------ end to end
@pytest.mark.slow
def test_one_input_fails_the_other_builds_and_resume_skips_it(tmp_path, capsys):
    _touch(tmp_path / "in" / "broken.nii.gz", b"not a NIfTI file")
    out = tmp_path / "run"
    argv = ["-q", "build-many", str(tmp_path / "in"), "--phantom", "--out", str(out)]
    argv += ["--preset", "coarse", "--no-figures", "--hyperparameter", "0.03", "--workers", "2"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    rows = {r["name"]: r for r in csv.DictReader((out / "summary.csv").open())}
    assert "1 of 2 inputs failed: broken" in err, rows
    assert rows["phantom"]["status"] == "ok"
    assert int(rows["phantom"]["fwd_tets"]) > int(rows["phantom"]["inv_tets"]) > 0
    built = json.loads((out / "phantom" / "build.json").read_text())
    assert int(rows["phantom"]["n_elec"]) == built["sizes"]["n_elec"] > 0
    assert int(rows["phantom"]["fwd_tets"]) == built["sizes"]["fwd_tets"]
    assert float(rows["phantom"]["fwd_dihedral_in_band_pct"]) > 90
    assert rows["broken"]["status"] == "failed"
    assert "not a readable NIfTI" in rows["broken"]["error"]
    assert read_marker(out / "phantom")["command"] == "build"
    assert not (out / "broken").exists()
    assert "phantom" in (out / "summary.html").read_text()
    first = read_marker(out / "phantom")["created"]

    # resume: the finished build is kept as it is, the failed input is tried again
    assert main([*argv, "--resume"]) == 2
    rows2 = {r["name"]: r for r in csv.DictReader((out / "summary.csv").open())}
    assert rows2["phantom"]["status"] == "skipped"
    assert rows2["phantom"]["fwd_tets"] == rows["phantom"]["fwd_tets"]
    assert rows2["broken"]["status"] == "failed"
    assert read_marker(out / "phantom")["created"] == first
    record = json.loads((out / RECORD).read_text())
    assert {r["name"]: r["status"] for r in record["rows"]} == {
        "phantom": "skipped",
        "broken": "failed",
    }
