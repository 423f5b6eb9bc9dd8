"""Reorientation to the closest RAS grid and checks shared by every reader."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import nibabel.orientations as nio
import numpy as np

from meshgen.errors import CTReadError
from meshgen.types import Volume
from solver.threads import start_thread

log = logging.getLogger(__name__)

#: Flips patient LPS (DICOM, ITK/MetaImage, most NRRD) to RAS millimetres.
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])

#: Largest voxel array a reader allocates (bytes): a 1024^3 float64 CT is 8 GiB, so twice
#: that leaves room for any real scan while a header claiming 10^12 voxels fails at once.
MAX_VOLUME_BYTES = 16 * 2**30
#: deflate never expands more than 1032:1 (its longest match costs ~2 bits for 258 bytes);
#: a compressed payload that would have to exceed this is corrupt or crafted.
ZLIB_MAX_RATIO = 1032


def check_spacing(values: Sequence[float] | np.ndarray, source: str, field: str) -> np.ndarray:
    """Refuse a header voxel size that is 0, negative, NaN or infinite.

    Parameters
    ----------
    values : sequence of float
        Voxel sizes in mm as stored in the header.
    source : str
        File name for the message.
    field : str
        The header field, e.g. ``"ElementSpacing"`` or ``"pixdim[1:4]"``.

    Returns
    -------
    ndarray of float64
        ``values``, checked.

    Raises
    ------
    CTReadError
        Naming the file, the field and its values. Valid but implausible sizes (e.g.
        100 mm voxels) are not this check's business.
    """
    sp = np.asarray(values, dtype=np.float64).ravel()
    if not np.all(np.isfinite(sp)) or np.any(sp <= 0):
        raise CTReadError(
            f"{source}: header field {field} gives voxel size(s) {sp.tolist()} mm; every "
            "voxel size must be a finite number > 0 (some tools write 0 for unknown: fix the "
            "header, e.g. with nibabel or SimpleITK, to the scanner's real spacing)"
        )
    return sp


def check_volume_bytes(
    shape: Sequence[int],
    itemsize: int,
    source: str,
    field: str,
    *,
    stored_bytes: int | None = None,
    compressed: bool = False,
) -> int:
    """Bytes a declared voxel array needs, refused before any allocation when absurd.

    Parameters
    ----------
    shape : sequence of int
        Declared dimensions (any number of axes).
    itemsize : int
        Bytes per voxel.
    source, field : str
        File and header field (e.g. ``"DimSize"``) for the message.
    stored_bytes : int, optional
        Bytes of payload actually present in the file; uncompressed data must fill the
        array, compressed data can expand at most :data:`ZLIB_MAX_RATIO` times.
    compressed : bool
        Whether ``stored_bytes`` are zlib/gzip compressed.

    Returns
    -------
    int
        ``prod(shape) * itemsize`` (exact Python integer arithmetic, no overflow).

    Raises
    ------
    CTReadError
        A dimension below 1, more than :data:`MAX_VOLUME_BYTES`, or more than the payload
        can hold.
    """
    dims = [int(n) for n in shape]
    if any(n < 1 for n in dims):
        raise CTReadError(f"{source}: header field {field} {dims} has a dimension below 1")
    need = math.prod(dims) * int(itemsize)
    if need > MAX_VOLUME_BYTES:
        raise CTReadError(
            f"{source}: header field {field} {dims} declares {need / 2**30:.3g} GiB of voxels, "
            f"over the reader's limit of {MAX_VOLUME_BYTES / 2**30:.0f} GiB; the header is "
            "corrupt, or crop/resample the volume first"
        )
    if stored_bytes is not None:
        can_hold = stored_bytes * ZLIB_MAX_RATIO + 1024 if compressed else stored_bytes
        if need > can_hold:
            what = (
                f"{stored_bytes} compressed bytes expand to at most {can_hold}"
                if compressed
                else f"the file holds {stored_bytes} bytes of data"
            )
            raise CTReadError(
                f"{source}: header field {field} {dims} needs {need} bytes but {what}; "
                "the file is truncated or its header is wrong"
            )
    return need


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
    # the storage grid is kept so that outputs can go back onto it (see to_storage_grid)
    storage = {
        "orientation": codes,
        "storage_affine": affine.tolist(),
        "storage_shape": list(data.shape),
    }
    return Volume(c_order(out), new_affine, {**meta, **storage})


#: Edge of the square tiles :func:`c_order` copies at a time (voxels along axes 0 and 1).
_TILE = 32


def c_order(data: np.ndarray) -> np.ndarray:
    """``data`` as a C-contiguous array, copied tile by tile when its axes are reordered.

    NIfTI stores x fastest, so a reoriented CT is a Fortran-order (often flipped) view; one
    ``np.ascontiguousarray`` of it strides through the whole volume for every output row
    and thrashes the cache (4 s for a 512 x 512 x 133 float32 CT). Copying 32 x 32 tiles of
    axes 0 and 1 keeps both the reads and the writes of a tile in cache: same values, 2-3x
    faster.

    Parameters
    ----------
    data : ndarray of shape (n0, n1, n2)
        Any strides.

    Returns
    -------
    ndarray
        ``data`` itself when already C-contiguous, else a C-contiguous copy.
    """
    if data.flags.c_contiguous or data.ndim != 3:
        return np.ascontiguousarray(data)
    out = np.empty(data.shape, dtype=data.dtype)
    n0 = data.shape[0]
    if n0 < 4 * _TILE or data.dtype.hasobject:
        _copy_tiles(out, data, 0, n0)
        return out
    # two threads, each on half the rows of tiles (numpy copies without the GIL): the
    # second core is idle while a CT is read
    half = (n0 // (2 * _TILE)) * _TILE
    other = start_thread(_copy_tiles, out, data, half, n0)
    _copy_tiles(out, data, 0, half)
    other.result()
    return out


def _copy_tiles(out: np.ndarray, data: np.ndarray, start: int, stop: int) -> None:
    """``out[start:stop] = data[start:stop]`` in ``_TILE`` x ``_TILE`` tiles of axes 0, 1."""
    for i in range(start, stop, _TILE):
        for j in range(0, data.shape[1], _TILE):
            out[i : i + _TILE, j : j + _TILE] = data[i : i + _TILE, j : j + _TILE]


def to_storage_grid(volume: Volume, reference: Volume) -> Volume:
    """``volume`` (on ``reference``'s RAS grid) put back on the grid ``reference`` was stored on.

    Readers reorient every image to the closest RAS axis order (:func:`to_closest_ras`);
    a label volume written on that grid does not match the input file voxel by voxel when
    the input was stored e.g. LPS or LAS. This undoes the permutation and flips, so the
    output has the input's own array shape, voxel order and affine, as segmentation tools
    write them.

    Parameters
    ----------
    volume : Volume
        Data on the same grid as ``reference`` (same shape and affine).
    reference : Volume
        As returned by a reader (its ``meta`` holds ``storage_affine``); a volume without
        it (the phantom, arrays made in memory) is its own storage grid.

    Returns
    -------
    Volume
        The same voxels in storage order, with the storage affine; ``volume`` itself when
        there is nothing to undo.

    Raises
    ------
    ValueError
        ``volume`` is not on ``reference``'s grid.
    """
    if volume.shape != reference.shape or not np.allclose(volume.affine, reference.affine):
        raise ValueError("volume and reference are on different grids")
    stored = reference.meta.get("storage_affine")
    if stored is None:
        return volume
    stored = np.asarray(stored, dtype=np.float64)
    back = nio.ornt_transform(nio.axcodes2ornt(("R", "A", "S")), nio.io_orientation(stored))
    data = nio.apply_orientation(np.asarray(volume.data), back)
    affine = volume.affine @ nio.inv_ornt_aff(back, volume.data.shape)
    if not np.allclose(affine, stored, atol=1e-6 * max(1.0, float(np.abs(stored).max()))):
        raise ValueError("the storage grid of reference does not match its RAS grid")
    meta = {k: v for k, v in volume.meta.items() if k not in ("storage_affine", "storage_shape")}
    return Volume(np.ascontiguousarray(data), stored, meta)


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
