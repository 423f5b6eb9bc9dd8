"""A deterministic synthetic thorax CT with its ground-truth labels.

The phantom is built from analytic shapes in patient RAS millimetres (``+x`` the
patient's right, ``+y`` anterior, ``+z`` head), sampled on a regular grid:

- an elliptic thorax tapering slightly upwards, with a subcutaneous fat layer (-100 HU)
  and a muscle layer (45 HU) that holds the ribs;
- two lungs (-850 HU with a mild texture and small vessels): rounded apices, diaphragm
  domes at the bottom (the right one higher, over a liver), the left lung smaller with a
  cardiac notch around the heart (40 HU), a mediastinum between them;
- the spine (vertebral bodies, pedicles, laminae, discs; 1200 HU cortex, 250 HU
  trabecular bone), eleven pairs of ribs descending anteriorly, the sternum;
- trachea and main bronchi (-1000 HU lumen, soft-tissue wall), descending aorta,
  a stomach gas bubble under the left dome (air that is *not* lung);
- air outside (-1000 HU), optionally a patient table, Gaussian blur and seeded noise.

Labels use :mod:`meshgen.labels` (1 soft tissue, 2 right lung, 3 left lung, 4 bone,
5 airways). Airway lumen inside a lung's outline counts as lung, as in TotalSegmentator's
lobes; label 5 is the trachea and the extrapulmonary main bronchi.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage as ndi

from meshgen import labels as L
from meshgen.segment.morph import fill_holes_inplane
from meshgen.types import Volume

log = logging.getLogger(__name__)

__all__ = ["Phantom", "make_phantom"]

AIR, FAT, MUSCLE, SOFT, BLOOD, LIVER = -1000.0, -100.0, 45.0, 35.0, 40.0, 60.0
LUNG, CORTEX, TRABECULAR = -850.0, 1200.0, 250.0


@dataclass(frozen=True)
class Phantom:
    """A synthetic CT and its ground truth on the same grid."""

    ct: Volume
    labels: Volume


def _seg_dist(px, py, pz, a, b):
    """Distance (mm) of grid points to the segment a-b."""
    a = np.asarray(a, float)
    d = np.asarray(b, float) - a
    t = ((px - a[0]) * d[0] + (py - a[1]) * d[1] + (pz - a[2]) * d[2]) / float(d @ d)
    t = np.clip(t, 0.0, 1.0)
    return np.sqrt(
        (px - a[0] - t * d[0]) ** 2 + (py - a[1] - t * d[1]) ** 2 + (pz - a[2] - t * d[2]) ** 2
    )


def make_phantom(
    spacing_mm: float = 3.0,
    *,
    slice_mm: float | None = None,
    z_range_mm: tuple[float, float] = (-165.0, 150.0),
    noise_hu: float = 12.0,
    blur_mm: float = 1.0,
    table: bool = False,
    junction: bool = False,
    seed: int = 0,
) -> Phantom:
    """Build the synthetic thorax.

    Parameters
    ----------
    spacing_mm : float
        In-plane voxel size (mm); 3 mm gives 140x100x105 voxels.
    slice_mm : float, optional
        Slice spacing (mm); defaults to ``spacing_mm``.
    z_range_mm : (float, float)
        Axial extent (mm); the lungs span about -125..125, so e.g. ``(-60, 80)`` makes a
        CT that starts and ends inside the lungs.
    noise_hu : float
        Standard deviation of the added white noise (HU).
    blur_mm : float
        Gaussian blur (sigma, mm) before the noise, a scanner's point spread.
    table : bool
        Add a curved patient table under the back (label 0).
    junction : bool
        Let the lungs touch along an anterior junction line (a harder split).
    seed : int
        Seed of the noise and texture.

    Returns
    -------
    Phantom
        ``ct`` (float32 HU) and ``labels`` (uint8), RAS affine, same grid.

    Examples
    --------
    >>> ph = make_phantom(spacing_mm=8.0)
    >>> ph.ct.shape == ph.labels.shape
    True
    >>> sorted(np.unique(ph.labels.data).tolist())
    [0, 1, 2, 3, 4, 5]
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    dz = float(slice_mm or spacing_mm)
    xs = np.arange(-210.0, 210.0 + 1e-6, spacing_mm)
    ys = np.arange(-160.0 if table else -140.0, 140.0 + 1e-6, spacing_mm)
    zs = np.arange(z_range_mm[0], z_range_mm[1] + 1e-6, dz)
    X = xs[:, None, None].astype(np.float32)
    Y = ys[None, :, None].astype(np.float32)
    Z = zs[None, None, :].astype(np.float32)
    shape = (xs.size, ys.size, zs.size)

    hu = np.full(shape, AIR, dtype=np.float32)
    lab = np.zeros(shape, dtype=np.uint8)

    def put(mask, value, label):
        hu[mask] = value
        lab[mask] = label

    # ---- trunk: ellipse per slice, fat then muscle, soft tissue inside
    A = 168.0 - 0.06 * Z
    B = 112.0 - 0.03 * Z
    rho = np.sqrt((X / A) ** 2 + (Y / B) ** 2)  # 1 on the skin
    mean_r = 0.5 * (A + B)
    depth = (1.0 - rho) * mean_r  # ~mm below the skin
    body = depth >= 0
    put(body, FAT, L.SOFT_TISSUE)
    put(depth >= 12.0, MUSCLE, L.SOFT_TISSUE)
    inner = depth >= 26.0
    put(inner, SOFT, L.SOFT_TISSUE)

    # ---- heart, aorta, liver (soft tissue)
    heart = ((X + 28) / 68) ** 2 + ((Y - 22) / 52) ** 2 + ((Z + 35) / 58) ** 2 <= 1.0
    put(heart & inner, BLOOD, L.SOFT_TISSUE)
    aorta = ((X + 24) ** 2 + (Y + 50) ** 2 <= 12.0**2) & (Z < 70)
    put(aorta & inner, BLOOD, L.SOFT_TISSUE)
    dome_r = -55.0 - ((X - 65) ** 2 + Y**2) / 110.0
    dome_l = -70.0 - ((X + 65) ** 2 + Y**2) / 110.0
    put(inner & (Z < dome_r - 4) & (X > -30), LIVER, L.SOFT_TISSUE)

    # ---- lungs: inner cavity, above the domes, below rounded apices, off the mediastinum
    cavity = depth >= 28.0
    spine_keepout = (X**2 + (Y + 80) ** 2) <= 38.0**2
    aorta_keepout = ((X + 24) ** 2 + (Y + 50) ** 2) <= 17.0**2
    heart_notch = ((X + 28) / 76) ** 2 + ((Y - 22) / 60) ** 2 + ((Z + 35) / 66) ** 2 <= 1.0
    med = 4.0 if junction else 16.0
    common = cavity & ~spine_keepout & ~aorta_keepout & ~heart_notch
    apex_r = Z <= 125.0 - ((X - 60) ** 2 + (Y + 15) ** 2) / 90.0
    apex_l = Z <= 121.0 - ((X + 60) ** 2 + (Y + 15) ** 2) / 90.0
    right = common & (X > med) & (Z > dome_r) & apex_r
    left = common & (X < -med) & (Z > dome_l) & apex_l
    if junction:
        # the lungs meet behind the sternum: a thin pleural line only
        bridge = cavity & (np.abs(X) <= med + spacing_mm) & (Y > 55) & (Z > -20) & (Z < 60)
        right |= bridge & (X > 0)
        left |= bridge & (X <= 0) & ~right
    texture = ndi.gaussian_filter(rng.standard_normal(shape).astype(np.float32), 2.0)
    texture *= 25.0 / max(float(texture.std()), 1e-6)
    hu[right | left] = LUNG + texture[right | left]
    lab[right] = L.RIGHT_LUNG
    lab[left] = L.LEFT_LUNG
    _vessels(hu, right | left, spacing_mm, dz, rng)

    # ---- spine: vertebral bodies with discs, pedicles and laminae around the canal
    zc = (Z + 200.0) % 30.0
    vert_z = zc < 24.0
    vbody = (X**2 + (Y + 80) ** 2 <= 19.0**2) & vert_z
    arch = (
        ((X / 26.0) ** 2 + ((Y + 110) / 14.0) ** 2 <= 1.0)
        | ((np.abs(np.abs(X) - 13) < 5) & (Y < -95) & (Y > -104))
    ) & vert_z
    canal = X**2 + (Y + 104) ** 2 <= 8.0**2
    disc = (X**2 + (Y + 80) ** 2 <= 19.0**2) & ~vert_z
    put(disc & body, SOFT, L.SOFT_TISSUE)
    _bone(hu, lab, (vbody | arch) & ~canal & body, spacing_mm)
    # ---- ribs: in the muscle layer, 11 pairs, sloping down towards the front
    Ar, Br = A - 19.0, B - 19.0
    theta = np.arctan2(Y / Br, X / Ar)
    rho_r = np.sqrt((X / Ar) ** 2 + (Y / Br) ** 2)
    radial = (rho_r - 1.0) * np.sqrt((Ar * np.cos(theta)) ** 2 + (Br * np.sin(theta)) ** 2)
    side = np.where(X >= 0, np.sin(theta), np.sin(np.pi - theta))
    ang = np.arctan2(np.sin(theta), np.abs(np.cos(theta)))  # -pi/2 back .. +pi/2 front
    ribs = np.zeros(shape, dtype=bool)
    for n in range(11):  # eleven rib levels
        z_post = 105.0 - 21.0 * n
        z_c = z_post - 38.0 * (1.0 + side) / 2.0
        e = (radial / 4.5) ** 2 + ((Z - z_c) / 6.0) ** 2
        ribs |= (e <= 1.0) & (ang > -1.35) & (ang < 0.95)
    _bone(hu, lab, ribs & body & ~cavity, spacing_mm)
    sternum = (np.abs(X) <= 15) & (Y >= B - 25) & (Y <= B - 13) & (Z > -45) & (Z < 100)
    _bone(hu, lab, sternum & body, spacing_mm)

    # ---- airways: trachea down to the carina, main bronchi into the hila
    carina = (0.0, -22.0, 45.0)
    tr_out = (X**2 + (Y + 22) ** 2 <= 12.0**2) & (Z >= carina[2])
    tr_in = (X**2 + (Y + 22) ** 2 <= 9.0**2) & (Z >= carina[2])
    d_r = _seg_dist(X, Y, Z, carina, (58.0, -20.0, 12.0))
    d_l = _seg_dist(X, Y, Z, carina, (-62.0, -22.0, 20.0))
    walls = (tr_out | (d_r <= 9.5) | (d_l <= 8.5)) & inner
    lumen = (tr_in | (d_r <= 7.0) | (d_l <= 6.0)) & inner
    hu[walls & ~lumen] = SOFT
    hu[lumen] = AIR
    # a bronchus enclosed by a lung's cross-section is part of that lung (label 5 is the
    # trachea and the extrapulmonary bronchi), the rest of the tube is wall or lumen
    hole = 600.0 / spacing_mm**2
    right_gt = fill_holes_inplane(right & ~walls, hole) & (right | walls)
    left_gt = fill_holes_inplane(left & ~walls, hole) & (left | walls) & ~right_gt
    lab[walls] = L.SOFT_TISSUE
    lab[lumen] = L.AIRWAY
    lab[right_gt] = L.RIGHT_LUNG
    lab[left_gt] = L.LEFT_LUNG

    # ---- stomach gas under the left dome: air inside the body that is not lung
    gas = ((X + 60) ** 2 + (Y - 20) ** 2 + (Z + 112) ** 2 <= 20.0**2) & inner
    put(gas, AIR, L.SOFT_TISSUE)

    if table:
        ty = -B.min() - 18.0 + 0.0006 * X**2
        slab = (Y <= ty) & (Y >= ty - 10.0) & (np.abs(X) < 200) & np.ones_like(Z, bool)
        put(slab, 250.0, L.OUTSIDE)

    if blur_mm > 0:
        hu = ndi.gaussian_filter(
            hu, sigma=(blur_mm / spacing_mm, blur_mm / spacing_mm, blur_mm / dz)
        )
    if noise_hu > 0:
        hu += rng.normal(0.0, noise_hu, shape).astype(np.float32)
    affine = np.diag([spacing_mm, spacing_mm, dz, 1.0])
    affine[:3, 3] = [xs[0], ys[0], zs[0]]
    meta = {"source": "phantom", "spacing_mm": spacing_mm, "seed": seed}
    log.info(
        "phantom %s voxels at %.3g mm in %.2f s",
        "x".join(map(str, shape)),
        spacing_mm,
        time.perf_counter() - t0,
    )
    return Phantom(
        Volume(hu.astype(np.float32), affine, dict(meta)),
        Volume(lab, affine.copy(), {**meta, "kind": "labels"}),
    )


def _bone(hu, lab, mask, spacing_mm):
    """Bone with a cortical shell (about 2 mm, at least one voxel) and trabecular core."""
    if not mask.any():
        return
    r = max(1, round(2.0 / spacing_mm))
    core = ndi.binary_erosion(mask, iterations=r)
    hu[mask] = CORTEX
    hu[core] = TRABECULAR
    lab[mask] = L.BONE


def _vessels(hu, lungs, spacing_mm, dz, rng, n_per_litre=12):
    """Small soft-tissue blobs (vessels seen end-on) fully inside the lungs."""
    r_mm = 3.5
    inner = ndi.binary_erosion(lungs, iterations=max(1, int(np.ceil(2 * r_mm / spacing_mm))))
    pts = np.argwhere(inner)
    if pts.size == 0:
        return
    litres = lungs.sum() * spacing_mm**2 * dz / 1e6
    pick = pts[rng.choice(len(pts), size=max(1, int(n_per_litre * litres)), replace=False)]
    r = int(np.ceil(r_mm / min(spacing_mm, dz)))
    ii, jj, kk = np.mgrid[-r : r + 1, -r : r + 1, -r : r + 1]
    ball = (ii * spacing_mm) ** 2 + (jj * spacing_mm) ** 2 + (kk * dz) ** 2 <= r_mm**2
    offs = np.argwhere(ball) - r
    cells = (pick[:, None, :] + offs[None, :, :]).reshape(-1, 3)
    cells = cells[np.all((cells >= 0) & (cells < np.array(hu.shape)), axis=1)]
    hu[cells[:, 0], cells[:, 1], cells[:, 2]] = BLOOD
