"""A tiny registry of volume file formats, dispatching on the file name's extension.

Each format module (:mod:`meshgen.io.nifti`, :mod:`meshgen.io.dicom`, ...) calls
:func:`register_format` once at import time with its ``read`` (and optionally ``write``)
function. :func:`format_for` picks the module for a path; unknown extensions raise
:class:`~meshgen.errors.CTReadError` listing what is supported.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from meshgen.errors import CTReadError

__all__ = ["VolumeFormat", "format_for", "formats", "register_format"]


@dataclass(frozen=True)
class VolumeFormat:
    """One registered format: its name, file-name endings and reader/writer."""

    name: str
    extensions: tuple[str, ...]
    read: Callable
    write: Callable | None = None
    directory: bool = False  # reads a folder (a DICOM series) rather than a file


_FORMATS: dict[str, VolumeFormat] = {}


def register_format(
    name: str,
    extensions: tuple[str, ...],
    read: Callable,
    write: Callable | None = None,
    *,
    directory: bool = False,
) -> None:
    """Add a format; ``extensions`` are lower-case endings with the dot (``".nii.gz"``)."""
    _FORMATS[name] = VolumeFormat(
        name, tuple(e.lower() for e in extensions), read, write, directory
    )


def formats() -> dict[str, VolumeFormat]:
    """The registered formats by name."""
    return dict(_FORMATS)


def _choices() -> str:
    parts = []
    for fmt in _FORMATS.values():
        ends = ", ".join(fmt.extensions)
        parts.append(f"{fmt.name} ({'a folder, or ' if fmt.directory else ''}{ends})")
    return "; ".join(parts)


def format_for(path: str | Path, *, writing: bool = False) -> VolumeFormat:
    """The format that handles ``path``, chosen by the longest matching extension.

    A directory is read as a DICOM series. Raises :class:`CTReadError` (naming the
    supported choices) for an unknown extension, or for a format that cannot write.
    """
    path = Path(path)
    if not writing and path.is_dir():
        for fmt in _FORMATS.values():
            if fmt.directory:
                return fmt
    name = path.name.lower()
    best: VolumeFormat | None = None
    best_len = 0
    for fmt in _FORMATS.values():
        for ext in fmt.extensions:
            if name.endswith(ext) and len(ext) > best_len:
                best, best_len = fmt, len(ext)
    if best is None:
        raise CTReadError(
            f"{path}: unknown volume format {''.join(path.suffixes) or '(no extension)'!r}; "
            f"supported: {_choices()}"
        )
    if writing and best.write is None:
        writable = ", ".join(f.name for f in _FORMATS.values() if f.write is not None)
        raise CTReadError(f"{path}: cannot write the {best.name} format; write one of: {writable}")
    return best
