"""Turn a :class:`~meshgen.electrodes.layout.Layout` into electrode sites on a surface.

A site is a centre on the surface plus a local frame (outward normal, ring tangent) and
the electrode's shape and contact impedance. Placement checks that ring electrodes fit
their perimeter and that no two electrodes overlap or nearly touch, before any meshing.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from meshgen.electrodes.geometry import closest_point_on_surface, face_normals
from meshgen.electrodes.layout import ElectrodeShape, Layout, resolve_z
from meshgen.electrodes.perimeter import perimeter_at, ring_centres
from meshgen.errors import ElectrodeError
from meshgen.types import TriSurface, Volume, transform_points

__all__ = [
    "ElectrodeSite",
    "check_crop_faces",
    "check_overlaps",
    "crop_face_electrodes",
    "crop_free_heights",
    "local_frame",
    "place_electrodes",
    "project_sites",
]

log = logging.getLogger(__name__)

#: Smallest allowed edge-to-edge gap between two electrodes, metres.
MIN_GAP = 1e-3

#: An electrode centre within this many voxels (at least :data:`CROP_FACE_MM`) of the
#: image's side faces sits on a crop face (the skin there is the flat cut of the field of
#: view, not the body's surface; surfaces are smoothed on a working grid of a few mm).
CROP_FACE_VOXELS = 1.5
CROP_FACE_MM = 4.0


@dataclass(frozen=True, eq=False)
class ElectrodeSite:
    """A placed electrode.

    Parameters
    ----------
    number : int
        Electrode number, 1-based, device order.
    ring : int
        Ring number (1-based), 0 for an explicitly placed electrode.
    centre : ndarray of shape (3,)
        Centre on the surface, metres (RAS).
    normal : ndarray of shape (3,)
        Outward unit surface normal at the centre (area-weighted over the electrode).
    tangent : ndarray of shape (3,)
        Unit ring tangent (horizontal, perpendicular to ``normal``): the rectangle's width
        direction. ``cross(normal, tangent)`` is the height direction (towards the head).
    shape : ElectrodeShape
    z_contact : float
        Contact impedance, ohm m^2.
    arc_fraction : float, optional
        Ring electrodes: position along the ring plane's perimeter as a fraction of its
        length from the start point (what :func:`project_sites` re-uses on another
        surface); None for explicit electrodes.
    start_angle_deg : float
        Ring electrodes: clinical angle of the ring's start point.
    direction : {"right", "left"}
        Ring electrodes: numbering direction.
    plane_z : float, optional
        Ring electrodes: height of their ring plane, metres.
    """

    number: int
    ring: int
    centre: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    shape: ElectrodeShape
    z_contact: float
    arc_fraction: float | None = None
    start_angle_deg: float = 0.0
    direction: str = "right"
    plane_z: float | None = None

    @property
    def bitangent(self) -> np.ndarray:
        """Unit height direction ``cross(normal, tangent)``, shape ``(3,)``."""
        return np.cross(self.normal, self.tangent)


def local_frame(
    points: np.ndarray, faces: np.ndarray, centre: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted outward normal over the faces near ``centre`` and the ring tangent.

    Faces whose centroids lie within ``radius`` (at least the closest face) are averaged.

    Returns
    -------
    normal, tangent : ndarray of shape (3,)
        ``tangent = normalize(z x normal)`` (x axis if the normal is vertical).
    """
    dv = np.linalg.norm(points - centre, axis=1)
    faces = faces[(dv[faces] <= max(radius, float(dv.min())) * 3.0 + 1e-12).any(axis=1)]
    nrm, area = face_normals(points, faces)
    cen = points[faces].mean(axis=1)
    d = np.linalg.norm(cen - centre, axis=1)
    near = d <= max(radius, float(d.min()) * 1.0001)
    n = (nrm[near] * area[near, None]).sum(axis=0)
    n /= np.linalg.norm(n)
    t = np.cross([0.0, 0.0, 1.0], n)
    if np.linalg.norm(t) < 1e-6:
        t = np.cross(n, [0.0, 1.0, 0.0])
    return n, t / np.linalg.norm(t)


def _shape_polygon(site: ElectrodeSite, k: int = 72) -> np.ndarray:
    """Outline of a site's shape in 3D (tangent plane), shape ``(k or 4, 3)``."""
    s = site.shape
    if s.kind == "circle":
        ang = 2 * np.pi * np.arange(k) / k
        uv = s.radius * np.stack([np.cos(ang), np.sin(ang)], 1)
    else:
        a, b = s.width / 2, s.height / 2
        uv = np.array([[-a, -b], [a, -b], [a, b], [-a, b]])
    return site.centre + uv[:, :1] * site.tangent + uv[:, 1:] * site.bitangent


def _convex_gap(p: np.ndarray, q: np.ndarray) -> float:
    """Distance between two convex polygons in 2D (negative: they overlap)."""

    def seg_dist(pts: np.ndarray, poly: np.ndarray) -> float:
        a, b = poly, np.roll(poly, -1, axis=0)
        d = b - a
        t = np.clip(
            np.einsum("pkd,kd->pk", pts[:, None] - a, d) / np.einsum("kd,kd->k", d, d), 0, 1
        )
        return float(np.linalg.norm(a + t[..., None] * d - pts[:, None], axis=2).min())

    for poly in (p, q):  # separating-axis test over both polygons' edge normals
        e = np.roll(poly, -1, axis=0) - poly
        nrm = np.stack([e[:, 1], -e[:, 0]], 1)
        pp, qq = transform_points(p, nrm), transform_points(q, nrm)
        if np.any((pp.max(0) < qq.min(0)) | (qq.max(0) < pp.min(0))):
            return min(seg_dist(p, q), seg_dist(q, p))
    return -1.0


def check_overlaps(sites: Sequence[ElectrodeSite], min_gap: float = MIN_GAP) -> float:
    """Raise if two electrodes overlap or are closer than ``min_gap``; return the min gap.

    Each pair is compared in the tangent plane of the first electrode of the pair.

    Raises
    ------
    ElectrodeError
        Naming both electrodes and their gap.
    """
    if len(sites) < 2:
        return math.inf
    c = np.array([s.centre for s in sites])
    r = np.array([s.shape.circumradius for s in sites])
    best = math.inf
    dist = np.linalg.norm(c[:, None] - c[None], axis=2)
    ii, jj = np.nonzero(np.triu(dist < r[:, None] + r[None] + 4 * min_gap, k=1))
    for i, j in zip(ii, jj, strict=True):  # loop over close pairs only
        si, sj = sites[i], sites[j]
        frame = np.stack([si.tangent, si.bitangent])
        pi = transform_points(_shape_polygon(si) - si.centre, frame)
        pj = transform_points(_shape_polygon(sj) - si.centre, frame)
        gap = _convex_gap(pi, pj)
        best = min(best, gap)
        if gap < min_gap:
            what = "overlap" if gap < 0 else f"are only {gap * 1000:.2f} mm apart"
            raise ElectrodeError(
                f"electrodes {si.number} and {sj.number} {what} (centres "
                f"{dist[i, j] * 1000:.1f} mm apart; the gap must be at least "
                f"{min_gap * 1000:.1f} mm): use smaller electrodes, fewer per ring, or move them"
            )
    if ii.size == 0:
        best = float((dist + np.eye(len(sites)) * 1e9 - r[:, None] - r[None]).min())
    return best


def _check_ring_fit(
    ring_no: int,
    length: float,
    n_same_plane: int,
    n_elec: int,
    shape: ElectrodeShape,
    min_gap: float,
) -> None:
    spacing = length / n_same_plane
    need = shape.extent_along_ring + min_gap
    if spacing < need:
        per_plane = n_elec // n_same_plane
        fit = int(length // need) * per_plane
        size = (spacing - min_gap) * 1000
        dim = f"radius {size / 2:.1f}" if shape.kind == "circle" else f"width {size:.1f}"
        raise ElectrodeError(
            f"ring {ring_no}: {n_elec} electrodes of {shape.extent_along_ring * 1000:.1f} mm "
            f"do not fit a {length * 1000:.0f} mm perimeter (centre spacing "
            f"{spacing * 1000:.1f} mm, need {need * 1000:.1f} mm including a "
            f"{min_gap * 1000:.1f} mm gap): at most {fit} fit, or use a {dim} mm or less"
        )


def place_electrodes(
    surface: TriSurface,
    layout: Layout,
    landmarks: Mapping[str, float] | None = None,
    max_distance: float = 0.01,
    min_gap: float = MIN_GAP,
) -> list[ElectrodeSite]:
    """Electrode sites of a layout on a closed thorax surface.

    Parameters
    ----------
    surface : TriSurface
        Closed, outward-oriented thorax surface in metres (RAS).
    layout : Layout
    landmarks : mapping of str to float, optional
        Landmark heights (RAS mm) usable as height references.
    max_distance : float
        Explicit ``xyz`` points farther than this from the surface (metres) are an error.
    min_gap : float
        Smallest edge-to-edge distance between electrodes, metres.

    Returns
    -------
    list of ElectrodeSite
        In device order.

    Raises
    ------
    ElectrodeError
        Ring plane outside the body or cutting it into several loops, electrodes that do
        not fit the perimeter, explicit points far from the surface, overlaps.
    """
    pts, tri = surface.points, surface.faces
    zr = (float(pts[:, 2].min()), float(pts[:, 2].max()))
    zcs = layout.z_contacts
    sites: list[ElectrodeSite] = []

    def zc_for(default: float | None) -> float:
        if zcs is not None:
            return zcs[len(sites)]
        return float(default if default is not None else layout.z_contact)

    for ri, ring in enumerate(layout.rings, start=1):
        shape = ring.shape or layout.shape
        z0 = resolve_z(ring.z_fraction, ring.z_mm, ring.reference, zr, landmarks)
        offs = np.array(ring.z_offsets_mm) / 1000.0
        plane_of = np.arange(ring.n_elec) % offs.size
        n_planes = min(offs.size, ring.n_elec)
        centres = np.zeros((ring.n_elec, 3))
        for p in range(n_planes):  # one cut per belt plane
            on = plane_of == p
            per = perimeter_at(pts, tri, z0 + offs[p], ring.direction)
            _check_ring_fit(ri, per.length, int(on.sum()), ring.n_elec, shape, min_gap)
            fr = np.flatnonzero(on) / ring.n_elec
            centres[on] = ring_centres(per, int(on.sum()), ring.start_angle_deg, fractions=fr)
            log.info(
                "ring %d plane z=%.1f mm: perimeter %.1f mm, %d electrodes",
                ri,
                (z0 + offs[p]) * 1000,
                per.length * 1000,
                int(on.sum()),
            )
        for j, c in enumerate(centres):
            pz = float(z0 + offs[plane_of[j]])
            n, t = local_frame(pts, tri, c, shape.circumradius)
            sites.append(
                ElectrodeSite(
                    len(sites) + 1,
                    ri,
                    c,
                    n,
                    t,
                    shape,
                    zc_for(ring.z_contact),
                    arc_fraction=j / ring.n_elec,
                    start_angle_deg=ring.start_angle_deg,
                    direction=ring.direction,
                    plane_z=pz,
                )
            )

    for pi, spec in enumerate(layout.points, start=1):
        shape = spec.shape or layout.shape
        if spec.xyz_mm is not None:
            q = np.array(spec.xyz_mm) / 1000.0
            cp, _, dist = closest_point_on_surface(pts, tri, q[None])
            if dist[0] > max_distance:
                raise ElectrodeError(
                    f"explicit electrode {pi} at {tuple(round(v, 1) for v in spec.xyz_mm)} mm "
                    f"is {dist[0] * 1000:.1f} mm from the surface (limit "
                    f"{max_distance * 1000:.1f} mm): give RAS millimetres on the skin"
                )
            c = cp[0]
        else:
            z = resolve_z(spec.z_fraction, spec.z_mm, spec.reference, zr, landmarks)
            per = perimeter_at(pts, tri, z)
            c = per.at(np.array([per.ray_hit(float(spec.angle_deg))]))[0]
        n, t = local_frame(pts, tri, c, shape.circumradius)
        sites.append(ElectrodeSite(len(sites) + 1, 0, c, n, t, shape, zc_for(spec.z_contact)))

    gap = check_overlaps(sites, min_gap)
    log.info("placed %d electrodes; smallest gap %.1f mm", len(sites), gap * 1000)
    return sites


def project_sites(
    surface: TriSurface, sites: Sequence[ElectrodeSite], max_distance: float = 0.01
) -> list[ElectrodeSite]:
    """The same layout on another surface of the same body (e.g. the inverse mesh's).

    Ring electrodes are placed again on ``surface`` with their ring plane's height, start
    angle, direction and arc fractions, so rings keep their heights and equal spacing on
    the new perimeter; explicit electrodes move to the closest point of ``surface``.
    Frames are recomputed on ``surface`` and overlaps are checked again.

    Raises
    ------
    ElectrodeError
        If a centre moves farther than ``max_distance`` (metres), or the ring plane does
        not cut ``surface`` in one loop.
    """
    c = np.array([s.centre for s in sites])
    new = np.empty_like(c)
    ring = np.array(
        [s.ring > 0 and s.arc_fraction is not None and s.plane_z is not None for s in sites]
    )
    if (~ring).any():
        new[~ring] = closest_point_on_surface(surface.points, surface.faces, c[~ring])[0]
    keys = [(s.plane_z, s.start_angle_deg, s.direction) for s in sites]
    for key in sorted({k for k, r in zip(keys, ring, strict=True) if r}):  # per ring plane
        on = np.array([k == key and r for k, r in zip(keys, ring, strict=True)])
        z, angle, direction = float(key[0]), key[1], key[2]
        per = perimeter_at(surface.points, surface.faces, z, direction)
        fr = np.array([s.arc_fraction for s, o in zip(sites, on, strict=True) if o])
        new[on] = ring_centres(per, int(on.sum()), angle, fractions=fr)
    dist = np.linalg.norm(new - c, axis=1)
    out = []
    for s, q, d in zip(sites, new, dist, strict=True):
        if d > max_distance:
            raise ElectrodeError(
                f"electrode {s.number} lands {d * 1000:.1f} mm from its place on the other "
                f"surface (limit {max_distance * 1000:.1f} mm): the two surfaces do not "
                "describe the same body"
            )
        n, t = local_frame(surface.points, surface.faces, q, s.shape.circumradius)
        out.append(replace(s, centre=q, normal=n, tangent=t))
    check_overlaps(out)
    log.info(
        "electrodes on %s: moved at most %.2f mm from the other surface",
        surface.name or "the surface",
        float(dist.max(initial=0.0)) * 1000,
    )
    return out


def _side_names(volume: Volume) -> list[tuple[str, str]]:
    # (low-index face, high-index face) per in-plane axis, in patient words
    words = (("patient's left", "patient's right"), ("posterior", "anterior"))
    out = []
    for a in (0, 1):
        lo, hi = words[a]
        out.append((lo, hi) if volume.affine[a, a] >= 0 else (hi, lo))
    return out


def crop_face_electrodes(
    volume: Volume, numbers: Sequence[int], centres: np.ndarray
) -> list[tuple[int, str]]:
    """Electrodes whose centre lies on a crop face of the image.

    A crop face is a side face of the image (``i`` or ``j`` at its first or last value)
    that the body touches near the electrode's height: a field of view cut through the
    body, whose flat cut the surface mesh follows.

    Parameters
    ----------
    volume : Volume
        The label volume the skin came from (0 outside).
    numbers : sequence of int
        Electrode numbers (1-based).
    centres : ndarray of shape (n, 3)
        Electrode centres, metres (RAS).

    Returns
    -------
    list of (int, str)
        Electrode number and side (``"patient's right"``, ``"anterior"``, ...).

    Examples
    --------
    >>> v = Volume(np.ones((20, 20, 20), np.uint8), np.eye(4))
    >>> crop_face_electrodes(v, [1, 2], np.array([[19.0, 10, 10], [10, 10, 10]]) * 1e-3)
    [(1, "patient's right")]
    """
    c = np.atleast_2d(np.asarray(centres, dtype=float)) * 1000.0
    if c.size == 0:
        return []
    inv = np.linalg.inv(volume.affine)
    ijk = transform_points(c, inv[:3, :3], inv[:3, 3])
    data = np.asarray(volume.data)
    shape = np.array(data.shape[:3])
    nz = shape[2]
    # body on each side face, per slice k: (4, nz)
    faces = np.stack(
        [
            (data[0] != 0).any(axis=0),
            (data[-1] != 0).any(axis=0),
            (data[:, 0] != 0).any(axis=0),
            (data[:, -1] != 0).any(axis=0),
        ]
    )
    sp = np.asarray(volume.spacing, dtype=float)
    tol = np.maximum(CROP_FACE_VOXELS, CROP_FACE_MM / sp)  # in voxels, per axis
    k = np.rint(ijk[:, 2]).astype(int)
    reach = int(np.ceil(tol[2]))
    # body on the cut face within reach of the electrode's slice: (4, n) via a running max
    near_k = np.zeros((4, len(c)), dtype=bool)
    for dk in range(-reach, reach + 1):
        near_k |= faces[:, np.clip(k + dk, 0, nz - 1)]
    on = (
        np.stack(
            [
                ijk[:, 0] <= tol[0],
                ijk[:, 0] >= shape[0] - 1 - tol[0],
                ijk[:, 1] <= tol[1],
                ijk[:, 1] >= shape[1] - 1 - tol[1],
            ]
        )
        & near_k
    )
    names = [n for pair in _side_names(volume) for n in pair]
    return [
        (int(numbers[e]), names[int(np.argmax(on[:, e]))]) for e in np.flatnonzero(on.any(axis=0))
    ]


def crop_free_heights(volume: Volume) -> tuple[float, float, float, float] | None:
    """The longest run of slices where the body touches no side face of the image.

    Parameters
    ----------
    volume : Volume
        The label volume the skin came from (0 outside).

    Returns
    -------
    tuple of float or None
        ``(z_low, z_high)`` in RAS mm and the same heights as fractions of the body's
        length along the slices (0 its lowest slice, 1 its highest; the skin's own
        extent differs by the smoothing, so these are approximate); ``None`` when the
        body touches a side face on every slice (or is empty).

    Examples
    --------
    >>> d = np.zeros((10, 10, 10), np.uint8)
    >>> d[2:8, 2:8, 1:9] = 1
    >>> d[0:8, 2:8, 1:4] = 1  # cut by the i = 0 face on slices 1-3
    >>> crop_free_heights(Volume(d, np.eye(4)))
    (4.0, 8.0, 0.43, 1.0)
    """
    data = np.asarray(volume.data) != 0
    body = data.any(axis=(0, 1))
    if not body.any():
        return None
    touches = data[0].any(axis=0) | data[-1].any(axis=0) | data[:, 0].any(axis=0)
    touches |= data[:, -1].any(axis=0)
    free = body & ~touches
    if not free.any():
        return None
    # longest run of free slices: run starts and ends from the padded difference
    step = np.diff(np.concatenate([[0], free.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(step == 1), np.flatnonzero(step == -1) - 1
    r = int(np.argmax(ends - starts))
    k = np.flatnonzero(body)
    ks = np.array([starts[r], ends[r], k[0], k[-1]], dtype=float)
    z = volume.affine[2, 2] * ks + volume.affine[2, 3]
    lo, hi = sorted(z[:2])
    base, top = sorted(z[2:])
    span = max(top - base, 1e-9)
    return (
        float(lo),
        float(hi),
        round(float((lo - base) / span), 2),
        round(float((hi - base) / span), 2),
    )


def check_crop_faces(
    volume: Volume,
    numbers: Sequence[int],
    centres: np.ndarray,
    *,
    allow_implausible: bool = False,
) -> None:
    """Refuse electrodes placed on crop faces (see :func:`crop_face_electrodes`).

    Raises
    ------
    ElectrodeError
        Naming the electrodes and sides, and the fix; with ``allow_implausible`` a
        warning is logged instead.
    """
    hits = crop_face_electrodes(volume, numbers, centres)
    if not hits:
        return
    by_side: dict[str, list[int]] = {}
    for n, side in hits:
        by_side.setdefault(side, []).append(n)
    where = "; ".join(
        f"{side}: {', '.join(str(n) for n in ns)}" for side, ns in sorted(by_side.items())
    )
    clear = crop_free_heights(volume)
    hint = (
        f" (here: --ring-z between {clear[0]:.0f}mm and {clear[1]:.0f}mm, about "
        f"{clear[2]:.2f} to {clear[3]:.2f} of the thorax length)"
        if clear is not None
        else ""
    )
    msg = (
        f"{len(hits)} of {len(numbers)} electrodes lie on the flat faces where the image "
        f"cuts through the body ({where}): the field of view is too narrow there; use a CT "
        f"with a wider field of view, or ring heights where the body is inside the image{hint}"
    )
    if not allow_implausible:
        raise ElectrodeError(msg + " (or --allow-implausible to mesh it anyway)")
    log.warning("%s (going on: allow_implausible)", msg)
