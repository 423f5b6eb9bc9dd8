"""Trachea and main bronchi: seed in the top slices, region growing with leak control.

The airway lumen is air (~-1000 HU) while lung parenchyma is ~-850 HU, so a strict
threshold grown from a seed in the trachea follows the airway tree and stays out of the
lungs, until the threshold gets loose enough to "leak" through a bronchial wall into the
parenchyma: the grown volume then jumps. We raise the threshold in steps and keep the
last one before such a jump.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import ndimage as ndi
from skimage.segmentation import flood

log = logging.getLogger(__name__)

__all__ = ["AirwayResult", "find_trachea_seeds", "grow_airways"]


@dataclass(frozen=True)
class AirwayResult:
    """Grown airway mask and how it was found."""

    mask: np.ndarray
    threshold: float | None
    seed_slice: int | None
    volume_ml: float
    steps: list[tuple[float, float]]  # (threshold HU, grown volume mL) per step


def find_trachea_seeds(
    hu: np.ndarray,
    low: np.ndarray,
    body: np.ndarray,
    spacing: np.ndarray,
    *,
    air_hu: float = -900.0,
    search_mm: float = 80.0,
    min_diam_mm: float = 6.0,
    max_diam_mm: float = 32.0,
    max_offset: float = 0.12,
    max_candidates: int = 3,
) -> list[tuple[int, np.ndarray]]:
    """Candidate trachea cross-sections: small, central air blobs in the top slices.

    Parameters
    ----------
    hu : ndarray of shape (nx, ny, nz)
        CT numbers (a coarse grid is fine).
    low : ndarray of bool, same shape
        Enclosed low-density voxels (lungs, airways, gas).
    body : ndarray of bool, same shape
        The body; its left-right middle is where the trachea is looked for.
    spacing : ndarray of shape (3,)
        Voxel size in mm.
    air_hu : float
        A seed blob is made of voxels darker than this (lumen, not parenchyma).
    search_mm : float
        How far below the top of ``low`` to look.
    max_offset : float
        Largest distance of the blob from the body's middle, as a fraction of its width.
    max_candidates : int
        At most this many blobs, darkest first, from the first slice (from the top)
        that has any. Near the carina a main bronchus can look like the trachea: the
        caller grows each and keeps the one that grows into the longest tube.

    Returns
    -------
    list of (k, seed)
        Slice index and boolean in-plane mask of each candidate; empty if none.
    """
    ks = np.flatnonzero(low.any(axis=(0, 1)))
    if ks.size == 0:
        return []
    top = int(ks[-1])
    n_search = max(1, round(search_mm / spacing[2]))
    area_px = spacing[0] * spacing[1]
    a_min = np.pi * (min_diam_mm / 2) ** 2 / area_px
    a_max = np.pi * (max_diam_mm / 2) ** 2 / area_px
    for k in range(top, max(-1, top - n_search), -1):  # loop over slices, top first
        ii = np.flatnonzero(body[:, :, k].any(axis=1))
        if ii.size < 2:
            continue
        x_mid, width = 0.5 * (ii[0] + ii[-1]), float(ii[-1] - ii[0])
        lab, n = ndi.label(low[:, :, k] & (hu[:, :, k] < air_hu))
        if n == 0:
            continue
        idx = np.arange(1, n + 1)
        area = np.bincount(lab.ravel(), minlength=n + 1)[1:]
        cx = np.asarray(ndi.mean(np.indices(lab.shape)[0], lab, idx))
        ok = (area >= a_min) & (area <= a_max) & (np.abs(cx - x_mid) < max_offset * width)
        if ok.any():
            # darkest first: the lumen is air (~-1000 HU), a lung tip seen alone in a
            # slice is parenchyma (~-850 HU)
            dark = np.asarray(ndi.mean(hu[:, :, k], lab, idx))
            picks = idx[ok][np.argsort(dark[ok])][:max_candidates]
            return [(k, lab == p) for p in picks]
    return []


def grow_airways(
    hu: np.ndarray,
    allowed: np.ndarray,
    seed_k: int,
    seed: np.ndarray,
    voxel_ml: float,
    *,
    start_hu: float = -990.0,
    stop_hu: float = -700.0,
    step_hu: float = 10.0,
    leak_ratio: float = 1.5,
    leak_jump_ml: float = 20.0,
    max_ml: float = 250.0,
    backoff_steps: int = 2,
) -> AirwayResult:
    """Grow the airways from ``seed`` at increasing thresholds; stop before a leak.

    Parameters
    ----------
    hu : ndarray of shape (nx, ny, nz)
        CT numbers.
    allowed : ndarray of bool
        Where the airways may go (enclosed low-density voxels).
    seed_k, seed : int, ndarray of bool of shape (nx, ny)
        Seed slice and in-plane seed mask from :func:`find_trachea_seed`.
    voxel_ml : float
        Volume of one voxel.
    leak_ratio, leak_jump_ml : float
        A step that grows the region ``leak_ratio`` times *and* by more than
        ``leak_jump_ml`` mL is a leak (a leak floods the parenchyma: hundreds of mL at once,
        while a lumen gains a few mL per step as its partial-volume rim joins).
    max_ml : float
        Upper bound for trachea + bronchi; a larger region is a leak too.
    backoff_steps : int
        Steps to step back from a detected leak: the last steps before a big leak often
        already seep a little into the parenchyma.
    """
    # flood() compares with the seed value: give the seed the lowest value in the image
    # so that "within tolerance" means "below the threshold"
    base = -4096.0
    img = np.where(allowed, hu, 4096.0).astype(np.float32)
    # start from the darkest voxel of the blob: the middle of the lumen, never the
    # parenchyma a blob may have swallowed through a partial-volume wall
    sl = np.where(seed, hu[:, :, seed_k], np.inf)
    i0, j0 = np.unravel_index(int(np.argmin(sl)), sl.shape)
    s = (int(i0), int(j0), int(seed_k))
    img[s] = base
    steps: list[tuple[float, float]] = []
    masks: list[np.ndarray] = []
    leaked = False
    prev_v = None
    for t in np.arange(start_hu, stop_hu + 0.5 * step_hu, step_hu):
        grown = flood(img, s, tolerance=float(t - base), connectivity=1)
        v = float(grown.sum() * voxel_ml)
        steps.append((float(t), v))
        jump = prev_v is not None and v > leak_ratio * prev_v and v - prev_v > leak_jump_ml
        if v > max_ml or jump:
            log.debug("airway leak at %.0f HU (%.1f mL after %.1f mL)", t, v, prev_v or 0.0)
            leaked = True
            break
        masks.append(grown)
        prev_v = v
    if leaked:
        masks = masks[: max(1, len(masks) - backoff_steps)]
    if not masks:
        return AirwayResult(np.zeros_like(allowed), None, seed_k, 0.0, steps)
    mask = masks[-1]
    t_best = steps[len(masks) - 1][0]
    return AirwayResult(mask, t_best, seed_k, float(mask.sum() * voxel_ml), steps)
