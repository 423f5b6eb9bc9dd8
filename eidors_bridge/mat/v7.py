"""MATLAB v5/v7 .mat files through :mod:`scipy.io`, in the bridge's plain-value form.

The plain-value form is what :mod:`eidors_bridge.mat` works with, for v5/v7 and v7.3
alike:

=====================  ===============================================================
MATLAB                 Python
=====================  ===============================================================
1×1 struct             ``dict`` (field order kept)
other struct array     :class:`~eidors_bridge.types.StructArray`
cell                   ``numpy`` object array (2-D, MATLAB shape)
char row / ``''``      ``str``
1×1 numeric/logical    ``numpy`` scalar of the same class (``np.float64``, ``np.uint8``)
n×1 numeric/logical    1-D ``numpy`` array
other numeric          ``numpy`` array in MATLAB shape
sparse                 ``scipy.sparse.csc_matrix``
=====================  ===============================================================

Writing reverses the table (1-D arrays become columns), so read → write → read returns
identical values. ``scipy`` reads MATLAB ``logical`` as ``uint8``; fields known to be
logical (``meas_select``) are turned back into ``bool`` by :mod:`eidors_bridge.mat.structs`.
"""

from __future__ import annotations

import io
import numbers
import os
import struct
import zlib
from typing import Any

import numpy as np
import scipy.io as sio
import scipy.sparse as sp

from eidors_bridge.errors import FormatError
from eidors_bridge.mat.bounds import check_v5, decompression_limit
from eidors_bridge.types import StructArray

__all__ = ["from_scipy", "load", "plain_value", "save"]


def from_scipy(x: Any) -> Any:
    """One value as returned by ``scipy.io.loadmat`` (record structs) in plain-value form."""
    if sp.issparse(x):
        return sp.csc_matrix(x)
    if not isinstance(x, np.ndarray):
        return x
    if x.dtype.names is not None:
        fields = x.dtype.names
        recs = [{f: from_scipy(el[f]) for f in fields} for el in x.ravel(order="F")]
        if x.shape == (1, 1):
            return recs[0]
        return StructArray(fields, recs, x.shape)
    if x.dtype == object:
        if x.shape == (1, 1) and x[0, 0] is None:
            return {}  # struct() without fields
        out = np.empty(x.shape, dtype=object)
        for idx in np.ndindex(x.shape):
            out[idx] = from_scipy(x[idx])
        return out
    if x.dtype.kind == "U":
        if x.shape == (1,):
            return str(x[0])
        if x.size == 0:
            return ""
        return x
    return squeeze_numeric(x)


def squeeze_numeric(x: np.ndarray) -> Any:
    """MATLAB 1×1 → numpy scalar, n×1 → 1-D; anything else unchanged."""
    if x.ndim == 2 and x.shape == (1, 1):
        return x[0, 0]
    if x.ndim == 2 and x.shape[1] == 1 and x.shape[0] != 0:
        return x[:, 0]
    return x


def load(path: str, max_bytes: int | None = None) -> dict[str, Any]:
    """All variables of a v5/v7 file in plain-value form, in file order.

    Parameters
    ----------
    path : str
        The file.
    max_bytes : int, optional
        Total bytes its compressed variables may inflate to (default
        :func:`~eidors_bridge.mat.bounds.decompression_limit` of the file size).

    Raises
    ------
    FormatError
        A variable inflating beyond its declared size or the limit (checked before scipy
        reads anything, as scipy cannot bound it), or a truncated file.
    """
    with open(path, "rb") as fh:
        check_v5(fh, path, decompression_limit(os.fstat(fh.fileno()).st_size, max_bytes))
        fh.seek(0)
        # the same open file: what scipy reads is what was checked
        raw = sio.loadmat(
            fh, squeeze_me=False, struct_as_record=True, chars_as_strings=True, mat_dtype=False
        )
    return {k: from_scipy(v) for k, v in raw.items() if not k.startswith("__")}


def plain_value(v: Any, where: str) -> Any:
    """Coerce a user value to the plain-value form (Python numbers become MATLAB doubles).

    Raises
    ------
    FormatError
        When the value has no MATLAB equivalent; ``where`` names it.
    """
    if v is None:
        return np.zeros((0, 0))
    if isinstance(v, (dict, StructArray, str, np.ndarray)) or sp.issparse(v):
        return v
    if isinstance(v, (bool, np.bool_)):
        return np.bool_(v)
    if isinstance(v, np.generic):
        return v
    if isinstance(v, numbers.Integral | numbers.Real):
        return np.float64(v)
    if isinstance(v, numbers.Complex):
        return np.complex128(v)
    if isinstance(v, (list, tuple)):
        if all(isinstance(e, (numbers.Number, np.generic)) for e in v) and v:
            return np.asarray(
                v, dtype=np.float64 if not any(isinstance(e, complex) for e in v) else np.complex128
            )
        cell = np.empty((1, len(v)), dtype=object)
        for i, e in enumerate(v):
            cell[0, i] = plain_value(e, f"{where}{{{i + 1}}}")
        return cell
    raise FormatError(f"{where}: cannot store a {type(v).__name__} in a .mat file")


def _to_scipy(v: Any, where: str) -> Any:
    v = plain_value(v, where)
    if isinstance(v, dict):
        out = {}
        for k, val in v.items():
            _check_field_name(k, where)
            out[k] = _to_scipy(val, f"{where}.{k}")
        return out
    if isinstance(v, StructArray):
        for f in v.fields:
            _check_field_name(f, where)
        arr = np.empty(v.shape, dtype=[(f, object) for f in v.fields])
        for i, rec in enumerate(v.records):
            idx = np.unravel_index(i, v.shape, order="F")
            for f in v.fields:
                arr[idx][f] = _to_scipy(rec[f], f"{where}({i + 1}).{f}")
        return arr
    if isinstance(v, np.ndarray) and v.dtype == object:
        out = np.empty(v.shape, dtype=object)
        for idx in np.ndindex(v.shape):
            out[idx] = _to_scipy(v[idx], f"{where}{{{idx}}}")
        return out
    if sp.issparse(v):
        return sp.csc_matrix(v)
    if isinstance(v, np.generic):
        return np.asarray(v).reshape(1, 1)
    return v


def _check_field_name(name: Any, where: str) -> None:
    if not (isinstance(name, str) and name.isidentifier() and not name.startswith("_")):
        raise FormatError(
            f"{where}: {name!r} is not a valid MATLAB field name (letters, digits and "
            "underscores, starting with a letter)"
        )
    if len(name) > 63:
        raise FormatError(f"{where}: field name {name!r} is longer than MATLAB's 63 characters")


#: zlib level of the compressed variables: scipy's fixed default (6) took 1.0 s on a 55 k-tet
#: ``inv_model``, level 1 a third of that for a file about 15 % larger.
ZLIB_LEVEL = 1

_MI_COMPRESSED = 15  # MAT-file data type of a zlib-compressed element


def _compress_elements(raw: bytes, level: int) -> bytes:
    """An uncompressed v5 file as written by scipy, with each top-level element compressed.

    This is what ``savemat(do_compression=True)`` writes (one ``miCOMPRESSED`` element per
    variable), at a chosen zlib level: scipy has no option for it.
    """
    order = "<" if raw[126:128] == b"IM" else ">"
    tag = struct.Struct(order + "II")
    parts, pos = [raw[:128]], 128
    while pos < len(raw):
        _, nbytes = tag.unpack_from(raw, pos)
        end = pos + 8 + nbytes
        if end > len(raw):
            raise FormatError(f"internal: element at byte {pos} overruns the written file")
        packed = zlib.compress(raw[pos:end], level)
        parts += [tag.pack(_MI_COMPRESSED, len(packed)), packed]
        pos = end + (-nbytes % 8)  # uncompressed elements are padded to 8 bytes
    return b"".join(parts)


def save(path: str, variables: dict[str, Any], level: int = ZLIB_LEVEL) -> None:
    """Write plain-value variables to a compressed v7 file at ``path`` (not atomic).

    ``level``: zlib level of each variable (0-9; 6 is what ``scipy.io.savemat`` uses).
    """
    out = {}
    for k, v in variables.items():
        _check_field_name(k, "variable")
        out[k] = _to_scipy(v, k)
    buf = io.BytesIO()
    sio.savemat(buf, out, format="5", do_compression=False, oned_as="column", long_field_names=True)
    with open(path, "wb") as fh:
        fh.write(_compress_elements(buf.getvalue(), level))
