"""TotalSegmentator output as thoraxmesh labels: its multi-label NIfTI or its mask folder.

TotalSegmentator (Wasserthal et al., Radiology: AI 5:e230024, 2023) writes either one
NIfTI with its v2 label numbering (``--ml``) or a folder with one ``<name>.nii.gz`` mask
per structure. :func:`read_totalseg` reads both and maps them to :mod:`meshgen.labels`:

=====================  ================================================================
thoraxmesh label       TotalSegmentator v2 structures (ids)
=====================  ================================================================
2 right lung           lung upper/middle/lower lobe right (12, 13, 14)
3 left lung            lung upper/lower lobe left (10, 11)
5 airway               trachea (16)
6 heart                heart (51), left atrial appendage (61)
7 great vessels        aorta (52), pulmonary vein (53), brachiocephalic trunk (54),
                       subclavian and common carotid arteries (55-58), brachiocephalic
                       veins (59, 60), superior and inferior vena cava (62, 63)
4 bone                 vertebrae C1-S1 and sacrum (25-50), humeri, scapulae, clavicles,
                       femora, hips (69-78), skull (91), ribs (92-115), sternum (116)
1 soft tissue          every other structure (liver, stomach, oesophagus, muscles, the
                       costal cartilages 118, ...) and the rest of the body
0 outside              outside the body
=====================  ================================================================

TotalSegmentator labels no skin and no subcutaneous fat, so the body outline comes from
elsewhere (:func:`totalseg_to_labels`): with the CT on the same grid it is the CT's own
body segmentation (:func:`meshgen.segment.body.body_mask`, the same as for a CT input);
without a CT it is the per-slice convex hull of all labels, widened by
``body_margin_mm`` (25 mm: the chest-wall muscles and fat outside the ribs, which
TotalSegmentator leaves unlabelled; on the LIDC CT this hull has a Dice of 0.93 against
the CT's body and 98 % of its volume). That outline is an approximation (a warning says
so): electrodes placed on it sit on the hull, not on the skin.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull
from skimage.draw import polygon

from meshgen import labels as L
from meshgen.errors import SegmentationError
from meshgen.io import read_volume
from meshgen.segment.body import body_mask
from meshgen.types import Volume

log = logging.getLogger(__name__)

__all__ = [
    "TOTALSEG",
    "TOTALSEG_V2_NAMES",
    "is_totalseg_folder",
    "looks_like_totalseg",
    "read_totalseg",
    "read_totalseg_folder",
    "totalseg_to_labels",
]

#: TotalSegmentator v2 label id -> structure name (its ``total`` task).
TOTALSEG_V2_NAMES: dict[int, str] = {
    1: "spleen",
    2: "kidney_right",
    3: "kidney_left",
    4: "gallbladder",
    5: "liver",
    6: "stomach",
    7: "pancreas",
    8: "adrenal_gland_right",
    9: "adrenal_gland_left",
    10: "lung_upper_lobe_left",
    11: "lung_lower_lobe_left",
    12: "lung_upper_lobe_right",
    13: "lung_middle_lobe_right",
    14: "lung_lower_lobe_right",
    15: "esophagus",
    16: "trachea",
    17: "thyroid_gland",
    18: "small_bowel",
    19: "duodenum",
    20: "colon",
    21: "urinary_bladder",
    22: "prostate",
    23: "kidney_cyst_left",
    24: "kidney_cyst_right",
    25: "sacrum",
    26: "vertebrae_S1",
    27: "vertebrae_L5",
    28: "vertebrae_L4",
    29: "vertebrae_L3",
    30: "vertebrae_L2",
    31: "vertebrae_L1",
    32: "vertebrae_T12",
    33: "vertebrae_T11",
    34: "vertebrae_T10",
    35: "vertebrae_T9",
    36: "vertebrae_T8",
    37: "vertebrae_T7",
    38: "vertebrae_T6",
    39: "vertebrae_T5",
    40: "vertebrae_T4",
    41: "vertebrae_T3",
    42: "vertebrae_T2",
    43: "vertebrae_T1",
    44: "vertebrae_C7",
    45: "vertebrae_C6",
    46: "vertebrae_C5",
    47: "vertebrae_C4",
    48: "vertebrae_C3",
    49: "vertebrae_C2",
    50: "vertebrae_C1",
    51: "heart",
    52: "aorta",
    53: "pulmonary_vein",
    54: "brachiocephalic_trunk",
    55: "subclavian_artery_right",
    56: "subclavian_artery_left",
    57: "common_carotid_artery_right",
    58: "common_carotid_artery_left",
    59: "brachiocephalic_vein_left",
    60: "brachiocephalic_vein_right",
    61: "atrial_appendage_left",
    62: "superior_vena_cava",
    63: "inferior_vena_cava",
    64: "portal_vein_and_splenic_vein",
    65: "iliac_artery_left",
    66: "iliac_artery_right",
    67: "iliac_vena_left",
    68: "iliac_vena_right",
    69: "humerus_left",
    70: "humerus_right",
    71: "scapula_left",
    72: "scapula_right",
    73: "clavicula_left",
    74: "clavicula_right",
    75: "femur_left",
    76: "femur_right",
    77: "hip_left",
    78: "hip_right",
    79: "spinal_cord",
    80: "gluteus_maximus_left",
    81: "gluteus_maximus_right",
    82: "gluteus_medius_left",
    83: "gluteus_medius_right",
    84: "gluteus_minimus_left",
    85: "gluteus_minimus_right",
    86: "autochthon_left",
    87: "autochthon_right",
    88: "iliopsoas_left",
    89: "iliopsoas_right",
    90: "brain",
    91: "skull",
    92: "rib_left_1",
    93: "rib_left_2",
    94: "rib_left_3",
    95: "rib_left_4",
    96: "rib_left_5",
    97: "rib_left_6",
    98: "rib_left_7",
    99: "rib_left_8",
    100: "rib_left_9",
    101: "rib_left_10",
    102: "rib_left_11",
    103: "rib_left_12",
    104: "rib_right_1",
    105: "rib_right_2",
    106: "rib_right_3",
    107: "rib_right_4",
    108: "rib_right_5",
    109: "rib_right_6",
    110: "rib_right_7",
    111: "rib_right_8",
    112: "rib_right_9",
    113: "rib_right_10",
    114: "rib_right_11",
    115: "rib_right_12",
    116: "sternum",
    117: "carpal",
    118: "costal_cartilages",
}

#: TotalSegmentator v2 ids per thoraxmesh label; every other id is soft tissue.
TOTALSEG: dict[int, tuple[int, ...]] = {
    L.RIGHT_LUNG: (12, 13, 14),
    L.LEFT_LUNG: (10, 11),
    L.AIRWAY: (16,),
    L.HEART: (51, 61),
    L.GREAT_VESSELS: (52, 53, 54, 55, 56, 57, 58, 59, 60, 62, 63),
    L.BONE: (*range(25, 51), *range(69, 79), 91, *range(92, 117)),
}

_IDS_BY_NAME = {name: i for i, name in TOTALSEG_V2_NAMES.items()}
_MAX_ID = max(TOTALSEG_V2_NAMES)


def _lut() -> np.ndarray:
    """Look-up table TotalSegmentator id -> thoraxmesh label (256 entries)."""
    lut = np.full(256, L.SOFT_TISSUE, dtype=np.uint8)
    lut[0] = L.OUTSIDE
    for ours, ids in TOTALSEG.items():
        lut[list(ids)] = ours
    return lut


def looks_like_totalseg(data: np.ndarray) -> bool:
    """Whether an integer volume has TotalSegmentator v2 values: ids within 0..118 with
    lobes of both lungs (10/11 and 12/13/14) among them.

    >>> d = np.zeros((4, 4, 4), np.uint8); d[0] = 10; d[1] = 13; d[2] = 51
    >>> looks_like_totalseg(d), looks_like_totalseg(np.minimum(d, 5))
    (True, False)
    """
    data = np.asarray(data)
    if data.size == 0 or not np.issubdtype(data.dtype, np.integer):
        return False
    if int(data.min()) < 0 or int(data.max()) > _MAX_ID:
        return False
    present = np.bincount(data.ravel(), minlength=_MAX_ID + 1) > 0
    return bool(
        present[list(TOTALSEG[L.LEFT_LUNG])].any() and present[list(TOTALSEG[L.RIGHT_LUNG])].any()
    )


def _hull_body(inside: np.ndarray, spacing: np.ndarray, margin_mm: float) -> np.ndarray:
    """Per-slice convex hull of ``inside``, widened in-plane by ``margin_mm``.

    The widened hull is the convex hull of a 32-gon of radius ``margin_mm`` around every
    hull vertex (a Minkowski sum), rasterised once per slice.
    """
    hull = np.zeros_like(inside)
    t = np.linspace(0.0, 2.0 * np.pi, 32, endpoint=False)
    ring = np.c_[np.cos(t) * margin_mm / spacing[0], np.sin(t) * margin_mm / spacing[1]]
    rows = inside.any(axis=1)  # (nx, nz): rows i of slice k with a label
    ny = inside.shape[1]
    # the first and last labelled j of every row span the same hull as all the pixels
    j_first = np.argmax(inside, axis=1)
    j_last = ny - 1 - np.argmax(inside[:, ::-1, :], axis=1)
    for k in np.flatnonzero(rows.any(axis=0)):
        i = np.flatnonzero(rows[:, k])
        pts = np.r_[np.c_[i, j_first[i, k]], np.c_[i, j_last[i, k]]].astype(float)
        if len(pts) >= 3 and np.linalg.matrix_rank(pts - pts[0]) == 2:
            pts = pts[ConvexHull(pts).vertices]
        pts = (pts[:, None, :] + ring[None, :, :]).reshape(-1, 2)
        v = pts[ConvexHull(pts).vertices]
        rr, cc = polygon(v[:, 0], v[:, 1], hull.shape[:2])
        hull[rr, cc, k] = True
    return hull | inside


def totalseg_to_labels(
    ts: Volume,
    *,
    ct: Volume | None = None,
    body: np.ndarray | None = None,
    body_margin_mm: float = 25.0,
) -> Volume:
    """TotalSegmentator v2 labels in thoraxmesh numbering, with a body outline.

    Parameters
    ----------
    ts : Volume
        TotalSegmentator v2 multi-label volume.
    ct : Volume, optional
        The CT on the same grid: the body outline is its body segmentation.
    body : ndarray of bool, optional
        A body mask to use instead (e.g. a reference body); takes precedence over ``ct``.
    body_margin_mm : float
        Without ``ct`` and ``body``: how far the per-slice hull of all labels is widened.

    Returns
    -------
    Volume
        uint8 :mod:`meshgen.labels`; every TotalSegmentator structure keeps its voxels
        (the body only adds soft tissue around them).

    Raises
    ------
    SegmentationError
        Values outside TotalSegmentator's ids, no lungs, or a CT / body on another grid.
    """
    data = np.asarray(ts.data)
    if not np.issubdtype(data.dtype, np.integer) or data.size == 0:
        raise SegmentationError(f"TotalSegmentator labels must be integers, got {data.dtype}")
    lo, hi = int(data.min()), int(data.max())
    if lo < 0 or hi > _MAX_ID:
        raise SegmentationError(
            f"TotalSegmentator labels: values {lo}..{hi} outside its v2 ids 0..{_MAX_ID}"
        )
    if body is None and ct is not None:
        if ct.shape != ts.shape or not np.allclose(ct.affine, ts.affine, atol=1e-3):
            raise SegmentationError(
                f"--ct: the CT grid {ct.shape} differs from the TotalSegmentator labels' "
                f"{ts.shape} (affines must match too); give the CT they were made from"
            )
        body = body_mask(ct)
    elif body is None:
        log.warning(
            "TotalSegmentator labels without a CT: the body outline is the hull of all "
            "labels widened by %g mm, an approximation of the skin; electrodes sit on it",
            body_margin_mm,
        )
        body = _hull_body(data > 0, ts.spacing, body_margin_mm)
    elif np.shape(body) != ts.shape:
        raise SegmentationError(f"body mask {np.shape(body)} is not on the labels' grid {ts.shape}")
    out = np.where(body, np.uint8(L.SOFT_TISSUE), np.uint8(L.OUTSIDE))
    mapped = _lut()[data]
    labelled = data > 0
    out[labelled] = mapped[labelled]
    if not ((out == L.RIGHT_LUNG).any() or (out == L.LEFT_LUNG).any()):
        raise SegmentationError("TotalSegmentator labels hold no lung lobe (ids 10-14)")
    return Volume(
        out, ts.affine.copy(), {**ts.meta, "kind": "labels", "source_numbering": "totalseg_v2"}
    )


def _mask_name(path: Path) -> str:
    name = path.name
    for suffix in (".nii.gz", ".nii"):
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def is_totalseg_folder(path: str | Path) -> bool:
    """Whether ``path`` is a folder of NIfTI masks all named like TotalSegmentator's."""
    path = Path(path)
    if not path.is_dir():
        return False
    names = [_mask_name(p) for p in path.iterdir() if p.name.lower().endswith((".nii", ".nii.gz"))]
    return bool(names) and all(n in _IDS_BY_NAME for n in names)


def read_totalseg_folder(folder: str | Path) -> Volume:
    """A TotalSegmentator mask folder (``<name>.nii.gz`` per structure) as one v2 volume.

    Raises
    ------
    SegmentationError
        A file that is no known structure, masks on different grids, an empty folder.
    """
    folder = Path(folder)
    files = sorted(
        p for p in folder.iterdir() if p.is_file() and p.name.lower().endswith((".nii", ".nii.gz"))
    )
    if not files:
        raise SegmentationError(f"{folder}: no .nii/.nii.gz masks in this folder")
    out: np.ndarray | None = None
    first: Volume | None = None
    for p in files:
        name = _mask_name(p)
        if name not in _IDS_BY_NAME:
            raise SegmentationError(
                f"{p}: {name!r} is not a TotalSegmentator v2 structure (e.g. "
                "lung_upper_lobe_left, heart, aorta, rib_left_5)"
            )
        vol = read_volume(p)
        if first is None:
            first = vol
            out = np.zeros(vol.shape, dtype=np.uint8)
        elif vol.shape != first.shape or not np.allclose(vol.affine, first.affine, atol=1e-3):
            raise SegmentationError(
                f"{p}: grid {vol.shape} differs from {files[0].name}'s {first.shape} "
                "(shape and affine of every mask must match)"
            )
        out[np.asarray(vol.data) > 0] = _IDS_BY_NAME[name]
    assert first is not None and out is not None
    log.info("TotalSegmentator folder %s: %d masks", folder, len(files))
    return Volume(out, first.affine.copy(), {**first.meta, "kind": "labels"})


def read_totalseg(
    path: str | Path, *, ct: Volume | None = None, body_margin_mm: float = 25.0
) -> tuple[Volume, dict[str, Any]]:
    """Read TotalSegmentator output (multi-label NIfTI or mask folder) as thoraxmesh labels.

    Parameters
    ----------
    path : str or Path
        The multi-label file or the folder of per-structure masks.
    ct : Volume, optional
        The CT on the same grid, for the body outline (see the module docstring).
    body_margin_mm : float
        Without ``ct``: widening of the hull of the labels that stands in for the body.

    Returns
    -------
    labels : Volume
    info : dict
        ``totalseg_voxels`` (voxel count per TotalSegmentator structure name present) and
        ``body`` (how the outline was made).

    Raises
    ------
    SegmentationError, CTReadError
    """
    path = Path(path)
    ts = read_totalseg_folder(path) if path.is_dir() else read_volume(path)
    data = np.asarray(ts.data)
    if np.issubdtype(data.dtype, np.floating) and np.array_equal(data, np.round(data)):
        ts = ts.with_data(data.astype(np.int16))
    labels = totalseg_to_labels(ts, ct=ct, body_margin_mm=body_margin_mm)
    counts = np.bincount(np.asarray(ts.data).ravel().astype(np.intp), minlength=_MAX_ID + 1)
    info = {
        "totalseg_voxels": {
            TOTALSEG_V2_NAMES[i]: int(c)
            for i, c in enumerate(counts)
            if i and c and i in TOTALSEG_V2_NAMES
        },
        "body": "CT body segmentation"
        if ct is not None
        else f"hull of the labels + {body_margin_mm:g} mm",
    }
    return labels, info
