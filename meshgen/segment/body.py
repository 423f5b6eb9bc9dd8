"""Input checks, the coarse grid and the body mask shared by :mod:`meshgen.segment`.

The body is the paper's "inverted, holes filled" thresholded image, in 3D: dense voxels
(``HU > T_k``, the per-slice isodata threshold); an in-plane opening and the largest 3D
component cut off the patient table and mattress; the background is every non-body
component touching the four side faces of the volume (not the top and bottom slabs, so
lungs cut by the first or last slice stay enclosed); the body is all the rest.
"""

from __future__ import annotations

import logging

import numpy as np

from meshgen.errors import SegmentationError
from meshgen.segment.morph import (
    block_reduce_xy,
    border_components,
    disk_morph_xy,
    largest_component,
    refine_band,
)
from meshgen.segment.threshold import HU_MAX, HU_MIN, ct_thresholds
from meshgen.types import Volume

log = logging.getLogger(__name__)

__all__ = ["body_mask", "coarse_body", "coarse_grid", "validate_ct"]


def validate_ct(volume: Volume) -> np.ndarray:
    """The voxel array of a CT fit to segment; raises :class:`SegmentationError` if not."""
    data = np.asarray(volume.data)
    if data.ndim != 3:
        raise SegmentationError(f"CT must be 3D, got shape {data.shape}")
    if min(data.shape) < 2 or data.shape[0] < 8 or data.shape[1] < 8:
        raise SegmentationError(f"CT of shape {data.shape} is too small to segment")
    if not (np.issubdtype(data.dtype, np.number) and not np.iscomplexobj(data)):
        raise SegmentationError(f"CT voxels must be real numbers, got {data.dtype}")
    lo, hi = float(data.min()), float(data.max())
    # a NaN anywhere makes the minimum NaN, an infinity the minimum or maximum infinite:
    # the voxels are counted only then (one pass fewer over a finite CT)
    if np.issubdtype(data.dtype, np.floating) and not (np.isfinite(lo) and np.isfinite(hi)):
        n_bad = int(np.count_nonzero(~np.isfinite(data)))
        raise SegmentationError(
            f"CT has {n_bad} NaN/infinite voxels; replace them (e.g. with -1024 HU)"
        )
    if lo == hi:
        raise SegmentationError(f"CT is constant ({lo:g} everywhere): nothing to segment")
    if lo > -500:
        log.warning(
            "CT minimum is %g: values do not look like Hounsfield units (air is -1000); "
            "was the rescale intercept applied?",
            lo,
        )
    return data


def coarse_grid(hu: np.ndarray, sp: np.ndarray, coarse_mm: float):
    """Coarse factor, block-mean CT, coarse spacing and voxel volume (mL)."""
    f = max(1, round(coarse_mm / max(min(sp[0], sp[1]), 1e-6)))
    hu_c = block_reduce_xy(hu, f, "mean")
    sp_c = np.array([sp[0] * f, sp[1] * f, sp[2]])
    return f, hu_c, sp_c, float(np.prod(sp_c)) / 1000.0


def coarse_body(dense_c, sp_c, vox_c, opening_mm, min_body_ml, t_global) -> np.ndarray:
    """Body on the coarse grid: largest opened dense component, holes filled."""
    r_open = opening_mm / min(sp_c[0], sp_c[1])
    core = largest_component(disk_morph_xy(dense_c, r_open, erode=True))
    body_dense = dense_c & disk_morph_xy(core, r_open + 1, erode=False)
    body_ml = float(body_dense.sum()) * vox_c
    if body_ml < min_body_ml:
        raise SegmentationError(
            f"no body found: the largest dense region is {body_ml:.1f} mL "
            f"(< {min_body_ml:g} mL) at threshold ~{t_global:.0f} HU; is this a CT in HU?"
        )
    return ~border_components(~body_dense)


def body_mask(
    volume: Volume,
    *,
    coarse_mm: float = 2.0,
    table_opening_mm: float = 4.0,
    min_body_ml: float = 100.0,
    slice_smoothing: int = 5,
) -> np.ndarray:
    """The body (everything inside the skin, table excluded) as a boolean mask.

    The first stages of :func:`meshgen.segment.segment_ct` only: per-slice isodata threshold, table
    removal, background = non-body reachable from the side faces.

    Parameters
    ----------
    volume : Volume
        CT in HU, shape ``(nx, ny, nz)``.

    Returns
    -------
    ndarray of bool of shape (nx, ny, nz)

    Raises
    ------
    SegmentationError
        Bad input or no body found.
    """
    data = validate_ct(volume)
    hu = np.clip(data, HU_MIN, HU_MAX).astype(np.float32, copy=False)
    t_slice, t_global, _ = ct_thresholds(hu, slice_smoothing)
    f, hu_c, sp_c, vox_c = coarse_grid(hu, volume.spacing, coarse_mm)
    dense_c = hu_c > t_slice[None, None, :]
    body_c = coarse_body(dense_c, sp_c, vox_c, table_opening_mm, min_body_ml, t_global)
    if f == 1:
        return body_c
    return refine_band(body_c, hu > t_slice[None, None, :], f, hu.shape)
