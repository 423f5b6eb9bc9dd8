"""NRRD volumes (``.nrrd``, ``.nhdr``) through pynrrd."""

from __future__ import annotations

import logging
from pathlib import Path

import nrrd as pynrrd
import numpy as np

from meshgen.errors import CTReadError
from meshgen.io._orient import LPS_TO_RAS, as_3d, to_closest_ras
from meshgen.io._registry import register_format
from meshgen.types import Volume

log = logging.getLogger(__name__)

__all__ = ["read"]

# NRRD "space" values -> the 4x4 flip taking that space to RAS.
_SPACES = {
    "right-anterior-superior": np.eye(4),
    "ras": np.eye(4),
    "left-anterior-superior": np.diag([-1.0, 1.0, 1.0, 1.0]),
    "las": np.diag([-1.0, 1.0, 1.0, 1.0]),
    "left-posterior-superior": LPS_TO_RAS,
    "lps": LPS_TO_RAS,
    # scanner-xyz is DICOM's patient frame, i.e. LPS
    "scanner-xyz": LPS_TO_RAS,
}


def read(path: str | Path, spacing=None) -> Volume:
    """Read an NRRD file and reorient it to the closest RAS grid.

    The geometry comes from ``space``, ``space directions`` and ``space origin``; a file
    with only ``spacings`` is taken as axis-aligned RAS (logged as an assumption).

    Parameters
    ----------
    path : str or Path
        ``.nrrd`` (or detached ``.nhdr``) file.
    spacing : ignored
        NRRD carries its own voxel size.
    """
    path = Path(path)
    if not path.exists():
        raise CTReadError(f"{path}: no such file")
    try:
        raw, header = pynrrd.read(str(path), index_order="F")
    except (pynrrd.NRRDError, OSError, EOFError, ValueError) as exc:
        raise CTReadError(f"{path}: not a readable NRRD file ({exc})") from exc
    src = str(path)
    data = as_3d(raw, src)
    meta: dict = {"source": src, "format": "nrrd"}
    dirs = header.get("space directions")
    if dirs is not None:
        dirs = np.array(
            [d for d in dirs if d is not None and np.all(np.isfinite(np.asarray(d, float)))],
            dtype=np.float64,
        )
    space = str(header.get("space", "")).lower()
    if dirs is not None and dirs.shape == (3, 3):
        if space not in _SPACES:
            log.warning("%s: NRRD space %r has no anatomical meaning; assuming LPS", src, space)
            meta["orientation_assumed"] = True
        to_ras = _SPACES.get(space, LPS_TO_RAS)
        affine = np.eye(4)
        affine[:3, :3] = dirs.T  # row d of "space directions" is the step along axis d
        affine[:3, 3] = np.asarray(header.get("space origin", np.zeros(3)), dtype=np.float64)
        affine = to_ras @ affine
    else:
        sp = np.asarray(header.get("spacings", [1.0, 1.0, 1.0]), dtype=np.float64)[:3]
        sp = np.where(np.isfinite(sp) & (sp > 0), sp, 1.0)
        log.warning("%s: NRRD without space directions; assuming RAS-aligned axes", src)
        meta["orientation_assumed"] = True
        affine = np.diag([*sp, 1.0])
    return to_closest_ras(data, affine, meta, src)


register_format("nrrd", (".nrrd", ".nhdr"), read)
