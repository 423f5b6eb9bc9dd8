"""A deterministic synthetic thorax CT with its ground-truth labels.

The phantom is built from analytic shapes in patient RAS millimetres (``+x`` the
patient's right, ``+y`` anterior, ``+z`` head), sampled on a regular grid:

- an elliptic thorax tapering slightly upwards, with a subcutaneous fat layer (-100 HU)
  and a muscle layer (45 HU) that holds the ribs;
- two lungs (-850 HU with a mild texture and small vessels): rounded apices, diaphragm
  domes at the bottom (the right one higher, over a liver), the left lung smaller with a
  cardiac notch around the heart (40 HU, in a 5 mm layer of pericardial fat), a
  mediastinum between them;
- the spine (vertebral bodies, pedicles, laminae, discs; 1200 HU cortex, 250 HU
  trabecular bone), eleven pairs of ribs descending anteriorly, the sternum;
- trachea and main bronchi (-1000 HU lumen, soft-tissue wall), descending aorta,
  a stomach gas bubble under the left dome (air that is *not* lung);
- air outside (-1000 HU), optionally a patient table, Gaussian blur and seeded noise.

Labels use :mod:`meshgen.labels` (1 soft tissue, 2 right lung, 3 left lung, 4 bone,
5 airways, 6 heart, 7 great vessels: the descending aorta). Airway lumen inside a lung's
outline counts as lung, as in TotalSegmentator's lobes; label 5 is the trachea and the
extrapulmonary main bronchi.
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


def _seg_dist(
    px: np.ndarray,
    py: np.ndarray,
    pz: np.ndarray,
    a: tuple[float, float, float],
    b: tuple[float, float, float],
) -> np.ndarray:
    """Distance (mm) of grid points to the segment a-b."""
    a = np.asarray(a, float)
    d = np.asarray(b, float) - a
    t = ((px - a[0]) * d[0] + (py - a[1]) * d[1] + (pz - a[2]) * d[2]) / float(np.sum(d * d))
    t = np.clip(t, 0.0, 1.0)
    return np.sqrt(
        (px - a[0] - t * d[0]) ** 2 + (py - a[1] - t * d[1]) ** 2 + (pz - a[2] - t * d[2]) ** 2
    )


@dataclass(frozen=True)
class _Grid:
    """The sampling grid: axes (mm, float64) and broadcastable coordinates (float32)."""

    xs: np.ndarray
    ys: np.ndarray
    zs: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    Z: np.ndarray
    spacing_mm: float
    dz: float

    @property
    def shape(self) -> tuple[int, int, int]:
        """Voxels along x, y, z."""
        return (self.xs.size, self.ys.size, self.zs.size)


class _Canvas:
    """HU and label volumes painted shape by shape; a later shape overwrites an earlier."""

    def __init__(self, shape: tuple[int, int, int]) -> None:
        self.hu = np.full(shape, AIR, dtype=np.float32)
        self.lab = np.zeros(shape, dtype=np.uint8)

    def put(self, mask: np.ndarray, value: float, label: int) -> None:
        """Set HU ``value`` and label ``label`` on ``mask``."""
        self.hu[mask] = value
        self.lab[mask] = label


@dataclass(frozen=True)
class _Trunk:
    """The trunk's shape, shared by the organs placed in it.

    Attributes
    ----------
    A, B : ndarray
        Semi-axes of the skin ellipse per slice (mm), x and y.
    body : ndarray of bool
        Inside the skin.
    inner : ndarray of bool
        Inside the muscle layer (organs go here).
    cavity : ndarray of bool
        The thoracic cavity, just inside ``inner`` (lungs go here, ribs outside).
    dome_r, dome_l : ndarray
        Height (mm) of the right and left diaphragm dome.
    """

    A: np.ndarray
    B: np.ndarray
    body: np.ndarray
    inner: np.ndarray
    cavity: np.ndarray
    dome_r: np.ndarray
    dome_l: np.ndarray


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
    [0, 1, 2, 3, 4, 5, 6, 7]
    """
    t0 = time.perf_counter()
    # one generator for texture, vessels and noise, drawn in that order
    rng = np.random.default_rng(seed)
    g = _grid(spacing_mm, float(slice_mm or spacing_mm), z_range_mm, table)
    canvas = _Canvas(g.shape)
    trunk = _paint_trunk(canvas, g)
    _paint_soft_organs(canvas, g, trunk)
    right, left = _paint_lungs(canvas, g, trunk, junction, rng)
    _paint_spine(canvas, g, trunk)
    _paint_ribs_and_sternum(canvas, g, trunk)
    _paint_airways(canvas, g, trunk, right, left)
    _paint_stomach_gas(canvas, g, trunk)
    if table:
        _paint_table(canvas, g, trunk)
    hu = _scanner(canvas.hu, g, blur_mm, noise_hu, rng)
    affine = np.diag([spacing_mm, spacing_mm, g.dz, 1.0])
    affine[:3, 3] = [g.xs[0], g.ys[0], g.zs[0]]
    meta = {"source": "phantom", "spacing_mm": spacing_mm, "seed": seed}
    log.info(
        "phantom %s voxels at %.3g mm in %.2f s",
        "x".join(map(str, g.shape)),
        spacing_mm,
        time.perf_counter() - t0,
    )
    return Phantom(
        Volume(hu.astype(np.float32), affine, dict(meta)),
        Volume(canvas.lab, affine.copy(), {**meta, "kind": "labels"}),
    )


def _grid(spacing_mm: float, dz: float, z_range_mm: tuple[float, float], table: bool) -> _Grid:
    """The phantom's grid: 420 mm wide, 280 mm deep (300 with the table), ``z_range_mm``.

    Parameters
    ----------
    spacing_mm : float
        In-plane voxel size (mm).
    dz : float
        Slice spacing (mm).
    z_range_mm : (float, float)
        Axial extent (mm).
    table : bool
        Make room for the table below the back.

    Returns
    -------
    _Grid
    """
    xs = np.arange(-210.0, 210.0 + 1e-6, spacing_mm)
    ys = np.arange(-160.0 if table else -140.0, 140.0 + 1e-6, spacing_mm)
    zs = np.arange(z_range_mm[0], z_range_mm[1] + 1e-6, dz)
    X = xs[:, None, None].astype(np.float32)
    Y = ys[None, :, None].astype(np.float32)
    Z = zs[None, None, :].astype(np.float32)
    return _Grid(xs, ys, zs, X, Y, Z, spacing_mm, dz)


def _paint_trunk(canvas: _Canvas, g: _Grid) -> _Trunk:
    """An ellipse per slice, tapering upwards: fat, then muscle, soft tissue inside.

    Parameters
    ----------
    canvas : _Canvas
        Painted in place.
    g : _Grid

    Returns
    -------
    _Trunk
    """
    X, Y, Z = g.X, g.Y, g.Z
    A = 168.0 - 0.06 * Z
    B = 112.0 - 0.03 * Z
    rho = np.sqrt((X / A) ** 2 + (Y / B) ** 2)  # 1 on the skin
    mean_r = 0.5 * (A + B)
    depth = (1.0 - rho) * mean_r  # ~mm below the skin
    body = depth >= 0
    canvas.put(body, FAT, L.SOFT_TISSUE)
    canvas.put(depth >= 12.0, MUSCLE, L.SOFT_TISSUE)
    inner = depth >= 26.0
    canvas.put(inner, SOFT, L.SOFT_TISSUE)
    dome_r = -55.0 - ((X - 65) ** 2 + Y**2) / 110.0
    dome_l = -70.0 - ((X + 65) ** 2 + Y**2) / 110.0
    return _Trunk(A, B, body, inner, depth >= 28.0, dome_r, dome_l)


def _paint_soft_organs(canvas: _Canvas, g: _Grid, trunk: _Trunk) -> None:
    """Heart (label 6) in pericardial fat, descending aorta (label 7), and the liver under
    the right dome (soft tissue).

    Parameters
    ----------
    canvas : _Canvas
        Painted in place.
    g : _Grid
    trunk : _Trunk
    """
    X, Y, Z, inner = g.X, g.Y, g.Z, trunk.inner
    # the pericardial fat a heart sits in (on a CT it is what sets the heart apart from
    # the rest of the mediastinum); the lungs' cardiac notch is 3 mm wider still
    fat = ((X + 28) / 73) ** 2 + ((Y - 22) / 57) ** 2 + ((Z + 35) / 63) ** 2 <= 1.0
    canvas.put(fat & inner, FAT, L.SOFT_TISSUE)
    heart = ((X + 28) / 68) ** 2 + ((Y - 22) / 52) ** 2 + ((Z + 35) / 58) ** 2 <= 1.0
    canvas.put(heart & inner, BLOOD, L.HEART)
    aorta = ((X + 24) ** 2 + (Y + 50) ** 2 <= 12.0**2) & (Z < 70)
    canvas.put(aorta & inner, BLOOD, L.GREAT_VESSELS)
    canvas.put(inner & (Z < trunk.dome_r - 4) & (X > -30), LIVER, L.SOFT_TISSUE)


def _paint_lungs(
    canvas: _Canvas, g: _Grid, trunk: _Trunk, junction: bool, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Textured lungs with vessels: in the cavity, above the domes, below rounded apices,
    off the mediastinum (spine, aorta, cardiac notch).

    Parameters
    ----------
    canvas : _Canvas
        Painted in place.
    g : _Grid
    trunk : _Trunk
    junction : bool
        Let the lungs meet behind the sternum.
    rng : numpy.random.Generator
        Draws the texture, then the vessels.

    Returns
    -------
    right, left : ndarray of bool
        The lungs before the bronchi are cut in.
    """
    X, Y, Z, cavity = g.X, g.Y, g.Z, trunk.cavity
    spine_keepout = (X**2 + (Y + 80) ** 2) <= 38.0**2
    aorta_keepout = ((X + 24) ** 2 + (Y + 50) ** 2) <= 17.0**2
    heart_notch = ((X + 28) / 76) ** 2 + ((Y - 22) / 60) ** 2 + ((Z + 35) / 66) ** 2 <= 1.0
    med = 4.0 if junction else 16.0
    common = cavity & ~spine_keepout & ~aorta_keepout & ~heart_notch
    apex_r = Z <= 125.0 - ((X - 60) ** 2 + (Y + 15) ** 2) / 90.0
    apex_l = Z <= 121.0 - ((X + 60) ** 2 + (Y + 15) ** 2) / 90.0
    right = common & (X > med) & (Z > trunk.dome_r) & apex_r
    left = common & (X < -med) & (Z > trunk.dome_l) & apex_l
    if junction:
        # the lungs meet behind the sternum: a thin pleural line only
        bridge = cavity & (np.abs(X) <= med + g.spacing_mm) & (Y > 55) & (Z > -20) & (Z < 60)
        right |= bridge & (X > 0)
        left |= bridge & (X <= 0) & ~right
    texture = ndi.gaussian_filter(rng.standard_normal(g.shape).astype(np.float32), 2.0)
    texture *= 25.0 / max(float(texture.std()), 1e-6)
    canvas.hu[right | left] = LUNG + texture[right | left]
    canvas.lab[right] = L.RIGHT_LUNG
    canvas.lab[left] = L.LEFT_LUNG
    _vessels(canvas.hu, right | left, g.spacing_mm, g.dz, rng)
    return right, left


def _paint_spine(canvas: _Canvas, g: _Grid, trunk: _Trunk) -> None:
    """Vertebral bodies with discs between them, pedicles and laminae around the canal.

    Parameters
    ----------
    canvas : _Canvas
        Painted in place.
    g : _Grid
    trunk : _Trunk
    """
    X, Y, Z, body = g.X, g.Y, g.Z, trunk.body
    zc = (Z + 200.0) % 30.0
    vert_z = zc < 24.0
    vbody = (X**2 + (Y + 80) ** 2 <= 19.0**2) & vert_z
    arch = (
        ((X / 26.0) ** 2 + ((Y + 110) / 14.0) ** 2 <= 1.0)
        | ((np.abs(np.abs(X) - 13) < 5) & (Y < -95) & (Y > -104))
    ) & vert_z
    canal = X**2 + (Y + 104) ** 2 <= 8.0**2
    disc = (X**2 + (Y + 80) ** 2 <= 19.0**2) & ~vert_z
    canvas.put(disc & body, SOFT, L.SOFT_TISSUE)
    _bone(canvas.hu, canvas.lab, (vbody | arch) & ~canal & body, g.spacing_mm)


def _paint_ribs_and_sternum(canvas: _Canvas, g: _Grid, trunk: _Trunk) -> None:
    """Eleven pairs of ribs in the muscle layer, sloping down towards the front; the sternum.

    Parameters
    ----------
    canvas : _Canvas
        Painted in place.
    g : _Grid
    trunk : _Trunk
    """
    X, Y, Z, A, B = g.X, g.Y, g.Z, trunk.A, trunk.B
    Ar, Br = A - 19.0, B - 19.0
    theta = np.arctan2(Y / Br, X / Ar)
    rho_r = np.sqrt((X / Ar) ** 2 + (Y / Br) ** 2)
    radial = (rho_r - 1.0) * np.sqrt((Ar * np.cos(theta)) ** 2 + (Br * np.sin(theta)) ** 2)
    side = np.where(X >= 0, np.sin(theta), np.sin(np.pi - theta))
    ang = np.arctan2(np.sin(theta), np.abs(np.cos(theta)))  # -pi/2 back .. +pi/2 front
    ribs = np.zeros(g.shape, dtype=bool)
    for n in range(11):  # eleven rib levels
        z_post = 105.0 - 21.0 * n
        z_c = z_post - 38.0 * (1.0 + side) / 2.0
        e = (radial / 4.5) ** 2 + ((Z - z_c) / 6.0) ** 2
        ribs |= (e <= 1.0) & (ang > -1.35) & (ang < 0.95)
    _bone(canvas.hu, canvas.lab, ribs & trunk.body & ~trunk.cavity, g.spacing_mm)
    sternum = (np.abs(X) <= 15) & (Y >= B - 25) & (Y <= B - 13) & (Z > -45) & (Z < 100)
    _bone(canvas.hu, canvas.lab, sternum & trunk.body, g.spacing_mm)


def _paint_airways(
    canvas: _Canvas, g: _Grid, trunk: _Trunk, right: np.ndarray, left: np.ndarray
) -> None:
    """Trachea down to the carina and the main bronchi into the hila, walls and lumen.

    A bronchus enclosed by a lung's cross-section is labelled as that lung (label 5 is
    the trachea and the extrapulmonary bronchi), as in TotalSegmentator's lobes.

    Parameters
    ----------
    canvas : _Canvas
        Painted in place.
    g : _Grid
    trunk : _Trunk
    right, left : ndarray of bool
        The lungs as :func:`_paint_lungs` made them.
    """
    X, Y, Z, inner = g.X, g.Y, g.Z, trunk.inner
    carina = (0.0, -22.0, 45.0)
    tr_out = (X**2 + (Y + 22) ** 2 <= 12.0**2) & (Z >= carina[2])
    tr_in = (X**2 + (Y + 22) ** 2 <= 9.0**2) & (Z >= carina[2])
    d_r = _seg_dist(X, Y, Z, carina, (58.0, -20.0, 12.0))
    d_l = _seg_dist(X, Y, Z, carina, (-62.0, -22.0, 20.0))
    walls = (tr_out | (d_r <= 9.5) | (d_l <= 8.5)) & inner
    lumen = (tr_in | (d_r <= 7.0) | (d_l <= 6.0)) & inner
    canvas.hu[walls & ~lumen] = SOFT
    canvas.hu[lumen] = AIR
    hole = 600.0 / g.spacing_mm**2
    right_gt = fill_holes_inplane(right & ~walls, hole) & (right | walls)
    left_gt = fill_holes_inplane(left & ~walls, hole) & (left | walls) & ~right_gt
    canvas.lab[walls] = L.SOFT_TISSUE
    canvas.lab[lumen] = L.AIRWAY
    canvas.lab[right_gt] = L.RIGHT_LUNG
    canvas.lab[left_gt] = L.LEFT_LUNG


def _paint_stomach_gas(canvas: _Canvas, g: _Grid, trunk: _Trunk) -> None:
    """A gas bubble under the left dome: air inside the body that is not lung.

    Parameters
    ----------
    canvas : _Canvas
        Painted in place.
    g : _Grid
    trunk : _Trunk
    """
    gas = ((g.X + 60) ** 2 + (g.Y - 20) ** 2 + (g.Z + 112) ** 2 <= 20.0**2) & trunk.inner
    canvas.put(gas, AIR, L.SOFT_TISSUE)


def _paint_table(canvas: _Canvas, g: _Grid, trunk: _Trunk) -> None:
    """A curved 10 mm patient table (250 HU, label 0) 18 mm below the back.

    Parameters
    ----------
    canvas : _Canvas
        Painted in place.
    g : _Grid
    trunk : _Trunk
    """
    X, Y = g.X, g.Y
    ty = -trunk.B.min() - 18.0 + 0.0006 * X**2
    slab = (Y <= ty) & (Y >= ty - 10.0) & (np.abs(X) < 200) & np.ones_like(g.Z, bool)
    canvas.put(slab, 250.0, L.OUTSIDE)


def _scanner(
    hu: np.ndarray, g: _Grid, blur_mm: float, noise_hu: float, rng: np.random.Generator
) -> np.ndarray:
    """The scanner's point spread (Gaussian blur), then white noise.

    Parameters
    ----------
    hu : ndarray
        The painted HU volume; the noise may be added in place.
    g : _Grid
    blur_mm : float
        Gaussian sigma (mm); 0: no blur.
    noise_hu : float
        Noise standard deviation (HU); 0: no noise.
    rng : numpy.random.Generator
        Draws the noise.

    Returns
    -------
    ndarray
        The CT's HU.
    """
    if blur_mm > 0:
        hu = ndi.gaussian_filter(
            hu, sigma=(blur_mm / g.spacing_mm, blur_mm / g.spacing_mm, blur_mm / g.dz)
        )
    if noise_hu > 0:
        hu += rng.normal(0.0, noise_hu, g.shape).astype(np.float32)
    return hu


def _bone(hu: np.ndarray, lab: np.ndarray, mask: np.ndarray, spacing_mm: float) -> None:
    """Bone with a cortical shell (about 2 mm, at least one voxel) and trabecular core."""
    if not mask.any():
        return
    r = max(1, round(2.0 / spacing_mm))
    core = ndi.binary_erosion(mask, iterations=r)
    hu[mask] = CORTEX
    hu[core] = TRABECULAR
    lab[mask] = L.BONE


def _vessels(
    hu: np.ndarray,
    lungs: np.ndarray,
    spacing_mm: float,
    dz: float,
    rng: np.random.Generator,
    n_per_litre: int = 12,
) -> None:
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
