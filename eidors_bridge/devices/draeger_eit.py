"""Dräger PulmoVista 500 ``.eit`` files, read the way EIDORS' ``eidors_readdata`` does.

Layout (as EIDORS reads it)
---------------------------
* bytes 0-3: format code, little-endian ``int32``: 31, 32 or 51 (0x1F, 0x20, 0x33), which
  fixes the frame size: 4112, 5200 or 5495 bytes;
* bytes 4-7: ``uint32`` ``h``, the end of the text header; EIDORS takes the frames to start
  at byte ``h + 16`` and frame ``k`` at ``h + 16 + k * frame_size``;
* a latin-1 text header from byte 12 holds ``---Draeger EIT-Software...`` (within the first
  80 bytes) and a line ``Framerate [Hz]: 20`` (within the first 2048 bytes);
* each frame is read as 600 little-endian float64 numbers; numbers 0-207 (``a``) and
  322-529 (``b``) are two sets of 208 transimpedances of the 16-electrode adjacent scan
  in *rotated* order (stimulation ``s`` read on pairs ``s+2, ..., s+14``), and the
  measurement is EIDORS' empirical calibration ``0.00098242 a - 0.00019607 b``.

The result is 208 rows, ``rotate_meas`` True, ``meas_select`` None, amplitude 5 mA, as
EIDORS' ``mk_stim_patterns(16,1,[0,1],[0,1],{'rotate_meas','no_meas_current'},.005)``.
Frames are read while their 600 numbers fit in the file (where EIDORS stops with an error
on a cut last frame, this reader reports the file as truncated).

Caveat: no Dräger recording was at hand when this was written; it reproduces EIDORS'
reader exactly (checked on files written in that layout), but two other public readers
disagree by one float64 about where each frame starts (one reads 8 bytes earlier, one
8 bytes later, describing an 8-byte ``**\\r\\n\\r\\n\\r\\n`` separator at ``h`` and a 16-byte
frame header holding a time stamp). Check a first real file: each stimulation's 13 values
should show the U-shaped profile, largest next to the drive.

Other ``.eit`` makers (GoeMF/CareFusion XML-headed files, Swisstom LQ) are recognised and
refused by name.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.devices._frames import frame_indices
from eidors_bridge.devices._recording import EITRecording
from eidors_bridge.devices._registry import (
    DeviceFormat,
    check_values,
    foreign_kind,
    register_format,
)
from eidors_bridge.errors import FormatError

__all__ = ["read"]

log = logging.getLogger(__name__)

N_ELEC = 16
N_MEAS = 208
#: Format code (first int32) -> bytes per frame.
FRAME_BYTES = {31: 4112, 32: 5200, 51: 5495}
#: float64 numbers read per frame, and where the second transimpedance set starts.
FRAME_DOUBLES = 600
B_START = 322
#: EIDORS' calibration of the two sets (its comment: estimated 2016-04-07).
CAL_A, CAL_B = 0.00098242, 0.00019607
DATA_SHIFT = 16
AMPLITUDE = 0.005
MAGIC = b"---Draeger EIT-Software"
DEVICE = "Draeger PulmoVista 500"


def _other_maker(head: bytes) -> str | None:
    if head[:2] == b"\xff\xfe" and b"<\x00?\x00x\x00m\x00l\x00" in head[:80]:
        return "a GoeMF/CareFusion .eit file (XML header)"
    if (head[:3] == b"\0\0\0" and head[3:4] in (b"\2", b"\3", b"\4")) or head[:4] == b"\4\0\0\0":
        return "a Swisstom (LQ) .eit file"
    return None


def _header(path: Path) -> tuple[int, int, float | None]:
    """(frame size, byte of frame 0, frame rate) from the header."""
    kind = foreign_kind(path)
    if kind:
        raise FormatError(f"{path} is {kind}, not a Draeger .eit file")
    with open(path, "rb") as fh:
        head = fh.read(2048)
    if MAGIC not in head[:80]:
        other = _other_maker(head)
        what = other or "not a Draeger .eit file (no '---Draeger EIT-Software' header)"
        raise FormatError(f"{path} is {what}; thoraxmesh reads only Draeger .eit files")
    if len(head) < 12:
        raise FormatError(f"{path}: header cut short ({len(head)} bytes); the file is truncated")
    code, h = (int(v) for v in np.frombuffer(head[:8], "<u4"))
    if code not in FRAME_BYTES:
        raise FormatError(
            f"{path}: Draeger .eit format code {code} is unknown (known: "
            f"{', '.join(map(str, FRAME_BYTES))}); it cannot be read"
        )
    m = re.search(rb"Framerate \[Hz\]:\s*([0-9.]+)", head)
    rate = float(m.group(1)) if m else None
    if rate is None:
        log.warning("%s: no 'Framerate [Hz]:' line in the header; frame rate unknown", path)
    return FRAME_BYTES[code], h + DATA_SHIFT, rate


def _n_frames(path: Path, spc: int, start: int, allow_truncated: bool) -> int:
    size = path.stat().st_size
    room = size - start - 8 * FRAME_DOUBLES
    n = room // spc + 1 if room >= 0 else 0
    if n == 0:
        raise FormatError(
            f"{path}: {size} bytes hold no whole Draeger frame (data from byte {start}, "
            f"{8 * FRAME_DOUBLES} bytes read per frame); the file is empty or truncated"
        )
    # A whole file ends a frame exactly, counting frames from byte `start` or 8 bytes
    # before it (the two layouts described in the module docstring).
    if (size - start) % spc not in (0, spc - 8):
        msg = f"{path}: the file ends inside frame {n} ({spc} bytes per frame); it is truncated"
        if not allow_truncated:
            raise FormatError(msg + "; pass allow_truncated=True to read the whole frames only")
        log.warning("%s; reading %d frames", msg, n)
    return n


def read(
    path: str | Path,
    frames: Any = None,
    *,
    variable: str | None = None,
    allow_truncated: bool = False,
) -> EITRecording:
    """Read a Dräger ``.eit`` file as EIDORS' ``eidors_readdata(file, 'DRAEGER-EIT')``.

    Parameters
    ----------
    path : str or Path
        The ``.eit`` file.
    frames : selection, optional
        Frames to read; all by default.
    variable : None
        Not used.
    allow_truncated : bool
        Read the whole frames of a file that ends inside a frame instead of failing.

    Returns
    -------
    EITRecording
        ``frames`` of shape (208, n_frames) in rotated order, ``meas_select`` None.

    Raises
    ------
    FormatError
        Foreign or other makers' ``.eit`` files, unknown format codes, truncated files,
        frames out of range.
    """
    path = Path(path)
    spc, start, rate = _header(path)
    n_total = _n_frames(path, spc, start, allow_truncated)
    idx = frame_indices(frames, n_total, path.name)
    mm = np.memmap(path, dtype=np.uint8, mode="r")
    # Frames are not float64-aligned (5495-byte stride): a strided view reads them in place.
    view = np.ndarray(
        (n_total, FRAME_DOUBLES), dtype="<f8", buffer=mm, offset=start, strides=(spc, 8)
    )
    with np.errstate(invalid="ignore"):
        block = np.array(view[idx], dtype=np.float64).T  # (600, n_selected)
    del view, mm
    used = np.concatenate([block[:N_MEAS], block[B_START : B_START + N_MEAS]])
    check_values(used, path, "Draeger .eit", 1e12)
    vv = CAL_A * block[:N_MEAS] - CAL_B * block[B_START : B_START + N_MEAS]
    return EITRecording(
        frames=vv,
        meas_select=None,
        n_elec=N_ELEC,
        frame_rate=rate,
        device=DEVICE,
        format="draeger-eit",
        source=str(path),
        frame_index=idx,
        rotate_meas=True,
        amplitude=AMPLITUDE,
        electrode_order="Not stored in the file; stimulation s drives electrodes s, s+1.",
        notes=(
            "EIDORS' calibrated transimpedances 0.00098242 a - 0.00019607 b (208, rotated "
            "order, 5 mA). Layout from EIDORS' reader, not yet checked on a real file."
        ),
        meta={"frame_bytes": spc, "data_start": start},
    )


def _sniff(path: Path) -> bool:
    with open(path, "rb") as fh:
        return MAGIC in fh.read(80)


register_format(
    DeviceFormat("draeger-eit", (".eit",), "Draeger PulmoVista 500 (EIDORS layout)", read, _sniff)
)
