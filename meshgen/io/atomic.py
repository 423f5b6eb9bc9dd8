"""Atomic outputs: a file or a whole folder appears complete or not at all.

The one place in thoraxmesh that publishes files with :func:`os.replace`; every writer of
:mod:`meshgen` and :mod:`eidors_bridge` goes through :func:`atomic_path` (files) or
:func:`atomic_directory` (all-or-nothing folders).

The temporary file or folder is made in the destination's own folder (a rename is only
atomic within one file system) with ``os.open(..., 0o666)`` / ``os.mkdir(..., 0o777)``,
so the kernel applies the umask (and any default ACL) exactly as for a normal ``open()``
or ``mkdir``. That is how the umask is "read" safely: :func:`os.umask` can only be read
by setting it, which races with other threads creating files.

>>> import pathlib, tempfile
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> atomic_write_text(d / "a.txt", "hello").name
'a.txt'
>>> (d / "a.txt").read_text()
'hello'
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

from meshgen.errors import MeshgenError

__all__ = [
    "OutputFolderError",
    "atomic_directory",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
]

#: Attempts at a free random temporary name before giving up (a clash is ~impossible).
_NAME_TRIES = 100


class OutputFolderError(MeshgenError, FileExistsError):
    """An output folder cannot be (re)placed: it is a file, or full and not to be replaced."""


def _folder_of(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def _tmp_suffix(path: Path) -> str:
    """The target's suffix as writers that pick a format by extension need it (``.nii.gz``)."""
    if path.name.lower().endswith(".gz") and len(path.suffixes) >= 2:
        return "".join(path.suffixes[-2:])
    return path.suffix


def _fsync(path: Path, *, directory: bool = False) -> None:
    """Flush ``path`` to disk; a folder's fsync is best effort (not every OS allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    except OSError:
        if directory:
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(
    path: str | os.PathLike, *, suffix: str | None = None, make_parents: bool = True
) -> Iterator[Path]:
    """Yield a temporary file next to ``path``; on success it replaces ``path``.

    Write the temporary by name (any library that takes a path will do); when the block
    ends without an exception the file is flushed to disk (fsync) and renamed onto
    ``path``, so a reader sees either the old file or the complete new one. If the block
    raises, the temporary is removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or path-like
        The final file.
    suffix : str, optional
        Ending of the temporary's name; by default the target's (``.nii.gz`` kept whole),
        because several writers choose the format from it.
    make_parents : bool
        Create missing parent folders (default); otherwise a missing folder raises.

    Yields
    ------
    Path
        ``.NAME.XXXXXXXX.tmpSUFFIX`` in the target's folder, created empty with mode
        ``0o666 & ~umask`` (what ``open(path, "w")`` gives a new file).

    Raises
    ------
    FileNotFoundError
        The folder is missing and ``make_parents`` is false.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "x.csv"
    >>> with atomic_path(target) as tmp:
    ...     _ = tmp.write_text("1,2\\n")
    >>> target.read_text()
    '1,2\\n'
    """
    path = Path(path)
    folder = _folder_of(path)
    if make_parents:
        folder.mkdir(parents=True, exist_ok=True)
    end = _tmp_suffix(path) if suffix is None else suffix
    for _ in range(_NAME_TRIES):
        tmp = folder / f".{path.name}.{secrets.token_hex(4)}.tmp{end}"
        try:
            # 0o666 through os.open: the umask applies as for open() (mkstemp would give 0600)
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 clashes of 32 random bits
        raise FileExistsError(f"no free temporary name next to {path}")
    try:
        yield tmp
        _fsync(tmp)  # the data is on disk before the name points at it
        os.replace(tmp, path)
    except BaseException:  # also Ctrl-C: never leave the temporary behind
        tmp.unlink(missing_ok=True)
        raise
    _fsync(folder, directory=True)  # and the rename itself survives a crash


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`); returns ``path``.

    Parameters
    ----------
    path : str or path-like
        The final file; missing folders are created.
    data : bytes
        The whole content.

    Returns
    -------
    Path
        ``path``.
    """
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`); returns ``path``.

    Parameters
    ----------
    path : str or path-like
        The final file; missing folders are created.
    text : str
        The whole content.
    encoding : str
        Text encoding (UTF-8).

    Returns
    -------
    Path
        ``path``.
    """
    return atomic_write_bytes(path, text.encode(encoding))


def _make_work_folder(out: Path) -> Path:
    for _ in range(_NAME_TRIES):
        work = out.parent / f".{out.name}.partial-{secrets.token_hex(4)}"
        try:
            # 0o777 through mkdir: the umask applies (mkdtemp's 0700 would stay on ``out``)
            work.mkdir(0o777)
            return work
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name next to {out}")  # pragma: no cover


@contextlib.contextmanager
def atomic_directory(
    out: str | os.PathLike,
    *,
    overwrite: bool = False,
    error: type[Exception] = OutputFolderError,
) -> Iterator[Path]:
    """Yield a fresh work folder that becomes ``out`` when the block succeeds.

    The work happens in a hidden sibling ``.OUT.partial-XXXXXXXX``: it is removed if the
    block raises (``out`` untouched), and renamed to ``out`` when it ends. An existing
    ``out`` is replaced only then, and only if it is empty or ``overwrite`` is true.

    Parameters
    ----------
    out : str or path-like
        The final folder.
    overwrite : bool
        Replace an existing, non-empty ``out`` (only once the new one is complete).
    error : type of Exception
        Raised when ``out`` cannot be used; lets a caller keep its own error family
        (e.g. :class:`eidors_bridge.errors.BridgeError`) without this package knowing it.

    Yields
    ------
    Path
        The work folder, mode ``0o777 & ~umask`` like a normal ``mkdir``.

    Raises
    ------
    OutputFolderError
        (or ``error``) ``out`` exists, is not empty, and ``overwrite`` is false; or it is
        a file. Nothing has been created then.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> base = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_directory(base / "run") as work:
    ...     _ = (work / "a.txt").write_text("x")
    >>> sorted(p.name for p in (base / "run").iterdir())
    ['a.txt']
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise error(f"{out} exists and is a file; choose a folder name for --out")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise error(
            f"{out} already exists and is not empty; pass --overwrite to replace it "
            "or choose another --out"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    work = _make_work_folder(out)
    try:
        yield work
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    old = None
    if out.exists():
        # a folder cannot be renamed over a non-empty one: move the old one aside first
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(work, out)
    _fsync(out.parent, directory=True)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
