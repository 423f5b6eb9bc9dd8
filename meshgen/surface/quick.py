"""A quick body surface straight from CT numbers, without segmentation or remeshing.

:func:`quick_body_surface` thresholds the CT, keeps the largest component, fills each
slice's holes, runs marching cubes and Taubin-smooths the result: a closed, consistently
oriented skin in a second or two, with marching-cubes triangles (irregular, some very
thin). It is a stand-in for electrode and mesh experiments on a real body shape (tests,
benchmarks, figures) where the full :func:`~meshgen.surface.extract_surfaces` pipeline
would only add time; models for EIT come from that pipeline, not from this.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp
from skimage.measure import marching_cubes

from meshgen.io import read_ct
from meshgen.types import TriSurface, Volume

__all__ = ["quick_body_surface"]


def _taubin(points: np.ndarray, faces: np.ndarray, n_iter: int) -> np.ndarray:
    """Taubin lambda/mu smoothing (umbrella weights): smooths without shrinking."""
    n = points.shape[0]
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    a = sp.coo_matrix(
        (np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)
    ).tocsr()
    a.data[:] = 1.0  # duplicate edges were summed; every neighbour counts once
    w = sp.diags(1.0 / np.asarray(a.sum(axis=1)).ravel()) @ a
    p = points.copy()
    for _ in range(n_iter):
        p = p + 0.5 * (w @ p - p)
        p = p - 0.53 * (w @ p - p)
    return p


def quick_body_surface(
    ct: Volume | str | Path,
    step: int = 1,
    smooth: int = 20,
    threshold_hu: float = -500.0,
) -> TriSurface:
    """Body surface of a CT: ``HU > threshold_hu``, largest component, holes filled.

    Parameters
    ----------
    ct : Volume, str or Path
        CT in HU (a path is read with :func:`meshgen.io.read_ct`).
    step : int
        Sample the smoothed mask every ``step`` voxels before marching cubes: ``step > 1``
        gives a coarser surface (a stand-in for an inverse mesh's skin).
    smooth : int
        Taubin smoothing iterations.
    threshold_hu : float
        Body threshold; -500 HU separates tissue from air (and from the lungs, whose
        holes are filled slice by slice).

    Returns
    -------
    TriSurface
        Closed, outward-oriented, in metres (RAS), named ``"thorax"``.

    Examples
    --------
    >>> import numpy as np
    >>> hu = np.full((30, 30, 30), -1000.0, dtype=np.float32)
    >>> hu[5:25, 8:22, 3:27] = 40.0
    >>> s = quick_body_surface(Volume(hu, np.diag([10.0, 10.0, 10.0, 1.0])), smooth=5)
    >>> 0.005 < s.enclosed_volume < 0.008  # the 6.7 L box, rounded at its edges
    True
    """
    if not isinstance(ct, Volume):
        ct = read_ct(ct)
    hu = np.asarray(ct.data, dtype=np.float32)
    m = ndi.binary_opening(hu > threshold_hu, iterations=2)
    lab, _ = ndi.label(m)
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    m = lab == sizes.argmax()
    for k in range(m.shape[2]):
        m[:, :, k] = ndi.binary_fill_holes(m[:, :, k])
    m = ndi.gaussian_filter(m.astype(np.float32), 0.8 * step)
    # Coarser surfaces sample the smoothed mask every ``step`` voxels (marching cubes'
    # own step_size can leave the surface open); the padding closes it at the volume's
    # faces.
    m = np.pad(m[::step, ::step, ::step], 1)
    v, f, _, _ = marching_cubes(m, 0.5)
    v = (v - 1.0) * step
    aff = np.asarray(ct.affine, dtype=float)
    xyz = (v @ aff[:3, :3].T + aff[:3, 3]) / 1000.0
    if np.linalg.det(aff[:3, :3]) < 0:  # a mirrored index->RAS map flips orientation
        f = f[:, ::-1]
    xyz = _taubin(xyz, f, smooth)
    s = TriSurface(xyz, f, name="thorax")
    if s.enclosed_volume < 0:
        s = TriSurface(xyz, f[:, ::-1], name="thorax")
    return s
