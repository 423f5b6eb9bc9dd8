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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage as ndi

from meshgen import labels as L
from meshgen.childproc import ForkedCall
from meshgen.errors import SegmentationError
from meshgen.segment.airway import find_trachea_seeds, grow_airways
from meshgen.segment.body import body_mask, coarse_body, coarse_grid, validate_ct
from meshgen.segment.bone import bone_from_pieces, bone_pieces
from meshgen.segment.heart import segment_heart
from meshgen.segment.lungs import assign_leftovers, lung_boundary_hu, smooth_lung, split_lungs
from meshgen.segment.morph import (
    CONN6,
    component_sizes,
    cross_morph,
    mask_box,
    refine_band,
    upsample_xy,
)
from meshgen.segment.threshold import HU_MAX, HU_MIN, ct_thresholds
from meshgen.types import Volume
from solver.threads import start_thread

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


#: Voxels per bincount in :func:`label_volumes_ml`.
_COUNT_SLAB = 1 << 16


def label_volumes_ml(labels: Volume) -> dict[str, float]:
    """Volume in mL of every label of :mod:`meshgen.labels` in ``labels``."""
    flat = np.asarray(labels.data).reshape(-1)
    if flat.dtype != np.uint8:  # other integers: one comparison per label
        counts = {v: np.count_nonzero(flat == v) for v in L.NAMES}
    else:
        # one pass: bincount on slabs of 64 k voxels (each cast to intp stays in cache; one
        # comparison per label costs 1.6x this, a bincount of the whole volume casts 280 MB)
        counts = np.zeros(256, dtype=np.int64)
        for start in range(0, flat.size, _COUNT_SLAB):
            counts += np.bincount(flat[start : start + _COUNT_SLAB], minlength=256)
    return {
        name: round(float(counts[v]) * labels.voxel_volume_ml, 3) for v, name in L.NAMES.items()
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


@dataclass(frozen=True)
class _CoarseGrid:
    """The CT on the grid where components are decided (block means in-plane).

    Attributes
    ----------
    factor : int
        In-plane block size: one coarse voxel is ``factor x factor`` CT voxels.
    hu : ndarray
        Block-mean HU, shape ``(ceil(nx / factor), ceil(ny / factor), nz)``.
    spacing : ndarray of shape (3,)
        Coarse voxel size (mm).
    voxel_ml : float
        Coarse voxel volume (mL).
    dense : ndarray of bool
        Voxels above their slice's isodata threshold.
    """

    factor: int
    hu: np.ndarray
    spacing: np.ndarray
    voxel_ml: float
    dense: np.ndarray


@dataclass(frozen=True)
class _CoarseAirways:
    """Trachea and bronchi on the coarse grid, with the growth threshold and seed slice."""

    mask: np.ndarray
    threshold: float | None = None
    seed_slice: int | None = None


@dataclass(frozen=True)
class _CoarseLungs:
    """Right lung, left lung and airways on the coarse grid, and how the lungs were split."""

    right: np.ndarray
    left: np.ndarray
    airway: np.ndarray
    split_info: dict[str, Any]


@dataclass(frozen=True)
class _FineMasks:
    """Body, lungs and airways on the CT's own grid."""

    body: np.ndarray
    right: np.ndarray
    left: np.ndarray
    airway: np.ndarray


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
    heart: bool = False,
    on_body: Callable[[Volume], Any] | None = None,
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
    heart : bool
        Segment the heart too (label 6, :func:`meshgen.segment.heart.segment_heart`), and
        the ascending aorta and superior vena cava cut from it (label 7, from the carina
        down to the heart); off by default: the paper's model is thorax and lungs.
    on_body : callable, optional
        Called with the body (bool mask on the CT grid, the CT's affine) as soon as it is
        final, to start work that needs the body alone while the lungs and bone are found
        (e.g. :func:`meshgen.surface.extract.start_thorax_mask`): ``labels >= 1`` of the
        result is this mask, voxel for voxel.

    Returns
    -------
    SegmentationResult

    Raises
    ------
    SegmentationError
        Not 3D, NaNs, constant volume, no body found, no lungs found; with ``heart``,
        the heart segmenter's refusals (no mediastinum, heart not covered, implausible
        volume).

    Examples
    --------
    >>> from meshgen.phantom import make_phantom
    >>> ph = make_phantom(spacing_mm=6.0)
    >>> res = segment_ct(ph.ct)
    >>> sorted(k for k, v in res.volumes_ml.items() if v > 0)
    ['airway', 'bone', 'left_lung', 'outside', 'right_lung', 'soft_tissue']
    """
    clock = _Clock()
    hu = np.clip(validate_ct(volume), HU_MIN, HU_MAX).astype(np.float32, copy=False)
    # the block means need no threshold: a thread reduces them (numpy releases the GIL)
    # while this one finds the thresholds, on the core that is otherwise idle here
    block_means = start_thread(coarse_grid, hu, volume.spacing, coarse_mm)
    t_slice, t_global, t_raw = ct_thresholds(hu, slice_smoothing)
    clock.lap("thresholds")
    grid = _coarse_grid(block_means.result(), t_slice)
    clock.lap("coarse")
    # the table goes first, then everything not reachable from the side faces
    body_c = coarse_body(
        grid.dense, grid.spacing, grid.voxel_ml, table_opening_mm, min_body_ml, t_global
    )
    body = _refine_body(hu, t_slice, grid, body_c)
    clock.lap("body")
    # Bone needs only the body: it is found in a forked child while this process finds
    # the lungs and airways (meshgen.childproc: the same voxels as found here), and its
    # mediastinal pieces are dropped once the lungs are known.
    bone_job = ForkedCall(
        bone_pieces,
        hu,
        body,
        body_c,
        grid.factor,
        grid.spacing,
        quantile=bone_quantile,
        cortex_hu=bone_cortex_hu,
        guard_mm=bone_guard_mm,
        low_hu=bone_low_hu,
    )
    if on_body is not None:
        # every label written later lies inside the body (_label_volume; the heart only
        # relabels soft tissue and bone): the body is final here
        on_body(volume.with_data(body, kind="body"))
    cand, low_big = _lung_candidates(grid, body_c, min_lung_ml)
    clock.lap("candidates")
    air = _coarse_airways(grid, cand, low_big, body_c, enabled=airways)
    clock.lap("airways")
    lungs_c = _coarse_lungs(
        volume,
        grid,
        cand,
        body_c,
        air.mask,
        min_lung_ml=min_lung_ml,
        max_hole_mm2=max_hole_mm2,
        lung_closing_mm=lung_closing_mm,
        intrapulmonary_airways=intrapulmonary_airways,
    )
    clock.lap("lungs")
    t_lung = lung_boundary_hu(
        grid.hu, lungs_c.right | lungs_c.left, body_c & grid.dense, t_global, lung_midpoint
    )
    fine = _refine_on_ct_grid(hu, t_lung, grid, body, lungs_c)
    clock.lap("refine")
    bone, t_bone = bone_from_pieces(
        bone_job.result(),
        grid.factor,
        grid.spacing,
        min_ml=min_bone_ml,
        lungs_c=(lungs_c.right, lungs_c.left),
    )
    clock.lap("bone")  # what is left of it once the lungs are done
    labels = _label_volume(volume, fine, bone)
    heart_info = None
    if heart:
        clock.lap("labels")
        res_h = segment_heart(volume.with_data(hu), labels)
        # the heart wins over soft tissue and over the bone threshold's false positives in
        # contrast-filled chambers; lungs and airways are outside it by construction
        lab = labels.data
        lab[res_h.mask & ((lab == L.SOFT_TISSUE) | (lab == L.BONE))] = L.HEART
        if res_h.vessels is not None:
            lab[res_h.vessels & ((lab == L.SOFT_TISSUE) | (lab == L.BONE))] = L.GREAT_VESSELS
        heart_info = res_h.info
        clock.lap("heart")
    volumes = label_volumes_ml(labels)
    clock.lap("volumes" if heart else "labels")
    thresholds = _threshold_record(
        t_global,
        t_slice,
        t_raw,
        t_lung=t_lung,
        t_bone=t_bone,
        t_air=air.threshold,
        bone_quantile=bone_quantile,
        bone_cortex_hu=bone_cortex_hu,
        bone_low_hu=bone_low_hu,
    )
    info = {
        "coarse_factor": grid.factor,
        "lung_split": lungs_c.split_info,
        "airway_seed_slice": air.seed_slice,
    }
    if heart_info is not None:
        info["heart"] = heart_info
    log.info(
        "segment: lungs R %.0f mL, L %.0f mL, airways %.1f mL, body %.0f mL, total %.2f s",
        *(volumes[k] for k in ("right_lung", "left_lung", "airway")),
        sum(v for k, v in volumes.items() if k != "outside"),
        sum(clock.times.values()),
    )
    return SegmentationResult(labels, volumes, thresholds, dict(clock.times), info)


def _coarse_grid(
    block_means: tuple[int, np.ndarray, np.ndarray, float], t_slice: np.ndarray
) -> _CoarseGrid:
    """Block means in-plane (slices kept) and the dense voxels on that grid.

    Parameters
    ----------
    block_means : tuple
        :func:`~meshgen.segment.body.coarse_grid` of the clipped float32 CT: factor,
        block-mean HU, coarse spacing and voxel volume.
    t_slice : ndarray of shape (nz,)
        Isodata threshold per slice (HU).

    Returns
    -------
    _CoarseGrid
    """
    f, hu_c, sp_c, vox_c = block_means
    return _CoarseGrid(f, hu_c, sp_c, vox_c, hu_c > t_slice[None, None, :])


def _lung_candidates(
    grid: _CoarseGrid, body_c: np.ndarray, min_lung_ml: float
) -> tuple[np.ndarray, np.ndarray]:
    """Enclosed low-density regions that may be lungs, and all sizable enclosed air.

    Lungs and airways are the big enclosed low-density components; a bowel or stomach gas
    bubble is dropped for being small or pure air (mean below -960 HU).

    Parameters
    ----------
    grid : _CoarseGrid
    body_c : ndarray of bool
        Body on the coarse grid.
    min_lung_ml : float
        Smallest lung accepted (mL).

    Returns
    -------
    cand : ndarray of bool
        Lung candidates (airways still included).
    low_big : ndarray of bool
        Every enclosed low-density component of at least 1 mL, where the airways are
        searched.

    Raises
    ------
    SegmentationError
        No component is large enough to be a lung.
    """
    low = body_c & ~grid.dense
    lab, n = ndi.label(low, structure=CONN6)
    sizes = component_sizes(lab, n).astype(np.float64) * grid.voxel_ml
    sizes[0] = 0.0
    mean_hu = np.zeros(n + 1)
    if n:
        mean_hu[1:] = ndi.mean(grid.hu, lab, np.arange(1, n + 1))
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
    # the airways may be walled off from the lungs (thin-slice CT): search all sizable
    # enclosed air, not only the lung candidates
    big_enough = sizes >= 1.0
    big_enough[0] = False
    return keep[lab], big_enough[lab]


def _coarse_airways(
    grid: _CoarseGrid, cand: np.ndarray, low_big: np.ndarray, body_c: np.ndarray, *, enabled: bool
) -> _CoarseAirways:
    """Trachea and bronchi grown from seeds in the top slices (the largest growth wins).

    Parameters
    ----------
    grid : _CoarseGrid
    cand : ndarray of bool
        Lung candidates (gives the mask's shape).
    low_big : ndarray of bool
        Sizable enclosed air, where the airways are searched.
    body_c : ndarray of bool
        Body on the coarse grid.
    enabled : bool
        False: no airways (they stay in the lungs).

    Returns
    -------
    _CoarseAirways
        An empty mask when disabled or when no trachea is found.
    """
    none = _CoarseAirways(np.zeros_like(cand))
    if not enabled:
        return none
    seeds = find_trachea_seeds(grid.hu, low_big, body_c, grid.spacing)
    grown = [grow_airways(grid.hu, low_big, k, m, grid.voxel_ml) for k, m in seeds]
    if not grown:
        log.warning("no trachea found in the top slices; airways stay in the lungs")
        return none
    res = grown[max(range(len(grown)), key=lambda i: grown[i].volume_ml)]
    log.info(
        "airways: seed slice %d, %.1f mL at %s HU", res.seed_slice, res.volume_ml, res.threshold
    )
    return _CoarseAirways(res.mask, res.threshold, res.seed_slice)


def _coarse_lungs(
    volume: Volume,
    grid: _CoarseGrid,
    cand: np.ndarray,
    body_c: np.ndarray,
    airway_c: np.ndarray,
    *,
    min_lung_ml: float,
    max_hole_mm2: float,
    lung_closing_mm: float,
    intrapulmonary_airways: bool,
) -> _CoarseLungs:
    """Split the candidates into right and left lung, fill and close them, trim the airways.

    Parameters
    ----------
    volume : Volume
        The CT (its affine tells right from left).
    grid : _CoarseGrid
    cand : ndarray of bool
        Lung candidates, airways included.
    body_c : ndarray of bool
        Body on the coarse grid.
    airway_c : ndarray of bool
        Airways on the coarse grid.
    min_lung_ml, max_hole_mm2, lung_closing_mm, intrapulmonary_airways
        As in :func:`segment_ct`.

    Returns
    -------
    _CoarseLungs

    Raises
    ------
    SegmentationError
        Nothing lung-sized is left once the airways are taken out.
    """
    f, hu_c, sp_c = grid.factor, grid.hu, grid.spacing
    shape = volume.shape
    lungs0 = cand & ~cross_morph(airway_c, erode=False) if airway_c.any() else cand
    # RAS x of every coarse column, taken at the centre of its block of CT voxels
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
        lungs0,
        hu_c,
        x_of_i,
        voxel_ml=grid.voxel_ml,
        min_lung_ml=min_lung_ml,
        body_mid_x=body_mid_x,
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
    return _CoarseLungs(right_c, left_c, airway_c, split_info)


def _refine_body(
    hu: np.ndarray, t_slice: np.ndarray, grid: _CoarseGrid, body_c: np.ndarray
) -> np.ndarray:
    """The body on the CT grid, refined in a one-coarse-voxel band.

    Parameters
    ----------
    hu : ndarray
        CT in HU on its own grid.
    t_slice : ndarray of shape (nz,)
        Isodata threshold per slice (the body's boundary).
    grid : _CoarseGrid
    body_c : ndarray of bool
        Body on the coarse grid.

    Returns
    -------
    ndarray of bool
    """
    if grid.factor == 1:
        return body_c
    return refine_band(body_c, lambda b: hu[b] > t_slice[None, None, b[2]], grid.factor, hu.shape)


def _refine_on_ct_grid(
    hu: np.ndarray,
    t_lung: float,
    grid: _CoarseGrid,
    body: np.ndarray,
    lungs_c: _CoarseLungs,
) -> _FineMasks:
    """Lungs and airways on the CT grid, refined in a one-coarse-voxel band.

    The lung surface is a lung/tissue interface, so its partial-volume midpoint
    ``t_lung`` is halfway between parenchyma and soft tissue, not the air/tissue isodata
    threshold the body uses.

    Parameters
    ----------
    hu : ndarray
        CT in HU on its own grid.
    t_lung : float
        HU of the lung boundary.
    grid : _CoarseGrid
    body : ndarray of bool
        Body on the CT grid (:func:`_refine_body`).
    lungs_c : _CoarseLungs
        Lungs and airways on the coarse grid.

    Returns
    -------
    _FineMasks
        Lungs and airways are disjoint; the body holds both.
    """
    f, shape = grid.factor, hu.shape

    def lung_ok(b):
        return (hu[b] < t_lung) & body[b]

    right = refine_band(lungs_c.right, lung_ok, f, shape)
    left = refine_band(lungs_c.left, lung_ok, f, shape) & ~right
    if f > 1:
        both_c = lungs_c.right | lungs_c.left

        def airway_ok(b):  # fine boxes from refine_band start on coarse block edges
            bc = (
                slice(b[0].start // f, -(-b[0].stop // f)),
                slice(b[1].start // f, -(-b[1].stop // f)),
                b[2],
            )
            sub = tuple(x.stop - x.start for x in b)
            return lung_ok(b) & ~upsample_xy(both_c[bc], f, sub)

        airway = refine_band(lungs_c.airway, airway_ok, f, shape)
    else:
        airway = lungs_c.airway
    right &= ~airway
    left &= ~airway
    return _FineMasks(body, right, left, airway)


def _label_volume(volume: Volume, fine: _FineMasks, bone: np.ndarray) -> Volume:
    """The uint8 label volume: later classes win, and every class stays inside the body.

    Parameters
    ----------
    volume : Volume
        The CT (affine and metadata are copied).
    fine : _FineMasks
        Body, lungs and airways on the CT grid.
    bone : ndarray of bool
        Bone on the CT grid.

    Returns
    -------
    Volume
        Labels of :mod:`meshgen.labels`, ``meta["kind"] == "labels"``.
    """
    body = fine.body
    # the body's bytes copied are its soft tissue (label 1): no masked write of every voxel
    out = body.astype(np.uint8)
    if L.SOFT_TISSUE != 1:
        out *= np.uint8(L.SOFT_TISSUE)
    for mask, value in (
        (bone, L.BONE),
        (fine.right, L.RIGHT_LUNG),
        (fine.left, L.LEFT_LUNG),
        (fine.airway, L.AIRWAY),
    ):
        box = mask_box(mask)  # each class written on its own box only
        if box is not None:
            out[box][mask[box] & body[box]] = value
    return Volume(out, volume.affine.copy(), {**volume.meta, "kind": "labels"})


def _threshold_record(
    t_global: float,
    t_slice: np.ndarray,
    t_raw: np.ndarray,
    *,
    t_lung: float,
    t_bone: float,
    t_air: float | None,
    bone_quantile: float,
    bone_cortex_hu: float | None,
    bone_low_hu: float | None,
) -> dict[str, Any]:
    """Every threshold of a segmentation, rounded to 0.1 HU, for
    :attr:`SegmentationResult.thresholds`.

    Parameters
    ----------
    t_global : float
        Global isodata threshold (HU).
    t_slice, t_raw : ndarray of shape (nz,)
        Per-slice isodata thresholds, smoothed and raw (NaN where a slice had none).
    t_lung, t_bone : float
        Lung boundary and bone thresholds (HU).
    t_air : float or None
        Airway growth threshold, ``None`` without airways.
    bone_quantile, bone_cortex_hu, bone_low_hu
        The bone options of :func:`segment_ct`.

    Returns
    -------
    dict
    """
    return {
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
