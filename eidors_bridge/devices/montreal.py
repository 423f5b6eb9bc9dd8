"""The Montreal 1995 data set (``montreal_data_1995.mat``, EIDORS contributed data).

Layout
------
A MATLAB v5 file of plain integer matrices, one per recording, named ``zc_*``: 256 rows
by one column per frame (int16; ``zc_respsc2`` uint16). Row ``16 s + m`` (0-based) holds
stimulation ``s`` (adjacent drive, electrodes ``s`` and ``s + 1``) read on the adjacent pair
``m``, ``m + 1``: EIDORS' fixed-order 256-number frame. The device measures only the 208
pairs away from the driven electrodes and stores zeros on the other 48, so ``meas_select``
is that of ``mk_stim_patterns(16,1,[0,1],[0,1],{'no_meas_current'},1)``; EIDORS'
tutorials pass the matrices to ``inv_solve`` unchanged. (The two stomach recordings hold
non-zero numbers on the driven pairs too; ``meta['driven_rows_zero']`` tells.)

Values are absolute values of the demodulated signal, device units. The system ran at 7
frames/s; ``zc_stomach_0_5_60min`` is one frame every 5 minutes. ``ecg_breathhold`` holds
16 ECG samples per frame of ``zc_breathhold`` and is returned in its ``meta['ecg']``
(16, n_frames). For the human recordings electrode 0 (EIDORS electrode 1) was at the
centre of the back; the file's documentation does not say which way the numbering runs.

Recordings: ``zc_h_demo3`` / ``zc_demo3`` (saline tank, 30 cm, non-conducting rod moved
round the tank: reference / frames), ``zc_h_demo4`` / ``zc_demo4`` (rod moved across),
``zc_resp`` and ``zc_respsc2`` (supine adult breathing normally, electrodes just below the
nipples), ``zc_breathhold`` (expiratory breath-hold at FRC), ``zc_h_stomach_pre`` and
``zc_stomach_0_5_60min`` (seated, stomach level, before and after drinking 355 mL).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.devices._frames import frame_indices
from eidors_bridge.devices._matvars import describe, list_variables, load_numeric
from eidors_bridge.devices._protocol import adjacent_meas_select
from eidors_bridge.devices._recording import EITRecording
from eidors_bridge.devices._registry import DeviceFormat, check_values, register_format
from eidors_bridge.errors import FormatError

__all__ = ["read", "recordings"]

N_ELEC = 16
DEVICE = "Montreal EIT system (Savoie & Guardo, 1994)"
FRAME_RATE = 7.0
_PREFIX = "zc_"

_ABOUT = {
    "zc_h_demo3": "saline tank, homogeneous reference for zc_demo3",
    "zc_demo3": "saline tank, non-conducting rod moved round the tank",
    "zc_h_demo4": "saline tank, homogeneous reference for zc_demo4",
    "zc_demo4": "saline tank, non-conducting rod moved across the tank",
    "zc_resp": "supine adult, normal breathing, electrodes just below the nipples",
    "zc_respsc2": "supine adult, normal breathing (second set)",
    "zc_breathhold": "supine adult, expiratory breath-hold at FRC (ECG in meta['ecg'])",
    "zc_h_stomach_pre": "seated adult, stomach level, FRC breath-hold before drinking",
    "zc_stomach_0_5_60min": "seated adult, stomach level, every 5 min for 1 h after drinking",
}
_RATE = {"zc_stomach_0_5_60min": 1.0 / 300.0, "zc_h_stomach_pre": None}


def recordings(path: str | Path) -> dict[str, int]:
    """Recording variables of a Montreal-layout file and their frame counts.

    Examples
    --------
    >>> recordings('missing.mat')
    Traceback (most recent call last):
    ...
    eidors_bridge.errors.FormatError: missing.mat: no such file
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    found = list_variables(path)
    return {
        n: int(shape[1])
        for n, (shape, cls) in found.items()
        if n.startswith(_PREFIX) and len(shape) == 2 and shape[0] == N_ELEC * N_ELEC
        and cls not in ("struct", "cell", "char")
    }  # fmt: skip


def _sniff(path: Path) -> bool:
    try:
        return bool(recordings(path))
    except FormatError:
        return False


def read(
    path: str | Path,
    frames: Any = None,
    *,
    variable: str | None = None,
    allow_truncated: bool = False,
) -> EITRecording:
    """Read one recording of the Montreal 1995 data set.

    Parameters
    ----------
    path : str or Path
        ``montreal_data_1995.mat`` or a file in its layout.
    frames : selection, optional
        Frames (columns) to read; all by default.
    variable : str, optional
        The recording, e.g. ``'zc_resp'``; needed when the file holds more than one.
    allow_truncated : bool
        Not used (a .mat variable is whole or unreadable).

    Returns
    -------
    EITRecording
        ``frames`` of shape (256, n_frames), ``meas_select`` with 208 True.

    Raises
    ------
    FormatError
        No ``zc_*`` recording in the file, ``variable`` missing or ambiguous, frames out
        of range.
    """
    path = Path(path)
    recs = recordings(path)
    if not recs:
        raise FormatError(
            f"{path} holds no Montreal-layout recording (256-row zc_* matrices); it has: "
            f"{describe(list_variables(path))}"
        )
    listing = ", ".join(f"{n} ({k} frames)" for n, k in recs.items())
    if variable is None:
        if len(recs) > 1:
            raise FormatError(
                f"{path.name} holds several recordings: {listing}; choose one with "
                f"variable='zc_resp' (on the command line {path.name}#zc_resp)"
            )
        variable = next(iter(recs))
    if variable not in recs:
        raise FormatError(f"{path.name} has no recording {variable!r}; it holds: {listing}")
    data = load_numeric(path, variable).astype(np.float64)
    idx = frame_indices(frames, data.shape[1], f"{path.name}#{variable}")
    check_values(data[:, idx], path, "Montreal 1995", 1e9)
    sel = adjacent_meas_select(N_ELEC)
    meta: dict[str, Any] = {
        "variable": variable,
        "driven_rows_zero": bool(np.all(data[~sel] == 0)),
    }
    if variable == "zc_breathhold" and "ecg_breathhold" in list_variables(path):
        ecg = load_numeric(path, "ecg_breathhold").astype(np.float64).ravel()
        if ecg.size == N_ELEC * data.shape[1]:
            meta["ecg"] = ecg.reshape(data.shape[1], N_ELEC).T[:, idx]
    return EITRecording(
        frames=data[:, idx],
        meas_select=sel,
        n_elec=N_ELEC,
        frame_rate=_RATE.get(variable, FRAME_RATE),
        device=DEVICE,
        format="montreal",
        source=f"{path}#{variable}",
        frame_index=idx,
        electrode_order=(
            "Human recordings: electrode 0 (EIDORS electrode 1) at the centre of the back; "
            "direction of numbering not documented. Stimulation s drives electrodes s, s+1."
        ),
        notes=(
            f"{_ABOUT.get(variable, 'Montreal-layout recording')}. Absolute values of the "
            "measured signal, device units (positive), zeros on pairs touching the drive."
        ),
        meta=meta,
    )


register_format(
    DeviceFormat("montreal", (".mat",), "Montreal 1995 data set, zc_* matrices", read, _sniff)
)
