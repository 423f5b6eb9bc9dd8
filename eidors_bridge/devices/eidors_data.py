"""EIDORS ``data`` structs saved in a .mat file (``save -v7 f.mat vh vi`` in EIDORS).

Layout
------
An EIDORS data object is a struct with ``type = 'data'``, a ``name`` and ``meas``: one
column per frame, rows stacked stimulation after stimulation in whatever protocol made
them (the struct does not say which). ``fwd_solve`` adds ``time`` and sometimes
``volt``. A 1×N struct array of data objects is read as N frames (their ``meas`` side by
side); a data struct one level down in another struct (``ref.vh``) is found too and named
``ref.vh``. The structs are read with :mod:`eidors_bridge.mat`.

Frames come back exactly as stored. Because the protocol is not in the file, ``n_elec``
and ``meas_select`` are None: take both from the model the data belongs to (or pass the
recording's ``frames[meas_select]`` yourself). A strictly increasing, finite ``time``
vector with one entry per frame gives the frame rate.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.devices._frames import frame_indices
from eidors_bridge.devices._matvars import describe, list_variables
from eidors_bridge.devices._recording import EITRecording
from eidors_bridge.devices._registry import DeviceFormat, check_values, register_format
from eidors_bridge.errors import FormatError
from eidors_bridge.mat.matfile import read_plain
from eidors_bridge.mat.structs import data_from_struct, eidors_type
from eidors_bridge.types import Data, StructArray

__all__ = ["find_data", "read"]


def _is_data_array(v: Any) -> bool:
    return (
        isinstance(v, StructArray)
        and len(v) > 0
        and all(eidors_type(r) == "data" for r in v.records)
    )


def find_data(variables: dict[str, Any]) -> dict[str, Any]:
    """The EIDORS data structs among plain .mat variables: name -> struct or struct array."""
    found: dict[str, Any] = {}
    for name, v in variables.items():
        if eidors_type(v) == "data" or _is_data_array(v):
            found[name] = v
        elif isinstance(v, dict) and eidors_type(v) is None:
            for key, w in v.items():
                if eidors_type(w) == "data" or _is_data_array(w):
                    found[f"{name}.{key}"] = w
    return found


def _as_matrix(data: Data, where: str) -> np.ndarray:
    meas = np.asarray(data.meas)
    if meas.ndim == 1:
        meas = meas[:, None]
    if meas.ndim != 2 or not (np.issubdtype(meas.dtype, np.number)):
        raise FormatError(f"{where}.meas must be a numeric (n_meas, n_frames) matrix")
    return meas


def _frames_of(value: Any, where: str) -> tuple[np.ndarray, dict[str, Any], str]:
    if isinstance(value, StructArray):
        parts = [data_from_struct(r, f"{where}({i + 1})") for i, r in enumerate(value.records)]
        mats = [_as_matrix(d, where) for d in parts]
        rows = {m.shape[0] for m in mats}
        if len(rows) != 1:
            raise FormatError(f"{where}: the data structs have different numbers of rows {rows}")
        return np.concatenate(mats, axis=1), {}, parts[0].name
    d = data_from_struct(value, where)
    return _as_matrix(d, where), dict(d.extra), d.name


def _frame_rate(extra: dict[str, Any], n_frames: int) -> float | None:
    t = np.asarray(extra.get("time", np.nan), dtype=float).ravel()
    if n_frames < 2 or t.size != n_frames or not np.isfinite(t).all():
        return None
    dt = np.diff(t)
    return float(1.0 / np.median(dt)) if np.all(dt > 0) else None


def _sniff(path: Path) -> bool:
    try:
        return any(cls == "struct" for _, cls in list_variables(path).values())
    except FormatError:
        return False


def read(
    path: str | Path,
    frames: Any = None,
    *,
    variable: str | None = None,
    allow_truncated: bool = False,
) -> EITRecording:
    """Read an EIDORS data struct from a .mat file.

    Parameters
    ----------
    path : str or Path
        The .mat file.
    frames : selection, optional
        Frames (columns of ``meas``) to read; all by default.
    variable : str, optional
        The struct's variable name (``'vi'``, or ``'ref.vi'`` one level down); needed when
        the file holds several.
    allow_truncated : bool
        Not used.

    Returns
    -------
    EITRecording
        ``frames`` = ``meas`` (n_meas, n_frames); ``n_elec`` and ``meas_select`` None.

    Raises
    ------
    FormatError
        No data struct in the file, ``variable`` missing or ambiguous, frames out of range.
    """
    path = Path(path)
    listing = list_variables(path)
    found = find_data(read_plain(path))
    if not found:
        raise FormatError(
            f"{path} holds no EIDORS data struct (type='data'); it has: {describe(listing)}"
        )
    names = ", ".join(found)
    if variable is None:
        if len(found) > 1:
            first = next(iter(found))
            raise FormatError(
                f"{path.name} holds several EIDORS data structs: {names}; choose one with "
                f"variable={first!r} (on the command line {path.name}#{first})"
            )
        variable = next(iter(found))
    if variable not in found:
        raise FormatError(f"{path.name} has no EIDORS data struct {variable!r}; it has: {names}")
    meas, extra, name = _frames_of(found[variable], variable)
    idx = frame_indices(frames, meas.shape[1], f"{path.name}#{variable}")
    check_values(np.abs(meas[:, idx]), path, "EIDORS data", np.inf)
    return EITRecording(
        frames=meas[:, idx],
        meas_select=None,
        n_elec=None,
        frame_rate=_frame_rate(extra, meas.shape[1]),
        device="EIDORS data struct",
        format="eidors-data",
        source=f"{path}#{variable}",
        frame_index=idx,
        electrode_order="Not stored in EIDORS data structs; see the model the data belongs to.",
        notes=(
            f"EIDORS data {name!r}: meas as stored (volt for simulated data). The protocol "
            "is not in the file: take stimulation and meas_select from the model."
        ),
        meta={"variable": variable, "name": name, "extra": extra},
    )


register_format(
    DeviceFormat("eidors-data", (".mat",), "EIDORS data structs (type='data')", read, _sniff)
)
