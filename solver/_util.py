"""Small array helpers shared by the solver modules."""

from __future__ import annotations

import numpy as np

__all__ = ["sorted_unique"]


def sorted_unique(a: np.ndarray) -> np.ndarray:
    """Sorted unique values of an integer array.

    Same result as ``np.unique(a)``, but always sort-based: numpy 2.3+ switched
    ``np.unique`` to hashing, which is 50-100 times slower on large int64 arrays.

    Examples
    --------
    >>> sorted_unique(np.array([3, 1, 3, 2])).tolist()
    [1, 2, 3]
    """
    s = np.sort(np.asarray(a).ravel())
    if s.size == 0:
        return s
    keep = np.empty(s.size, dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]
