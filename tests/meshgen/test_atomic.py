"""Atomic outputs (meshgen.io.atomic): the one file and the one folder publisher."""

from __future__ import annotations

import os
import stat
from contextlib import contextmanager

import pytest

from meshgen.errors import MeshgenError
from meshgen.io.atomic import (
    OutputFolderError,
    atomic_directory,
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
)


@contextmanager
def umask(mask: int):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


# ------------------------------------------------------------------ files
def test_file_appears_only_when_the_block_succeeds(tmp_path):
    target = tmp_path / "sub" / "a.txt"  # missing folders are made
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.name.startswith(".a.txt.")
        assert ".tmp" in tmp.name and tmp.suffix == ".txt"
        tmp.write_text("new")
        assert not target.exists()
    assert target.read_text() == "new"
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.txt"]


def test_failure_leaves_nothing_and_keeps_the_old_file(tmp_path):
    target = tmp_path / "a.txt"
    with pytest.raises(RuntimeError, match="disk full"), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert list(tmp_path.iterdir()) == []

    target.write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise KeyboardInterrupt
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_temporary_keeps_a_double_suffix(tmp_path):
    with atomic_path(tmp_path / "labels.nii.gz") as tmp:
        assert tmp.name.endswith(".tmp.nii.gz")
        tmp.write_bytes(b"x")
    with atomic_path(tmp_path / "t", suffix=".gif") as tmp:
        assert tmp.name.endswith(".tmp.gif")
        tmp.write_bytes(b"x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labels.nii.gz", "t"]


@pytest.mark.parametrize(("mask", "expected"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_file_mode_follows_the_umask(tmp_path, mask, expected):
    with umask(mask):
        atomic_write_text(tmp_path / "a.txt", "x")
        with atomic_path(tmp_path / "b.bin") as tmp:
            tmp.write_bytes(b"x")
        with open(tmp_path / "c.txt", "w") as fh:  # what a plain open() gives
            fh.write("x")
    assert mode(tmp_path / "a.txt") == expected
    assert mode(tmp_path / "b.bin") == expected
    assert mode(tmp_path / "c.txt") == expected


def test_replacing_a_file_gives_the_umask_mode(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    target.chmod(0o600)
    with umask(0o022):
        atomic_write_text(target, "new")
    assert target.read_text() == "new" and mode(target) == 0o644


def test_missing_folder_is_an_error_when_asked(tmp_path):
    target = tmp_path / "no" / "a.txt"
    with pytest.raises(FileNotFoundError), atomic_path(target, make_parents=False):
        pass
    assert list(tmp_path.iterdir()) == []


def test_write_text_and_bytes_return_the_path(tmp_path):
    assert atomic_write_text(tmp_path / "t.txt", "é\n").read_text(encoding="utf-8") == "é\n"
    assert atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01").read_bytes() == b"\x00\x01"


# ------------------------------------------------------------------ folders
def test_folder_appears_only_when_the_block_succeeds(tmp_path):
    out = tmp_path / "run"
    with atomic_directory(out) as work:
        assert work.parent == tmp_path and work.name.startswith(".run.partial-")
        (work / "a.txt").write_text("x")
        assert not out.exists()
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_folder_failure_leaves_nothing_and_keeps_the_old_folder(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError), atomic_directory(out) as work:
        (work / "half.mat").write_text("x")
        raise RuntimeError("stage failed")
    assert list(tmp_path.iterdir()) == []

    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_directory(out, overwrite=True) as work:
        (work / "new.txt").write_text("new")
        raise RuntimeError("stage failed")
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_full_folder_is_replaced_only_with_overwrite(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(OutputFolderError, match="pass --overwrite to replace it"):
        with atomic_directory(out):
            pytest.fail("the block must not run")
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]
    with atomic_directory(out, overwrite=True) as work:
        (work / "new.txt").write_text("new")
    # replaced as a whole: nothing of the old folder is left, no hidden siblings either
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_empty_folder_is_replaced_without_overwrite(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    with atomic_directory(out) as work:
        (work / "a.txt").write_text("x")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]


def test_a_file_is_never_replaced_by_a_folder(tmp_path):
    out = tmp_path / "run"
    out.write_text("data")
    with pytest.raises(OutputFolderError, match="exists and is a file"):
        with atomic_directory(out, overwrite=True):
            pass
    assert out.read_text() == "data"
    err = OutputFolderError("x")
    assert isinstance(err, MeshgenError) and isinstance(err, FileExistsError)


def test_caller_chooses_the_error_type(tmp_path):
    class MyError(Exception):
        pass

    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "x").write_text("x")
    with pytest.raises(MyError, match="choose another --out"):
        with atomic_directory(tmp_path / "run", error=MyError):
            pass


@pytest.mark.parametrize(("mask", "expected"), [(0o022, 0o755), (0o077, 0o700)])
def test_folder_mode_follows_the_umask(tmp_path, mask, expected):
    with umask(mask):
        with atomic_directory(tmp_path / "run") as work:
            (work / "a.txt").write_text("x")
    assert mode(tmp_path / "run") == expected
