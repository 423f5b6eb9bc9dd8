"""Landmark heights of a segmented thorax, for placing electrode rings by anatomy.

A CT covers whatever the scanner's field of view held, so a fraction of the thorax length
(``--ring-z 0.45``) lands at a different anatomical level on every scan. The landmarks
here come from the thoraxmesh label volume itself (no atlas, no rib labels):

``carina``
    The tracheal bifurcation: going down the largest airway component slice by slice,
    the height between the last slice with one tube and the first of two slices in a row
    where it has split into two pieces of at least 10 % of the tracheal cross-section.
``lung_apex``, ``lung_base``
    Highest and lowest slice whose lung cross-section is at least 1 % of the largest one
    (ignores stray voxels; the base is the posterior costophrenic recess).
``ics56``
    The ring height for a belt at the 5th-6th intercostal level:
    ``carina - ICS56_FRACTION * (carina - lung_base)``.
``ics56_lungs``
    The same level without the airway: ``lung_base + ICS56_LUNG_FRACTION * (lung_apex -
    lung_base)``.

The two fractions were set on the LIDC chest CT of the shared data, whose TotalSegmentator
labels give the ribs (``benchmarks/bench_realtime.py``, section "ring height"): on the
anterior chest (30-70 degrees from the midline, both sides) the rib centre lines lie at
z = -155 (5th), -184 (6th) and -212 mm (7th), so the 5th intercostal space is at -170 and
the 6th at -198 mm; the rule gives -186.9 mm on the 0.7 mm CT and -188.4 mm on the 3 mm
one (carina -113.8 / -116.5 mm, lung base -280 mm): the 6th rib, between the two spaces,
3-5 mm below its centre line. A horizontal ring there crosses the mid-axillary line below
the 7th rib (the ribs fall 55 mm from the side to the front). One CT fixes the
constants, so this is a calibration, not a validation across subjects; being fractions of
the carina-to-base distance they scale with the size of the lungs.

Named anatomy (:mod:`meshgen.segment.ribs`, :mod:`meshgen.segment.sternum`), computed only
when a ring asks for one (``names`` of :func:`segmentation_landmarks`), since numbering the
ribs takes seconds:

``rib1`` ... ``rib12``
    The rib's height at the anterior midclavicular line, left and right averaged; ribs
    counted from the top (rib 1 the highest, below the clavicle).
``ics1`` ... ``ics11``
    Intercostal space ``n``: half way between ribs ``n`` and ``n + 1`` there (``ics4`` is
    the 4th-5th space). ``ics56`` stays the carina rule above.
``xiphoid``
    The lower tip of the sternum.
``sternal-angle``
    The manubrium-body joint, where the 2nd costal cartilage meets the sternum: where the
    sternum's width falls half way from the manubrium's to the body's
    (:func:`sternum.sternum_heights`); for a sternum without a wider top, the height of
    the bony 2nd rib's anterior end (left and right averaged), since the cartilage runs
    about horizontally from it to the sternal angle.

``xiphoid`` and ``sternal-angle`` need the sternum only, not the rib numbering, so they
are found where the numbering refuses.

All heights are RAS z in millimetres, the unit ``--ring-z carina-70mm`` uses.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable

import numpy as np
from scipy import ndimage as ndi

from meshgen import labels as L
from meshgen.errors import SegmentationError
from meshgen.segment.morph import mask_box
from meshgen.segment.ribs import RibNumbering, number_ribs, rib_heights
from meshgen.segment.skeleton import bone_groups, skeleton_bone, slice_z
from meshgen.segment.sternum import sternum_heights
from meshgen.types import Volume

__all__ = [
    "ICS56_FRACTION",
    "ICS56_LUNG_FRACTION",
    "LANDMARK_NAMES",
    "anatomy_landmarks",
    "carina_z",
    "is_anatomy_name",
    "lung_extent",
    "segmentation_landmarks",
    "slice_heights",
]

log = logging.getLogger(__name__)

#: Fraction of the carina-to-lung-base distance below the carina of the 5th-6th
#: intercostal level (LIDC CT: carina -114 mm, base -280 mm, 6th rib anteriorly -184 mm).
ICS56_FRACTION = 0.44
#: Fraction of the lung height above the lung base of the same level.
ICS56_LUNG_FRACTION = 0.37
#: Landmarks from the lungs and airway, always computed (the rib-based ones on request).
LANDMARK_NAMES = ("carina", "lung_apex", "lung_base", "ics56", "ics56_lungs")


def slice_heights(vol: Volume) -> np.ndarray:
    """RAS z (mm) of each slice ``k`` of ``vol`` at the centre of the slice.

    Readers order the axes so that ``k`` runs towards the head; a tilted (oblique)
    affine is evaluated at the in-plane centre of the grid.

    Returns
    -------
    ndarray of shape (nz,)
    """
    return slice_z(vol)


def lung_extent(labels: Volume, min_share: float = 0.01) -> tuple[float, float] | None:
    """``(lung_base, lung_apex)`` in RAS mm, or None without lungs.

    Parameters
    ----------
    labels : Volume
        thoraxmesh labels (:mod:`meshgen.labels`).
    min_share : float
        A slice counts when its lung cross-section is at least this share of the largest.
    """
    d = np.asarray(labels.data)
    # two comparisons and a count over the slices' rows: half np.isin(...).sum(axis=(0, 1))
    lung = (d == L.RIGHT_LUNG) | (d == L.LEFT_LUNG)
    area = np.count_nonzero(lung.reshape(-1, lung.shape[2]), axis=0)
    if not area.any():
        return None
    keep = np.flatnonzero(area >= min_share * area.max())
    z = slice_heights(labels)[keep]
    return float(z.min()), float(z.max())


def carina_z(labels: Volume, min_share: float = 0.1) -> float | None:
    """Height of the tracheal bifurcation (RAS mm), or None when it cannot be found.

    Parameters
    ----------
    labels : Volume
        thoraxmesh labels with an airway (label 5).
    min_share : float
        Each branch must cover this share of the tracheal cross-section.

    Examples
    --------
    >>> d = np.zeros((20, 20, 12), np.uint8)
    >>> d[9:12, 9:12, 6:] = 5                       # trachea, slices 6-11
    >>> d[4:7, 9:12, :6] = 5; d[13:16, 9:12, :6] = 5  # two bronchi below
    >>> d[4:16, 9:12, 5] = 5                         # joined at slice 5
    >>> carina_z(Volume(d, np.eye(4)))
    4.5
    """
    air = np.asarray(labels.data) == L.AIRWAY
    box = mask_box(air)
    if box is None:
        return None
    # the airway's box only (a few % of the CT): labels and areas are the same there
    air, k0 = air[box], box[2].start
    comp, n = ndi.label(air, structure=np.ones((3, 3, 3), bool))
    if n > 1:
        sizes = np.bincount(comp.ravel())
        sizes[0] = 0
        air = comp == int(np.argmax(sizes))
    z = slice_heights(labels)
    ks = np.flatnonzero(air.any(axis=(0, 1)))
    top_down = ks[::-1] if z[-1] > z[0] else ks
    areas = air.sum(axis=(0, 1))
    upper = top_down[: max(1, len(top_down) // 3)]
    ref = float(np.median(areas[upper]))
    split = []
    for k in top_down:
        lab, _m = ndi.label(air[:, :, k])
        big = np.bincount(lab.ravel())[1:] >= max(2.0, min_share * ref)
        split.append(int(big.sum()) >= 2)
    for i in range(1, len(top_down) - 1):
        if split[i] and split[i + 1] and not split[i - 1]:
            return float(0.5 * (z[k0 + top_down[i - 1]] + z[k0 + top_down[i]]))
    log.info("no carina: the airway never splits into two branches")
    return None


_ANATOMY = re.compile(
    r"^(?:rib(?P<rib>[1-9]|1[0-2])|ics(?P<ics>[1-9]|1[01])|xiphoid|sternal-angle)$"
)


def is_anatomy_name(name: str) -> bool:
    """True for the rib-based names (``rib5``, ``ics4``, ``xiphoid``, ``sternal-angle``).

    >>> [is_anatomy_name(n) for n in ("rib5", "ics4", "ics56", "rib13", "carina")]
    [True, True, False, False, False]
    """
    return bool(_ANATOMY.match(name))


def anatomy_landmarks(
    labels: Volume,
    names: Iterable[str],
    ct: Volume | None = None,
    numbering: RibNumbering | None = None,
) -> dict[str, float]:
    """Heights (RAS mm) of named anatomy: ``ribN``, ``icsN``, ``xiphoid``, ``sternal-angle``.

    Parameters
    ----------
    labels : Volume
        thoraxmesh labels with bone.
    names : iterable of str
        The names wanted (others are ignored).
    ct : Volume, optional
        The CT on the labels' grid: widens the bone (:func:`skeleton.skeleton_bone`).
    numbering : RibNumbering, optional
        Ribs numbered before (otherwise numbered here).

    Raises
    ------
    SegmentationError
        The ribs cannot be numbered, or the CT does not reach a named rib.
    """
    wanted = [n for n in dict.fromkeys(names) if is_anatomy_name(n)]
    if not wanted:
        return {}
    ribs_wanted = any(_ANATOMY.match(n)["rib"] or _ANATOMY.match(n)["ics"] for n in wanted)
    if numbering is None and not ribs_wanted:
        # the sternum's heights need no rib numbering (it may refuse where they do not)
        sternum = bone_groups(labels, skeleton_bone(labels, ct))["sternum"]
    else:
        if numbering is None:
            numbering = number_ribs(labels, skeleton_bone(labels, ct))
        sternum = numbering.groups["sternum"]
        h = rib_heights(labels, numbering)
        mean = h["mean"]
        have = sorted(mean)
        lo_edge = numbering.z_range[0]
    out: dict[str, float] = {}

    def rib(n: int, name: str) -> float:
        if n in mean:
            return mean[n]
        if not have:
            raise SegmentationError(f"--ring-z {name}: no rib was found on both sides")
        if n > have[-1]:
            low = min(numbering.posterior_z["right"][-1], numbering.posterior_z["left"][-1])
            where = (
                f"not in the CT: the lowest rib found is rib {have[-1]} (posterior end at "
                f"z = {low:.0f} mm; the CT's lower edge is at z = {lo_edge:.1f} mm)"
            )
        else:
            where = "not found on both sides"
        raise SegmentationError(
            f"--ring-z {name}: rib {n} is {where}; use a rib between 1 and {have[-1]} "
            "(or an intercostal space between them), or a height in mm such as carina-70mm"
        )

    for name in wanted:
        m = _ANATOMY.match(name)
        if m["rib"]:
            out[name] = rib(int(m["rib"]), name)
        elif m["ics"]:
            n = int(m["ics"])
            out[name] = round(0.5 * (rib(n, name) + rib(n + 1, name)), 2)
        else:
            st = sternum_heights(labels, sternum)
            key = "xiphoid" if name == "xiphoid" else "sternal_angle"
            if key in st:
                out[name] = st[key]
                continue
            if numbering is None:
                try:
                    numbering = number_ribs(labels, skeleton_bone(labels, ct))
                except SegmentationError as exc:
                    raise SegmentationError(
                        f"--ring-z {name}: no manubrium-body junction found: the sternum found "
                        f"(z = {st['xiphoid']:.0f} to {st['sternum_top']:.0f} mm) has no wider "
                        f"top, and the 2nd rib cannot be found instead ({exc}); use a height "
                        "in mm such as carina+20mm"
                    ) from exc
                mean = rib_heights(labels, numbering)["mean"]
                have = sorted(mean)
                lo_edge = numbering.z_range[0]
            # a sternum without a wider top (the phantom's): the 2nd costal cartilage runs
            # about horizontally from the bony 2nd rib's anterior end to the sternal angle
            rib(2, name)  # refuses when the CT lacks rib 2 on either side
            ends = [_anterior_end(labels, numbering.labels == off + 2) for off in (0, 100)]
            out[name] = round(0.5 * (ends[0] + ends[1]), 2)
    log.info("named anatomy (RAS z, mm): %s", ", ".join(f"{k} {v:.1f}" for k, v in out.items()))
    return out


def _anterior_end(labels: Volume, rib: np.ndarray) -> float:
    """Mean z of a rib's voxels within 10 mm of its most medial anterior voxel."""
    idx = np.argwhere(rib)
    d = np.asarray(labels.data)
    body = d > 0
    nx = d.shape[0]
    cnt = body.sum(axis=(0, 1))
    k = idx[:, 2]
    xm = (body.sum(axis=1) * np.arange(nx)[:, None]).sum(axis=0)[k] / np.maximum(cnt[k], 1)
    yc = (body.sum(axis=0) * np.arange(d.shape[1])[:, None]).sum(axis=0)[k] / np.maximum(cnt[k], 1)
    ant = idx[:, 1] > yc
    if not ant.any():  # rib_heights found anterior voxels, so this is a posterior stub
        ant[:] = True
    dm = np.abs(idx[ant, 0] - xm[ant]) * labels.spacing[0]
    end = dm <= dm.min() + 10.0
    return float(slice_heights(labels)[k[ant][end]].mean())


def segmentation_landmarks(
    labels: Volume, names: Iterable[str] = (), ct: Volume | None = None
) -> dict[str, float]:
    """Landmark heights of a thoraxmesh label volume (RAS mm); see the module docstring.

    Landmarks that cannot be found (no airway, no lungs) are left out.

    Parameters
    ----------
    labels : Volume
        thoraxmesh labels.
    names : iterable of str
        Heights a layout refers to: the rib-based names among them (``rib5``, ``ics4``,
        ``xiphoid``, ``sternal-angle``) are computed too, and only then.
    ct : Volume, optional
        The CT, for the rib-based names (see :func:`anatomy_landmarks`).

    Returns
    -------
    dict of str to float
        Some of ``carina``, ``lung_apex``, ``lung_base``, ``ics56``, ``ics56_lungs``, and
        the named anatomy asked for.

    Raises
    ------
    SegmentationError
        A rib-based name was asked for and cannot be found (see :func:`anatomy_landmarks`).
    """
    out: dict[str, float] = {}
    out.update(anatomy_landmarks(labels, names, ct))
    ext = lung_extent(labels)
    if ext is not None:
        out["lung_base"], out["lung_apex"] = ext
        out["ics56_lungs"] = ext[0] + ICS56_LUNG_FRACTION * (ext[1] - ext[0])
    c = carina_z(labels)
    if c is not None:
        out["carina"] = c
        if ext is not None and ext[0] < c:
            out["ics56"] = c - ICS56_FRACTION * (c - ext[0])
    log.info("landmarks (RAS z, mm): %s", ", ".join(f"{k} {v:.1f}" for k, v in out.items()))
    return {k: round(float(v), 2) for k, v in out.items()}
