"""What a .mat file holds (names, sizes, classes) without loading it, and loading one
plain numeric variable; shared by the .mat-based device formats.

Reading EIDORS structs is :mod:`eidors_bridge.mat`'s job; this module only lists
variables and loads plain numeric arrays, for the data sets stored as bare matrices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.io

from eidors_bridge.devices._registry import foreign_kind
from eidors_bridge.errors import FormatError

__all__ = ["describe", "list_variables", "load_numeric"]

_HDF5 = b"\x89HDF\r\n\x1a\n"


def _is_v73(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(520)
    return head[:8] == _HDF5 or head[512:520] == _HDF5


def list_variables(path: Path) -> dict[str, tuple[tuple[int, ...], str]]:
    """Variable name -> (MATLAB size, MATLAB class) of a v5/v7/v7.3 .mat file.

    Raises
    ------
    FormatError
        When the file is not a .mat file.
    """
    path = Path(path)
    try:
        if _is_v73(path):
            import h5py

            with h5py.File(path, "r") as f:
                out = {}
                for name, obj in f.items():
                    if name.startswith("#"):
                        continue
                    cls = obj.attrs.get("MATLAB_class", b"struct")
                    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
                    shape = tuple(reversed(obj.shape)) if hasattr(obj, "shape") else (1, 1)
                    out[name] = (shape, cls)
                return out
        return {name: (tuple(shape), cls) for name, shape, cls in scipy.io.whosmat(path)}
    except Exception as exc:  # scipy and h5py raise many kinds on foreign files
        kind = foreign_kind(path)
        what = kind or "not a MATLAB .mat file"
        raise FormatError(f"{path} is {what} ({type(exc).__name__}: {exc})") from None


def load_numeric(path: Path, name: str) -> np.ndarray:
    """One numeric variable as a 2-D array (MATLAB orientation).

    Raises
    ------
    FormatError
        When the variable is missing or not numeric.
    """
    path = Path(path)
    try:
        if _is_v73(path):
            import h5py

            with h5py.File(path, "r") as f:
                ds = f[name]
                arr = np.asarray(ds[()])
                if arr.dtype.names and {"real", "imag"} <= set(arr.dtype.names):
                    arr = arr["real"] + 1j * arr["imag"]
                arr = arr.T
        else:
            arr = scipy.io.loadmat(path, variable_names=[name])[name]
    except (KeyError, ValueError, OSError, TypeError) as exc:
        raise FormatError(
            f"{path}: cannot read variable {name!r} ({exc}); the file is truncated or corrupt"
        ) from None
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise FormatError(f"{path}: variable {name!r} is {arr.dtype}, not a numeric matrix")
    return np.atleast_2d(arr)


def describe(variables: dict[str, tuple[tuple[int, ...], str]]) -> str:
    """``'a (3x4 double), b (1x1 struct)'`` for messages."""
    return (
        ", ".join(
            f"{n} ({'x'.join(str(s) for s in shape)} {cls})"
            for n, (shape, cls) in variables.items()
        )
        or "no variables"
    )
