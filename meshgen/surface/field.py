"""Smooth implicit surfaces from a label volume.

A binary organ mask is block-averaged to a working grid (partial-volume fractions), then
Gaussian-smoothed with width ``sigma`` (mm). For a smoothed half-space the value is
``Phi(d / sigma)`` with ``d`` the signed distance (inside positive) and ``Phi`` the normal
CDF, so ``sigma * Phi^-1(value)`` is a *pseudo-distance* in mm: zero on the organ surface
(the 0.5 level, which keeps the voxel volume of flat and gently curved parts), of unit
gradient near it, and usable for offsets such as "at least 3 mm inside the skin".

An :class:`ImplicitSurface` is the minimum of several such terms (a CSG intersection):
the lungs are intersected with the thorax eroded by a clearance and with the outside of the
other lung, which nests them with a guaranteed gap before any triangle exists.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage as ndi
from scipy.special import ndtr, ndtri

from meshgen.errors import SegmentationError
from meshgen.segment.morph import mask_box
from meshgen.segment.topology import HandleRepair, fill_handles, keep_topology, mask_topology
from meshgen.types import Volume, affine_rows, transform_points

__all__ = ["ImplicitSurface", "SmoothedMask", "smoothed_mask", "trilinear"]

#: Fractions are clipped to [EPS, 1 - EPS] before Phi^-1, which bounds |d| to 4.75 sigma.
_EPS = 1e-6
#: Phi^-1 at the clipped ends.
_NDTRI_LO, _NDTRI_HI = (float(x) for x in ndtri(np.array([_EPS, 1.0 - _EPS])))


def trilinear(values: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    """``ndi.map_coordinates(values, ijk, order=1, mode="constant", cval=0.0)``, bit for bit.

    scipy's loop, on whole arrays: a point outside ``[0, n - 1]`` on an axis gets 0; else
    the weights are ``w0 = 1 - (x - floor(x))`` and ``w1 = 1 - w0`` per axis, and the
    eight corners are summed as ``((v * wx) * wy) * wz`` in C order (last axis fastest)
    from 0.0 in float64, the sum rounded to ``values.dtype``. A point on the last plane of
    an axis is read from the cell below it (weights 0 and 1 instead of 1 and 0 beyond the
    array): the same nonzero terms in the same order, so the same sum. About 40 % faster
    than scipy on the remeshing's points (6.3 million in the full LIDC CT's surfaces).

    Parameters
    ----------
    values : ndarray of shape (nx, ny, nz)
        (An axis shorter than 2 is left to scipy.)
    ijk : ndarray of float64, shape (3, n)
        Fractional voxel indices.

    Returns
    -------
    ndarray of shape (n,), ``values.dtype``
    """
    shape = values.shape
    if min(shape) < 2:  # no cell below the last plane
        return ndi.map_coordinates(values, ijk, order=1, mode="constant", cval=0.0)
    flat = values.reshape(-1)
    x, y, z = ijk[0], ijk[1], ijk[2]
    inside = (x >= 0) & (x <= shape[0] - 1)
    inside &= (y >= 0) & (y <= shape[1] - 1)
    inside &= (z >= 0) & (z <= shape[2] - 1)
    rows = np.flatnonzero(inside)
    whole = rows.size == ijk.shape[1]
    strides = (shape[1] * shape[2], shape[2], 1)
    base = np.zeros(rows.size, dtype=np.intp)
    weights = []
    for axis, c in enumerate((x, y, z)):
        if not whole:
            c = c[rows]
        f = np.floor(c)
        np.minimum(f, shape[axis] - 2, out=f)
        w0 = 1.0 - (c - f)
        weights.append((w0, 1.0 - w0))
        base += f.astype(np.intp) * strides[axis]
    t = np.zeros(rows.size)
    for a in range(2):
        for b in range(2):
            for c in range(2):
                # a gather from the shifted view: no index array per corner
                coeff = flat[a * strides[0] + b * strides[1] + c :][base].astype(np.float64)
                coeff *= weights[0][a]
                coeff *= weights[1][b]
                coeff *= weights[2][c]
                t += coeff
    if whole:
        return t.astype(values.dtype)
    out = np.zeros(ijk.shape[1], dtype=values.dtype)
    out[rows] = t
    return out


@dataclass(frozen=True, eq=False)
class SmoothedMask:
    """A Gaussian-smoothed mask on a grid, read as a pseudo-distance.

    Attributes
    ----------
    values : ndarray of shape (nx, ny, nz), float32
        Smoothed fractions in [0, 1].
    affine : ndarray of shape (4, 4)
        Voxel index to RAS mm of ``values``.
    sigma : float
        Gaussian width in mm.
    volume_ml : float
        Volume of the (cleaned) binary mask in millilitres.
    repairs : tuple of dict
        Tunnels plugged to keep the mask genus 0 (``genus_zero``): ``stage``
        (``"opening"``: a piece the opening would have removed, put back; ``"mask"``: a
        tunnel of the cleaned binary mask; ``"smoothed"``: of its 0.5 level), ``location_mm``
        (RAS), ``volume_ml`` and ``radius_mm`` of the closing that plugged it.
    """

    values: np.ndarray
    affine: np.ndarray
    sigma: float
    volume_ml: float
    repairs: tuple[dict, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "_inv", np.linalg.inv(self.affine))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Pseudo signed distance (mm, inside positive) at ``points`` (n, 3) in RAS mm."""
        inv = self._inv  # type: ignore[attr-defined]
        ijk = affine_rows(points, inv[:3, :3], inv[:3, 3])
        return self.from_fractions(trilinear(self.values, ijk))

    def from_fractions(self, fractions: np.ndarray) -> np.ndarray:
        """Pseudo signed distance (mm) of smoothed fractions, as :meth:`distance` maps them.

        Parameters
        ----------
        fractions : ndarray of float32
            Values of the field (interpolated, or ``values`` at voxel centres).

        Returns
        -------
        ndarray of float64
        """
        v = np.asarray(fractions).astype(np.float64)
        # Most points of a grid or a volume count lie where the field is saturated (0 or 1
        # beyond 4 sigma): they get the clipped ends' values, Phi^-1 runs on the rest only
        # (the same numbers as clipping everything, at a fraction of the cost).
        lo, hi = v <= _EPS, v >= 1.0 - _EPS
        mid = ~(lo | hi)
        d = np.where(hi, _NDTRI_HI, _NDTRI_LO)  # lo and hi are disjoint; mid comes next
        d[mid] = ndtri(v[mid])
        d *= self.sigma
        return d

    def bounds(self, threshold: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """RAS-mm box ``(lo, hi)`` of the voxels above ``threshold``."""
        # the index box (not every voxel's index: np.argwhere of the thorax grid was a
        # quarter of a second per surface)
        box = mask_box(self.values > threshold)
        if box is None:
            raise ValueError("empty mask")
        corners = np.array(
            [[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=np.float64
        )
        lo = np.array([b.start for b in box], dtype=np.float64) - 1.0
        hi = np.array([b.stop - 1 for b in box], dtype=np.float64) + 1.0
        pts = lo + corners * (hi - lo)
        ras = transform_points(pts, self.affine[:3, :3], self.affine[:3, 3])
        return ras.min(axis=0), ras.max(axis=0)


@dataclass(frozen=True, eq=False)
class ImplicitSurface:
    """The surface ``f(x) = 0`` of ``f = min_k (sign_k * d_k(x) - offset_k)``; inside f > 0.

    Attributes
    ----------
    terms : sequence of (SmoothedMask, sign, offset)
        ``sign = +1`` keeps the inside of the mask, ``-1`` its outside; ``offset`` (mm)
        moves the boundary inwards by that much.
    name : str
        What the surface bounds.
    """

    terms: Sequence[tuple[SmoothedMask, float, float]]
    name: str = ""

    @property
    def primary(self) -> SmoothedMask:
        return self.terms[0][0]

    @property
    def primary_level(self) -> float:
        """Smoothed fraction of the primary mask inside which ``f > 0`` can hold: 0.5, or
        less when the first term grows the mask outwards (a negative offset)."""
        _, sign, offset = self.terms[0]
        if sign > 0 and offset < 0:
            return float(ndtr(offset / self.primary.sigma))
        return 0.5

    def value(self, points: np.ndarray) -> np.ndarray:
        """``f`` (mm) at ``points`` of shape (n, 3) in RAS mm."""
        points = np.asarray(points, dtype=np.float64)
        out = np.full(points.shape[0], np.inf)
        for mask, sign, offset in self.terms:
            np.minimum(out, sign * mask.distance(points) - offset, out=out)
        return out

    def gradient(self, points: np.ndarray, step: float | None = None) -> np.ndarray:
        """Central-difference gradient of ``f``, shape (n, 3), per mm."""
        h = 0.5 * float(np.abs(self.primary.affine[:3, :3]).max()) if step is None else step
        offsets = np.concatenate([np.eye(3), -np.eye(3)]) * h
        v = self.value((points[None, :, :] + offsets[:, None, :]).reshape(-1, 3))
        v = v.reshape(6, -1)
        return ((v[:3] - v[3:]) / (2.0 * h)).T

    def project(self, points: np.ndarray, iterations: int = 4, max_step: float = 2.0) -> np.ndarray:
        """Move ``points`` (n, 3) onto ``f = 0`` by damped Newton steps along the gradient.

        Steps are capped at ``max_step`` mm so a point in a flat (saturated) part of the
        field cannot jump across the organ.
        """
        x = np.array(points, dtype=np.float64)
        # Chord method: the gradient of the first step is kept (points move less than a
        # voxel along it), so each further step costs one evaluation instead of seven.
        g = self.gradient(x)
        gg = np.einsum("ij,ij->i", g, g)
        ok = gg > 1e-8
        direction = np.zeros_like(x)
        direction[ok] = g[ok] / gg[ok][:, None]
        for _ in range(iterations):
            f = self.value(x)
            if np.abs(f).max() < 1e-3:
                break
            step = -f[:, None] * direction
            length = np.linalg.norm(step, axis=1)
            scale = np.minimum(1.0, max_step / np.maximum(length, 1e-300))
            x += step * scale[:, None]
        return x

    def inside_voxels(self) -> tuple[np.ndarray, np.ndarray]:
        """The primary mask's voxels above :attr:`primary_level`, and where ``f > 0`` there.

        Every term is at most the primary one, so only those voxels can be inside. Computed
        once per surface and kept (read-only): the volume, the handle cut
        (:func:`meshgen.surface.genus.cut_handles`) and the mesh report all ask for it, and
        on the LIDC lungs each evaluation is a few million points.

        Returns
        -------
        idx : ndarray of int, shape (n, 3)
            Voxel indices of the primary grid.
        inside : ndarray of bool, shape (n,)
            ``f > 0`` at those voxel centres.
        """
        cached = self.__dict__.get("_inside_voxels")
        if cached is not None:
            return cached
        m = self.primary
        idx = np.argwhere(m.values > self.primary_level)
        _, sign, offset = self.terms[0]
        # The primary term at its own voxel centres is the stored value: linear
        # interpolation at (within round-off of) an integer index returns it unchanged, so
        # this skips one interpolation of every point and gives the same numbers.
        inside = sign * m.from_fractions(m.values[tuple(idx.T)]) - offset > 0
        if len(self.terms) > 1:
            pts = affine_rows(idx, m.affine[:3, :3], m.affine[:3, 3]).T
            # min_k f_k > 0 holds where every term is positive: each further term is read
            # only where the ones before it left the point inside
            for mask, sign, offset in self.terms[1:]:
                alive = np.flatnonzero(inside)
                inside[alive] = sign * mask.distance(pts[alive]) - offset > 0
        idx.setflags(write=False)
        inside.setflags(write=False)
        object.__setattr__(self, "_inside_voxels", (idx, inside))
        return idx, inside

    def volume(self) -> float:
        """Enclosed volume (mm^3): voxels of the primary mask's grid where ``f > 0``."""
        m = self.primary
        voxel = abs(float(np.linalg.det(m.affine[:3, :3])))
        if len(self.terms) == 1 and self.terms[0][1] > 0:
            offset = self.terms[0][2]
            level = 0.5 if offset == 0 else float(ndtr(offset / m.sigma))
            return float(np.count_nonzero(m.values > level)) * voxel
        return float(np.count_nonzero(self.inside_voxels()[1])) * voxel

    def sample_grid(self, spacing: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
        """``f`` on an axis-aligned RAS grid over the primary mask's box.

        Returns ``(values, origin)`` with ``values`` of shape (nx, ny, nz) at points
        ``origin + spacing * (i, j, k)`` (mm).
        """
        lo, hi = self.primary.bounds(self.primary_level)
        lo = lo - margin
        hi = hi + margin
        n = np.ceil((hi - lo) / spacing).astype(int) + 1
        axes = [lo[a] + spacing * np.arange(n[a]) for a in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return self.value(grid).reshape(tuple(n)), lo


def _block_mean(mask: np.ndarray, factors: tuple[int, int, int]) -> np.ndarray:
    """Mean over ``factors``-sized blocks (zero-padded to a multiple), float32."""
    pad = [(0, (-s) % f) for s, f in zip(mask.shape, factors, strict=True)]
    m = np.pad(mask, pad) if any(p for _, p in pad) else mask
    fx, fy, fz = factors
    sx, sy, sz = (m.shape[0] // fx, m.shape[1] // fy, m.shape[2] // fz)
    counts = m.reshape(sx, fx, sy, fy, sz, fz).sum(axis=(1, 3, 5), dtype=np.uint16)
    return counts.astype(np.float32) / np.float32(fx * fy * fz)


def _upsample(values: np.ndarray, factors: np.ndarray, start=(0, 0, 0)) -> np.ndarray:
    """Trilinear refinement by integer ``factors``: new voxel ``i`` sits at old index
    ``(i + 0.5) / u - 0.5`` (cell-centred, so the grid keeps its extent).

    ``start`` is the block index of ``values[0, 0, 0]`` in a larger grid: the positions are
    computed there and shifted (exactly), so a sub-box gets the weights of the whole grid.
    """
    out = values
    for axis, u in enumerate(factors):
        if u == 1:
            continue
        n = out.shape[axis]
        s0 = int(start[axis])
        c = (np.arange(s0 * u, (s0 + n) * u) + 0.5) / u - 0.5 - s0
        c = np.clip(c, 0.0, n - 1.0)
        i0 = np.minimum(np.floor(c).astype(int), n - 2) if n > 1 else np.zeros(c.size, int)
        w = (c - i0).astype(np.float32)
        shape = [1, 1, 1]
        shape[axis] = -1
        w = w.reshape(shape)
        a = np.take(out, i0, axis=axis)
        b = np.take(out, np.minimum(i0 + 1, n - 1), axis=axis)
        out = a + w * (b - a)
    return out.astype(np.float32, copy=False)


def _fill_cavities(mask: np.ndarray) -> np.ndarray:
    """``mask`` with every background component that does not touch the border filled."""
    comp, n = ndi.label(~mask)
    if n <= 1:
        return mask
    border = np.unique(
        np.concatenate(
            [comp[[0, -1]].ravel(), comp[:, [0, -1]].ravel(), comp[..., [0, -1]].ravel()]
        )
    )
    kept = np.zeros(n + 1, dtype=bool)  # a lookup per voxel: np.isin sorts them all
    kept[border] = True
    return mask | ~kept[comp]


def _ball(radius: float, spacing: np.ndarray) -> np.ndarray:
    n = np.ceil(radius / spacing).astype(int)
    g = np.meshgrid(
        *[np.arange(-k, k + 1) * h for k, h in zip(n, spacing, strict=True)], indexing="ij"
    )
    return (g[0] ** 2 + g[1] ** 2 + g[2] ** 2) <= radius * radius


def _ball_morph(mask: np.ndarray, ball: np.ndarray, *, erode: bool) -> np.ndarray:
    """``ndi.binary_erosion`` (or ``_dilation``) of ``mask`` by the symmetric, odd-sized
    ``ball``, bit for bit, with outside the array empty (scipy's ``border_value=0``).

    A voxel leaves the mask in an erosion when a voxel of the background lies within the
    ball around it; the nearest such voxel has a 6-neighbour in the mask (one step from it
    towards the voxel, along an axis where the two differ, comes nearer, so is not
    background). So the ball is stamped around those boundary voxels only, one shifted
    index write per ball voxel, and the erosion removes what it covers; a dilation stamps
    around the mask's own boundary voxels and adds it. On the full LIDC CT's masks (balls
    of 11 to 51 voxels) that is 2 to 6 times faster than scipy restricted to the shell
    where anything can change, whose cost is the ball's box per voxel of that shell.
    """
    half = np.asarray(ball.shape) // 2
    src = ~mask if erode else mask  # the voxels whose balls are stamped
    # one voxel more than the ball reaches: outside the array is background for an
    # erosion (its boundary voxels there are stamped too) and no stamp wraps around
    pad = [(int(h) + 1, int(h) + 1) for h in half]
    p = np.pad(src, pad, constant_values=erode)
    edge = np.zeros(p.shape, dtype=bool)
    for axis in range(3):
        lo = tuple(slice(0, -1) if a == axis else slice(None) for a in range(3))
        hi = tuple(slice(1, None) if a == axis else slice(None) for a in range(3))
        step = p[lo] != p[hi]
        edge[lo] |= step & p[lo]
        edge[hi] |= step & p[hi]
    seeds = np.flatnonzero(edge)
    strides = np.array([p.shape[1] * p.shape[2], p.shape[2], 1], dtype=np.int64)
    covered = np.zeros(p.size, dtype=bool)
    for offset in (np.argwhere(ball) - half) @ strides:
        covered[seeds + offset] = True
    covered = covered.reshape(p.shape)[tuple(slice(a, -b) for a, b in pad)]
    return mask & ~covered if erode else mask | covered


def _closing(mask: np.ndarray, radius: float, spacing: np.ndarray) -> np.ndarray:
    """Morphological closing by a ball of ``radius`` mm, padded so borders stay put."""
    ball = _ball(radius, spacing)
    pad = [(k + 1, k + 1) for k in np.asarray(ball.shape) // 2]
    m = np.pad(mask, pad)
    closed = _ball_morph(_ball_morph(m, ball, erode=False), ball, erode=True)
    return closed[tuple(slice(a, -b) for a, b in pad)] | mask


def _opening(mask: np.ndarray, radius: float, spacing: np.ndarray) -> np.ndarray:
    """Morphological opening by a ball of ``radius`` mm (on the mask's box, padded)."""
    ball = _ball(radius, spacing)
    box = mask_box(mask)
    pad = [(k + 1, k + 1) for k in np.asarray(ball.shape) // 2]
    sub = np.pad(mask[box], pad)
    opened = _ball_morph(_ball_morph(sub, ball, erode=True), ball, erode=False)
    out = np.zeros_like(mask)
    out[box] = opened[tuple(slice(a, -b) for a, b in pad)] & mask[box]
    return out


def smoothed_mask(
    labels: Volume,
    members: Sequence[int] | None,
    *,
    sigma: float,
    work_spacing: float,
    crop: tuple[np.ndarray, np.ndarray] | None = None,
    keep_largest: bool = True,
    open_radius: float = 0.0,
    close_radius: float = 0.0,
    genus_zero: bool = False,
    name: str = "mask",
) -> SmoothedMask:
    """Smooth the mask ``labels in members`` (``None``: every label >= 1).

    Parameters
    ----------
    labels : Volume
        Label volume (mm affine).
    members : sequence of int or None
        Label values that make the mask.
    sigma : float
        Gaussian width in mm.
    work_spacing : float
        Target voxel size in mm of the working grid; each axis is block-averaged by the
        integer factor closest to ``work_spacing / spacing`` (at least 1).
    crop : (lo, hi) index arrays, optional
        Sub-box of the label grid to use (voxel indices, ``hi`` exclusive).
    keep_largest : bool
        Keep only the largest connected component, with its cavities filled.
    open_radius : float
        Radius (mm) of a morphological opening (ball): removes parts
        thinner than twice the radius, such as razor-thin lung margins, which no
        triangulation at the target edge length could follow without folding.
    close_radius : float
        Radius (mm) of a morphological closing (ball): fills gaps and clefts narrower
        than twice the radius, such as a skin fold between chin and chest.
    genus_zero : bool
        Plug every tunnel (:func:`meshgen.segment.topology.fill_handles`) of the cleaned
        mask and of the smoothed 0.5 level (an opening or the smoothing can pierce a thin
        sheet), so the surface is a sphere topologically; for lungs (and the heart).
    name : str
        What the mask is, for messages.

    Returns
    -------
    SmoothedMask
        Padded by ``4 sigma`` of zeros on every side so the smoothing sees the outside.
    """
    data = np.asarray(labels.data)
    lo = np.zeros(3, dtype=int) if crop is None else np.asarray(crop[0], dtype=int)
    hi = np.asarray(data.shape[:3]) if crop is None else np.asarray(crop[1], dtype=int)
    sub = data[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    if members is None:
        binary = sub >= 1
    elif len(members) == 1:  # one comparison: np.isin sorts and searches every voxel
        binary = sub == members[0]
    else:
        binary = np.isin(sub, np.asarray(members))
    spacing = labels.spacing
    factors = tuple(int(max(1, round(work_spacing / s))) for s in spacing)
    f = np.asarray(factors)
    # A grid coarser than the morphology radii is refined (trilinear) so that openings
    # and closings act at their scale whatever the CT's voxel size.
    radii = [r for r in (open_radius, close_radius) if r > 0]
    fine = max(min(radii), work_spacing) if radii else np.inf
    up = np.maximum(1, np.ceil(spacing * f / (1.05 * fine))).astype(int)
    work = spacing * f / up
    pad = int(np.ceil(4.0 * sigma / work.min())) + 2
    # The work is done on the mask's own box (whole blocks, two empty blocks around it),
    # e.g. one lung of the thorax box, and the result put back into the grid of the whole
    # crop: every step gives there what it gives on the whole crop (the morphology is
    # boxed and padded, the Gaussian sees zeros beyond 4 sigma either way), bit for bit.
    blocks = -(-(hi - lo) // f)
    b_lo, b_hi = np.zeros(3, dtype=int), blocks.copy()
    box = mask_box(binary)
    if box is not None:
        b_lo = np.maximum(np.array([b.start for b in box]) // f - 2, 0)
        b_hi = np.minimum((np.array([b.stop for b in box]) - 1) // f + 3, blocks)
    part = binary[tuple(slice(a * k, b * k) for a, b, k in zip(b_lo, b_hi, f, strict=True))]
    smooth, volume_ml, found = _smooth_blocks(
        part,
        factors,
        up,
        b_lo,
        pad,
        voxel_ml=labels.voxel_volume_ml,
        sigma=sigma,
        work=work,
        keep_largest=keep_largest,
        open_radius=open_radius,
        close_radius=close_radius,
        genus_zero=genus_zero,
        name=name,
    )
    if smooth.shape != tuple(blocks * up + 2 * pad):
        whole = np.zeros(tuple(blocks * up + 2 * pad), dtype=smooth.dtype)
        at = b_lo * up
        whole[tuple(slice(a, a + n) for a, n in zip(at, smooth.shape, strict=True))] = smooth
        smooth = whole
    wvox = float(np.prod(work)) / 1000.0  # mL per working voxel
    # Voxel index of the working grid -> label-grid index -> RAS mm. A block of f voxels
    # starting at label index 0 has its centre at (f - 1) / 2.
    ff = f.astype(np.float64)
    to_label = np.eye(4)
    to_label[:3, :3] = np.diag(ff / up)
    # Working index i -> block index (i - pad + 0.5) / up - 0.5 -> label index.
    to_label[:3, 3] = lo + (ff - 1) / 2.0 + ff * ((0.5 - pad) / up - 0.5)
    affine = labels.affine @ to_label
    repairs = []
    for stage, h in found:
        # plugs of the opening and the mask were found before the padding, all in the box
        ijk = np.asarray(h.index) + (0 if stage == "smoothed" else pad) + b_lo * up
        ras = affine[:3, :3] @ ijk + affine[:3, 3]
        repairs.append(
            {
                "stage": stage,
                "location_mm": [round(float(v), 1) for v in ras],
                "volume_ml": round(h.voxels * wvox, 4),
                "radius_mm": round(h.radius * float(work.min()), 2),
            }
        )
    return SmoothedMask(
        values=smooth,
        affine=affine,
        sigma=float(sigma),
        volume_ml=volume_ml,
        repairs=tuple(repairs),
    )


def _smooth_blocks(
    binary: np.ndarray,
    factors: tuple[int, ...],
    up: np.ndarray,
    start: np.ndarray,
    pad: int,
    *,
    voxel_ml: float,
    sigma: float,
    work: np.ndarray,
    keep_largest: bool,
    open_radius: float,
    close_radius: float,
    genus_zero: bool,
    name: str,
) -> tuple[np.ndarray, float, list[tuple[str, HandleRepair]]]:
    """:func:`smoothed_mask` of the label-grid mask ``binary`` (block ``start`` of the crop).

    Returns the smoothed working grid (padded by ``pad``), the cleaned volume (mL) and the
    plugs as ``(stage, repair)`` with indices of this box's working grid.
    """
    frac = _block_mean(binary, factors)  # type: ignore[arg-type]
    volume_ml = float(binary.sum()) * voxel_ml
    if (up > 1).any():
        frac = _upsample(frac, up, start)
    wvox = float(np.prod(work)) / 1000.0  # mL per working voxel
    if keep_largest and frac.max() > 0.5:
        inside = frac > 0.5
        comp, n = ndi.label(inside)
        if n > 1:
            sizes = np.bincount(comp.ravel())
            sizes[0] = 0
            keep = comp == int(np.argmax(sizes))
            dropped = inside & ~keep
            frac[dropped] = 0.0
            volume_ml -= float(dropped.sum()) * wvox
            inside = keep
        filled = _fill_cavities(inside)
        volume_ml += float((filled & ~inside).sum()) * wvox
        frac[filled & ~inside] = 1.0
    if close_radius > 0 and frac.max() > 0.5:
        inside = frac > 0.5
        closed = _closing(inside, close_radius, work)
        added = closed & ~inside
        volume_ml += float(added.sum()) * wvox
        frac[added] = 1.0
    found: list[tuple[str, HandleRepair]] = []
    if open_radius > 0 and frac.max() > 0.5:
        opened = _opening(frac > 0.5, open_radius, work)
        if genus_zero:
            # the opening must not pierce a thin sheet of the organ
            opened, back = keep_topology(frac > 0.5, opened)
            found += [("opening", h) for h in back]
        removed = (frac > 0.5) & ~opened
        volume_ml -= float(removed.sum()) * wvox
        frac[removed] = 0.0
    # Tunnels up to about 30 mm across are plugged; a wider one is a segmentation error.
    max_r = int(np.ceil(15.0 / work.min())) + 1
    if genus_zero and frac.max() > 0.5:
        inside = frac > 0.5
        # not strict: the smoothing closes narrow tunnels too, its level is checked below
        filled, plugs = fill_handles(inside, name=name, max_radius=max_r, strict=False)
        frac[filled & ~inside] = 1.0
        volume_ml += float((filled & ~inside).sum()) * wvox
        found += [("mask", h) for h in plugs]
    frac = np.pad(frac, pad)
    smooth = ndi.gaussian_filter(frac, sigma / work, mode="constant", truncate=4.0)
    # Smoothing thins sheets thinner than about sigma and can pierce them again: plug the
    # 0.5 level's tunnels and smooth again (at most three rounds). The plug's voxels are
    # often full already (a thin sheet), so they get extra weight: a smooth local bump
    # that lifts the field above 0.5 there.
    clean = False
    for _ in range(3 if genus_zero else 0):
        inside = smooth > 0.5
        filled, plugs = fill_handles(inside, name=name, max_radius=max_r)
        if not plugs:
            clean = True  # fill_handles found no tunnel in this level
            break
        frac[filled & ~inside] += 1.0
        volume_ml += float((filled & ~inside).sum()) * wvox
        found += [("smoothed", h) for h in plugs]
        smooth = ndi.gaussian_filter(frac, sigma / work, mode="constant", truncate=4.0)
    if genus_zero and not clean and (left := mask_topology(smooth > 0.5).handles) > 0:
        raise SegmentationError(
            f"the {name} surface keeps {left} tunnel(s) after plugging the smoothed mask "
            "three times: a sheet of it is thinner than the smoothing; check the "
            "segmentation or use smaller sizes"
        )
    return smooth, volume_ml, found
