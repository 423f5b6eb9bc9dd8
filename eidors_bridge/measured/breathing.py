"""The global impedance signal of a recording and the frames of breathing phases.

Air is a poor conductor: on inspiration the lungs' conductivity falls, the transfer
impedances rise, and so do the measured voltages. The *global signal* of a frame is the
mean over channels of each channel's relative change from its own mean over the
recording, ``g(t) = mean_c v_c(t) / mean_t v_c - 1``, so that every channel weighs the
same whatever its size (adjacent readings next to the drive are 100 times larger than
the far ones). End-expiration is a minimum of ``g``, end-inspiration a maximum.

:func:`breath_extrema` finds one trough and one peak per breath: extrema of ``g`` (lightly
smoothed) whose prominence is at least ``min_prominence`` of the signal's 5-95 % range,
troughs and peaks alternating. :func:`select_auto` turns the ``auto-*`` selections of
:mod:`eidors_bridge.measured.protocol` into frame numbers.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.signal import find_peaks

from eidors_bridge.errors import FormatError

__all__ = ["breath_extrema", "global_signal", "select_auto"]

log = logging.getLogger(__name__)


def global_signal(frames: np.ndarray) -> np.ndarray:
    """Global impedance signal of frames (see the module docstring).

    Parameters
    ----------
    frames : ndarray of shape (n_meas, n_frames)
        Measurements (magnitudes of complex data are used). Channels whose mean is zero
        (padding) are ignored.

    Returns
    -------
    ndarray of shape (n_frames,)
        Relative change, dimensionless; rises on inspiration.

    Examples
    --------
    >>> v = np.array([[1.0, 1.1, 0.9], [100.0, 110.0, 90.0]])
    >>> global_signal(v).round(3).tolist()
    [0.0, 0.1, -0.1]
    """
    v = np.abs(np.asarray(frames)) if np.iscomplexobj(frames) else np.asarray(frames, float)
    if v.ndim != 2 or v.shape[1] == 0:
        raise FormatError(f"frames must be (n_meas, n_frames), got shape {v.shape}")
    m = v.mean(axis=1)
    ok = np.abs(m) > 0
    if not ok.any():
        raise FormatError("every measurement is zero: no global signal")
    return (v[ok] / m[ok, None]).mean(axis=0) - 1.0


def breath_extrema(
    g: np.ndarray,
    *,
    min_prominence: float = 0.3,
    smooth: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """End-expiration (troughs) and end-inspiration (peaks) frames of a global signal.

    Parameters
    ----------
    g : ndarray of shape (n_frames,)
    min_prominence : float
        Minimum prominence of an extremum as a share of the 5-95 % range of ``g``.
    smooth : int
        Width (frames) of the moving average applied first; 1 for none.

    Returns
    -------
    troughs, peaks : ndarray of int64
        0-based frame numbers in time order; troughs and peaks alternate.

    Examples
    --------
    >>> t = np.arange(100)
    >>> tr, pk = breath_extrema(np.sin(2 * np.pi * t / 20))
    >>> tr.tolist(), pk.tolist()[:2]
    ([15, 35, 55, 75, 95], [5, 25])
    """
    g = np.asarray(g, dtype=float).ravel()
    if g.size < 3:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    s = uniform_filter1d(g, size=max(1, int(smooth)), mode="nearest") if smooth > 1 else g
    lo, hi = np.percentile(s, [5, 95])
    prom = max(float(min_prominence) * float(hi - lo), 1e-12)
    peaks, _ = find_peaks(s, prominence=prom)
    troughs, _ = find_peaks(-s, prominence=prom)
    # keep them alternating: of two like extrema in a row keep the more extreme one
    ev = sorted([(int(i), 1) for i in peaks] + [(int(i), -1) for i in troughs])
    out: list[tuple[int, int]] = []
    for i, kind in ev:
        if out and out[-1][1] == kind:
            j = out[-1][0]
            if (kind == 1 and s[i] > s[j]) or (kind == -1 and s[i] < s[j]):
                out[-1] = (i, kind)
            continue
        out.append((i, kind))
    tr = np.array([i for i, k in out if k == -1], dtype=np.int64)
    pk = np.array([i for i, k in out if k == 1], dtype=np.int64)
    return tr, pk


def select_auto(
    g: np.ndarray, auto: str, count: int | None = None, *, what: str = "recording"
) -> np.ndarray:
    """Frames of an automatic selection.

    Parameters
    ----------
    g : ndarray of shape (n_frames,)
        Global signal (:func:`global_signal`).
    auto : {"auto-min", "auto-max", "auto-ee", "auto-ei"}
        ``auto-min`` / ``auto-max``: the ``count`` frames of lowest / highest global
        impedance (default 5 % of the frames, at least 1) in time order; ``auto-ee`` /
        ``auto-ei``: one end-expiration / end-inspiration frame per breath.
    count : int, optional
    what : str
        Name of the recording, for messages.

    Returns
    -------
    ndarray of int64

    Raises
    ------
    FormatError
        No breath found for ``auto-ee``/``auto-ei``, or more frames asked than there are.

    Examples
    --------
    >>> select_auto(np.array([3.0, 1.0, 2.0, 0.5]), "auto-min", 2).tolist()
    [1, 3]
    """
    g = np.asarray(g, dtype=float).ravel()
    n = g.size
    if auto in ("auto-min", "auto-max"):
        k = max(1, round(0.05 * n)) if count is None else int(count)
        if k > n:
            raise FormatError(f"{auto}={k}: {what} has only {n} frames")
        order = np.argsort(g if auto == "auto-min" else -g, kind="stable")
        return np.sort(order[:k]).astype(np.int64)
    if auto in ("auto-ee", "auto-ei"):
        tr, pk = breath_extrema(g)
        idx = tr if auto == "auto-ee" else pk
        if idx.size == 0:
            raise FormatError(
                f"{auto}: no breath found in the global signal of {what} ({n} frames); use "
                "auto-min / auto-max or explicit frames"
            )
        return idx
    raise FormatError(
        f"automatic selection {auto!r} is none of auto-min, auto-max, auto-ee, auto-ei"
    )
