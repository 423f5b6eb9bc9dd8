"""Is a (segmented) chest volume plausible? Voxel size, body volume, left/right.

A header can be valid and still wrong: 100 mm voxels make a 718 m³ "body" whose meshes
take gigabytes; a flipped x axis swaps the lungs. These checks run before any meshing:

* :func:`check_spacing_plausible`: voxel edges outside :data:`SPACING_RANGE_MM`;
* :func:`check_body_volume`: the body (every label but outside) outside
  :data:`BODY_VOLUME_RANGE_L`;
* :func:`left_right_check`: the "right" lung on the patient's left of the "left" one
  (a label file), much smaller (:data:`RIGHT_LEFT_MIN_RATIO`), or smaller with the
  mediastinum on the patient's right of the body midline (:data:`MEDIASTINUM_RIGHT_MM`):
  a warning, never an error.

The first two raise :class:`~meshgen.errors.SegmentationError` unless
``allow_implausible`` (``--allow-implausible`` on the command line), which turns them into
logged warnings.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from meshgen import labels as L
from meshgen.errors import SegmentationError
from meshgen.segment.morph import mask_box
from meshgen.types import Volume

__all__ = [
    "BODY_VOLUME_RANGE_L",
    "MEDIASTINUM_RIGHT_MM",
    "RIGHT_LEFT_MIN_RATIO",
    "SPACING_RANGE_MM",
    "check_body_volume",
    "check_plausibility",
    "check_spacing_plausible",
    "left_right_check",
]

log = logging.getLogger(__name__)

#: Voxel edge lengths (mm) accepted without ``allow_implausible``: clinical and
#: preclinical CT lies well inside; 0, NaN and negative are the readers' errors.
SPACING_RANGE_MM = (0.05, 20.0)

#: Body volume (litres) of the scanned region accepted without ``allow_implausible``:
#: from the chest of a small neonate (a few hundred mL) to a whole-body scan of a large
#: adult or a large animal such as a pig; beyond that the voxel size is most likely wrong.
BODY_VOLUME_RANGE_L = (0.2, 200.0)

#: Below this right/left lung volume ratio the sides may be swapped (the right lung is
#: normally the larger one, a little over half of the total).
RIGHT_LEFT_MIN_RATIO = 0.6

#: A mediastinum whose centre lies more than this (mm) on the patient's right of the body
#: midline, together with a right lung smaller than the left, suggests swapped sides (the
#: heart normally sits left of the midline: -9 mm on the phantom, -2.6 mm on the shared
#: LIDC scan, so the offset alone is too weak a sign).
MEDIASTINUM_RIGHT_MM = 2.0

_OVERRIDE = "pass --allow-implausible (allow_implausible=True) to go on anyway"


def _refuse_or_warn(message: str, allow: bool) -> None:
    if not allow:
        raise SegmentationError(f"{message}; {_OVERRIDE}")
    log.warning("%s (going on: allow_implausible)", message)


def check_spacing_plausible(
    volume: Volume, source: str, *, allow_implausible: bool = False
) -> None:
    """Refuse voxel edges outside :data:`SPACING_RANGE_MM`.

    Raises
    ------
    SegmentationError
        Unless ``allow_implausible`` (then a warning is logged).
    """
    sp = np.asarray(volume.spacing, dtype=float)
    lo, hi = SPACING_RANGE_MM
    if np.all((sp >= lo) & (sp <= hi)):
        return
    _refuse_or_warn(
        f"{source}: voxel size {' x '.join(f'{s:g}' for s in sp)} mm is outside the "
        f"plausible {lo:g}-{hi:g} mm per edge; check the header's spacing (pixdim)",
        allow_implausible,
    )


def check_body_volume(labels: Volume, source: str, *, allow_implausible: bool = False) -> float:
    """The body volume (litres: every voxel not outside); refused outside the range.

    Returns
    -------
    float
        Litres.

    Raises
    ------
    SegmentationError
        Outside :data:`BODY_VOLUME_RANGE_L`, unless ``allow_implausible``.
    """
    litres = float(np.count_nonzero(np.asarray(labels.data))) * labels.voxel_volume_ml / 1000.0
    lo, hi = BODY_VOLUME_RANGE_L
    if not lo <= litres <= hi:
        sp = " x ".join(f"{s:g}" for s in labels.spacing)
        _refuse_or_warn(
            f"{source}: the body is {litres:.4g} L (voxels {sp} mm), outside the plausible "
            f"{lo:g}-{hi:g} L of a human or animal chest; check the voxel size in the header",
            allow_implausible,
        )
    return litres


def _row_ends(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last ``i`` of ``mask`` in every row ``(j, k)``; -1 where a row is empty."""
    hit = mask.any(axis=0)
    first = np.where(hit, np.argmax(mask, axis=0), -1)
    last = np.where(hit, mask.shape[0] - 1 - np.argmax(mask[::-1], axis=0), -1)
    return first, last


def left_right_check(labels: Volume) -> dict[str, Any]:
    """Signs of swapped sides: the "right" lung on the left, much smaller, or smaller with
    the mediastinum on the right.

    The mediastinum is taken, in every image row (fixed ``j``, ``k``) crossing both lungs,
    as the non-lung body voxels between the lungs' medial edges; its volume-weighted
    centre is compared with the midpoint of the body's left-right extent.

    Returns
    -------
    dict
        ``right_left_ratio`` (lung volumes), ``mediastinum_right_mm`` (its centre's offset
        towards the patient's right of the body midline; normally negative), and
        ``warning`` (text, or None).

    Examples
    --------
    >>> v = Volume(np.zeros((4, 4, 4), np.uint8), np.eye(4))
    >>> left_right_check(v)["warning"] is None
    True
    """
    data = np.asarray(labels.data)
    vml = labels.voxel_volume_ml
    right, left = data == L.RIGHT_LUNG, data == L.LEFT_LUNG
    out: dict[str, Any] = {"right_left_ratio": None, "mediastinum_right_mm": None, "warning": None}
    # every count below is taken on the lungs' box (a third of the LIDC CT's voxels)
    box = mask_box(right | left)
    if box is None:
        return out
    n_r = np.count_nonzero(right[box], axis=(1, 2))  # lung voxels per i of the box
    n_l = np.count_nonzero(left[box], axis=(1, 2))
    v_r, v_l = float(n_r.sum()) * vml, float(n_l.sum()) * vml
    if v_r == 0.0 or v_l == 0.0:
        return out
    out["right_left_ratio"] = round(v_r / v_l, 4)
    # RAS x of each i (closest-RAS grid: x follows i, obliquity ignored as in split_lungs)
    x = labels.affine[0, 0] * np.arange(data.shape[0]) + labels.affine[0, 3]
    # per row (j, k): the medial edges of both lungs; the heart widens the gap to the left.
    # x is monotonic in i, so the edges are the first / last lung voxel of each row (index
    # arithmetic instead of full-volume float arrays of x).
    counts = np.zeros(data.shape[0])
    if labels.affine[0, 0] != 0.0:
        # rows crossing both lungs lie in the lungs' box, and so does the gap between them
        r, lf, d = right[box], left[box], data[box]
        (r_first, r_last), (l_first, l_last) = _row_ends(r), _row_ends(lf)
        both = (r_first >= 0) & (l_first >= 0)
        # x grows with i: the left lung (lower x) comes first along i, else the right
        lo, hi = (l_last, r_first) if labels.affine[0, 0] > 0 else (r_last, l_first)
        i = np.arange(d.shape[0])[:, None, None]
        soft = (d != L.OUTSIDE) & ~r & ~lf
        between = soft & (i > lo[None]) & (i < hi[None]) & both[None]
        counts[box[0]] = between.sum(axis=(1, 2))  # per i
    if counts.sum() > 0:
        body_i = (data != L.OUTSIDE).any(axis=(1, 2))
        body_mid = 0.5 * (x[body_i].min() + x[body_i].max())
        offset = float((counts * x).sum() / counts.sum() - body_mid)
        out["mediastinum_right_mm"] = round(offset, 2)
    reasons = []
    # a label file made elsewhere can carry the lungs on the wrong sides outright
    x_box = x[box[0]]
    cx_r = float((n_r * x_box).sum() / n_r.sum())
    cx_l = float((n_l * x_box).sum() / n_l.sum())
    if cx_r < cx_l:
        reasons.append(
            f"the right lung's centre (x {cx_r:.0f} mm) is on the patient's left of the left "
            f"lung's (x {cx_l:.0f} mm)"
        )
    if v_r < RIGHT_LEFT_MIN_RATIO * v_l:
        reasons.append(f"the right lung is {v_r:.0f} mL, the left {v_l:.0f} mL")
    med = out["mediastinum_right_mm"]
    if med is not None and med > MEDIASTINUM_RIGHT_MM and v_r < v_l:
        if not reasons:
            reasons.append(f"the right lung ({v_r:.0f} mL) is smaller than the left ({v_l:.0f} mL)")
        reasons.append(f"the mediastinum (heart) lies {med:.1f} mm right of the body midline")
    if reasons:
        out["warning"] = (
            "left/right may be swapped: check the header's orientation (" + "; ".join(reasons) + ")"
        )
    return out


def check_plausibility(
    labels: Volume, source: str, *, allow_implausible: bool = False
) -> dict[str, Any]:
    """Body volume (refused outside its range) and the left/right check (a warning).

    Returns
    -------
    dict
        ``body_volume_l``, ``right_left_ratio``, ``mediastinum_right_mm`` and
        ``warnings`` (list of str), for ``build.json``.

    Raises
    ------
    SegmentationError
        Implausible body volume, unless ``allow_implausible``.
    """
    litres = check_body_volume(labels, source, allow_implausible=allow_implausible)
    lr = left_right_check(labels)
    warnings = []
    if lr["warning"]:
        log.warning("%s: %s", source, lr["warning"])
        warnings.append(lr["warning"])
    return {
        "body_volume_l": round(litres, 4),
        "right_left_ratio": lr["right_left_ratio"],
        "mediastinum_right_mm": lr["mediastinum_right_mm"],
        "warnings": warnings,
    }
