"""Cropping and resampling of volumes (CT with linear interpolation, labels by vote).

- :func:`crop_to_mask` / :func:`crop_to_body`: the smallest box holding the body (or any
  mask), plus a margin in mm;
- :func:`keep_every`: the paper's reduction, keeping every ``k``-th voxel in ``x``/``y``;
- :func:`resample`: onto a grid of given spacing (mm) over the same extent; CT values
  trilinearly, labels by nearest neighbour or by majority over each new voxel's footprint.

Every function returns a new :class:`~meshgen.types.Volume` whose affine still maps its
voxel indices to the same RAS millimetres.

>>> import numpy as np
>>> from meshgen.types import Volume
>>> v = Volume(np.arange(64.0).reshape(4, 4, 4), np.eye(4))
>>> keep_every(v, 2).shape, keep_every(v, 2).spacing.tolist()
((2, 2, 4), [2.0, 2.0, 1.0])
>>> float(resample(v, 2.0).data[1, 1, 1]), float(v.data[2, 2, 2])
(42.0, 42.0)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import ndimage as ndi

from meshgen.errors import SegmentationError
from meshgen.segment.body import body_mask
from meshgen.types import Volume

__all__ = ["crop_to_body", "crop_to_mask", "keep_every", "resample"]


def _translate(affine: np.ndarray, ijk0) -> np.ndarray:
    out = affine.copy()
    out[:3, 3] = affine[:3, :3] @ np.asarray(ijk0, dtype=np.float64) + affine[:3, 3]
    return out


def crop_to_mask(volume: Volume, mask: np.ndarray, margin_mm: float = 10.0) -> Volume:
    """Crop ``volume`` to the bounding box of ``mask`` grown by ``margin_mm``.

    Parameters
    ----------
    volume : Volume
        Any volume, shape ``(nx, ny, nz)``.
    mask : ndarray of bool, same shape
        What must stay inside the box.
    margin_mm : float
        Extra room on every side (clipped at the volume's edge).

    Raises
    ------
    SegmentationError
        ``mask`` is empty or has the wrong shape.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != volume.shape:
        raise SegmentationError(f"mask shape {mask.shape} differs from volume {volume.shape}")
    if not mask.any():
        raise SegmentationError("cannot crop to an empty mask")
    lo, hi = [], []
    for ax in range(3):
        idx = np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax)))
        m = int(np.ceil(margin_mm / volume.spacing[ax]))
        lo.append(max(0, int(idx[0]) - m))
        hi.append(min(volume.shape[ax], int(idx[-1]) + 1 + m))
    sl = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    meta = {**volume.meta, "crop_origin_ijk": lo}
    return Volume(np.ascontiguousarray(volume.data[sl]), _translate(volume.affine, lo), meta)


def crop_to_body(volume: Volume, margin_mm: float = 10.0) -> Volume:
    """Crop a CT to the smallest box holding the body (table excluded) plus a margin.

    The body is :func:`meshgen.segment.body_mask`. For a label volume use
    ``crop_to_mask(labels, labels.data > 0)``.
    """

    return crop_to_mask(volume, body_mask(volume), margin_mm)


def keep_every(volume: Volume, k: int) -> Volume:
    """Keep every ``k``-th voxel along ``i`` and ``j`` (the paper's in-plane reduction).

    Plain subsampling, no averaging, as in the paper (512 -> 171 with ``k = 3``); fine for
    labels too. Voxel ``(0, 0, kz)`` stays where it was.
    """
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    k = int(k)
    aff = volume.affine.copy()
    aff[:3, 0] *= k
    aff[:3, 1] *= k
    data = np.ascontiguousarray(volume.data[::k, ::k, :])
    return Volume(data, aff, {**volume.meta, "keep_every": k})


def _axis_weights(n_old: int, n_new: int, ratio: float):
    pos = np.arange(n_new) * ratio
    i0 = np.clip(np.floor(pos).astype(np.int64), 0, n_old - 1)
    i1 = np.minimum(i0 + 1, n_old - 1)
    w = (pos - i0).astype(np.float32)
    return pos, i0, i1, w


def _linear(a: np.ndarray, new_shape, ratios) -> np.ndarray:
    out = a.astype(np.float32, copy=False)
    for ax in range(3):  # separable: trilinear = three 1D linear passes
        _, i0, i1, w = _axis_weights(out.shape[ax], new_shape[ax], ratios[ax])
        shp = [1, 1, 1]
        shp[ax] = -1
        w = w.reshape(shp)
        out = np.take(out, i0, axis=ax) * (1 - w) + np.take(out, i1, axis=ax) * w
    return out


def resample(
    volume: Volume,
    spacing_mm: float | Sequence[float],
    *,
    kind: str = "ct",
    method: str | None = None,
) -> Volume:
    """Resample onto a grid of spacing ``spacing_mm`` covering the same extent.

    The first voxel centre stays; the new grid has ``floor((n - 1) * s / s_new) + 1``
    voxels along each axis, so it never reaches outside the old one.

    Parameters
    ----------
    volume : Volume
        CT (HU) or labels, shape ``(nx, ny, nz)``.
    spacing_mm : float or sequence of 3 floats
        New voxel size in mm.
    kind : {"ct", "labels"}
        ``"ct"`` interpolates linearly (float32 out); ``"labels"`` keeps label values.
    method : {"linear", "nearest", "majority"}, optional
        Default ``"linear"`` for CT and ``"majority"`` for labels: each new voxel takes
        the label covering most of its footprint (a box of the new voxel's size), which
        keeps thin structures better than nearest neighbour when downsampling.

    Returns
    -------
    Volume
    """
    new_sp = np.broadcast_to(np.asarray(spacing_mm, dtype=np.float64), (3,)).copy()
    if not np.all(np.isfinite(new_sp)) or np.any(new_sp <= 0):
        raise ValueError(f"spacing_mm must be positive, got {spacing_mm!r}")
    if kind not in ("ct", "labels"):
        raise ValueError(f"kind must be 'ct' or 'labels', got {kind!r}")
    method = method or ("linear" if kind == "ct" else "majority")
    if method not in ("linear", "nearest", "majority"):
        raise ValueError(f"method must be linear, nearest or majority, got {method!r}")
    old_sp = volume.spacing
    ratios = new_sp / old_sp  # new step in old voxels
    new_shape = tuple(
        int(np.floor((n - 1) / r + 1e-9)) + 1 for n, r in zip(volume.shape, ratios, strict=True)
    )
    data = np.asarray(volume.data)
    if method == "linear":
        out = _linear(data, new_shape, ratios)
        if kind == "labels":
            out = np.rint(out).astype(data.dtype)
    elif method == "nearest":
        out = data
        for ax in range(3):
            pos = np.rint(np.arange(new_shape[ax]) * ratios[ax]).astype(np.int64)
            out = np.take(out, np.clip(pos, 0, data.shape[ax] - 1), axis=ax)
    else:
        values = np.unique(data)
        size = [max(1, round(r)) for r in ratios]
        best = np.full(new_shape, -1.0, dtype=np.float32)
        out = np.zeros(new_shape, dtype=data.dtype)
        for v in values:  # loop over the few label values, not voxels
            frac = ndi.uniform_filter((data == v).astype(np.float32), size=size, mode="nearest")
            frac = _linear(frac, new_shape, ratios)
            win = frac > best
            out[win] = v
            best[win] = frac[win]
    aff = volume.affine.copy()
    aff[:3, :3] = volume.affine[:3, :3] * (new_sp / old_sp)
    return Volume(np.ascontiguousarray(out), aff, {**volume.meta, "resampled_mm": new_sp.tolist()})
