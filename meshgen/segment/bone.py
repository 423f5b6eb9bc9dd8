"""Bone: the paper's quantile threshold, grown into trabecular bone, guarded against contrast.

The paper thresholds at the 0.96 quantile (here: of the body voxels' HU over the whole
volume), fills holes and removes isolated voxels. On a contrast-enhanced CT that
quantile (~350 HU) also takes the blood in the heart and aorta, and it misses most
trabecular bone (~150-300 HU). So, beyond the paper:

- **guard**: bone must lie within ``guard_mm`` of cortical bone: thin shells above
  ``cortex_hu``, which blood does not reach (iodinated blood is ~250-550 HU); a thick
  bright blob (a vein full of undiluted contrast) is not cortex;
- **hysteresis**: from the quantile-threshold voxels, bone grows into voxels above
  ``low_hu`` (trabecular bone, partial-volume cortex) that touch them;
- **mediastinum**: a piece lying almost wholly between the two lungs is contrast in the
  heart or great vessels (or a calcification), not bone; vertebrae and sternum reach
  outside that region;
- holes are filled slice by slice (marrow), pieces below ``min_ml`` dropped.

Components and holes are decided on the coarse grid ("any bone in the block"), the
voxels themselves come from the CT's own grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage as ndi

from meshgen.segment.morph import (
    block_reduce_xy,
    component_sizes,
    disk_morph_xy,
    fill_holes_inplane,
    mask_box,
    upsample_xy,
)

__all__ = ["BonePieces", "bone_from_pieces", "bone_mask", "bone_pieces"]

_CONN26 = ndi.generate_binary_structure(3, 3)


@dataclass(frozen=True)
class BonePieces:
    """Bone before the pieces are judged (:func:`bone_pieces`).

    Attributes
    ----------
    bone : ndarray of bool, shape of the CT
        Bone of every seeded piece, holes filled: what :func:`bone_from_pieces` returns
        when it drops no piece (it then clears the dropped pieces' blocks).
    filled_c : ndarray of bool, coarse grid
        Coarse blocks holding candidates of seeded pieces, in-slice holes filled.
    labels_c : ndarray of int, coarse grid
        The pieces of ``filled_c`` (26-connected), numbered 1..``n_pieces``.
    n_pieces : int
    threshold : float
        The quantile threshold in HU (NaN for an empty body).
    """

    bone: np.ndarray
    filled_c: np.ndarray
    labels_c: np.ndarray
    n_pieces: int
    threshold: float


def bone_mask(
    hu: np.ndarray,
    body: np.ndarray,
    body_c: np.ndarray,
    f: int,
    sp_c: np.ndarray,
    *,
    quantile: float = 0.96,
    cortex_hu: float | None = 700.0,
    guard_mm: float = 6.0,
    low_hu: float | None = 150.0,
    min_ml: float = 0.1,
    max_hole_mm2: float = 2500.0,
    thick_mm: float = 3.0,
    lungs_c: tuple[np.ndarray, np.ndarray] | None = None,
    mediastinal_fraction: float = 0.8,
) -> tuple[np.ndarray, float]:
    """Bone on the CT grid.

    Parameters
    ----------
    hu : ndarray of shape (nx, ny, nz)
        CT numbers on the CT grid.
    body, body_c : ndarray of bool
        Body on the CT grid and on the coarse grid (``f`` x ``f`` in-plane blocks).
    f : int
        Coarse factor; ``sp_c`` the coarse spacing (mm).
    quantile : float
        Quantile of the body voxels' HU taken as the bone threshold (paper: 0.96).
    cortex_hu, guard_mm : float
        Guard against contrast-filled vessels (``cortex_hu=None`` switches it off).
    thick_mm : float
        Bright regions thicker than about twice this (in-plane) are contrast, not cortex.
    lungs_c : (right, left) coarse masks, optional
        With them, a bone piece of which more than ``mediastinal_fraction`` lies between
        the lungs (row by row, in the mediastinum) is dropped.
    low_hu : float or None
        Hysteresis floor; ``None`` keeps the plain quantile threshold.
    min_ml : float
        Smallest bone piece kept.
    max_hole_mm2 : float
        Largest in-slice hole filled (a vertebral body's marrow, not a rib ring).

    Returns
    -------
    bone : ndarray of bool of shape (nx, ny, nz)
    threshold : float
        The quantile threshold in HU.
    """
    pieces = bone_pieces(
        hu, body, body_c, f, sp_c, quantile=quantile, cortex_hu=cortex_hu, guard_mm=guard_mm,
        low_hu=low_hu, max_hole_mm2=max_hole_mm2, thick_mm=thick_mm,
    )  # fmt: skip
    return bone_from_pieces(
        pieces, f, sp_c, min_ml=min_ml, lungs_c=lungs_c, mediastinal_fraction=mediastinal_fraction
    )


def bone_pieces(
    hu: np.ndarray,
    body: np.ndarray,
    body_c: np.ndarray,
    f: int,
    sp_c: np.ndarray,
    *,
    quantile: float = 0.96,
    cortex_hu: float | None = 700.0,
    guard_mm: float = 6.0,
    low_hu: float | None = 150.0,
    max_hole_mm2: float = 2500.0,
    thick_mm: float = 3.0,
) -> BonePieces:
    """The first part of :func:`bone_mask`: what needs neither lungs nor airways.

    Threshold, cortex guard, hysteresis and hole filling; it needs only the body, so the
    segmentation computes it in a forked child while it finds the lungs. Parameters as in
    :func:`bone_mask`.

    Returns
    -------
    BonePieces
    """
    shape = hu.shape
    sub = hu[::2, ::2][body[::2, ::2]]
    if sub.size == 0:
        empty_c = np.zeros(body_c.shape, dtype=bool)
        no_labels = np.zeros(body_c.shape, dtype=np.int32)
        return BonePieces(np.zeros(shape, dtype=bool), empty_c, no_labels, 0, float("nan"))
    t_bone = float(np.quantile(sub, quantile))
    lo = t_bone if low_hu is None else min(low_hu, t_bone)
    cand = (hu > lo) & body
    if cortex_hu is not None:
        top = max(cortex_hu, t_bone)
        bright_c = ((block_reduce_xy(hu, f, "max") if f > 1 else hu) > top) & body_c
        # cortex is a thin shell; a thick bright blob is contrast (a filled vein or
        # chamber): what survives an in-plane opening of ~3 mm radius is no cortex
        r_thick = max(1.0, thick_mm / min(sp_c[0], sp_c[1]))
        opened = disk_morph_xy(disk_morph_xy(bright_c, r_thick, erode=True), r_thick, erode=False)
        cortex_c = bright_c & ~opened
        near = disk_morph_xy(cortex_c, guard_mm / min(sp_c[0], sp_c[1]), erode=False)
        rz = max(1, round(guard_mm / sp_c[2]))
        near = ndi.maximum_filter1d(near.view(np.uint8), 2 * rz + 1, axis=2).view(bool)
        cand &= upsample_xy(near, f, shape)
    any_c = block_reduce_xy(cand, f, "any") if f > 1 else cand
    # hysteresis on the coarse grid: keep candidate pieces that hold quantile-bone voxels
    seeds_c = block_reduce_xy(cand & (hu > t_bone), f, "any") if f > 1 else cand & (hu > t_bone)
    lab, n = ndi.label(any_c, structure=_CONN26)
    if n:
        has_seed = np.zeros(n + 1, dtype=bool)
        has_seed[np.unique(lab[seeds_c])] = True
        has_seed[0] = False
        any_c = has_seed[lab]
    filled_c = fill_holes_inplane(any_c, max_hole_mm2 / (sp_c[0] * sp_c[1]))
    # the voxels of every piece are made here, in the segmentation's forked child, which
    # has time to spare; the caller, waiting on the lungs, only clears dropped pieces
    if f == 1:
        bone = filled_c
    else:
        bone = cand & upsample_xy(filled_c, f, shape)
        bone |= upsample_xy(filled_c & ~any_c, f, shape)
    lab_f, n_f = ndi.label(filled_c, structure=_CONN26)
    return BonePieces(bone, filled_c, lab_f, int(n_f), t_bone)


def bone_from_pieces(
    pieces: BonePieces,
    f: int,
    sp_c: np.ndarray,
    *,
    min_ml: float = 0.1,
    lungs_c: tuple[np.ndarray, np.ndarray] | None = None,
    mediastinal_fraction: float = 0.8,
) -> tuple[np.ndarray, float]:
    """The second part of :func:`bone_mask`: small and mediastinal pieces dropped.

    Parameters as in :func:`bone_mask`; ``pieces`` from :func:`bone_pieces`, whose
    ``bone`` becomes the result (the dropped pieces cleared in it, in place).

    Returns
    -------
    bone : ndarray of bool of shape (nx, ny, nz)
    threshold : float
    """
    t_bone = pieces.threshold
    if np.isnan(t_bone):
        return np.zeros(pieces.bone.shape, dtype=bool), t_bone
    lab, n = pieces.labels_c, pieces.n_pieces
    if not n:
        return pieces.bone, t_bone
    sizes = component_sizes(lab, n)
    drop = sizes * (float(np.prod(sp_c)) / 1000.0) < min_ml
    if lungs_c is not None:
        # a piece lying (almost) wholly between the lungs is a contrast-filled heart
        # chamber or vessel, or a calcification; spine and sternum reach outside
        med = _between_lungs(*lungs_c)
        inside = ndi.sum_labels(med, lab, np.arange(n + 1)) / np.maximum(sizes, 1)
        drop |= inside > mediastinal_fraction
    drop[0] = False
    if not drop.any():
        return pieces.bone, t_bone
    dropped_c = drop[lab]
    if f == 1:
        return pieces.bone & ~dropped_c, t_bone
    # the bone of a piece lies in its blocks: clear them, on their box only
    bone = pieces.bone
    box_c = mask_box(dropped_c)
    assert box_c is not None  # a dropped piece has blocks
    box = tuple(
        slice(b.start * k, min(b.stop * k, size))
        for b, k, size in zip(box_c, (f, f, 1), bone.shape, strict=True)
    )
    bone[box] &= ~upsample_xy(dropped_c[box_c], f, bone[box].shape)
    return bone, t_bone


def _between_lungs(right: np.ndarray, left: np.ndarray) -> np.ndarray:
    """Voxels between the two lungs along ``i`` (left-right), in rows holding both."""
    if not (right.any() and left.any()):
        return np.zeros_like(right)
    n = right.shape[0]
    ii = np.arange(n)[:, None, None]
    w_r, w_l = right.sum(axis=(1, 2)), left.sum(axis=(1, 2))
    if np.average(np.arange(n), weights=w_r) < np.average(np.arange(n), weights=w_l):
        right, left = left, right  # i grows towards the patient's left on this grid
    lo = np.where(left, ii, -1).max(axis=0)  # inner edge of the lung at low i
    hi = np.where(right, ii, n).min(axis=0)  # inner edge of the lung at high i
    return (ii > lo[None]) & (ii < hi[None]) & (lo[None] >= 0) & (hi[None] < n)
