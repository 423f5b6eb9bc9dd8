"""Readers for measured EIT data files, one module per format behind a tiny registry.

Every reader returns an :class:`EITRecording` whose ``frames`` (one column per frame) are
laid out as EIDORS' ``eidors_readdata`` returns them, so an EIDORS user gets the same
numbers in the same rows:

===============  =========  ================================================  ====
format           extension  device                                            rows
===============  =========  ================================================  ====
``get``          .get       Viasys/Göttingen GoeMF II (EIDORS ``'GET'``)      256
``get-raw``      .get       GoeMF II as stored (EIDORS ``'GET-RAW'``)         208
``sheffield``    .RAW       Sheffield APT Mk 1 (EIDORS ``'RAW'``)             256
``montreal``     .mat       Montreal 1995 data set (``zc_*`` variables)       256
``iirc``         .mat       IIRC 2006 saline tank (``v_reference``, ...)      256
``eidors-data``  .mat       EIDORS ``data`` structs (``type='data'``)         any
``draeger-eit``  .eit       Dräger PulmoVista 500 (EIDORS ``'DRAEGER-EIT'``)  208
===============  =========  ================================================  ====

256-row layouts put stimulation ``s`` read on pair ``m`` at row ``16 s + m`` (0-based)
with ``meas_select`` marking the 208 pairs away from the driven electrodes, the selection of
``mk_stim_patterns(16,1,'{ad}','{ad}',{'no_meas_current'},1)``; :attr:`EITRecording.selected`
gives those 208 rows. Each module's docstring describes its file layout.

Frame selections use 0-based frame numbers: ``'100-200'`` (both ends included), ``'0,5,9'``,
``'100-'``; on the command line ``FILE[#VARIABLE][:FRAMES]`` (:func:`parse_data_spec`).

Examples
--------
>>> [f.name for f in formats()][:3]
['get', 'get-raw', 'sheffield']
"""

from __future__ import annotations

import logging
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

# Importing a format module registers it; the order sets the order of the listings.
from eidors_bridge.devices import (  # noqa: F401
    draeger_eit,
    eidors_data,
    goe_get,
    iirc,
    montreal,
    sheffield_raw,
)
from eidors_bridge.devices._frames import DataSpec, frame_indices, parse_data_spec
from eidors_bridge.devices._matvars import describe, list_variables
from eidors_bridge.devices._protocol import adjacent_meas_select
from eidors_bridge.devices._recording import EITRecording
from eidors_bridge.devices._registry import (
    DeviceFormat,
    choices_text,
    foreign_kind,
    formats,
    get_format,
)
from eidors_bridge.errors import FormatError

__all__ = [
    "DataSpec",
    "DeviceFormat",
    "EITRecording",
    "adjacent_meas_select",
    "detect_format",
    "formats",
    "frame_indices",
    "get_format",
    "parse_data_spec",
    "read_eit",
    "read_eit_spec",
]

log = logging.getLogger(__name__)


def _check_path(path: Path) -> None:
    if not path.exists():
        raise FormatError(f"{path}: no such file")
    if path.is_dir():
        raise FormatError(f"{path} is a folder; give an EIT data file")


def detect_format(path: str | os.PathLike) -> DeviceFormat:
    """The format a file would be read with: by extension, then by content.

    Raises
    ------
    FormatError
        Missing file, or an extension no format claims (the message lists the choices).
    """
    path = Path(path)
    _check_path(path)
    ext = path.suffix.lower()
    cands = [f for f in formats() if ext in f.extensions and f.default]
    if not cands:
        kind = foreign_kind(path)
        what = f" (it looks like {kind})" if kind else ""
        raise FormatError(
            f"{path}: no EIT data format has the extension {path.suffix or '(none)'!r}{what}; "
            f"formats: {choices_text()}. Pass format=NAME to read a renamed file."
        )
    for fmt in cands:
        if fmt.sniff is None or fmt.sniff(path):
            return fmt
    if len(cands) == 1:
        return cands[0]  # its reader explains best what is wrong with the file
    listing = "; ".join(f"{f.name} ({f.description})" for f in cands)
    kind = foreign_kind(path)
    if kind and "MATLAB" not in kind and "HDF5" not in kind:
        raise FormatError(f"{path} is {kind}, not EIT data ({path.suffix} formats: {listing})")
    try:
        inside = f"it holds: {describe(list_variables(path))}"
    except FormatError as exc:
        inside = str(exc)
    raise FormatError(
        f"{path} is none of the {path.suffix} formats thoraxmesh reads: {listing}; {inside}"
    )


def read_eit(
    path: str | os.PathLike,
    format: str | None = None,
    frames: Any = None,
    *,
    variable: str | None = None,
    frame_rate: float | None = None,
    allow_truncated: bool = False,
) -> EITRecording:
    """Read a measured EIT data file.

    Parameters
    ----------
    path : str or path-like
        The data file.
    format : str, optional
        A registered format name (:func:`formats`); by default chosen from the extension
        and, for shared extensions such as ``.mat``, the content.
    frames : None, str, int, slice or sequence of int
        Frames to read, 0-based: ``'100-200'`` (inclusive), ``'0,5,9'``, ``'100-'``; all by
        default.
    variable : str, optional
        For .mat files holding several recordings, which one (e.g. ``'zc_resp'``).
    frame_rate : float, optional
        Frames per second, overriding (or supplying) the file's.
    allow_truncated : bool
        Read the whole frames of a file that ends inside a frame, instead of failing.

    Returns
    -------
    EITRecording
        ``frames`` of shape (n_meas, n_frames) in EIDORS' layout for the format.

    Raises
    ------
    FormatError
        Missing, foreign, truncated or corrupt file; unknown format or extension (the
        message lists the choices); frame selection out of range; ``variable`` given for
        a format without variables or naming none of the file's.
    """
    path = Path(path)
    _check_path(path)
    fmt = get_format(format) if format else detect_format(path)
    if variable is not None and ".mat" not in fmt.extensions:
        raise FormatError(
            f"{path}: variable={variable!r} only applies to .mat files; {fmt.name} files hold "
            "one recording"
        )
    log.info("reading %s as %s", path, fmt.name)
    rec = fmt.read(path, frames, variable=variable, allow_truncated=allow_truncated)
    if frame_rate is not None:
        if not frame_rate > 0:
            raise FormatError(f"frame_rate must be positive, got {frame_rate!r}")
        rec = replace(rec, frame_rate=float(frame_rate))
    return rec


def read_eit_spec(spec: str, format: str | None = None, **kwargs: Any) -> EITRecording:
    """Read ``FILE[#VARIABLE][:FRAMES]`` (the command-line form) with :func:`read_eit`.

    Examples
    --------
    >>> read_eit_spec('missing.get:0-3')
    Traceback (most recent call last):
    ...
    eidors_bridge.errors.FormatError: missing.get: no such file
    """
    s = parse_data_spec(spec)
    return read_eit(s.path, format, s.frames, variable=s.variable, **kwargs)
