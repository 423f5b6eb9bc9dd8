"""Regional indices of a tidal image or an inflation: the weighted median, the global
inhomogeneity index (Zhao 2009) and the regional ventilation delay (Muders 2012)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["global_inhomogeneity", "regional_delay", "weighted_median"]


def weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """Median of ``x`` with weights ``w`` (the smallest value holding half the weight).

    Examples
    --------
    >>> weighted_median(np.array([1.0, 2.0, 10.0]), np.array([1.0, 1.0, 5.0]))
    10.0
    >>> weighted_median(np.array([3.0, 1.0, 2.0]), np.ones(3))
    2.0
    """
    x = np.asarray(x, dtype=float).ravel()
    w = np.asarray(w, dtype=float).ravel()
    keep = w > 0
    if not keep.any():
        raise ValueError("weighted median of no weight")
    x, w = x[keep], w[keep]
    order = np.argsort(x, kind="stable")
    cw = np.cumsum(w[order])
    return float(x[order][np.searchsorted(cw, 0.5 * cw[-1])])


def global_inhomogeneity(tidal_dz: np.ndarray, lung_w: np.ndarray) -> float | None:
    """Global inhomogeneity index of a tidal image over the lung (Zhao 2009).

    Parameters
    ----------
    tidal_dz : ndarray of shape (n_cells,)
        Tidal impedance change (positive = ventilated).
    lung_w : ndarray of shape (n_cells,)
        Lung weights (volume x lung fraction).

    Returns
    -------
    float or None
        None when the lungs hold no net tidal change.

    Examples
    --------
    >>> global_inhomogeneity(np.ones(4), np.ones(4))
    0.0
    >>> global_inhomogeneity(np.array([0.0, 0.0, 2.0, 2.0]), np.ones(4))
    1.0
    """
    t = np.asarray(tidal_dz, dtype=float)
    lw = np.asarray(lung_w, dtype=float)
    total = float((lw * t).sum())
    if not lw.any() or total <= 0:
        return None
    med = weighted_median(t, lw)
    return float((lw * np.abs(t - med)).sum() / total)


def _first_crossing(rel: np.ndarray, level: float) -> np.ndarray:
    """Fractional frame (per row) where ``rel`` first reaches ``level``."""
    above = rel >= level
    k = np.argmax(above, axis=1)
    rows = np.arange(rel.shape[0])
    prev = np.maximum(k - 1, 0)
    a, b = rel[rows, prev], rel[rows, k]
    frac = np.where((k > 0) & (b > a), (level - a) / np.where(b > a, b - a, 1.0), 0.0)
    return np.where(k > 0, k - 1 + frac, 0.0)


def regional_delay(
    dz: np.ndarray,
    start: int,
    end: int,
    lung_w: np.ndarray,
    *,
    level: float = 0.4,
    silent: float = 0.1,
) -> dict[str, Any]:
    """Regional ventilation delay of the lung cells over one inflation (Muders 2012).

    Parameters
    ----------
    dz : ndarray of shape (n_cells, n_frames)
        Impedance change per cell and frame.
    start, end : int
        Frames of the start (global minimum) and end (global maximum) of the inflation.
    lung_w : ndarray of shape (n_cells,)
        Lung weights; cells with less than ``silent`` of the largest cell change over the
        inflation are left out (no ventilation, no delay).
    level : float
        Share of the cell's maximal change that defines its arrival time.
    silent : float

    Returns
    -------
    dict
        ``rvd`` (per cell, % of the inflation time; -1 for the cells left out),
        ``mean_pct``, ``rvdi_pct`` (weighted SD; None without a ventilated cell), ``cells``.

    Examples
    --------
    >>> t = np.linspace(0, 1, 11)
    >>> dz = np.stack([t, np.clip(2 * t - 1, 0, None)])
    >>> r = regional_delay(dz, 0, 10, np.ones(2))
    >>> r["rvd"].round(1).tolist()
    [40.0, 70.0]
    """
    if end - start < 2:
        raise ValueError("an inflation needs at least 3 frames")
    seg = np.asarray(dz[:, start : end + 1], dtype=float)
    rise = seg - seg[:, :1]
    amp = rise.max(axis=1)
    lw = np.asarray(lung_w, dtype=float)
    top = float(amp[lw > 0].max()) if (lw > 0).any() else 0.0
    use = (lw > 0) & (amp > silent * top) & (amp > 0)
    rvd = np.full(seg.shape[0], -1.0)
    if use.any():
        rel = rise[use] / amp[use, None]
        rvd[use] = 100.0 * _first_crossing(rel, level) / (end - start)
    if not use.any():
        return {"rvd": rvd, "mean_pct": None, "rvdi_pct": None, "cells": 0}
    ww = lw[use]
    m = float((ww * rvd[use]).sum() / ww.sum())
    sd = float(np.sqrt((ww * (rvd[use] - m) ** 2).sum() / ww.sum()))
    return {"rvd": rvd, "mean_pct": m, "rvdi_pct": sd, "cells": int(use.sum())}
