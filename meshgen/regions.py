"""Which organs the forward mesh has as regions (``--regions lungs,heart,bone``).

The paper meshes the thorax with the two lungs inside; the heart (label 6), the great
vessels (7) and bone (4) can be meshed as regions of their own too. Regions are chosen by
group name; the lungs are always meshed. Labels of organs not chosen stay part of the
soft-tissue region (they are inside the body surface either way).

============  ======================  ==========================================
group         labels                  region names (EIDORS ``mat_names``, VTU)
============  ======================  ==========================================
``lungs``     2, 3                    ``right_lung``, ``left_lung``
``heart``     6                       ``heart``
``vessels``   7                       ``great_vessels``
``bone``      4                       ``bone``
============  ======================  ==========================================

With both ``heart`` and ``vessels`` chosen, the two are meshed as one blood surface and
split into their two regions by the labels (:data:`BLOOD`).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

import numpy as np
from scipy import ndimage

from meshgen import labels as L
from meshgen.errors import MeshgenError
from meshgen.segment.morph import mask_box
from meshgen.types import Volume

__all__ = [
    "BLOOD",
    "BLOOD_NAME",
    "DEFAULT_REGIONS",
    "REGION_GROUPS",
    "RegionError",
    "check_regions_present",
    "clear_crop_ends",
    "drop_small_pieces",
    "label_counts",
    "parse_regions",
    "region_groups",
]

log = logging.getLogger(__name__)

#: Label values of each ``--regions`` group, in meshing order.
REGION_GROUPS: dict[str, tuple[int, ...]] = {
    "lungs": (L.RIGHT_LUNG, L.LEFT_LUNG),
    "heart": (L.HEART,),
    "vessels": (L.GREAT_VESSELS,),
    "bone": (L.BONE,),
}

#: What the paper meshes.
DEFAULT_REGIONS: tuple[int, ...] = REGION_GROUPS["lungs"]

#: Organs meshed as one closed blood surface when both are chosen (same conductivity,
#: :mod:`meshgen.conductivity`), its tets split between them by the labels afterwards
#: (:func:`meshgen.tetra.split.split_region`): they touch along the valve planes, where two
#: surfaces would need a gap (on LIDC 17 % of the vessels). The first keeps the region id.
BLOOD: tuple[int, ...] = (L.HEART, L.GREAT_VESSELS)

#: Name of that surface (its STL, its implicit surface).
BLOOD_NAME = "blood"


class RegionError(MeshgenError):
    """A ``--regions`` choice that cannot be met (unknown name, organ not segmented)."""


def parse_regions(spec: str | Iterable[str] | None) -> tuple[int, ...]:
    """The organ labels of a ``--regions`` value, lungs first and always included.

    Parameters
    ----------
    spec : str, iterable of str or None
        Comma-separated group names (``"lungs,heart,bone"``) or a sequence of them;
        ``None`` or empty: the lungs only.

    Returns
    -------
    tuple of int
        Label values in the order of :data:`REGION_GROUPS`.

    Raises
    ------
    RegionError
        An unknown group name.

    >>> parse_regions("bone,heart")
    (2, 3, 6, 4)
    """
    if spec is None:
        names: list[str] = []
    elif isinstance(spec, str):
        names = [s.strip() for s in spec.split(",") if s.strip()]
    else:
        names = [str(s).strip() for s in spec]
    unknown = sorted(set(names) - set(REGION_GROUPS))
    if unknown:
        raise RegionError(
            f"unknown region {', '.join(repr(u) for u in unknown)}; choose from "
            f"{', '.join(REGION_GROUPS)} (comma-separated; the lungs are always meshed)"
        )
    chosen = {"lungs", *names}
    return tuple(lab for g, labs in REGION_GROUPS.items() if g in chosen for lab in labs)


def region_groups(organs: Iterable[int]) -> list[str]:
    """The group names of organ labels (``[2, 3, 6] -> ["lungs", "heart"]``)."""
    organs = set(int(o) for o in organs)
    return [g for g, labs in REGION_GROUPS.items() if organs & set(labs)]


def drop_small_pieces(
    labels: Volume, organs: Iterable[int], min_ml: float
) -> tuple[Volume, dict[str, dict[str, float]]]:
    """Relabel connected pieces of the non-lung ``organs`` below ``min_ml`` as soft tissue.

    A bone fragment of a few voxels (a costal cartilage tip, a calcification) would be a
    handful of flat tets in the mesh; it is dropped with a log line instead.

    Returns
    -------
    Volume, dict
        The labels (the input itself when nothing was dropped) and per organ name
        ``{"pieces", "dropped", "dropped_ml"}``.
    """
    data = np.asarray(labels.data)
    out = None
    stats: dict[str, dict[str, float]] = {}
    vox = labels.voxel_volume_ml
    for o in organs:
        if o in REGION_GROUPS["lungs"]:
            continue
        # labelled on the organ's box only (the heart's is a fiftieth of the LIDC grid)
        mask = data == o
        box = mask_box(mask) or (slice(0, 0),) * 3
        comp, n = ndimage.label(mask[box], structure=np.ones((3, 3, 3), dtype=bool))
        counts = np.bincount(comp.ravel(), minlength=n + 1)[1:]
        small = np.flatnonzero(counts * vox < min_ml) + 1
        name = L.NAMES.get(int(o), f"label_{o}")
        stats[name] = {
            "pieces": int(n),
            "dropped": int(small.size),
            "dropped_ml": round(float(counts[small - 1].sum() * vox), 3),
        }
        if small.size:
            if out is None:
                out = data.copy()
            out[box][np.isin(comp, small)] = L.SOFT_TISSUE
            log.info(
                "%s: dropped %d of %d pieces below %.2g mL (%.2f mL in all) as soft tissue",
                name,
                small.size,
                n,
                min_ml,
                stats[name]["dropped_ml"],
            )
    return (labels if out is None else labels.with_data(out)), stats


def label_counts(data: np.ndarray, values: Iterable[int]) -> dict[int, int]:
    """Voxel count of each label value in ``values``.

    Parameters
    ----------
    data : ndarray
        Label values (non-negative integers).
    values : iterable of int
        The labels to count.

    Returns
    -------
    dict
        ``{value: count}``.

    Notes
    -----
    One comparison and count per value (27 ms on the 35 M-voxel LIDC labels): for the few
    labels a mesh needs, several times faster than one ``np.bincount`` of the whole volume
    (0.26-0.47 s there; it casts every voxel to a 64-bit index, 280 MB). The body (labels
    >= 1) is ``np.count_nonzero(data)``.
    """
    data = np.asarray(data)
    return {int(v): int(np.count_nonzero(data == v)) for v in values}


def check_regions_present(labels: Volume, organs: Iterable[int]) -> None:
    """Raise :class:`RegionError` naming each chosen organ that has no voxels in ``labels``."""
    organs = [int(o) for o in organs]
    present = label_counts(labels.data, set(organs))
    missing = [o for o in organs if present[o] == 0]
    if missing:
        what = ", ".join(f"{L.NAMES.get(o, o)} (label {o})" for o in missing)
        raise RegionError(
            f"--regions asks for {what}, but the labels have no such voxels: segment them "
            "(a CT with the heart segmenter, or TotalSegmentator labels) or leave them out"
        )


def clear_crop_ends(
    labels: Volume, organs: Iterable[int], margin_mm: float
) -> tuple[Volume, dict[str, float]]:
    """Relabel non-lung organ voxels within ``margin_mm`` of a cropped body end as tissue.

    Where the image cuts through the body (its first or last slice holds body voxels) the
    skin surface has a rim whose chords cut deep inside; a vertebra running into that
    slice would intersect them. Organs are kept ``margin_mm`` (the skin edge) away from
    such ends instead. Slices are along the third voxel axis.

    Returns
    -------
    Volume, dict
        The labels (the input itself when nothing changed) and mL cleared per organ name.
    """
    data = np.asarray(labels.data)
    body_slices = np.flatnonzero((data >= L.SOFT_TISSUE).any(axis=(0, 1)))
    if body_slices.size == 0:
        return labels, {}
    step = float(np.linalg.norm(labels.affine[:3, 2]))
    n = int(np.ceil(margin_mm / step))
    ends = []
    if body_slices[0] == 0:
        ends.append(slice(0, n))
    if body_slices[-1] == data.shape[2] - 1:
        ends.append(slice(max(data.shape[2] - n, 0), data.shape[2]))
    others = [o for o in organs if o not in REGION_GROUPS["lungs"]]
    if not ends or not others:
        return labels, {}
    out = data.copy()
    cleared: dict[str, float] = {}
    for o in others:
        n_vox = 0
        for sl in ends:
            hit = out[:, :, sl] == o
            n_vox += int(hit.sum())
            out[:, :, sl][hit] = L.SOFT_TISSUE
        name = L.NAMES.get(int(o), f"label_{o}")
        cleared[name] = round(n_vox * labels.voxel_volume_ml, 3)
        if n_vox:
            log.info(
                "%s: %.2f mL within %.0f mm of the image's cut through the body left as "
                "soft tissue",
                name,
                cleared[name],
                margin_mm,
            )
    return labels.with_data(out), cleared
