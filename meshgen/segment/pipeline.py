"""Thorax segmentation of a chest CT: body, right/left lung, bone, airways.

Follows the paper's section 3.1, in 3D and with its known gaps closed:

1. **Thresholds.** Ridler–Calvard (isodata) per axial slice, checked against a global
   one and smoothed along ``k`` (no slice-to-slice flicker).
2. **Body.** Dense voxels (``HU > T_k``); the patient table and mattress are cut off by
   an in-plane opening and keeping the largest 3D component; the background is every
   non-body component touching the in-plane border of the volume, the body is the rest
   (the paper's "inverted, holes filled"; :mod:`meshgen.segment.body`). Only the four
   side faces count as border, so a CT that starts or ends inside the lungs keeps them
   enclosed.
3. **Lungs and airways.** The enclosed low-density components large enough to be lungs
   (a stomach or bowel gas bubble is not: too small or pure air); the trachea is found in
   the top slices and grown at strict thresholds with leak control
   (:mod:`meshgen.segment.airway`); what remains is split into right and left
   (:mod:`meshgen.segment.lungs`), its small in-slice holes filled (vessels, nodules,
   intrapulmonary bronchi; not the diaphragm dome a lung base rings) and closed in-plane
   (juxtapleural vessels). The lung surface sits at the HU halfway between parenchyma
   and soft tissue.
4. **Bone.** The paper's 0.96 quantile threshold, taken over the **body voxels** of the
   whole volume, grown into trabecular bone, kept near thin cortical shells so
   contrast-filled heart and vessels are mostly not bone (:mod:`meshgen.segment.bone`),
   holes filled slice by slice, isolated bits removed.

Topology decisions run on a coarse grid (about ``coarse_mm`` in-plane, block means);
the boundaries are then refined on the CT's own grid in a one-coarse-voxel band, which
keeps a 512x512x133 CT to a few seconds.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage as ndi

from meshgen import labels as L
from meshgen.errors import SegmentationError
from meshgen.segment.airway import find_trachea_seeds, grow_airways
from meshgen.segment.body import body_mask, coarse_body, coarse_grid, validate_ct
from meshgen.segment.bone import bone_mask
from meshgen.segment.lungs import assign_leftovers, lung_boundary_hu, smooth_lung, split_lungs
from meshgen.segment.morph import (
    CONN6,
    component_sizes,
    refine_band,
    upsample_xy,
)
from meshgen.segment.threshold import HU_MAX, HU_MIN, ct_thresholds
from meshgen.types import Volume

log = logging.getLogger(__name__)

__all__ = ["SegmentationResult", "body_mask", "label_volumes_ml", "segment_ct"]


@dataclass(frozen=True)
class SegmentationResult:
    """Output of :func:`segment_ct`.

    Attributes
    ----------
    labels : Volume
        uint8 labels on the CT grid (:mod:`meshgen.labels`: 0 outside, 1 soft tissue,
        2 right lung, 3 left lung, 4 bone, 5 airways).
    volumes_ml : dict
        Volume per label name in mL.
    thresholds : dict
        Every threshold found (HU): per-slice and global isodata, bone, airway.
    timings : dict
        Seconds per stage.
    info : dict
        How the lungs were split, airway seed slice, coarse factor, ...
    """

    labels: Volume
    volumes_ml: dict[str, float]
    thresholds: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


def label_volumes_ml(labels: Volume) -> dict[str, float]:
    """Volume in mL of every label of :mod:`meshgen.labels` in ``labels``."""
    data = np.asarray(labels.data)
    # one comparison per label: cheaper than bincount, which casts every voxel to intp
    return {
        name: round(float(np.count_nonzero(data == v)) * labels.voxel_volume_ml, 3)
        for v, name in L.NAMES.items()
    }


class _Clock:
    def __init__(self) -> None:
        self.t = time.perf_counter()
        self.times: dict[str, float] = {}

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.times[stage] = round(now - self.t, 3)
        log.info("segment: %-10s %.2f s", stage, now - self.t)
        self.t = now


def segment_ct(
    volume: Volume,
    *,
    coarse_mm: float = 2.0,
    table_opening_mm: float = 4.0,
    min_body_ml: float = 100.0,
    min_lung_ml: float = 30.0,
    slice_smoothing: int = 5,
    max_hole_mm2: float = 600.0,
    lung_midpoint: bool = True,
    lung_closing_mm: float = 4.0,
    airways: bool = True,
    intrapulmonary_airways: bool = False,
    bone_quantile: float = 0.96,
    bone_cortex_hu: float | None = 700.0,
    bone_guard_mm: float = 6.0,
    bone_low_hu: float | None = 150.0,
    min_bone_ml: float = 0.1,
) -> SegmentationResult:
    """Segment a chest CT into outside, soft tissue, right/left lung, bone and airways.

    Parameters
    ----------
    volume : Volume
        CT in HU on a closest-RAS grid (as :func:`meshgen.io.read_ct` returns it), shape
        ``(nx, ny, nz)``; ``k`` is the axial slice index.
    coarse_mm : float
        In-plane voxel size (mm) of the grid on which components are decided.
    table_opening_mm : float
        Radius of the in-plane opening that detaches the table and mattress.
    min_body_ml, min_lung_ml : float
        Smallest body / lung accepted (mL).
    slice_smoothing : int
        Median window (slices) applied to the per-slice thresholds.
    max_hole_mm2 : float
        Largest in-slice hole of a lung that is filled (vessels, bronchi, nodules), mm^2.
    lung_midpoint : bool
        Put the lung surface at the HU halfway between parenchyma and soft tissue
        (partial-volume midpoint of that interface); False keeps the isodata threshold.
    lung_closing_mm : float
        Radius of the in-plane closing of each lung (juxtapleural vessels, nodules).
    airways : bool
        Separate trachea and bronchi (label 5); if False they stay in the lungs.
    intrapulmonary_airways : bool
        Keep airway voxels that lie inside a lung (in-plane) as airway; by default only
        the trachea and the main bronchi outside the lungs are label 5.
    bone_quantile : float
        Quantile of the body voxels' HU used as bone threshold (paper: 0.96).
    bone_cortex_hu : float or None
        Bone must lie within ``bone_guard_mm`` of a voxel above this (cortical bone);
        ``None`` is the paper's plain quantile threshold.
    bone_guard_mm : float
        See ``bone_cortex_hu``.
    bone_low_hu : float or None
        Bone grows from the quantile threshold down to this HU (trabecular bone);
        ``None``: the plain quantile threshold.
    min_bone_ml : float
        Bone pieces smaller than this are removed.

    Returns
    -------
    SegmentationResult

    Raises
    ------
    SegmentationError
        Not 3D, NaNs, constant volume, no body found, no lungs found.

    Examples
    --------
    >>> from meshgen.phantom import make_phantom
    >>> ph = make_phantom(spacing_mm=6.0)
    >>> res = segment_ct(ph.ct)
    >>> sorted(k for k, v in res.volumes_ml.items() if v > 0)
    ['airway', 'bone', 'left_lung', 'outside', 'right_lung', 'soft_tissue']
    """
    clock = _Clock()
    data = validate_ct(volume)
    hu = np.clip(data, HU_MIN, HU_MAX).astype(np.float32, copy=False)
    shape = hu.shape
    sp = volume.spacing
    t_slice, t_global, t_raw = ct_thresholds(hu, slice_smoothing)
    clock.lap("thresholds")

    # ---- coarse grid: block means in-plane, slices kept
    f, hu_c, sp_c, vox_c = coarse_grid(hu, sp, coarse_mm)
    dense_c = hu_c > t_slice[None, None, :]
    clock.lap("coarse")

    # ---- body: drop the table, then everything not reachable from the side faces
    body_c = coarse_body(dense_c, sp_c, vox_c, table_opening_mm, min_body_ml, t_global)
    clock.lap("body")

    # ---- enclosed low-density regions: lungs + airways (+ bowel gas, dropped here)
    low = body_c & ~dense_c
    lab, n = ndi.label(low, structure=CONN6)
    sizes = component_sizes(lab, n).astype(np.float64) * vox_c
    sizes[0] = 0.0
    mean_hu = np.zeros(n + 1)
    if n:
        mean_hu[1:] = ndi.mean(hu_c, lab, np.arange(1, n + 1))
    largest = float(sizes.max()) if n else 0.0
    keep = (sizes >= min_lung_ml) & (sizes >= 0.1 * largest) & (mean_hu > -960.0)
    if n and largest >= min_lung_ml:
        keep[int(np.argmax(sizes))] = True
    keep[0] = False
    if not keep.any():
        raise SegmentationError(
            f"no lungs found: the largest enclosed low-density region is {largest:.1f} mL "
            f"(< {min_lung_ml:g} mL); is this a chest CT?"
        )
    cand = keep[lab]
    # the airways may be walled off from the lungs (thin-slice CT): search all sizable
    # enclosed air, not only the lung candidates
    big_enough = sizes >= 1.0
    big_enough[0] = False
    low_big = big_enough[lab]
    del lab
    clock.lap("candidates")

    # ---- airways
    airway_c = np.zeros_like(cand)
    t_air = None
    seed_k = None
    if airways:
        seeds = find_trachea_seeds(hu_c, low_big, body_c, sp_c)
        grown = [grow_airways(hu_c, low_big, k, m, vox_c) for k, m in seeds]
        if not grown:
            log.warning("no trachea found in the top slices; airways stay in the lungs")
        else:
            best = max(range(len(grown)), key=lambda i: grown[i].volume_ml)
            res = grown[best]
            airway_c, t_air, seed_k = res.mask, res.threshold, res.seed_slice
            log.info("airways: seed slice %d, %.1f mL at %s HU", seed_k, res.volume_ml, t_air)
    clock.lap("airways")

    # ---- right / left lung
    lungs0 = cand & ~ndi.binary_dilation(airway_c, structure=CONN6) if airway_c.any() else cand
    x_of_i = volume.index_to_ras(
        np.c_[
            (np.arange(shape[0] // f + (shape[0] % f > 0)) + 0.5) * f - 0.5,
            np.full(hu_c.shape[0], shape[1] / 2),
            np.full(hu_c.shape[0], shape[2] / 2),
        ]
    )[:, 0]
    bx = np.flatnonzero(body_c.any(axis=(1, 2)))
    body_mid_x = float(x_of_i[(bx[0] + bx[-1]) // 2])
    right_c, left_c, split_info = split_lungs(
        lungs0, hu_c, x_of_i, voxel_ml=vox_c, min_lung_ml=min_lung_ml, body_mid_x=body_mid_x
    )
    if not (right_c.any() or left_c.any()):
        raise SegmentationError(
            f"no lungs found: nothing of at least {min_lung_ml:g} mL is left once the airways "
            "are taken out; is this a chest CT?"
        )
    # leftovers of the enclosed region (airway rim, bits cut off) join what they touch
    right_c, left_c, airway_c = assign_leftovers(cand, right_c, left_c, airway_c)
    # vessels and airways inside a lung are holes in its slices; the dome of the diaphragm
    # ringed by the lung base is a big hole that must stay out
    hole_px = max_hole_mm2 / (sp_c[0] * sp_c[1])
    right_c = smooth_lung(right_c, hole_px, lung_closing_mm / min(sp_c[0], sp_c[1]), body_c)
    left_c = smooth_lung(left_c, hole_px, lung_closing_mm / min(sp_c[0], sp_c[1]), body_c)
    left_c &= ~right_c
    if not intrapulmonary_airways:
        airway_c &= ~(right_c | left_c)
    right_c &= ~airway_c
    left_c &= ~airway_c
    clock.lap("lungs")

    # ---- back to the CT grid: refine boundaries inside a one-coarse-voxel band. The lung
    # surface is a lung/tissue interface, so its partial-volume midpoint is halfway
    # between parenchyma and soft tissue, not the air/tissue isodata threshold
    t_lung = lung_boundary_hu(hu_c, right_c | left_c, body_c & dense_c, t_global, lung_midpoint)
    if f > 1:
        body = refine_band(body_c, lambda b: hu[b] > t_slice[None, None, b[2]], f, shape)
    else:
        body = body_c

    def lung_ok(b):
        return (hu[b] < t_lung) & body[b]

    right = refine_band(right_c, lung_ok, f, shape)
    left = refine_band(left_c, lung_ok, f, shape) & ~right
    if f > 1:
        lungs_c = right_c | left_c

        def airway_ok(b):  # fine boxes from refine_band start on coarse block edges
            bc = (
                slice(b[0].start // f, -(-b[0].stop // f)),
                slice(b[1].start // f, -(-b[1].stop // f)),
                b[2],
            )
            sub = tuple(x.stop - x.start for x in b)
            return lung_ok(b) & ~upsample_xy(lungs_c[bc], f, sub)

        airway = refine_band(airway_c, airway_ok, f, shape)
    else:
        airway = airway_c
    right &= ~airway
    left &= ~airway
    clock.lap("refine")

    # ---- bone
    bone, t_bone = bone_mask(
        hu,
        body,
        body_c,
        f,
        sp_c,
        quantile=bone_quantile,
        cortex_hu=bone_cortex_hu,
        guard_mm=bone_guard_mm,
        low_hu=bone_low_hu,
        min_ml=min_bone_ml,
        lungs_c=(right_c, left_c),
    )
    clock.lap("bone")

    out = np.zeros(shape, dtype=np.uint8)  # later classes win, all inside the body
    out[body] = L.SOFT_TISSUE
    out[bone & body] = L.BONE
    out[right & body] = L.RIGHT_LUNG
    out[left & body] = L.LEFT_LUNG
    out[airway & body] = L.AIRWAY
    labels = Volume(out, volume.affine.copy(), {**volume.meta, "kind": "labels"})
    volumes = label_volumes_ml(labels)
    clock.lap("labels")
    thresholds = {
        "isodata_global_hu": round(t_global, 1),
        "isodata_slice_hu": [round(float(v), 1) for v in t_slice],
        "isodata_slice_raw_hu": [None if not np.isfinite(v) else round(float(v), 1) for v in t_raw],
        "lung_boundary_hu": round(t_lung, 1),
        "bone_hu": round(float(t_bone), 1),
        "bone_quantile": bone_quantile,
        "bone_quantile_of": "body voxels",
        "bone_cortex_hu": bone_cortex_hu,
        "bone_low_hu": bone_low_hu,
        "airway_hu": t_air,
    }
    info = {"coarse_factor": f, "lung_split": split_info, "airway_seed_slice": seed_k}
    log.info(
        "segment: lungs R %.0f mL, L %.0f mL, airways %.1f mL, body %.0f mL, total %.2f s",
        volumes["right_lung"],
        volumes["left_lung"],
        volumes["airway"],
        sum(v for k, v in volumes.items() if k != "outside"),
        sum(clock.times.values()),
    )
    return SegmentationResult(labels, volumes, thresholds, dict(clock.times), info)
