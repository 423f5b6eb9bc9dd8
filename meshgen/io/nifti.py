"""NIfTI-1/2 volumes (``.nii``, ``.nii.gz``) through nibabel."""

from __future__ import annotations

import gzip
import logging
import zlib
from pathlib import Path

import nibabel as nib
import numpy as np

from meshgen.errors import CTReadError
from meshgen.io._orient import as_3d, check_spacing, check_volume_bytes, to_closest_ras
from meshgen.io._registry import register_format
from meshgen.io.atomic import atomic_path
from meshgen.types import Volume

try:  # ISA-L's inflate (the optional ``isal`` package): half zlib's CPU on a CT
    from isal import isal_zlib as _inflate_lib
except ImportError:  # pragma: no cover - without it, zlib
    _inflate_lib = zlib

log = logging.getLogger(__name__)

#: What a damaged compressed stream raises (ISA-L's error is not a zlib.error).
_INFLATE_ERRORS: tuple[type[Exception], ...] = tuple({zlib.error, _inflate_lib.error})

__all__ = ["read", "write"]


def _stored_pixdim(path: Path) -> np.ndarray:
    """``pixdim[1:4]`` as stored: nibabel's loaded header has already replaced 0 by 1."""
    opener = gzip.open if path.name.lower().endswith(".gz") else open
    try:
        with opener(path, "rb") as fh:
            head = fh.read(540)
    except (OSError, EOFError) as exc:
        raise CTReadError(f"{path}: not a readable NIfTI file ({exc})") from exc
    for endian in "<>":
        n = int(np.frombuffer(head[:4], dtype=endian + "i4")[0])
        if n == 348 and len(head) >= 108:  # NIfTI-1: 8 float32 from byte 76
            return np.frombuffer(head[76:108], dtype=endian + "f4")[1:4].astype(np.float64)
        if n == 540 and len(head) >= 168:  # NIfTI-2: 8 float64 from byte 104
            return np.frombuffer(head[104:168], dtype=endian + "f8")[1:4].copy()
    raise CTReadError(f"{path}: not a NIfTI header (sizeof_hdr is neither 348 nor 540)")


def _check_header(img: nib.Nifti1Image, path: Path) -> None:
    """Refuse, before the voxels are read, a 0/negative/NaN voxel size (nibabel would
    silently use 1 mm) and more voxels than the limit or the file can hold."""
    header = img.header
    check_spacing(_stored_pixdim(path), str(path), "pixdim[1:4]")
    size = path.stat().st_size
    compressed = path.name.lower().endswith(".gz")
    offset = 0 if compressed else int(header["vox_offset"])
    check_volume_bytes(
        img.shape,
        img.get_data_dtype().itemsize,
        str(path),
        "dim",
        stored_bytes=size - offset,
        compressed=compressed,
    )


def _inflated(path: Path, img: nib.Nifti1Image) -> nib.Nifti1Image:
    """The image of a ``.nii.gz`` inflated in one call, header and voxels.

    nibabel reads a gzip file through :mod:`gzip` in small blocks (1.5 s of CPU for the
    34 MB LIDC CT against 0.7 s in one zlib call, 0.35 s in one ISA-L call when the
    ``isal`` package is installed: the same bytes, CRC checked too). At most the bytes the
    header declares are inflated (the header check has bounded them), whatever the stream
    holds beyond.

    Raises
    ------
    CTReadError
        The compressed stream ends before the declared voxels.
    """
    proxy = img.dataobj  # its offset, not the header's vox_offset (0 in files nibabel wrote)
    need = int(proxy.offset) + int(np.prod(proxy.shape)) * np.dtype(proxy.dtype).itemsize
    with open(path, "rb") as fh:
        raw = fh.read()
    inflate = _inflate_lib.decompressobj(wbits=31)  # gzip framing, its CRC checked at the end
    data = inflate.decompress(raw, need)
    # a file of concatenated gzip members (allowed by the format) goes on in the next one
    while len(data) < need and inflate.eof and inflate.unused_data:
        rest = inflate.unused_data
        inflate = _inflate_lib.decompressobj(wbits=31)
        data += inflate.decompress(rest, need - len(data))
    if not inflate.eof and len(data) == need:
        # output full before the gzip trailer was read: read it, so the CRC is checked
        # (a stream going on beyond the declared voxels yields one more byte, unused)
        inflate.decompress(inflate.unconsumed_tail, 1)
    if len(data) < need:
        raise CTReadError(
            f"{path}: not a readable NIfTI file (the compressed data end after {len(data)} "
            f"of the {need} bytes the header declares)"
        )
    return type(img).from_bytes(data)


def read(path: str | Path, spacing=None) -> Volume:
    """Read a NIfTI file, apply its scaling, reorient to the closest RAS grid.

    Parameters
    ----------
    path : str or Path
        ``.nii`` or ``.nii.gz`` file.
    spacing : ignored
        NIfTI carries its own voxel size.

    Returns
    -------
    Volume
        Scaled values (float32 when the file has a slope/intercept, else the stored dtype).
    """
    path = Path(path)
    try:
        img = nib.load(str(path))
    except FileNotFoundError as exc:
        raise CTReadError(f"{path}: no such file") from exc
    except (nib.filebasedimages.ImageFileError, OSError, EOFError, zlib.error, ValueError) as exc:
        raise CTReadError(f"{path}: not a readable NIfTI file ({exc})") from exc
    _check_header(img, path)
    try:
        if path.name.lower().endswith(".gz"):
            img = _inflated(path, img)
        proxy = img.dataobj
        raw = np.asanyarray(proxy.get_unscaled()) if hasattr(proxy, "get_unscaled") else proxy
        raw = np.asarray(raw)
        slope = float(getattr(proxy, "slope", 1.0))
        inter = float(getattr(proxy, "inter", 0.0))
    except FileNotFoundError as exc:
        raise CTReadError(f"{path}: no such file") from exc
    except (
        nib.filebasedimages.ImageFileError,
        OSError,
        EOFError,
        ValueError,
        *_INFLATE_ERRORS,
    ) as exc:
        raise CTReadError(f"{path}: not a readable NIfTI file ({exc})") from exc
    data = as_3d(raw, str(path))
    header = img.header
    qcode = int(header["qform_code"]) if "qform_code" in header else 1
    scode = int(header["sform_code"]) if "sform_code" in header else 1
    meta = {"source": str(path), "format": "nifti", "qform_code": qcode, "sform_code": scode}
    if qcode == 0 and scode == 0:
        log.warning(
            "%s: NIfTI has neither qform nor sform; patient orientation is unknown, "
            "assuming nibabel's default (x towards the patient's left)",
            path,
        )
        meta["orientation_assumed"] = True
    volume = to_closest_ras(data, img.affine, meta, str(path))
    if slope == 1.0 and inter == 0.0:
        return volume
    # scaled after the reorientation: its transposing copy moves the stored int16 voxels,
    # half the bytes of float32 (1.6x faster on the LIDC CT, the same values)
    # the cast fused into the first operation (the same float32 numbers as casting first),
    # and no multiplication by a slope of 1 (the LIDC CT's): one pass over the voxels
    if slope == 1.0:
        scaled = np.add(volume.data, np.float32(inter), dtype=np.float32)
    else:
        scaled = np.multiply(volume.data, np.float32(slope), dtype=np.float32)
        scaled += np.float32(inter)
    return Volume(scaled, volume.affine, volume.meta)


def write(path: str | Path, volume: Volume) -> Path:
    """Write ``volume`` as NIfTI (gzip-compressed for ``.nii.gz``), atomically.

    Integer data keep their dtype (labels stay uint8); the affine goes to both qform and
    sform (code 1, scanner).
    """
    path = Path(path)
    img = nib.Nifti1Image(np.asarray(volume.data), volume.affine)
    img.set_qform(volume.affine, code=1)
    img.set_sform(volume.affine, code=1)
    img.header.set_xyzt_units("mm")
    with atomic_path(path) as tmp:
        nib.save(img, str(tmp))
    return path


register_format("nifti", (".nii", ".nii.gz"), read, write)
