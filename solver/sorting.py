"""Sorting helpers for non-negative integer keys (solver and mesh code share them)."""

from __future__ import annotations

import numpy as np

__all__ = [
    "is_permutation",
    "run_starts",
    "sorted_unique",
    "sorted_with_order",
    "stable_argsort",
    "unique_inverse",
]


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


def _int_keys(keys: np.ndarray) -> np.ndarray:
    """``keys`` flat, as int32 (kept: the packing widens them) or int64."""
    keys = np.asarray(keys).ravel()
    return keys if keys.dtype == np.int32 else keys.astype(np.int64, copy=False)


def stable_argsort(keys: np.ndarray, key_bound: int) -> np.ndarray:
    """Stable sorting permutation of non-negative integer keys below ``key_bound``.

    Packs key and position into one int64 and sorts values, which numpy does with SIMD
    several times faster than ``np.argsort``; falls back to ``np.argsort`` when the pair
    does not fit in 63 bits.

    Examples
    --------
    >>> stable_argsort(np.array([5, 1, 5, 0]), 6).tolist()
    [3, 1, 0, 2]
    """
    keys = _int_keys(keys)
    n = keys.size
    shift = max(int(n - 1).bit_length(), 1)
    if int(max(key_bound, 1) - 1).bit_length() + shift > 63:
        return np.argsort(keys, kind="stable")
    packed = np.left_shift(keys, shift, dtype=np.int64)  # one new array; the rest in place
    packed |= np.arange(n, dtype=np.int64)
    packed.sort()
    packed &= (1 << shift) - 1
    return packed


def sorted_with_order(keys: np.ndarray, key_bound: int) -> tuple[np.ndarray, np.ndarray]:
    """Sorted non-negative int keys below ``key_bound`` and their stable sorting permutation.

    As :func:`stable_argsort`, but the sorted keys come out of the packed values too (no
    random-access gather of the keys).

    Examples
    --------
    >>> s, order = sorted_with_order(np.array([5, 1, 5, 0]), 6)
    >>> s.tolist(), order.tolist()
    ([0, 1, 5, 5], [3, 1, 0, 2])
    """
    keys = _int_keys(keys)
    n = keys.size
    shift = max(int(n - 1).bit_length(), 1)
    if int(max(key_bound, 1) - 1).bit_length() + shift > 63:
        order = np.argsort(keys, kind="stable")
        return keys[order], order
    packed = np.left_shift(keys, shift, dtype=np.int64)
    packed |= np.arange(n, dtype=np.int64)
    packed.sort()
    sk = packed >> shift
    order = packed
    order &= (1 << shift) - 1
    return sk, order


def run_starts(sorted_keys: np.ndarray) -> np.ndarray:
    """Whether each entry of a sorted array differs from the one before (the first: True).

    Examples
    --------
    >>> run_starts(np.array([0, 1, 1, 4])).tolist()
    [True, True, False, True]
    """
    new = np.empty(sorted_keys.size, dtype=bool)
    if sorted_keys.size:
        new[0] = True
        np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new[1:])
    return new


def unique_inverse(keys: np.ndarray, key_bound: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(keys, return_inverse=True)`` for non-negative int keys below ``key_bound``.

    Examples
    --------
    >>> u, inv = unique_inverse(np.array([5, 1, 5, 0]), 6)
    >>> u.tolist(), inv.tolist()
    ([0, 1, 5], [2, 1, 2, 0])
    """
    sk, order = sorted_with_order(keys, key_bound)
    new = run_starts(sk)
    inv = np.empty(sk.size, dtype=np.int64)
    inv[order] = np.cumsum(new) - 1
    return sk[new], inv


def is_permutation(order: np.ndarray, n: int) -> bool:
    """Whether ``order`` holds each of ``0 .. n-1`` exactly once (integer-valued floats,
    as a ``.mat`` file may store them, count).

    Examples
    --------
    >>> is_permutation(np.array([2.0, 0.0, 1.0]), 3), is_permutation(np.array([0, 0, 1]), 3)
    (True, False)
    """
    order = np.asarray(order).ravel()
    if order.size != n or (order.dtype.kind not in "iuf") or n == 0:
        return order.size == n == 0
    if order.dtype.kind == "f" and not np.all(order == np.round(order)):
        return False
    if order.min() < 0 or order.max() >= n:
        return False
    return bool(np.all(np.bincount(order.astype(np.int64), minlength=n) == 1))
