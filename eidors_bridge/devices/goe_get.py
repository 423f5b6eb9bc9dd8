"""Viasys / Göttingen GoeMF II (also sold as MCEIT) ``.get`` files.

Layout
------
No header. The file is a run of frames of 256 little-endian float32 numbers (1024 bytes):

* numbers 0-207: the 208 non-driven measurements of one 16-electrode adjacent scan, in the
  device's *rotated* order: stimulation ``s`` (current through electrodes ``s``, ``s+1``;
  0-based) is read on pairs ``s+2, s+3, ..., s+14`` (mod 16), 13 per stimulation, so
  number ``13 s + j`` is pair ``(s + 2 + j) mod 16``;
* numbers 208-223: one number per stimulation that times 0.00512 gives the injected
  current in ampere (about 4.6 mA rms in the shared recordings);
* numbers 224-239: per stimulation, times 12 gives the drive voltage in V rms;
* numbers 240-255: 16 samples of the auxiliary analogue input taken during the frame.

Some recordings hold only the 104 independent measurements: then the reciprocal slots are
zero, and slot 38 of the first frame (stimulation 2 read on pair 0, the first slot that
is the reciprocal of an earlier one) being exactly zero marks such a file. The reader fills
each empty slot from its reciprocal (stimulation ``m`` on pair ``s`` equals stimulation
``s`` on pair ``m``), as EIDORS does.

Measurements are positive magnitudes in the device's units. That is the sign the EIDORS
model gives with injection ``[0,1]`` (current out of ``s``, into ``s+1``) and measurement
``V_m - V_{m+1}``. The file stores no frame rate: the GoeMF II runs at 13 or 44 frames/s; a
``.prl`` file next to the data (``Framerate = 13 per second``) is read when present.
Electrode placement is not in the file: electrode 1 is wherever the operator put it (the
shared adult recordings: on the sternum, numbered towards the subject's right; the
neonate: front of the chest, 5 on the left side, 9 on the back).

Two layouts are offered, matching EIDORS' ``eidors_readdata``:

* ``'get'`` (EIDORS format ``'GET'``): 256 rows in the fixed order (row ``16 s + m``),
  zeros where the pair touches a driven electrode, and ``meas_select`` marking the 208
  others; this is ``mk_stim_patterns(16,1,[0,1],[0,1],{'no_meas_current'},1)``;
* ``'get-raw'`` (EIDORS ``'GET-RAW'``): the 208 numbers as stored (reduced files are not
  filled), ``rotate_meas`` True: ``mk_stim_patterns(16,1,[0,1],[0,1],
  {'no_meas_current','rotate_meas'},1)``.

A pre-2007 Dräger ``.get`` (text header ``---Draeger EIT-Software---``) is recognised and
refused with a clear message.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.devices._frames import frame_indices
from eidors_bridge.devices._protocol import (
    adjacent_meas_select,
    reciprocal_rotated,
    rotated_positions,
)
from eidors_bridge.devices._recording import EITRecording
from eidors_bridge.devices._registry import (
    DeviceFormat,
    binary_frames,
    check_values,
    foreign_kind,
    register_format,
)
from eidors_bridge.errors import FormatError

__all__ = ["read", "read_raw"]

log = logging.getLogger(__name__)

N_ELEC = 16
FRAME_FLOATS = 256
N_MEAS = 208
#: Scale of numbers 208-223 to ampere and of 224-239 to volt rms (EIDORS' constants).
CURRENT_SCALE = 0.00512
VOLTAGE_SCALE = 12.0
#: Slot whose zero in frame 0 marks a 104-measurement file.
REDUCED_FLAG_SLOT = 38
DEVICE = "Viasys/Goettingen GoeMF II"
_DRAEGER_MAGIC = b"---Draeger EIT-Software---"
# Measurements, currents and drive voltages are O(1); random bytes as float32 are not.
_VALUE_LIMIT = 1e6

_NOTES = (
    "GoeMF II magnitudes in device units (positive; proportional to the measured voltage). "
    "meta: current_A (16, n_frames) injected current per stimulation in A, drive_voltage_Vrms "
    "(16, n_frames), aux (16, n_frames) analogue input samples, reduced (True when the file "
    "held only the 104 independent measurements)."
)
_ORDER = (
    "Not stored in the file: electrode 1 is where the operator placed it; stimulation s "
    "drives electrodes s and s+1 (1-2 first), numbering in the belt's order."
)


def _sidecar_frame_rate(path: Path) -> float | None:
    for cand in (path.with_suffix(".prl"), path.with_suffix(".PRL")):
        if cand.is_file():
            text = cand.read_text(errors="replace")
            m = re.search(r"frame\s*rate\s*[=:]\s*([0-9.]+)", text, re.IGNORECASE)
            if m:
                log.info("%s: frame rate %s/s from %s", path.name, m.group(1), cand.name)
                return float(m.group(1))
    return None


def _check_file(path: Path) -> None:
    kind = foreign_kind(path)
    if kind:
        raise FormatError(f"{path} is {kind}, not a GoeMF II .get file")
    with open(path, "rb") as fh:
        head = fh.read(len(_DRAEGER_MAGIC))
    if head == _DRAEGER_MAGIC:
        raise FormatError(
            f"{path} is a pre-2007 Draeger .get file (text header '---Draeger EIT-Software---'),"
            " which thoraxmesh does not read; export it from the Draeger software instead"
        )


def _load(path: Path, frames: Any, allow_truncated: bool) -> tuple[np.ndarray, np.ndarray, bool]:
    path = Path(path)
    _check_file(path)
    n_total = binary_frames(path, 4 * FRAME_FLOATS, "GoeMF II .get", allow_truncated)
    idx = frame_indices(frames, n_total, path.name)
    mm = np.memmap(path, dtype="<f4", mode="r", shape=(n_total, FRAME_FLOATS))
    with np.errstate(invalid="ignore"):  # NaN patterns of foreign files
        block = np.array(mm[idx], dtype=np.float64).T  # (256, n_selected)
    reduced = bool(mm[0, REDUCED_FLAG_SLOT] == 0)
    del mm
    check_values(block, path, "GoeMF II .get", _VALUE_LIMIT)
    return block, idx, reduced


def _meta(block: np.ndarray, reduced: bool) -> dict[str, Any]:
    return {
        "current_A": CURRENT_SCALE * block[N_MEAS : N_MEAS + 16],
        "drive_voltage_Vrms": VOLTAGE_SCALE * block[N_MEAS + 16 : N_MEAS + 32],
        "aux": block[N_MEAS + 32 :].copy(),
        "reduced": reduced,
    }


def read(
    path: str | Path,
    frames: Any = None,
    *,
    variable: str | None = None,
    allow_truncated: bool = False,
) -> EITRecording:
    """Read a GoeMF II ``.get`` file in the fixed 256-row layout (EIDORS ``'GET'``).

    Parameters
    ----------
    path : str or Path
        The ``.get`` file.
    frames : selection, optional
        Frames to read (see :func:`eidors_bridge.devices.frame_indices`); all by default.
    variable : None
        Not used (a .get holds one recording).
    allow_truncated : bool
        Read the whole frames of a file that ends inside a frame instead of failing.

    Returns
    -------
    EITRecording
        ``frames`` of shape (256, n_frames), ``meas_select`` with 208 True.

    Raises
    ------
    FormatError
        Foreign, Dräger, truncated or corrupt files; frames out of range.
    """
    path = Path(path)
    block, idx, reduced = _load(path, frames, allow_truncated)
    meas = block[:N_MEAS].copy()
    if reduced:
        recip = reciprocal_rotated(N_ELEC)
        first = np.nonzero(recip > np.arange(N_MEAS))[0]
        meas[recip[first]] = meas[first]
        log.info("%s: 104-measurement file, reciprocal slots filled", path.name)
    full = np.zeros((N_ELEC * N_ELEC, meas.shape[1]))
    full[rotated_positions(N_ELEC)] = meas
    return EITRecording(
        frames=full,
        meas_select=adjacent_meas_select(N_ELEC),
        n_elec=N_ELEC,
        frame_rate=_sidecar_frame_rate(path),
        device=DEVICE,
        format="get",
        source=str(path),
        frame_index=idx,
        electrode_order=_ORDER,
        notes=_NOTES,
        meta=_meta(block, reduced),
    )


def read_raw(
    path: str | Path,
    frames: Any = None,
    *,
    variable: str | None = None,
    allow_truncated: bool = False,
) -> EITRecording:
    """Read a GoeMF II ``.get`` file as stored: 208 rows, rotated order (EIDORS ``'GET-RAW'``).

    Parameters and errors as :func:`read`; ``frames`` of the result has shape
    (208, n_frames), ``meas_select`` is None and ``rotate_meas`` True. A 104-measurement file
    keeps its zero slots, as EIDORS' ``'GET-RAW'`` does.
    """
    path = Path(path)
    block, idx, reduced = _load(path, frames, allow_truncated)
    return EITRecording(
        frames=block[:N_MEAS].copy(),
        meas_select=None,
        n_elec=N_ELEC,
        frame_rate=_sidecar_frame_rate(path),
        device=DEVICE,
        format="get-raw",
        source=str(path),
        frame_index=idx,
        rotate_meas=True,
        electrode_order=_ORDER,
        notes=_NOTES,
        meta=_meta(block, reduced),
    )


def _sniff(path: Path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(len(_DRAEGER_MAGIC)) != _DRAEGER_MAGIC


register_format(
    DeviceFormat(
        "get", (".get",), "Viasys/Goettingen GoeMF II, 256 rows + meas_select", read, _sniff
    )
)
register_format(
    DeviceFormat(
        "get-raw",
        (".get",),
        "GoeMF II as stored, 208 rows in rotated order",
        read_raw,
        _sniff,
        default=False,
    )
)
