"""Per-piece iso-levels: each piece of a smoothed mask keeps the volume of its labels.

The 0.5 level of a Gaussian-smoothed mask keeps the volume of flat and gently curved
parts, but a part thinner than about 1.4 sigma vanishes (its smoothed peak stays below
0.5) and thin parts shrink; an opening (:func:`meshgen.surface.field.smoothed_mask`'s
``open_radius``) takes away what the edge length cannot follow. For bone, whose ribs are a
few mm thick, that was 29 % of the mask on the LIDC CT. Here the pseudo-distance of each
connected piece of the labels is shifted by its own constant (at most ``max_shift`` mm) so
that its level set encloses the piece's label volume again: the volume a thin part cannot
keep is spread as a fraction of a mm over the rest of the piece.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy import ndimage as ndi
from scipy.spatial import cKDTree
from scipy.special import ndtr, ndtri

from meshgen.surface.field import SmoothedMask
from meshgen.types import Volume

__all__ = ["keep_piece_volumes"]

log = logging.getLogger(__name__)

_CONN26 = np.ones((3, 3, 3), dtype=bool)
#: Fractions are clipped like :class:`~meshgen.surface.field.SmoothedMask` does.
_EPS = 1e-6


def keep_piece_volumes(
    mask: SmoothedMask,
    labels: Volume,
    members: tuple[int, ...],
    *,
    max_shift: float,
    name: str = "mask",
) -> tuple[SmoothedMask, dict[str, float]]:
    """``mask`` with each piece's level moved so that it encloses its label volume.

    Parameters
    ----------
    mask : SmoothedMask
        The smoothed mask of ``labels in members`` (:func:`~meshgen.surface.field.smoothed_mask`,
        any opening included); its grid must be axis-aligned with the label grid.
    labels : Volume
        The label volume the mask was made from.
    members : tuple of int
        Label values of the mask.
    max_shift : float
        Largest shift (mm) of a piece's surface along its normal, either way.
    name : str
        What the mask is, for messages.

    Returns
    -------
    SmoothedMask, dict
        The shifted mask (same grid, sigma and ``volume_ml``) and ``{"pieces",
        "capped" (pieces whose shift hit ``max_shift``), "too_thin", "too_thin_ml" (pieces
        with nothing inside their 0.5 level, left as they are), "median_shift_mm",
        "max_shift_mm", "before_ml", "after_ml", "labels_ml"}``.

    Raises
    ------
    ValueError
        ``max_shift`` not positive, or grids that are not axis-aligned.

    >>> data = np.zeros((40, 40, 40), dtype=np.uint8)
    >>> data[10:30, 10:30, 19:21] = 1  # a 2 mm plate: its smoothed 0.5 level is thinner
    >>> from meshgen.surface.field import smoothed_mask, ImplicitSurface
    >>> lab = Volume(data, np.eye(4))
    >>> m = smoothed_mask(lab, [1], sigma=1.0, work_spacing=1.0, keep_largest=False)
    >>> kept, stats = keep_piece_volumes(m, lab, (1,), max_shift=1.0)
    >>> v0, v1 = (ImplicitSurface([(x, 1.0, 0.0)]).volume() for x in (m, kept))
    >>> bool(v0 < 700 < v1 < 900)
    True
    """
    if not max_shift > 0:
        raise ValueError(f"max_shift must be positive, got {max_shift!r}")
    # Working-grid index -> label-grid index, per axis (both grids are axis-aligned).
    to_label = np.linalg.inv(labels.affine) @ mask.affine
    scale = np.diag(to_label[:3, :3])
    if not np.allclose(to_label[:3, :3], np.diag(scale), atol=1e-6 * np.abs(scale).max()):
        raise ValueError(f"the {name} mask's grid is not axis-aligned with the label grid")
    data = np.asarray(labels.data)
    binary = np.isin(data, np.asarray(members))
    comp, n = ndi.label(binary, structure=_CONN26)
    values = mask.values
    wvox = abs(float(np.linalg.det(mask.affine[:3, :3])))  # mm^3 per working voxel
    before = float(np.count_nonzero(values > 0.5)) * wvox
    stats = {"pieces": int(n), "capped": 0, "too_thin": 0, "too_thin_ml": 0.0}
    stats.update(median_shift_mm=0.0, max_shift_mm=0.0)
    stats.update(before_ml=before / 1000.0, after_ml=before / 1000.0)
    stats["labels_ml"] = float(binary.sum()) * labels.voxel_volume_ml
    if n == 0:
        return mask, stats
    axes = []
    for a in range(3):
        idx = np.rint(scale[a] * np.arange(values.shape[a]) + to_label[a, 3]).astype(np.int64)
        inside = (idx >= 0) & (idx < data.shape[a])
        axes.append((np.clip(idx, 0, data.shape[a] - 1), inside))
    seed = comp[np.ix_(*(i for i, _ in axes))]
    seed[~np.logical_and.outer(np.logical_and.outer(axes[0][1], axes[1][1]), axes[2][1])] = 0
    work = np.abs(scale) * labels.spacing
    floor = float(ndtr(-max_shift / mask.sigma))  # the lowest level the cap allows
    # Only voxels above half the floor can be inside a shifted level: each belongs to the
    # piece of its nearest seed voxel (a piece's territory).
    flat = values.ravel()
    reach = np.flatnonzero(flat > 0.5 * floor)
    if not seed.any():
        return mask, stats
    # The nearest seed of a voxel outside the seeds is on a piece's boundary (a step
    # towards it from an inner one is nearer), so only those are searched, only for them.
    edge = (seed > 0) & ~ndi.binary_erosion(seed > 0)
    seeds = np.flatnonzero(edge.ravel())
    territory = seed.ravel()[reach]
    out_r = np.flatnonzero(territory == 0)
    tree = cKDTree(np.column_stack(np.unravel_index(seeds, values.shape)) * work)
    _, near = tree.query(np.column_stack(np.unravel_index(reach[out_r], values.shape)) * work)
    territory[out_r] = seed.ravel()[seeds[near]]
    v_r = flat[reach].astype(np.float64)
    # Target of each piece in working voxels: its label volume.
    target = np.bincount(comp.ravel(), minlength=n + 1)[1:] * (
        labels.voxel_volume_ml * 1000.0 / wvox
    )
    # The level of piece p is the target-th largest value in its territory (among those
    # above the floor the shift cap allows).
    cand = v_r > floor
    t_c, v_c = territory[cand], v_r[cand]
    order = np.lexsort((-v_c, t_c))
    t_c, v_c = t_c[order], v_c[order]
    starts = np.searchsorted(t_c, np.arange(1, n + 2))
    count = np.diff(starts)
    k = np.clip(np.rint(target).astype(np.int64), 1, None)
    have = count > 0
    level = np.full(n, floor)  # a piece short of voxels above the floor: the capped shift
    enough = have & (k <= count)
    level[enough] = v_c[starts[:-1][enough] + k[enough] - 1]
    d_r = ndtri(np.clip(v_r, _EPS, 1.0 - _EPS))
    inside0 = np.bincount(territory[v_r > 0.5], minlength=n + 1)[1:]
    # A piece with nothing left inside its 0.5 level is thinner everywhere than the opening
    # (the edge length) allows: it is not grown back out of its partial-volume remnants.
    have &= inside0 > 0
    shift = np.where(have, -mask.sigma * ndtri(np.clip(level, _EPS, 1.0 - _EPS)), 0.0)
    shift = np.clip(shift, -max_shift, max_shift)

    # The field is zero beyond the reach, so it is smoothed on the reach's box grown by
    # the kernel's radius alone (the same numbers as on the whole grid).
    radius = np.ceil(3.0 * mask.sigma / work).astype(int) + 1
    r_ijk = np.unravel_index(reach, values.shape)
    box = tuple(
        slice(max(int(i.min()) - r, 0), min(int(i.max()) + r + 1, m))
        for i, r, m in zip(r_ijk, radius, values.shape, strict=True)
    )
    in_box = tuple(i - b.start for i, b in zip(r_ijk, box, strict=True))

    def shifted(shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The shift field on ``box`` (smoothed across where territories meet, so no step
        in it makes a wall there) and the voxels of each piece inside the shifted level."""
        field = np.zeros(tuple(b.stop - b.start for b in box), dtype=np.float32)
        field[in_box] = np.concatenate([[0.0], shift])[territory]
        field = ndi.gaussian_filter(field, mask.sigma / work, mode="constant", truncate=3.0)
        got = np.bincount(territory[d_r + field[in_box] / mask.sigma > 0], minlength=n + 1)
        return field, got[1:]

    field, got = shifted(shift)
    # The smoothing of the field takes a little of each shift near its piece's edges: one
    # secant step per piece on its own volume.
    moved_by = got - inside0
    ok = have & (np.abs(shift) > 1e-6) & (moved_by != 0)
    shift[ok] *= (target[ok] - inside0[ok]) / moved_by[ok]
    shift = np.clip(shift, -max_shift, max_shift)
    capped = have & (np.abs(shift) >= max_shift * (1.0 - 1e-9))
    field, _ = shifted(shift)
    moved = np.nonzero(field)
    out = values.copy()
    part = out[box]
    v = np.clip(part[moved].astype(np.float64), _EPS, 1.0 - _EPS)
    part[moved] = ndtr(ndtri(v) + field[moved] / mask.sigma)
    after = float(np.count_nonzero(out > 0.5)) * wvox
    stats.update(
        capped=int(capped.sum()),
        too_thin=int((~have).sum()),
        too_thin_ml=round(float(target[~have].sum()) * wvox / 1000.0, 3),
        median_shift_mm=round(float(np.median(shift[have])), 3) if have.any() else 0.0,
        max_shift_mm=round(float(np.abs(shift).max()), 3),
        after_ml=after / 1000.0,
    )
    log.info(
        "%s: %d pieces' levels moved to their label volumes (median shift %.2f mm, %d at "
        "the %.2f mm cap; %d too thin for the opening, %.2f mL): %.1f -> %.1f mL (labels "
        "%.1f mL)",
        name, n, stats["median_shift_mm"], stats["capped"], max_shift, stats["too_thin"],
        stats["too_thin_ml"], before / 1000.0, after / 1000.0, stats["labels_ml"],
    )  # fmt: skip
    return (
        SmoothedMask(
            values=out,
            affine=mask.affine,
            sigma=mask.sigma,
            volume_ml=mask.volume_ml,
            repairs=mask.repairs,
        ),
        stats,
    )
