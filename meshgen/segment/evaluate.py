"""Scoring a segmentation: Dice, an independent body reference, TotalSegmentator mapping.

The LIDC test CT ships with TotalSegmentator (v2) labels: lung lobes 10, 11 (left) and
12, 13, 14 (right), trachea 16, vertebrae 25-50, limb-girdle bones 69-78, ribs 92-115,
sternum 116. TotalSegmentator does not label skin and subcutaneous fat, so the union of
its labels is *not* the body; :func:`reference_body` derives one from the CT instead.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from meshgen.segment.totalseg import TOTALSEG, totalseg_to_labels
from meshgen.types import Volume

__all__ = ["TOTALSEG", "dice", "from_totalsegmentator", "reference_body"]


def dice(a: np.ndarray, b: np.ndarray) -> float:
    """Dice coefficient ``2|A & B| / (|A| + |B|)`` of two boolean masks (1.0 if both empty).

    >>> round(dice(np.array([1, 1, 0], bool), np.array([1, 0, 0], bool)), 4)
    0.6667
    """
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    total = np.count_nonzero(a) + np.count_nonzero(b)
    return 1.0 if total == 0 else float(2.0 * np.count_nonzero(a & b) / total)


def reference_body(ct: Volume, *, hu: float = -500.0, opening_mm: float = 3.0) -> np.ndarray:
    """A body mask made independently of :func:`meshgen.segment.segment_ct`.

    A fixed threshold (``hu``, halfway between air and water), an in-plane opening of
    ``opening_mm`` radius (cuts thin mattress sheets touching the back), the largest 3D
    component (drops the table), then scipy's 2D hole filling slice by slice.

    Returns
    -------
    ndarray of bool of shape (nx, ny, nz)
    """
    dense = np.asarray(ct.data) > hu
    r = opening_mm / float(min(ct.spacing[0], ct.spacing[1]))
    n = int(np.ceil(r))
    ii, jj = np.mgrid[-n : n + 1, -n : n + 1]
    disk = (ii**2 + jj**2 <= r * r)[:, :, None]
    lab, _ = ndi.label(ndi.binary_opening(dense, structure=disk))
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    body = lab == np.argmax(sizes)
    for k in range(body.shape[2]):  # 2D filling, one slice at a time
        body[:, :, k] = ndi.binary_fill_holes(body[:, :, k])
    return body


def from_totalsegmentator(ts_labels: Volume, body: np.ndarray | None = None) -> Volume:
    """TotalSegmentator labels in thoraxmesh numbering (:mod:`meshgen.segment.totalseg`).

    Parameters
    ----------
    ts_labels : Volume
        TotalSegmentator v2 label volume.
    body : ndarray of bool, optional
        Body mask (e.g. :func:`reference_body` of the CT); its voxels without another
        label become soft tissue. Without it only TotalSegmentator's labelled organs are.

    Returns
    -------
    Volume
        uint8 labels (:mod:`meshgen.labels`) on the same grid.
    """
    inside = np.asarray(ts_labels.data) > 0 if body is None else body
    return totalseg_to_labels(ts_labels, body=inside)
