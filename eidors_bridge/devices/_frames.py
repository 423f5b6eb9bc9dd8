"""Frame selections (``'100-200'``, ``'0,5,9'``) and ``FILE[#VARIABLE][:FRAMES]`` specs.

Frame numbers are 0-based, like the columns of :attr:`EITRecording.frames`; a range
``a-b`` includes both ends, ``a-`` runs to the last frame, and items are joined by commas
(``'0-9,20,30-'``). Order and repeats are kept as written.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.errors import FormatError

__all__ = ["DataSpec", "frame_indices", "parse_data_spec"]

_ITEM = re.compile(r"^\s*(\d+)\s*(?:(-)\s*(\d*)\s*)?$")
_FRAMES_TAIL = re.compile(r"^[\d\s,\-]+$")
_VARIABLE = re.compile(r"^[A-Za-z]\w*(?:\.[A-Za-z]\w*)*$")


def _parse_text(text: str, n_total: int, what: str) -> np.ndarray:
    parts = text.split(",")
    out: list[np.ndarray] = []
    for part in parts:
        m = _ITEM.match(part)
        if not m:
            raise FormatError(
                f"bad frame selection {text!r} for {what}: {part.strip()!r} is not N, A-B or "
                "A- (0-based frame numbers, ranges include both ends, items joined by commas)"
            )
        start = int(m.group(1))
        if m.group(2) is None:
            stop = start
        elif m.group(3):
            stop = int(m.group(3))
        else:
            stop = n_total - 1
        if stop < start:
            raise FormatError(
                f"bad frame selection {text!r} for {what}: range {start}-{stop} runs backwards"
            )
        out.append(np.arange(start, stop + 1, dtype=np.int64))
    return np.concatenate(out)


def frame_indices(frames: Any, n_total: int, what: str = "file") -> np.ndarray:
    """Turn a frame selection into 0-based frame numbers, checked against the frame count.

    Parameters
    ----------
    frames : None, str, int, slice or sequence of int
        None selects every frame. A string uses the syntax of this module's docstring:
        ``'100-200'`` (inclusive), ``'0,5,9'``, ``'100-'``. Integers must be non-negative.
    n_total : int
        Frames available.
    what : str
        Name of the file, for messages.

    Returns
    -------
    ndarray of shape (n_selected,), int64

    Raises
    ------
    FormatError
        On bad syntax, an empty selection, or a frame number ``>= n_total``.

    Examples
    --------
    >>> frame_indices('2-4,0', 10).tolist()
    [2, 3, 4, 0]
    >>> frame_indices('7-', 10).tolist()
    [7, 8, 9]
    >>> frame_indices(slice(None, None, 4), 10).tolist()
    [0, 4, 8]
    """
    if frames is None:
        idx = np.arange(n_total, dtype=np.int64)
    elif isinstance(frames, str):
        idx = _parse_text(frames, n_total, what)
    elif isinstance(frames, slice):
        idx = np.arange(n_total, dtype=np.int64)[frames]
    elif isinstance(frames, (int, np.integer)) and not isinstance(frames, bool):
        idx = np.array([int(frames)], dtype=np.int64)
    elif isinstance(frames, (Sequence, np.ndarray)):
        arr = np.asarray(frames)
        if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
            raise FormatError(
                f"frame selection for {what} must be a flat list of integers, got {frames!r}"
            )
        idx = arr.astype(np.int64)
    else:
        raise FormatError(
            f"frame selection for {what} must be None, a string like '100-200', an int, a "
            f"slice or a list of ints, got {type(frames).__name__}"
        )
    if idx.size == 0:
        raise FormatError(f"frame selection {frames!r} selects no frames of {what}")
    bad = idx[(idx < 0) | (idx >= n_total)]
    if bad.size:
        raise FormatError(
            f"frame {int(bad[0])} is out of range: {what} has {n_total} frames, numbered "
            f"0-{n_total - 1}"
        )
    return idx


@dataclass(frozen=True)
class DataSpec:
    """A parsed ``FILE[#VARIABLE][:FRAMES]`` argument.

    Attributes
    ----------
    path : Path
        The file.
    variable : str or None
        For .mat files holding several recordings, the variable to read.
    frames : str or None
        The frame selection text, None for all frames.
    """

    path: Path
    variable: str | None = None
    frames: str | None = None


def parse_data_spec(text: str) -> DataSpec:
    """Split ``FILE[#VARIABLE][:FRAMES]`` into its parts.

    A name that exists as given is taken whole, so files whose names contain ``:`` or
    ``#`` still work. Otherwise a trailing ``:FRAMES`` made of digits, commas and dashes
    is split off, then a trailing ``#VARIABLE``.

    Parameters
    ----------
    text : str
        e.g. ``'vivo150905_t1_002.get:100-200'``, ``'montreal_data_1995.mat#zc_resp:0'``.

    Returns
    -------
    DataSpec

    Raises
    ------
    FormatError
        When the ``:`` part is empty.

    Examples
    --------
    >>> s = parse_data_spec('montreal_data_1995.mat#zc_resp:0,5-7')
    >>> str(s.path), s.variable, s.frames
    ('montreal_data_1995.mat', 'zc_resp', '0,5-7')
    >>> parse_data_spec('scan.get').frames is None
    True
    """
    if Path(text).exists():
        return DataSpec(Path(text))
    rest, frames = text, None
    head, sep, tail = text.rpartition(":")
    if sep and head and not tail.strip():
        raise FormatError(
            f"{text!r}: nothing after ':'; give frames like FILE:100-200 or drop the ':'"
        )
    if sep and head and _FRAMES_TAIL.match(tail):
        rest, frames = head, tail.strip()
    variable = None
    head, sep, tail = rest.rpartition("#")
    if sep and head and _VARIABLE.match(tail) and not Path(rest).exists():
        rest, variable = head, tail
    return DataSpec(Path(rest), variable, frames)
