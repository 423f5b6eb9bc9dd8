"""The tiny registry of device formats and the file checks that every reader shares."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eidors_bridge.devices._recording import EITRecording
from eidors_bridge.errors import FormatError

__all__ = [
    "DeviceFormat",
    "binary_frames",
    "check_values",
    "foreign_kind",
    "formats",
    "get_format",
    "register_format",
]

log = logging.getLogger(__name__)

#: name -> format.
_FORMATS: dict[str, DeviceFormat] = {}

# Leading bytes of files people might hand us by mistake.
_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"GIF8", "a GIF image"),
    (b"%PDF", "a PDF document"),
    (b"PK\x03\x04", "a ZIP archive (unzip it first)"),
    (b"\x1f\x8b", "a gzip file (gunzip it first)"),
    (b"\x89HDF\r\n\x1a\n", "an HDF5 file (a MATLAB v7.3 .mat?)"),
    (b"MATLAB 5.0 MAT-file", "a MATLAB .mat file"),
    (b"<?xml", "an XML text file"),
    (b"DICM", "a DICOM file"),
)


@dataclass(frozen=True)
class DeviceFormat:
    """One registered format.

    Attributes
    ----------
    name : str
        What ``read_eit(..., format=name)`` takes.
    extensions : tuple of str
        Lower-case file endings with the dot, e.g. ``('.get',)``.
    description : str
        One line for listings and error messages.
    read : callable
        ``read(path, frames, variable=None, allow_truncated=False) -> EITRecording``.
    sniff : callable or None
        ``sniff(path) -> bool``: does the content look like this format? Used to choose
        among formats sharing an extension; None means "take any file with the extension".
    default : bool
        Whether the extension alone may pick this format (a variant such as ``'get-raw'``
        is only used when named).
    """

    name: str
    extensions: tuple[str, ...]
    description: str
    read: Callable[..., EITRecording]
    sniff: Callable[[Path], bool] | None = None
    default: bool = True


def register_format(fmt: DeviceFormat) -> None:
    """Add a format (each device module calls this once at import)."""
    _FORMATS[fmt.name] = fmt


#: Listing (and content-sniffing) order; formats not named here follow in registration order.
_ORDER = ("get", "get-raw", "sheffield", "montreal", "iirc", "eidors-data", "draeger-eit")


def formats() -> list[DeviceFormat]:
    """Every registered format, devices first, in a fixed order."""
    rank = {n: i for i, n in enumerate(_ORDER)}
    return sorted(_FORMATS.values(), key=lambda f: rank.get(f.name, len(rank)))


def choices_text() -> str:
    """``'get (.get: ...), ...'`` for error messages."""
    return "; ".join(f"{f.name} ({', '.join(f.extensions)}: {f.description})" for f in formats())


def get_format(name: str) -> DeviceFormat:
    """The format registered as ``name`` (case-insensitive).

    Raises
    ------
    FormatError
        For an unknown name; the message lists the choices.
    """
    key = name.strip().lower()
    if key not in _FORMATS:
        raise FormatError(f"unknown EIT data format {name!r}; choose one of: {choices_text()}")
    return _FORMATS[key]


def foreign_kind(path: Path) -> str | None:
    """Name the kind of a file that is plainly not EIT data, from its first bytes."""
    with open(path, "rb") as fh:
        head = fh.read(32)
    for magic, kind in _MAGIC:
        if head.startswith(magic):
            return kind
    return None


def binary_frames(
    path: Path, frame_bytes: int, what: str, allow_truncated: bool, offset: int = 0
) -> int:
    """Number of whole frames in a headerless file of fixed-size frames.

    Raises
    ------
    FormatError
        When the file is empty or ends inside a frame (unless ``allow_truncated``, which
        drops the partial frame as EIDORS does, with a warning).
    """
    size = path.stat().st_size - offset
    n, rest = divmod(size, frame_bytes)
    if n == 0:
        raise FormatError(
            f"{path}: {size} bytes is less than one {what} frame ({frame_bytes} bytes); "
            "the file is empty or truncated"
        )
    if rest:
        msg = (
            f"{path}: file ends {rest} bytes into frame {n} ({frame_bytes} bytes per {what} "
            f"frame); the file is truncated or not a {what} file"
        )
        if not allow_truncated:
            raise FormatError(msg + "; pass allow_truncated=True to read the whole frames only")
        log.warning("%s; reading the %d whole frames", msg, n)
    return n


def check_values(values: np.ndarray, path: Path, what: str, limit: float) -> None:
    """Reject frames that cannot be measurements (NaN, inf, absurd magnitudes).

    Random bytes read as floats are almost never all finite and below ``limit``.
    """
    finite = np.isfinite(values)
    if not finite.all() or np.abs(values).max(initial=0.0) >= limit:
        bad = int((~finite).sum() + (np.abs(np.where(finite, values, 0)) >= limit).sum())
        raise FormatError(
            f"{path}: {bad} of {values.size} numbers are NaN, infinite or beyond {limit:g}; "
            f"this is not a {what} file (or it is corrupt)"
        )
