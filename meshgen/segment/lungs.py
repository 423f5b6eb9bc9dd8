"""Right/left lung separation.

Usually the two lungs are two 3D components once the airways are removed. When they
touch (the anterior or posterior junction line, a thin pleural contact), we erode the
joint mask until it falls apart into two large pieces, then give every lung voxel back
to one of them by a marker watershed on the CT numbers: the junction is the pleura, a
ridge of higher HU between the two lungs, so the watershed line follows the weakest cut.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy import ndimage as ndi
from skimage.segmentation import watershed

from meshgen.segment.morph import (
    CONN6,
    component_sizes,
    cross_morph,
    disk_morph_xy,
    fill_holes_inplane,
    mask_box,
)

log = logging.getLogger(__name__)

__all__ = ["assign_leftovers", "lung_boundary_hu", "smooth_lung", "split_lungs"]


def split_lungs(
    lungs: np.ndarray,
    hu: np.ndarray,
    x_of_i: np.ndarray,
    *,
    voxel_ml: float,
    min_lung_ml: float,
    max_erosions: int = 12,
    body_mid_x: float = 0.0,
    min_piece_ml: float = 5.0,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Split a lung mask into (right, left).

    Parameters
    ----------
    lungs : ndarray of bool of shape (nx, ny, nz)
        Both lungs, airways already removed.
    hu : ndarray of shape (nx, ny, nz)
        CT numbers (for the watershed).
    x_of_i : ndarray of shape (nx,)
        RAS x (mm, + = patient's right) of every ``i`` (the grid is closest-RAS, so
        ``x`` depends on ``i`` only, up to obliquity).
    voxel_ml : float
        Voxel volume.
    min_lung_ml : float
        A piece smaller than this is not a lung.
    body_mid_x : float
        RAS x of the body's middle, used to side a single lung.
    min_piece_ml : float
        Further components at least this large join the lung whose side they are on.

    Returns
    -------
    right, left : ndarray of bool
    info : dict
        ``method`` ("components", "erosion+watershed", "single") and ``erosions``.
    """
    lab, n = ndi.label(lungs, structure=CONN6)
    sizes = component_sizes(lab, n).astype(np.float64)
    sizes[0] = 0
    order = np.argsort(sizes)[::-1]
    big = [int(c) for c in order[:2] if sizes[c] * voxel_ml >= min_lung_ml]
    info: dict = {"method": "components", "erosions": 0}
    if len(big) == 2 and sizes[big[1]] >= 0.15 * sizes[big[0]]:
        a, b = (lab == big[0]), (lab == big[1])
    elif len(big) >= 1:
        main = lab == big[0]
        pieces = _erode_apart(main, voxel_ml, min_lung_ml, max_erosions, x_of_i)
        if pieces is None:
            xs = x_of_i[np.flatnonzero(main.any(axis=(1, 2)))]
            side = "right" if np.mean(xs) > body_mid_x else "left"
            log.warning("only one lung found (%s side)", side)
            empty = np.zeros_like(main)
            info["method"] = "single"
            return (main, empty, info) if side == "right" else (empty, main, info)
        markers, n_ero = pieces
        # watershed inside the bounding box of the joint lung only: keeps it cheap
        box = ndi.find_objects(main.astype(np.uint8))[0]
        smooth = ndi.gaussian_filter(hu[box].astype(np.float32), 1.0)
        ws = watershed(smooth, markers[box], mask=main[box])
        a = np.zeros_like(main)
        b = np.zeros_like(main)
        a[box] = ws == 1
        b[box] = ws == 2
        info = {"method": "erosion+watershed", "erosions": n_ero}
        log.info("lungs joined: split after %d erosions + watershed", n_ero)
    else:
        empty = np.zeros_like(lungs)
        return empty, empty, {"method": "none", "erosions": 0}
    xa = np.average(x_of_i, weights=a.sum(axis=(1, 2)))
    xb = np.average(x_of_i, weights=b.sum(axis=(1, 2)))
    # further sizable pieces (a lung cut in two by a bulla or a consolidation) join the
    # lung on their side
    used = set(np.unique(lab[a | b]).tolist())
    for c in order[1:]:  # sorted by size, largest first
        if sizes[c] * voxel_ml < min_piece_ml:
            break
        if int(c) in used:
            continue
        piece = lab == c
        xc = np.average(x_of_i, weights=piece.sum(axis=(1, 2)))
        if abs(xc - xa) < abs(xc - xb):
            a |= piece
        else:
            b |= piece
        info["extra_pieces"] = info.get("extra_pieces", 0) + 1
    return (a, b, info) if xa > xb else (b, a, info)


def _erode_apart(
    mask: np.ndarray,
    voxel_ml: float,
    min_lung_ml: float,
    max_erosions: int,
    x_of_i: np.ndarray,
    min_side_gap_mm: float = 40.0,
) -> tuple[np.ndarray, int] | None:
    """Erode until two pieces of at least a fifth of ``min_lung_ml`` appear side by side.

    The two pieces must lie left and right of each other (centroids ``min_side_gap_mm``
    apart in x), not be the upper and lower part of one lung. Returns int markers 1, 2.
    """
    # Erosions and labels on the mask's box: outside it the mask is empty, so each erosion
    # (border value 0) and each labelling (raster order kept) is what it is on the grid.
    box = mask_box(mask)
    if box is None:
        return None
    cur = mask[box]
    weights = np.zeros(mask.shape[0], dtype=np.int64)  # per i over the whole grid, as before
    for it in range(1, max_erosions + 1):
        cur = cross_morph(cur, erode=True)
        lab, n = ndi.label(cur, structure=CONN6)
        if n < 2:
            if n == 0:
                return None
            continue
        sizes = component_sizes(lab, n).astype(np.float64)
        sizes[0] = 0
        o = np.argsort(sizes)[::-1]
        if sizes[o[1]] * voxel_ml >= 0.2 * min_lung_ml and sizes[o[1]] >= 0.1 * sizes[o[0]]:
            xs = []
            for c in o[:2]:
                weights[:] = 0
                weights[box[0]] = (lab == c).sum(axis=(1, 2))
                xs.append(np.average(x_of_i, weights=weights))
            if abs(xs[0] - xs[1]) < min_side_gap_mm:
                continue
            markers = np.zeros(mask.shape, dtype=np.int32)
            markers[box][lab == o[0]] = 1
            markers[box][lab == o[1]] = 2
            return markers, it
    return None


def assign_leftovers(cand, right, left, airway, passes: int = 3):
    """Give enclosed low-density voxels outside every class to the class they touch."""
    lab = np.zeros(cand.shape, dtype=np.uint8)
    lab[right] = 1
    lab[left] = 2
    lab[airway] = 3
    free = cand & (lab == 0)
    # only the free voxels change and only their 6-neighbours are read: the dilation on
    # their box grown by one voxel gives them what it gives on the whole grid
    box = mask_box(free, 1)
    if box is not None:
        sub, free = lab[box], free[box]  # sub is a view: lab changes with it
        for _ in range(passes):  # a few geodesic steps: only the thin rims and small bits
            if not free.any():
                break
            grown = ndi.grey_dilation(sub, footprint=CONN6)
            take = free & (grown > 0)
            sub[take] = grown[take]
            free &= ~take
    return lab == 1, lab == 2, lab == 3


def smooth_lung(lung, hole_px, r_close, body) -> np.ndarray:
    """Fill a lung's small in-slice holes, then close its outline in-plane.

    The closing takes in the vessels and nodules that touch the pleura (juxtapleural),
    which a threshold leaves as notches, and gives the mesher a smoother surface.
    """
    out = fill_holes_inplane(lung, hole_px)
    if r_close >= 0.5 and out.any():
        box = ndi.find_objects(out.astype(np.uint8))[0]
        pad = int(np.ceil(r_close)) + 1
        box = tuple(
            slice(max(0, b.start - pad), min(n, b.stop + pad)) if ax < 2 else b
            for ax, (b, n) in enumerate(zip(box, out.shape, strict=True))
        )
        closed = disk_morph_xy(disk_morph_xy(out[box], r_close, erode=False), r_close, erode=True)
        out[box] |= closed & body[box]
    return out


def lung_boundary_hu(hu_c, lungs_c, tissue_c, t_global, enabled) -> float:
    """HU halfway between lung parenchyma and soft tissue (or ``t_global`` if disabled)."""
    if not enabled or not lungs_c.any():
        return float(t_global)
    core = cross_morph(cross_morph(lungs_c, erode=True), erode=True)
    lung_hu = float(np.median(hu_c[core if core.any() else lungs_c]))
    soft = tissue_c & (hu_c > -200) & (hu_c < 200)
    soft_hu = float(np.median(hu_c[soft])) if soft.any() else 40.0
    # stay near the isodata value whatever the medians say (e.g. a white-out lung)
    return float(np.clip(0.5 * (lung_hu + soft_hu), t_global - 50.0, t_global + 200.0))
