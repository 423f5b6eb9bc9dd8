"""Reorientation to the closest RAS grid and checks shared by every reader."""

from __future__ import annotations

import logging

import nibabel.orientations as nio
import numpy as np

from meshgen.errors import CTReadError
from meshgen.types import Volume

log = logging.getLogger(__name__)

#: Flips patient LPS (DICOM, ITK/MetaImage, most NRRD) to RAS millimetres.
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def as_3d(data: np.ndarray, source: str) -> np.ndarray:
    """``data`` as a 3D array; trailing singleton axes are dropped, anything else refused."""
    data = np.asarray(data)
    while data.ndim > 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        extra = ""
        if data.ndim == 4:
            extra = f" (a 4D series of {data.shape[3]} volumes: pass a single volume)"
        raise CTReadError(
            f"{source}: expected a 3D volume, got {data.ndim}D data of shape {data.shape}{extra}"
        )
    if min(data.shape) < 2:
        raise CTReadError(
            f"{source}: volume of shape {data.shape} has an axis of length < 2; "
            "a CT needs at least 2 voxels along every axis"
        )
    return data


def to_closest_ras(data: np.ndarray, affine: np.ndarray, meta: dict, source: str) -> Volume:
    """Permute/flip ``data`` so its axes run closest to R, A, S; keep the exact affine.

    Parameters
    ----------
    data : ndarray of shape (n0, n1, n2)
        Voxel values in storage order.
    affine : ndarray of shape (4, 4)
        Storage voxel index to RAS millimetres.
    meta : dict
        Provenance; ``orientation`` (the stored axis codes, e.g. ``"LAS"``) is added.
    source : str
        File name for error messages.
    """
    affine = np.asarray(affine, dtype=np.float64)
    if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
        raise CTReadError(f"{source}: voxel-to-world matrix is singular or not finite: {affine}")
    ornt = nio.io_orientation(affine)
    codes = "".join(c for c in nio.aff2axcodes(affine) if c)
    ras = nio.axcodes2ornt(("R", "A", "S"))
    transform = nio.ornt_transform(ornt, ras)
    out = nio.apply_orientation(data, transform)
    new_affine = affine @ nio.inv_ornt_aff(transform, data.shape)
    if codes != "RAS":
        log.debug("%s: reoriented %s -> RAS", source, codes)
    return Volume(np.ascontiguousarray(out), new_affine, {**meta, "orientation": codes})


def check_finite(data: np.ndarray, source: str) -> None:
    """Refuse NaN / infinite voxels with a count and a fix."""
    if np.issubdtype(data.dtype, np.floating):
        bad = ~np.isfinite(data)
        n_bad = int(np.count_nonzero(bad))
        if n_bad:
            raise CTReadError(
                f"{source}: {n_bad} of {data.size} voxels are NaN or infinite; replace them "
                "(e.g. with -1024 HU, air) before reading, or crop them away"
            )
