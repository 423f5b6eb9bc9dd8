"""Plain values read from a ``.mat`` file, as the struct converters need them.

One home for the small coercions that :mod:`~eidors_bridge.mat.electrode_struct`,
:mod:`~eidors_bridge.mat.fwd_struct` and :mod:`~eidors_bridge.mat.structs` all apply to
field values: sparse or dense numbers as an array, MATLAB char arrays as ``str``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from eidors_bridge.errors import FormatError

__all__ = ["dense_array", "mat_string"]


def dense_array(value: Any) -> np.ndarray:
    """A field value as a dense array (scipy sparse matrices are expanded).

    Parameters
    ----------
    value : array-like or scipy sparse matrix
        A numeric field as the readers return it.

    Returns
    -------
    ndarray

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> dense_array(sp.eye(2, format="csc")).tolist()
    [[1.0, 0.0], [0.0, 1.0]]
    >>> dense_array([1, 2]).tolist()
    [1, 2]
    """
    return value.toarray() if sp.issparse(value) else np.asarray(value)


def mat_string(value: Any, where: str) -> str:
    """A char field as ``str`` (a ``str`` as is, a unicode array joined).

    Parameters
    ----------
    value : str or ndarray of unicode
        The field as the readers return it.
    where : str
        The field's name for the error message, e.g. ``"fwd_model.name"``.

    Returns
    -------
    str

    Raises
    ------
    FormatError
        ``value`` is not text.

    Examples
    --------
    >>> import numpy as np
    >>> mat_string(np.array(["ab", "c"]), "x.name")
    'abc'
    >>> mat_string(3, "x.name")
    Traceback (most recent call last):
    ...
    eidors_bridge.errors.FormatError: x.name must be a string (char), got int
    """
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray) and value.dtype.kind == "U":
        return "".join(value.ravel().tolist())
    raise FormatError(f"{where} must be a string (char), got {type(value).__name__}")
