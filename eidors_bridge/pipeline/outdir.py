"""All-or-nothing output folders: build in a hidden sibling, rename when complete.

A failing stage leaves no partial ``DIR``: the work happens in ``.DIR.partial-XXXX`` next
to it, which is removed on error and renamed to ``DIR`` on success.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from eidors_bridge.errors import BridgeError

__all__ = ["atomic_directory"]


@contextmanager
def atomic_directory(out: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a fresh work folder that becomes ``out`` when the block succeeds.

    Parameters
    ----------
    out : path
        The final folder.
    overwrite : bool
        Replace an existing, non-empty ``out`` (only once the new one is complete).

    Raises
    ------
    BridgeError
        ``out`` exists, is not empty, and ``overwrite`` is false; or it is a file.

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
        raise BridgeError(f"{out} exists and is a file; choose a folder name for --out")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise BridgeError(
            f"{out} already exists and is not empty; pass --overwrite to replace it "
            "or choose another --out"
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(work, 0o777 & ~umask)  # mkdtemp's 0700 would stay on the final folder
    try:
        yield work
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(work, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
