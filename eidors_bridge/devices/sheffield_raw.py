"""Sheffield APT Mk 1 ``.RAW`` files.

Layout
------
No header. Frames of 104 little-endian float32 numbers (416 bytes). The Mk 1 records
only the 104 *independent* measurements of a 16-electrode adjacent scan (the other 104
non-driven ones are their reciprocals): for stimulation ``s = 0, ..., 13`` (current through
electrodes ``s`` and ``s + 1``, 0-based) it reads pairs ``m = s + 2, ..., min(s + 14, 15)``
without wrapping round, so 13, 13, 12, 11, ..., 1 numbers.

Each stored number is the reading before the device's gain stage; the gain depends on how
far the pair is from the drive, ``d = m - s``:

====  ===  ===  ==  ==  ==  ==  ==  ==  ==  ==  ==  ===  ===
d     2    3    4   5   6   7   8   9   10  11  12  13   14
gain  849  213  87  45  28  21  19  21  28  45  87  213  849
====  ===  ===  ==  ==  ==  ==  ==  ==  ==  ==  ==  ===  ===

(the hardware gain table EIDORS applies). The reader multiplies by it and writes each value
both at stimulation ``s`` / pair ``m`` and at its reciprocal, stimulation ``m`` / pair
``s``, giving EIDORS' 256-row fixed-order layout (row ``16 s + m``, zeros on pairs touching
a driven electrode, ``meas_select`` marking the 208 others), i.e.
``mk_stim_patterns(16,1,[0,1],[0,1],{'no_meas_current'},1)``; the result matches
``eidors_readdata(file, 'RAW')``.

Values are positive magnitudes in device units, the sign of the EIDORS model with
injection ``[0,1]``. The file stores neither the frame rate (the shared pig recordings ran
at 1 frame/s; pass ``frame_rate``) nor the electrode placement. A file whose size is not a
multiple of 416 bytes is refused (EIDORS would pad the last frame with zeros).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.devices._frames import frame_indices
from eidors_bridge.devices._protocol import adjacent_meas_select
from eidors_bridge.devices._recording import EITRecording
from eidors_bridge.devices._registry import (
    DeviceFormat,
    binary_frames,
    check_values,
    foreign_kind,
    register_format,
)
from eidors_bridge.errors import FormatError

__all__ = ["read", "stored_positions"]

N_ELEC = 16
N_STORED = 104
DEVICE = "Sheffield APT Mk 1"
#: Hardware gain by distance d = m - s between measured pair and drive, d = 2..14.
GAIN_BY_DISTANCE = np.array([849, 213, 87, 45, 28, 21, 19, 21, 28, 45, 87, 213, 849], float)
# Stored readings are ADC-sized numbers (hundreds to thousands).
_VALUE_LIMIT = 1e7


def stored_positions(n_elec: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Stimulation and pair of each stored number, in file order.

    Returns
    -------
    stim, meas : ndarray of shape (104,), int64 (for 16 electrodes)

    Examples
    --------
    >>> s, m = stored_positions()
    >>> s[:2].tolist(), m[:2].tolist(), m[-1].item()
    ([0, 0], [2, 3], 15)
    """
    s, m = np.meshgrid(np.arange(n_elec), np.arange(n_elec), indexing="ij")
    d = m - s
    keep = (d >= 2) & (d <= n_elec - 2)
    return s[keep].astype(np.int64), m[keep].astype(np.int64)


def read(
    path: str | Path,
    frames: Any = None,
    *,
    variable: str | None = None,
    allow_truncated: bool = False,
) -> EITRecording:
    """Read a Sheffield Mk 1 ``.RAW`` file into EIDORS' 256-row layout.

    Parameters
    ----------
    path : str or Path
        The ``.RAW`` file.
    frames : selection, optional
        Frames to read (see :func:`eidors_bridge.devices.frame_indices`); all by default.
    variable : None
        Not used.
    allow_truncated : bool
        Read the whole frames of a file that ends inside a frame instead of failing.

    Returns
    -------
    EITRecording
        ``frames`` of shape (256, n_frames), ``meas_select`` with 208 True,
        ``meta['stored']`` the (104, n_frames) numbers as read (before the gains).

    Raises
    ------
    FormatError
        Foreign, truncated or corrupt files; frames out of range.
    """
    path = Path(path)
    kind = foreign_kind(path)
    if kind:
        raise FormatError(f"{path} is {kind}, not a Sheffield Mk 1 .RAW file")
    n_total = binary_frames(path, 4 * N_STORED, "Sheffield Mk 1 .RAW", allow_truncated)
    idx = frame_indices(frames, n_total, path.name)
    mm = np.memmap(path, dtype="<f4", mode="r", shape=(n_total, N_STORED))
    with np.errstate(invalid="ignore"):  # NaN patterns of foreign files
        stored = np.array(mm[idx], dtype=np.float64).T  # (104, n_selected)
    del mm
    check_values(stored, path, "Sheffield Mk 1 .RAW", _VALUE_LIMIT)
    s, m = stored_positions(N_ELEC)
    scaled = stored * GAIN_BY_DISTANCE[m - s - 2][:, None]
    full = np.zeros((N_ELEC * N_ELEC, stored.shape[1]))
    full[N_ELEC * s + m] = scaled
    full[N_ELEC * m + s] = scaled
    return EITRecording(
        frames=full,
        meas_select=adjacent_meas_select(N_ELEC),
        n_elec=N_ELEC,
        frame_rate=None,
        device=DEVICE,
        format="sheffield",
        source=str(path),
        frame_index=idx,
        electrode_order=(
            "Not stored in the file; stimulation s drives electrodes s and s+1 (1-2 first). "
            "EIDORS' pig tutorial for the shared lung-injury data reverses electrodes 2-16 "
            "and turns its model by 180 degrees to match these recordings."
        ),
        notes=(
            "Sheffield Mk 1 magnitudes after the hardware gain table, device units (positive). "
            "Only 104 independent readings are stored; each fills two rows (reciprocity), so "
            "rows 16s+m and 16m+s are equal. meta['stored']: the numbers as read."
        ),
        meta={"stored": stored},
    )


register_format(DeviceFormat("sheffield", (".raw",), "Sheffield APT Mk 1, 104 stored", read))
