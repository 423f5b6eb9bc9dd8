"""Bone groups (vertebrae, sternum, ribs, other) and numbered ribs, from a bone mask.

The input is the thoraxmesh bone label (:data:`meshgen.labels.BONE`, from
:mod:`meshgen.segment.bone` or a label file), optionally widened by the CT's own HU
(:func:`skeleton_bone`), because the segmentation's bone misses most of the thin
anterior ribs and the sternum on a 3 mm CT. Everything is decided slice by slice
against the body's own axes, no atlas:

``vertebrae``
    Bone in the posterior midline column: ``|x - midline| <= column_mm`` and behind the
    body's centre (the slice's body centroid).
``sternum``
    Bone in the anterior midline: ``|x - midline| <= sternum_mm`` and within
    ``sternum_depth_mm`` of the front of the body at the midline.
``ribs``
    The remaining pieces (26-connected, at least ``min_rib_ml``) that reach to within
    ``joint_mm`` of the column behind the body's centre: a rib's costovertebral end.
``other``
    Every other bone piece: scapulae, clavicles, humeri, fragments. They never reach the
    column, which is how they are told from ribs (a scapula lies 5-7 cm off the midline).

Ribs are **numbered from the top**, on each side separately: removing the column cuts
every rib off at its costovertebral joint, and the pieces are ordered by the height of
their posterior ends (mean z of the voxels within ``joint_mm`` of the column); rib 1 is
the highest rib (the clavicles never reach the column, so "below the clavicle" holds by
construction). The numbering is refused (:class:`~meshgen.errors.SegmentationError`)

- when the CT does not reach rib 1: the lungs' apex or the highest rib touches the
  CT's upper edge (the true rib 1 may be cut off, and every number would shift);
- when one piece holds two posterior ends at different heights (two ribs merged, or a
  rib fused with a scapula through partial volume), or when two consecutive posterior
  ends lie more than ``max_gap_factor`` times the median rib spacing apart (a rib is
  missing from the bone mask).

Heights at the **anterior, midclavicular line** (:func:`rib_heights`): on each side the
midclavicular line is half way between the midline and the lateral edge of the body in
that slice; a rib's height is the mean z of its anterior voxels within ``mcl_band_mm`` of
that line. A rib whose bony part ends before the line (the lower ribs; cartilage is not
bone on CT) takes the height of its anterior end (its most medial anterior voxels). Left
and right are averaged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage as ndi

from meshgen import labels as L
from meshgen.errors import SegmentationError
from meshgen.types import Volume

__all__ = [
    "RibNumbering",
    "bone_groups",
    "number_ribs",
    "rib_heights",
    "skeleton_bone",
    "sternum_heights",
]

log = logging.getLogger(__name__)

_CONN26 = np.ones((3, 3, 3), dtype=bool)


@dataclass(frozen=True)
class _Axes:
    """Per-slice body axes in voxel indices: midline ``xm``, centre ``yc``, front ``yf``,
    lateral edges ``x_lo`` / ``x_hi``; NaN in slices without body."""

    xm: np.ndarray
    yc: np.ndarray
    yf: np.ndarray
    x_lo: np.ndarray
    x_hi: np.ndarray


def _body_axes(body: np.ndarray) -> _Axes:
    nx, ny, _nz = body.shape
    n = body.sum(axis=(0, 1)).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        xm = (body.sum(axis=1) * np.arange(nx)[:, None]).sum(axis=0) / n
        yc = (body.sum(axis=0) * np.arange(ny)[:, None]).sum(axis=0) / n
    xs = body.any(axis=1)
    has = xs.any(axis=0)
    x_lo = np.where(has, np.argmax(xs, axis=0), np.nan)
    x_hi = np.where(has, nx - 1 - np.argmax(xs[::-1], axis=0), np.nan)
    # the front of the body at the midline (the sternum lies just under it)
    col = np.clip(np.nan_to_num(np.round(xm)).astype(int), 0, nx - 1)
    front = body[col, :, np.arange(body.shape[2])]  # (nz, ny)
    yf = np.where(has, ny - 1 - np.argmax(front[:, ::-1], axis=1), np.nan)
    return _Axes(xm, yc, yf, x_lo, x_hi)


def skeleton_bone(labels: Volume, ct: Volume | None = None, *, hu: float = 200.0) -> np.ndarray:
    """The bone mask used for the groups: the bone label, widened by ``ct > hu``.

    The CT term only adds voxels of the body that are neither lung nor airway and that lie
    outside the mediastinum's blood (not inside the per-slice convex hull of the lungs,
    unless in the posterior column), so contrast in the heart and aorta is not taken.

    Parameters
    ----------
    labels : Volume
        thoraxmesh labels.
    ct : Volume, optional
        The CT in HU on the same grid.
    hu : float
        Threshold of the CT term (thin ribs at 3 mm voxels average to 200-400 HU).

    Returns
    -------
    ndarray of bool
    """
    d = np.asarray(labels.data)
    bone = d == L.BONE
    if ct is None:
        return bone
    h = np.asarray(ct.data)
    if h.shape != d.shape:
        raise SegmentationError(f"CT grid {h.shape} differs from the labels' {d.shape}")
    soft = np.isin(d, (L.SOFT_TISSUE, L.BONE))
    lungs = np.isin(d, (L.RIGHT_LUNG, L.LEFT_LUNG))
    # between the lungs along x in each row: the mediastinum (heart, aorta, their contrast)
    nx = d.shape[0]
    ii = np.arange(nx)[:, None, None]
    lo = np.where(lungs, ii, nx).min(axis=0)
    hi = np.where(lungs, ii, -1).max(axis=0)
    inside = (ii > lo[None]) & (ii < hi[None])
    ax = _body_axes(d > 0)
    sp = labels.spacing
    dx = np.abs(ii - ax.xm[None, None, :]) * sp[0]
    jj = np.arange(d.shape[1])[None, :, None]
    column = (dx <= 30.0) & (jj < ax.yc[None, None, :])
    return bone | ((h > hu) & soft & (~inside | column))


def bone_groups(
    labels: Volume,
    bone: np.ndarray | None = None,
    *,
    column_mm: float = 25.0,
    sternum_mm: float = 25.0,
    sternum_depth_mm: float = 40.0,
    joint_mm: float = 12.0,
    min_rib_ml: float = 0.3,
) -> dict[str, np.ndarray]:
    """Split the bone into vertebrae, sternum, ribs and other bone (see the module docstring).

    Parameters
    ----------
    labels : Volume
        thoraxmesh labels (the body is every non-zero voxel).
    bone : ndarray of bool, optional
        Bone mask on the labels' grid (default: the bone label; see :func:`skeleton_bone`).
    column_mm, sternum_mm : float
        Half widths of the vertebral column and of the sternum about the midline.
    sternum_depth_mm : float
        The sternum lies within this depth under the front of the body.
    joint_mm : float
        A rib's posterior end reaches to within this distance of the column.
    min_rib_ml : float
        Smallest rib piece.

    Returns
    -------
    dict of str to ndarray of bool
        ``vertebrae``, ``sternum``, ``ribs``, ``other``: disjoint, their union is the bone.
    """
    groups, _lab, _ribs = _split(
        labels, bone, column_mm, sternum_mm, sternum_depth_mm, joint_mm, min_rib_ml
    )
    return groups


def _split(labels, bone, column_mm, sternum_mm, sternum_depth_mm, joint_mm, min_rib_ml):
    d = np.asarray(labels.data)
    bone = (d == L.BONE) if bone is None else np.asarray(bone, dtype=bool)
    if bone.shape != d.shape:
        raise SegmentationError(f"bone mask {bone.shape} differs from the labels' {d.shape}")
    sp = labels.spacing
    ax = _body_axes(d > 0)
    ii = np.arange(d.shape[0])[:, None, None]
    jj = np.arange(d.shape[1])[None, :, None]
    with np.errstate(invalid="ignore"):
        dx = np.abs(ii - ax.xm[None, None, :]) * sp[0]
        back = jj < ax.yc[None, None, :]
        column = bone & (dx <= column_mm) & back
        sternum = (
            bone
            & (dx <= sternum_mm)
            & ~back
            & ((ax.yf[None, None, :] - jj) * sp[1] <= sternum_depth_mm)
        )
    rest = bone & ~column & ~sternum
    lab, n = ndi.label(rest, structure=_CONN26)
    ribs_idx = np.zeros(0, dtype=np.int64)
    if n:
        size_ml = np.bincount(lab.ravel(), minlength=n + 1) * float(np.prod(sp)) / 1000.0
        with np.errstate(invalid="ignore"):
            near = (lab > 0) & back & (dx <= column_mm + joint_mm)
        touches = np.bincount(lab[near], minlength=n + 1) > 0
        # a rib runs round the chest; a transverse process cut off the column stays near it
        reach_x = ndi.maximum(dx, lab, np.arange(n + 1))
        ok = touches & (size_ml >= min_rib_ml) & (np.asarray(reach_x) >= column_mm + 40.0)
        ok[0] = False
        ribs_idx = np.flatnonzero(ok)
    is_rib = np.zeros(n + 1, dtype=bool)
    is_rib[ribs_idx] = True
    ribs = is_rib[lab]
    groups = {
        "vertebrae": column,
        "sternum": sternum,
        "ribs": ribs,
        "other": rest & ~ribs,
    }
    return groups, lab, (ribs_idx, ax, dx, back, column_mm + joint_mm)


@dataclass(frozen=True)
class RibNumbering:
    """Numbered ribs of one CT.

    Attributes
    ----------
    labels : ndarray of int16
        0 outside the ribs; ``n`` for the patient's right rib ``n``, ``100 + n`` for the
        left rib ``n`` (1 = highest).
    posterior_z : dict of str to list of float
        ``{"right": [...], "left": [...]}``: RAS z (mm) of each rib's posterior end, rib 1
        first.
    groups : dict of str to ndarray of bool
        :func:`bone_groups` of the same bone.
    z_range : (float, float)
        Lower and upper edge of the CT (slice centres), mm.
    """

    labels: np.ndarray
    posterior_z: dict[str, list[float]]
    groups: dict[str, np.ndarray] = field(repr=False)
    z_range: tuple[float, float] = (0.0, 0.0)

    def count(self) -> int:
        """Ribs numbered on both sides (the smaller count of the two)."""
        return min(len(v) for v in self.posterior_z.values())


def number_ribs(
    labels: Volume,
    bone: np.ndarray | None = None,
    *,
    max_gap_factor: float = 1.8,
    merge_gap_mm: float = 8.0,
    merge_extent: float = 0.9,
    **group_options: float,
) -> RibNumbering:
    """Number the ribs 1-12 on each side, from the top (see the module docstring).

    Parameters
    ----------
    labels : Volume
        thoraxmesh labels.
    bone : ndarray of bool, optional
        Bone mask (default: the bone label).
    max_gap_factor : float
        Consecutive posterior ends further apart than this times the median spacing mean
        a rib is missing.
    merge_gap_mm : float
        A piece whose posterior-end voxels split into height clusters separated by more
        than this holds two ribs; so does one whose posterior end spans more than
        ``merge_extent`` times the median spacing of the posterior ends.
    **group_options
        Passed to :func:`bone_groups`.

    Raises
    ------
    SegmentationError
        No ribs, rib 1 not in the CT, merged or missing ribs (the message says which).
    """
    opts = {
        "column_mm": 25.0,
        "sternum_mm": 25.0,
        "sternum_depth_mm": 40.0,
        "joint_mm": 12.0,
        "min_rib_ml": 0.3,
        **group_options,
    }
    groups, lab, (ribs_idx, ax, dx, back, reach) = _split(labels, bone, *opts.values())
    z = _slice_z(labels)
    zr = (float(z.min()), float(z.max()))
    top_k = int(np.argmax(z))
    d = np.asarray(labels.data)
    if not ribs_idx.size:
        raise SegmentationError(
            "no ribs found: no bone piece reaches the vertebral column (is bone segmented?)"
        )
    lungs = np.isin(d, (L.RIGHT_LUNG, L.LEFT_LUNG))
    area = lungs.sum(axis=(0, 1))
    if area.any() and area[top_k] > 0.02 * area.max():
        raise SegmentationError(
            f"the CT does not reach rib 1: the lungs are cut by its upper edge at z = "
            f"{z[top_k]:.1f} mm (the apices lie above it); ribs are numbered from rib 1 down, "
            "so give a CT that holds the lung apices"
        )
    with np.errstate(invalid="ignore"):
        near = np.isin(lab, ribs_idx) & back & (dx <= reach)
    idx = np.argwhere(near)
    comp = lab[near]
    xs = idx[:, 0] - ax.xm[idx[:, 2]]
    # a piece belongs to the side where its posterior end lies (the column cut separates
    # the sides; the sign of x - midline decides)
    sums = np.bincount(comp, weights=xs, minlength=lab.max() + 1)[ribs_idx]
    high_i = _right_is_high_i(labels)
    table = np.zeros(int(lab.max()) + 1, dtype=np.int16)
    post: dict[str, list[float]] = {}
    for side, offset in (("right", 0), ("left", 100)):
        mine = ribs_idx[(sums > 0) == ((side == "right") == high_i)]
        ends = [(c, z[idx[comp == c, 2]]) for c in mine]
        heights = sorted(((float(zc.mean()), c) for c, zc in ends), reverse=True)
        if not heights:
            raise SegmentationError(f"no {side} ribs found")
        hz = np.array([h for h, _ in heights])
        med = float(np.median(-np.diff(hz))) if len(hz) > 2 else np.inf
        for _c, zc in ends:
            zs = np.unique(zc)
            gaps = np.diff(zs)
            # two posterior ends in one piece: a gap between them, or (bridged near the
            # joint) one end taller than most of the spacing between ribs
            if (gaps.size and gaps.max() > merge_gap_mm) or np.ptp(zs) > merge_extent * med:
                raise SegmentationError(
                    f"rib numbering is ambiguous: one {side} bone piece joins the spine from "
                    f"z = {zs.min():.0f} to {zs.max():.0f} mm (two ribs merged, or a rib "
                    "fused with the scapula); the ribs cannot be counted from the top"
                )
        if len(hz) > 2:
            gaps = -np.diff(hz)
            bad = np.flatnonzero(gaps > max_gap_factor * med)
            if bad.size:
                k = int(bad[0])
                raise SegmentationError(
                    f"rib numbering is ambiguous: on the {side}, the posterior ends of ribs "
                    f"{k + 1} and {k + 2} (counted from the top) lie {gaps[k]:.0f} mm apart, "
                    f"{gaps[k] / med:.1f} x the median spacing of {med:.0f} mm; a rib is "
                    "missing from the bone segmentation"
                )
        top_rib = lab == heights[0][1]
        if top_rib[:, :, top_k].any():
            raise SegmentationError(
                f"the CT does not reach rib 1: the highest {side} rib is cut by the CT's "
                f"upper edge at z = {z[top_k]:.1f} mm"
            )
        for n, (_h, c) in enumerate(heights, start=1):
            table[c] = offset + n
        post[side] = [round(h, 2) for h, _ in heights]
    log.info("ribs numbered from the top: %d right, %d left", len(post["right"]), len(post["left"]))
    return RibNumbering(table[lab], post, groups, zr)


def _slice_z(vol: Volume) -> np.ndarray:
    nx, ny, nz = vol.shape
    a = vol.affine
    return a[2, 0] * (nx - 1) / 2 + a[2, 1] * (ny - 1) / 2 + a[2, 2] * np.arange(nz) + a[2, 3]


def _right_is_high_i(vol: Volume) -> bool:
    """True when index ``i`` grows towards the patient's right (RAS +x)."""
    return bool(vol.affine[0, 0] >= 0)


def rib_heights(
    labels: Volume,
    numbering: RibNumbering | np.ndarray,
    *,
    mcl_band_mm: float = 6.0,
    left_offset: int = 100,
) -> dict[str, dict[int, float]]:
    """Height of each numbered rib at the anterior midclavicular line, per side (RAS mm).

    Parameters
    ----------
    labels : Volume
        thoraxmesh labels (for the body's midline and lateral edges).
    numbering : RibNumbering or ndarray of int
        Rib labels: ``n`` right rib ``n``, ``left_offset + n`` left rib ``n``.
    mcl_band_mm : float
        Half width of the band about the midclavicular line.

    Returns
    -------
    dict
        ``{"right": {n: z}, "left": {n: z}, "mean": {n: z}}``; ``mean`` only for ribs
        found on both sides.
    """
    rl = numbering.labels if isinstance(numbering, RibNumbering) else np.asarray(numbering)
    d = np.asarray(labels.data)
    ax = _body_axes(d > 0)
    sp = labels.spacing
    z = _slice_z(labels)
    idx = np.argwhere(rl > 0)
    val = rl[rl > 0].astype(np.int64)
    k = idx[:, 2]
    ant = idx[:, 1] > ax.yc[k]
    right_high = _right_is_high_i(labels)
    out: dict[str, dict[int, float]] = {"right": {}, "left": {}}
    for side, off in (("right", 0), ("left", left_offset)):
        edge = ax.x_hi if (side == "right") == right_high else ax.x_lo
        mcl = 0.5 * (ax.xm + edge)
        sel_side = (val > off) & (val <= off + 50)
        for n in np.unique(val[sel_side]) - off:
            m = (val == off + n) & ant
            if not m.any():
                continue
            dist = np.abs(idx[m, 0] - mcl[k[m]]) * sp[0]
            on = dist <= mcl_band_mm
            if on.any():
                h = float(z[k[m][on]].mean())
            else:
                # bony rib ends before the line: its anterior end, the most medial voxels
                dm = np.abs(idx[m, 0] - ax.xm[k[m]]) * sp[0]
                end = dm <= dm.min() + mcl_band_mm
                h = float(z[k[m][end]].mean())
            out[side][int(n)] = round(h, 2)
    both = sorted(set(out["right"]) & set(out["left"]))
    out["mean"] = {n: round(0.5 * (out["right"][n] + out["left"][n]), 2) for n in both}
    return out


def sternum_heights(labels: Volume, sternum: np.ndarray) -> dict[str, float]:
    """``xiphoid`` (lower tip) and ``sternum_top`` of a sternum mask (RAS mm).

    Raises
    ------
    SegmentationError
        An empty sternum mask.
    """
    ks = np.flatnonzero(np.asarray(sternum).any(axis=(0, 1)))
    if not ks.size:
        raise SegmentationError("no sternum found in the bone segmentation")
    # the largest run of slices: stray bone (a calcified cartilage) does not move the tip
    runs = np.split(ks, np.flatnonzero(np.diff(ks) > 2) + 1)
    best = max(runs, key=len)
    z = _slice_z(labels)[best]
    return {"xiphoid": round(float(z.min()), 2), "sternum_top": round(float(z.max()), 2)}
