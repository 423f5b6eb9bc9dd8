"""Iterative intermeans (Ridler–Calvard / isodata) thresholds, per slice and global.

The paper (section 3.1) thresholds every slice with Ridler and Calvard's iteration:
start from the mean, split the pixels at ``T``, set ``T`` to the mean of the two class
means, repeat until ``T`` no longer changes. We run it on 1-HU histograms, all slices at
once (one ``bincount``), so the cost does not grow with the number of iterations.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from meshgen.errors import SegmentationError

__all__ = ["ct_thresholds", "isodata_threshold", "slice_thresholds"]

#: CT numbers are clipped to this range before any histogram (the scanner's own range;
#: values below -1024 are out-of-field padding and count as air).
HU_MIN, HU_MAX = -1024, 3071


def _isodata_rows(hist: np.ndarray, values: np.ndarray, max_iter: int = 200) -> np.ndarray:
    """Fixed point of the intermeans iteration for every row of ``hist``.

    ``hist`` is ``(n_rows, n_bins)`` counts at bin values ``values`` (increasing). Returns
    the threshold per row (a value between bins); NaN for an empty or one-valued row.
    """
    hist = np.asarray(hist, dtype=np.float64)
    c0 = np.cumsum(hist, axis=1)
    c1 = np.cumsum(hist * values, axis=1)
    n_tot, s_tot = c0[:, -1], c1[:, -1]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = s_tot / n_tot
    rows = np.arange(hist.shape[0])
    done = ~np.isfinite(t)
    prev = np.full_like(t, np.nan)
    for _ in range(max_iter):
        # class "low" = values <= t
        idx = np.searchsorted(values, np.where(done, values[0], t), side="right") - 1
        idx = np.clip(idx, -1, values.size - 1)
        n_lo = np.where(idx >= 0, c0[rows, np.maximum(idx, 0)], 0.0)
        s_lo = np.where(idx >= 0, c1[rows, np.maximum(idx, 0)], 0.0)
        n_hi, s_hi = n_tot - n_lo, s_tot - s_lo
        ok = (n_lo > 0) & (n_hi > 0) & ~done
        with np.errstate(invalid="ignore", divide="ignore"):
            new = 0.5 * (s_lo / n_lo + s_hi / n_hi)
        # a row whose split empties one class has no second mode: stop it as it is
        done |= ~ok
        new = np.where(ok, new, t)
        # on a discrete histogram the iteration settles or flips between two values
        settled = (np.abs(new - t) < 1e-6) | (np.abs(new - prev) < 1e-6)
        prev, t = t, new
        done |= settled
        if done.all():
            break
    # a row that never split (constant) has no threshold
    t[~np.isfinite(t)] = np.nan
    single = (hist > 0).sum(axis=1) < 2
    t[single] = np.nan
    return t


def isodata_threshold(values: np.ndarray) -> float:
    """Ridler–Calvard threshold of a set of CT numbers (HU, rounded to 1 HU).

    Parameters
    ----------
    values : ndarray
        Any shape; clipped to [-1024, 3071] HU.

    Returns
    -------
    float
        ``T`` with ``T == (mean(v[v <= T]) + mean(v[v > T])) / 2`` up to the 1-HU binning;
        NaN when the values are constant.

    Examples
    --------
    >>> v = np.r_[np.full(100, -1000.0), np.full(100, 40.0)]
    >>> isodata_threshold(v)
    -480.0
    """
    v = np.clip(np.rint(np.asarray(values, dtype=np.float64).ravel()), HU_MIN, HU_MAX)
    hist = np.bincount((v - HU_MIN).astype(np.int64), minlength=HU_MAX - HU_MIN + 1)
    bins = np.arange(HU_MIN, HU_MAX + 1, dtype=np.float64)
    return float(_isodata_rows(hist[None, :], bins)[0])


def slice_thresholds(hu: np.ndarray, *, step: int = 2) -> np.ndarray:
    """Raw per-slice Ridler–Calvard thresholds of a CT, one per axial slice ``k``.

    Parameters
    ----------
    hu : ndarray of shape (nx, ny, nz)
        CT numbers.
    step : int
        Every ``step``-th voxel in ``i`` and ``j`` enters the histograms (the threshold is
        a statistic of ~10^5 pixels per slice; subsampling keeps it exact to ~1 HU).

    Returns
    -------
    ndarray of shape (nz,)
        Threshold in HU per slice; NaN for a constant slice.
    """
    sub = hu[::step, ::step, :]
    nz = sub.shape[2]
    nb = HU_MAX - HU_MIN + 1
    q = np.clip(np.rint(sub), HU_MIN, HU_MAX).astype(np.int64) - HU_MIN
    q += (np.arange(nz, dtype=np.int64) * nb)[None, None, :]
    hist = np.bincount(q.ravel(), minlength=nz * nb).reshape(nz, nb)
    return _isodata_rows(hist, np.arange(HU_MIN, HU_MAX + 1, dtype=np.float64))


def ct_thresholds(hu: np.ndarray, smoothing: int = 5) -> tuple[np.ndarray, float, np.ndarray]:
    """Per-slice thresholds made safe and smooth along ``k``.

    A slice without both air and tissue (all air above the head, all tissue in a
    cropped volume) has a meaningless isodata threshold; it gets the global one. The
    series is then median-filtered over ``smoothing`` slices and kept within 150 HU of
    the global threshold, so the body outline does not flicker from slice to slice.

    Returns
    -------
    thresholds : ndarray of shape (nz,)
        Used per slice (HU, float32).
    global : float
        Isodata threshold of the whole volume.
    raw : ndarray of shape (nz,)
        The plain per-slice isodata thresholds (NaN for a constant slice).

    Raises
    ------
    SegmentationError
        No threshold separates anything (constant volume).
    """
    raw = slice_thresholds(hu)
    t_global = isodata_threshold(hu[::4, ::4, ::2])
    if not np.isfinite(t_global):
        raise SegmentationError("CT has no contrast: no threshold separates air and tissue")
    # a slice without both air and tissue has a meaningless threshold: use the global one
    ok = np.isfinite(raw) & (raw > -800) & (raw < -150)
    t = np.where(ok, raw, t_global)
    if smoothing > 1 and t.size > 2:
        t = ndi.median_filter(t, size=min(smoothing, t.size), mode="nearest")
    t = np.clip(t, t_global - 150.0, t_global + 150.0)
    return t.astype(np.float32), float(t_global), raw
