"""DICOM CT series (a folder of single-slice files) through pydicom.

Slices are ordered by their position along the slice normal (not by file name or
InstanceNumber), each slice gets its own RescaleSlope/RescaleIntercept, and a folder
holding more than one series is refused with the SeriesInstanceUIDs named.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pydicom
from pydicom.errors import InvalidDicomError

from meshgen.errors import CTReadError
from meshgen.io._orient import (
    LPS_TO_RAS,
    check_finite,
    check_spacing,
    check_volume_bytes,
    to_closest_ras,
)
from meshgen.io._registry import register_format
from meshgen.types import Volume, transform_points

log = logging.getLogger(__name__)

__all__ = ["read"]

#: Relative spread of slice gaps tolerated before the series counts as irregular.
_GAP_TOLERANCE = 0.05


def _headers(folder: Path) -> tuple[list[tuple[Path, pydicom.Dataset]], int]:
    """DICOM single-slice image files in ``folder`` (headers only), and the number of
    multi-frame files seen."""
    found = []
    n_multiframe = 0
    for f in sorted(p for p in folder.iterdir() if p.is_file()):
        try:
            ds = pydicom.dcmread(f, stop_before_pixels=True)
        except (InvalidDicomError, OSError, EOFError, ValueError):
            continue  # folders often hold notes, thumbnails, a DICOMDIR ...
        if int(ds.get("NumberOfFrames", 1) or 1) > 1:
            n_multiframe += 1
        elif "ImagePositionPatient" in ds and "Rows" in ds:
            found.append((f, ds))
    return found, n_multiframe


def _series(folder: Path, want_uid: str | None) -> list[tuple[Path, pydicom.Dataset]]:
    entries, n_multiframe = _headers(folder)
    if not entries:
        hint = (
            f"; {n_multiframe} multi-frame (enhanced) DICOM file(s) found, which this "
            "reader does not take: convert them to NIfTI first (e.g. with dcm2niix)"
            if n_multiframe
            else ""
        )
        raise CTReadError(
            f"{folder}: no DICOM image files found (need single-slice files with "
            f"ImagePositionPatient and pixel data){hint}"
        )
    by_uid: dict[str, list] = {}
    for f, ds in entries:
        by_uid.setdefault(str(ds.get("SeriesInstanceUID", "")), []).append((f, ds))
    if want_uid is not None:
        return by_uid[want_uid]
    if len(by_uid) > 1:
        listing = "; ".join(f"{uid or '(none)'}: {len(v)} files" for uid, v in by_uid.items())
        raise CTReadError(
            f"{folder}: the folder mixes {len(by_uid)} DICOM series ({listing}); "
            "put each series in its own folder, or pass one file of the wanted series"
        )
    return entries


def read(path: str | Path, spacing=None) -> Volume:
    """Read a DICOM series folder (or the series of one given ``.dcm`` file).

    Parameters
    ----------
    path : str or Path
        A folder holding exactly one series, or one file of the wanted series.
    spacing : ignored
        DICOM carries its own geometry.

    Returns
    -------
    Volume
        float32 HU (RescaleSlope/Intercept applied per slice), closest-RAS axes,
        ``meta["series_uid"]`` set.

    Raises
    ------
    CTReadError
        Missing folder, no images, several series, inconsistent or missing geometry,
        fewer than two slices, irregular slice gaps.
    """
    path = Path(path)
    if not path.exists():
        raise CTReadError(f"{path}: no such file or folder")
    want_uid = None
    folder = path
    if path.is_file():
        try:
            want_uid = str(pydicom.dcmread(path, stop_before_pixels=True).SeriesInstanceUID)
        except (InvalidDicomError, OSError, AttributeError, EOFError) as exc:
            raise CTReadError(f"{path}: not a readable DICOM file ({exc})") from exc
        folder = path.parent
    entries = _series(folder, want_uid)
    src = str(path)
    if len(entries) < 2:
        raise CTReadError(f"{src}: the series has {len(entries)} slice; a 3D CT needs at least 2")

    first = entries[0][1]
    try:
        iop = np.array([float(v) for v in first.ImageOrientationPatient])
        dy, dx = (float(v) for v in first.PixelSpacing)  # row spacing, column spacing
    except AttributeError as exc:
        raise CTReadError(f"{src}: slices lack ImageOrientationPatient/PixelSpacing") from exc
    check_spacing([dy, dx], str(entries[0][0]), "PixelSpacing")
    row_dir, col_dir = iop[:3], iop[3:]  # along a row (column index grows), down a column
    normal = np.cross(row_dir, col_dir)
    shape0 = (int(first.Rows), int(first.Columns))
    for f, ds in entries:
        if (int(ds.Rows), int(ds.Columns)) != shape0:
            raise CTReadError(f"{f}: slice size {ds.Rows}x{ds.Columns} differs from {shape0}")
        if not np.allclose([float(v) for v in ds.ImageOrientationPatient], iop, atol=1e-4):
            raise CTReadError(f"{f}: ImageOrientationPatient differs from the first slice")
    pos = np.array([[float(v) for v in ds.ImagePositionPatient] for _, ds in entries])
    depth = transform_points(pos, np.asarray(normal, dtype=np.float64)[None])[:, 0]
    order = np.argsort(depth, kind="stable")
    depth = depth[order]
    gaps = np.diff(depth)
    if np.any(gaps < 1e-3):
        dup = entries[order[int(np.argmin(gaps)) + 1]][0]
        raise CTReadError(
            f"{src}: two slices share one position (e.g. {dup.name}); the folder holds "
            "duplicates or several acquisitions of one series"
        )
    gap = float(np.median(gaps))
    if np.max(np.abs(gaps - gap)) > _GAP_TOLERANCE * gap:
        raise CTReadError(
            f"{src}: irregular slice spacing (gaps {gaps.min():.3g}..{gaps.max():.3g} mm); "
            "missing slices? resample the series to a regular grid first"
        )

    shape = (shape0[1], shape0[0], len(entries))
    check_volume_bytes(shape, 4, src, "Rows x Columns x slices")  # float32 HU
    data = np.empty(shape, dtype=np.float32)
    for k, idx in enumerate(order):
        f = entries[idx][0]
        try:
            ds = pydicom.dcmread(f)
            pix = ds.pixel_array
        except Exception as exc:  # pydicom raises many types for broken / compressed pixels
            raise CTReadError(f"{f}: cannot decode the pixel data ({exc})") from exc
        slope = float(ds.get("RescaleSlope", 1.0))
        inter = float(ds.get("RescaleIntercept", 0.0))
        # pixel_array is (rows, columns); our i runs along a row (columns), j down a column
        data[:, :, k] = pix.T.astype(np.float32) * slope + inter
    check_finite(data, src)

    step = (pos[order[-1]] - pos[order[0]]) / (len(entries) - 1)
    affine_lps = np.eye(4)
    affine_lps[:3, 0] = row_dir * dx
    affine_lps[:3, 1] = col_dir * dy
    affine_lps[:3, 2] = step
    affine_lps[:3, 3] = pos[order[0]]
    meta = {
        "source": src,
        "format": "dicom",
        "series_uid": str(first.get("SeriesInstanceUID", "")),
        "patient_position": str(first.get("PatientPosition", "")),
        "n_files": len(entries),
    }
    log.info("%s: %d DICOM slices, gap %.3g mm", src, len(entries), gap)
    return to_closest_ras(data, LPS_TO_RAS @ affine_lps, meta, src)


register_format("dicom", (".dcm",), read, directory=True)
