"""Breath and inflation timing of a global signal: end-expiration / end-inspiration pairs
and the slow inflation the RVD needs."""

from __future__ import annotations

import numpy as np

from eidors_bridge.measured.breathing import breath_extrema
from eidors_bridge.measured.clinical.definitions import MIN_INFLATION_FRAMES

__all__ = ["breath_pairs", "breath_timing", "leading_trough", "slow_inflation"]


def breath_pairs(troughs: np.ndarray, peaks: np.ndarray) -> np.ndarray:
    """(end-expiration, end-inspiration) frame pairs: each trough with the next peak.

    Parameters
    ----------
    troughs, peaks : ndarray of int

    Returns
    -------
    ndarray of shape (n_breaths, 2), int64

    Examples
    --------
    >>> breath_pairs(np.array([2, 10, 18]), np.array([0, 6, 14])).tolist()
    [[2, 6], [10, 14]]
    """
    tr = np.sort(np.asarray(troughs, dtype=np.int64))
    pk = np.sort(np.asarray(peaks, dtype=np.int64))
    if tr.size == 0 or pk.size == 0:
        return np.zeros((0, 2), np.int64)
    j = np.searchsorted(pk, tr, side="right")
    ok = j < pk.size
    nxt = np.append(tr[1:], np.iinfo(np.int64).max)
    ok &= np.where(ok, pk[np.minimum(j, pk.size - 1)] < nxt, False)
    return np.stack([tr[ok], pk[j[ok]]], axis=1)


def leading_trough(
    g: np.ndarray, troughs: np.ndarray, peaks: np.ndarray, *, min_prominence: float = 0.3
) -> np.ndarray:
    """``troughs`` with the end-expiration before the first peak when the recording starts
    in expiration's pause (a trough at the first frames is no local minimum of the signal,
    so a one-breath recording would have no breath).

    The added trough is the lowest frame before the first peak, kept if the peak rises
    above it by ``min_prominence`` of the signal's 5-95 % range (the rule of
    :func:`eidors_bridge.measured.breathing.breath_extrema`).

    Examples
    --------
    >>> g = np.r_[0.0, 0.0, 0.5, 1.0, 0.5, 0.1, 0.2]
    >>> leading_trough(g, np.array([5]), np.array([3])).tolist()
    [0, 5]
    """
    tr = np.asarray(troughs, dtype=np.int64)
    pk = np.asarray(peaks, dtype=np.int64)
    if pk.size == 0 or pk[0] == 0 or (tr.size and tr.min() < pk[0]):
        return tr
    g = np.asarray(g, dtype=float)
    j = int(np.argmin(g[: pk[0]]))
    lo, hi = np.percentile(g, [5, 95])
    if g[pk[0]] - g[j] < min_prominence * (hi - lo):
        return tr
    return np.sort(np.r_[j, tr]).astype(np.int64)


def slow_inflation(
    g: np.ndarray, times: np.ndarray | None, *, min_inflation_s: float = 3.0
) -> tuple[tuple[int, int] | None, str]:
    """The largest rise of the global signal, if it is a slow inflation.

    Parameters
    ----------
    g : ndarray of shape (n_frames,)
        Global signal (rises on inspiration).
    times : ndarray of shape (n_frames,) or None
        Seconds (None: the frame rate is unknown).
    min_inflation_s : float
        Shortest inflation counted as slow.

    Returns
    -------
    (start, end) or None, reason
        Frames of the (last) global minimum before the global maximum and of that maximum.

    Examples
    --------
    >>> g = np.r_[np.zeros(3), np.linspace(0, 1, 60), np.ones(3)]
    >>> slow_inflation(g, np.arange(66) / 10.0)[0]
    (3, 62)
    """
    g = np.asarray(g, dtype=float)
    if times is None:
        return None, "the frame rate is unknown, so no inflation time"
    end = int(np.argmax(g))
    # the last frame at the minimum: a pause at end-expiration is not part of the inflation
    start = end - int(np.argmin(g[end::-1]))
    dur = float(times[end] - times[start])
    if end - start + 1 < MIN_INFLATION_FRAMES:
        return None, (
            f"the largest rise of the global signal spans {end - start + 1} frames "
            f"(< {MIN_INFLATION_FRAMES}): no slow inflation"
        )
    if dur < min_inflation_s:
        return None, (
            f"the largest rise of the global signal lasts {dur:.2f} s (< {min_inflation_s:g} s):"
            " no slow inflation"
        )
    return (start, end), ""


def breath_timing(
    g: np.ndarray,
    times: np.ndarray | None,
    troughs: np.ndarray | None,
    peaks: np.ndarray | None,
    contiguous: bool,
    min_inflation_s: float,
) -> tuple[np.ndarray, tuple[int, int] | None, str]:
    """Breath pairs and the slow inflation of a global signal.

    Parameters
    ----------
    g : ndarray of shape (n_frames,)
        Global signal.
    times : ndarray of shape (n_frames,) or None
        Seconds of the frames.
    troughs, peaks : ndarray of int or None
        End-expirations / end-inspirations (None: found in ``g``).
    contiguous : bool
        The frames follow each other in the recording.
    min_inflation_s : float
        Shortest slow inflation, s.

    Returns
    -------
    pairs : ndarray of shape (n_breaths, 2)
    inflation : (int, int) or None
    why : str
        Why there is no inflation ("" when there is one).
    """
    pairs = np.zeros((0, 2), np.int64)
    if not (contiguous and g.size >= 3):
        return pairs, None, "the data frames are not one contiguous run"
    if troughs is None or peaks is None:
        troughs, peaks = breath_extrema(g)
    pairs = breath_pairs(leading_trough(g, troughs, peaks), peaks)
    t = None if times is None else np.asarray(times, dtype=float).ravel()
    infl, why = slow_inflation(g, t, min_inflation_s=min_inflation_s)
    return pairs, infl, why
