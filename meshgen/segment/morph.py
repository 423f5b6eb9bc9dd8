"""Mask helpers for :mod:`meshgen.segment`: coarse/fine grids, components, hole filling.

Everything works on 3D boolean arrays indexed ``[i, j, k]`` with ``k`` the slice axis.
"In-plane" operations never connect voxels of different slices; the in-plane border of a
volume is its four side faces (``i`` or ``j`` at the edge), never the top/bottom slabs,
so that a CT cut through the lungs still sees them as enclosed.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

__all__ = [
    "block_reduce_xy",
    "border_components",
    "cross_morph",
    "disk_morph_xy",
    "disk_xy",
    "fill_holes_inplane",
    "keep_large_components",
    "largest_component",
    "mask_box",
    "refine_band",
    "upsample_xy",
]

#: 6-connectivity in 3D (faces), and its in-plane 4-connected counterpart.
CONN6 = ndi.generate_binary_structure(3, 1)
CROSS_XY = np.zeros((3, 3, 3), dtype=bool)
CROSS_XY[:, :, 1] = ndi.generate_binary_structure(2, 1)


def disk_xy(radius: float) -> np.ndarray:
    """In-plane disk of ``radius`` voxels as a ``(2r+1, 2r+1, 1)`` structuring element."""
    r = int(np.ceil(radius))
    ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
    return (ii**2 + jj**2 <= radius**2 + 1e-9)[:, :, None]


def _disk_rectangles(radius: float) -> list[tuple[int, int]]:
    """Half-sizes ``(hi, hj)`` of rectangles whose union is :func:`disk_xy` of ``radius``.

    Row ``di`` of the disk spans ``|dj| <= w(di)``, ``w`` falling with ``|di|``: each
    distinct width ``w`` with the largest ``|di|`` that still has it is one rectangle.
    """
    disk = disk_xy(radius)[:, :, 0]
    counts = disk.sum(axis=1)[disk.shape[0] // 2 :]
    widths = counts[counts > 0] // 2  # half-width of the rows di = 0, 1, ... that hold any
    rects = []
    for di in range(len(widths)):
        if di == len(widths) - 1 or widths[di + 1] < widths[di]:
            rects.append((di, int(widths[di])))
    return rects


def disk_morph_xy(mask: np.ndarray, radius: float, *, erode: bool) -> np.ndarray:
    """``ndi.binary_erosion`` (``erode``) or ``ndi.binary_dilation`` of a 3D mask with
    :func:`disk_xy` of ``radius``, voxel for voxel, at a fraction of the cost.

    The disk is a union of rectangles (:func:`_disk_rectangles`): its erosion is the
    intersection of the rectangles' erosions, its dilation the union of their dilations,
    and a rectangle's is a run of shifted ANDs (ORs) along ``i`` and then ``j``, outside
    the volume empty as ``border_value=0`` has it.
    """
    a = np.asarray(mask, dtype=bool)
    out = None
    for hi, hj in _disk_rectangles(radius):
        r = _run_along(_run_along(a, hi, 0, erode), hj, 1, erode)
        if out is None:
            out = r.copy() if r is a else r
        elif erode:
            out &= r
        else:
            out |= r
    return out


def cross_morph(mask: np.ndarray, *, erode: bool, axes: tuple[int, ...] = (0, 1, 2)) -> np.ndarray:
    """``ndi.binary_erosion`` (``erode``) or ``ndi.binary_dilation`` of a 3D mask with the
    face-neighbour cross of ``axes`` (all three: :data:`CONN6`; ``(0, 1)``:
    :data:`CROSS_XY`), voxel for voxel: the cross is the union of one 3-voxel line per
    axis, so the result is the intersection (union) of three shifted ANDs (ORs)."""
    a = np.asarray(mask, dtype=bool)
    out = _run_along(a, 1, axes[0], erode)
    for axis in axes[1:]:
        if erode:
            out &= _run_along(a, 1, axis, erode)
        else:
            out |= _run_along(a, 1, axis, erode)
    return out


def _run_along(a: np.ndarray, h: int, axis: int, erode: bool) -> np.ndarray:
    """AND (``erode``) or OR of ``a`` over the window ``[-h, h]`` along ``axis``, False
    beyond the ends; ``a`` itself when ``h == 0``."""
    if h == 0:
        return a
    out = a.copy()

    def at(sl: slice) -> tuple[slice, ...]:
        return (slice(None),) * axis + (sl,)

    n = a.shape[axis]
    for d in range(1, min(h, n) + 1):
        if erode:
            out[at(slice(d, None))] &= a[at(slice(None, -d))]
            out[at(slice(None, -d))] &= a[at(slice(d, None))]
        else:
            out[at(slice(d, None))] |= a[at(slice(None, -d))]
            out[at(slice(None, -d))] |= a[at(slice(d, None))]
    if erode:  # the window reaches beyond the ends there
        out[at(slice(None, h))] = False
        out[at(slice(max(n - h, 0), None))] = False
    return out


def block_reduce_xy(a: np.ndarray, f: int, how: str = "mean") -> np.ndarray:
    """Reduce ``f x f`` in-plane blocks (edge-padded) by ``mean``, ``max`` or ``any``."""
    if f == 1:
        return a.copy() if how != "mean" else a.astype(np.float32)
    if how == "max":
        return _block_max_xy(a, f)
    if how == "any":
        return _block_max_xy(a if a.dtype == bool else a != 0, f)
    if how != "mean":
        raise ValueError(f"how must be 'mean', 'max' or 'any', got {how!r}")
    nx, ny, nz = a.shape
    px, py = (-nx) % f, (-ny) % f
    if px or py:
        a = np.pad(a, ((0, px), (0, py), (0, 0)), mode="edge")
    b = a.reshape(a.shape[0] // f, f, a.shape[1] // f, f, nz)
    return b.mean(axis=(1, 3), dtype=np.float32)


def _block_max_xy(a: np.ndarray, f: int) -> np.ndarray:
    """Maximum (``any`` for masks) of ``f x f`` in-plane blocks, the last ones partial.

    The same as the maximum of the edge-padded volume (a repeated edge voxel changes no
    maximum) without its copy: full blocks are reduced through a strided view, the partial
    last row, column and corner apart.
    """
    nx, ny, nz = a.shape
    bx, by, fx, fy = -(-nx // f), -(-ny // f), nx // f, ny // f
    out = np.empty((bx, by, nz), dtype=a.dtype)
    out[:fx, :fy] = a[: fx * f, : fy * f].reshape(fx, f, fy, f, nz).max(axis=(1, 3))
    if fx < bx:
        out[fx, :fy] = a[fx * f :, : fy * f].reshape(nx - fx * f, fy, f, nz).max(axis=(0, 2))
    if fy < by:
        out[:fx, fy] = a[: fx * f, fy * f :].reshape(fx, f, ny - fy * f, nz).max(axis=(1, 2))
    if fx < bx and fy < by:
        out[fx, fy] = a[fx * f :, fy * f :].max(axis=(0, 1))
    return out


def upsample_xy(m: np.ndarray, f: int, shape: tuple[int, int, int]) -> np.ndarray:
    """Inverse of :func:`block_reduce_xy` for masks: repeat each block, crop to ``shape``."""
    if f == 1:
        return m
    nx, ny, nz = m.shape
    # one copy through a broadcast view (two np.repeat calls would copy twice)
    up = np.broadcast_to(m[:, None, :, None, :], (nx, f, ny, f, nz)).reshape(nx * f, ny * f, nz)
    return up[: shape[0], : shape[1], : shape[2]]


def mask_box(mask: np.ndarray, margin: int = 0) -> tuple[slice, slice, slice] | None:
    """Index box of the set voxels of a 3D mask grown by ``margin`` (clipped), or ``None``.

    One pass over the volume (the projection on the first two axes), the third axis read
    on the box only: cheaper than three projections or :func:`scipy.ndimage.find_objects`.

    Examples
    --------
    >>> m = np.zeros((6, 7, 8), bool); m[2:4, 1, 5:7] = True
    >>> mask_box(m)
    (slice(2, 4, None), slice(1, 2, None), slice(5, 7, None))
    >>> mask_box(m, 2)[2], mask_box(~np.ones((2, 2, 2), bool)) is None
    (slice(3, 8, None), True)
    """
    m = np.asarray(mask, dtype=bool)
    ij = m.any(axis=2)
    i = np.flatnonzero(ij.any(axis=1))
    if i.size == 0:
        return None
    j = np.flatnonzero(ij.any(axis=0))
    k = np.flatnonzero(m[i[0] : i[-1] + 1, j[0] : j[-1] + 1].any(axis=(0, 1)))
    return tuple(
        slice(max(int(a[0]) - margin, 0), min(int(a[-1]) + 1 + margin, n))
        for a, n in zip((i, j, k), m.shape, strict=True)
    )  # type: ignore[return-value]


def component_sizes(labels: np.ndarray, n: int) -> np.ndarray:
    """Voxel count of components ``0..n`` (index 0 is the background)."""
    return np.bincount(labels.ravel(), minlength=n + 1)


def largest_component(mask: np.ndarray, structure: np.ndarray = CONN6) -> np.ndarray:
    """The largest connected component of ``mask`` (empty if ``mask`` is empty)."""
    lab, n = ndi.label(mask, structure=structure)
    if n == 0:
        return np.zeros_like(mask, dtype=bool)
    sizes = component_sizes(lab, n)
    sizes[0] = 0
    return lab == int(np.argmax(sizes))


def keep_large_components(
    mask: np.ndarray, min_voxels: float, structure: np.ndarray = CONN6
) -> np.ndarray:
    """``mask`` without its components smaller than ``min_voxels``."""
    lab, n = ndi.label(mask, structure=structure)
    if n == 0:
        return mask.copy()
    keep = component_sizes(lab, n) >= min_voxels
    keep[0] = False
    return keep[lab]


def border_components(mask: np.ndarray, structure: np.ndarray = CONN6) -> np.ndarray:
    """Components of ``mask`` touching the in-plane border (the four side faces)."""
    lab, n = ndi.label(mask, structure=structure)
    if n == 0:
        return np.zeros_like(mask, dtype=bool)
    edge = np.unique(
        np.concatenate([lab[0].ravel(), lab[-1].ravel(), lab[:, 0].ravel(), lab[:, -1].ravel()])
    )
    hit = np.zeros(n + 1, dtype=bool)
    hit[edge] = True
    hit[0] = False
    return hit[lab]


def fill_holes_inplane(mask: np.ndarray, max_area: float | None = None) -> np.ndarray:
    """Fill the holes of every axial slice (regions not reachable from the slice border).

    Parameters
    ----------
    mask : ndarray of bool of shape (nx, ny, nz)
    max_area : float, optional
        Only fill holes of at most this many pixels (vessels and nodules inside a lung,
        not the diaphragm dome that a lung base rings in the slices above the dome's top).
    """
    out = mask.copy()
    # A hole lies inside the mask's box, and the box grown by one voxel in-plane has a
    # background ring (or the volume's border) around it that joins everything outside:
    # the holes found in that box are those of the whole slices, at a fraction of the cost.
    # (the slice axis's margin is harmless: in-plane operations never join slices)
    box = mask_box(mask, 1)
    if box is None:
        return out
    sub = mask[box]
    inside = ~sub & ~border_components(~sub, structure=CROSS_XY)
    if max_area is None:
        out[box] |= inside
        return out
    lab, n = ndi.label(inside, structure=CROSS_XY)  # one component = one hole in one slice
    if n == 0:
        return out
    small = component_sizes(lab, n) <= max_area
    small[0] = False
    out[box] |= small[lab]
    return out


def refine_band(mask_c: np.ndarray, ok, f: int, shape) -> np.ndarray:
    """Bring a coarse mask to the fine grid, refining its boundary.

    The coarse interior (eroded by one coarse voxel in-plane) is kept whole; in the
    one-coarse-voxel band around the boundary a fine voxel belongs to the mask where
    ``ok`` (e.g. the fine-grid threshold) says so. Work is confined to the mask's
    bounding box.

    Parameters
    ----------
    mask_c : ndarray of bool
        Mask on the coarse grid (``f`` x ``f`` in-plane blocks).
    ok : ndarray of bool of shape ``shape``, or callable
        Fine-grid criterion used in the band; a callable gets the fine-grid box (a tuple
        of slices) and returns the criterion there, so it is only computed where needed.
    shape : tuple of int
        Fine grid shape.
    """
    out = np.zeros(shape, dtype=bool)
    # the dilation and erosion on the mask's box grown by one voxel: what they give there
    # is what they give on the whole grid (outside it both are empty), and the box of the
    # dilated mask is that grown box clipped to the slices holding the mask
    box = mask_box(mask_c, 1)
    if box is None:
        return out
    bc = (box[0], box[1], mask_box(mask_c)[2])
    sub_c = mask_c[bc]
    outer = cross_morph(sub_c, erode=False, axes=(0, 1))
    inner = cross_morph(sub_c, erode=True, axes=(0, 1))
    bf = tuple(
        slice(b.start * g, min(b.stop * g, n)) for b, g, n in zip(bc, (f, f, 1), shape, strict=True)
    )
    sub_shape = tuple(b.stop - b.start for b in bf)
    band = upsample_xy(outer & ~inner, f, sub_shape)
    crit = ok(bf) if callable(ok) else ok[bf]
    out[bf] = upsample_xy(inner, f, sub_shape) | (band & crit)
    return out
