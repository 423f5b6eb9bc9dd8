"""MetaImage volumes (ITK ``.mha`` with inline data, ``.mhd`` + ``.raw``/``.zraw``).

A small reader of our own: the text header (``Key = Value`` lines ending with
``ElementDataFile``), then raw or zlib-compressed voxels, x fastest. Geometry follows
ITK: ``Offset`` is the first voxel centre and the ``TransformMatrix`` triples are the
direction cosines of the image axes, in LPS millimetres.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

from meshgen.errors import CTReadError
from meshgen.io._orient import LPS_TO_RAS, as_3d, check_finite, to_closest_ras
from meshgen.io._registry import register_format
from meshgen.io.atomic import atomic_path
from meshgen.types import Volume

__all__ = ["read", "read_header", "write"]

_TYPES = {
    "MET_CHAR": "i1",
    "MET_UCHAR": "u1",
    "MET_SHORT": "i2",
    "MET_USHORT": "u2",
    "MET_INT": "i4",
    "MET_UINT": "u4",
    "MET_LONG": "i4",  # MetaIO's LONG is 4 bytes on every platform
    "MET_ULONG": "u4",
    "MET_LONG_LONG": "i8",
    "MET_ULONG_LONG": "u8",
    "MET_FLOAT": "f4",
    "MET_DOUBLE": "f8",
}
_SYNONYMS = {
    "ElementSize": "ElementSpacing",
    "Origin": "Offset",
    "Position": "Offset",
    "Rotation": "TransformMatrix",
    "Orientation": "TransformMatrix",
    "BinaryDataByteOrderMSB": "ElementByteOrderMSB",
}


def read_header(path: str | Path) -> tuple[dict[str, str], int]:
    """Parse the text header; returns ``(fields, byte offset just past it)``."""
    path = Path(path)
    try:
        blob = path.read_bytes()
    except FileNotFoundError as exc:
        raise CTReadError(f"{path}: no such file") from exc
    except OSError as exc:
        raise CTReadError(f"{path}: cannot read ({exc})") from exc
    fields: dict[str, str] = {}
    pos = 0
    while pos < len(blob):
        end = blob.find(b"\n", pos)
        end = len(blob) if end < 0 else end
        line = blob[pos:end].decode("latin-1").strip()
        pos = end + 1
        if not line:
            continue
        if "=" not in line:
            raise CTReadError(f"{path}: not a MetaImage header (line {line[:40]!r})")
        key, value = (s.strip() for s in line.split("=", 1))
        key = _SYNONYMS.get(key, key)
        fields.setdefault(key, value)
        if key == "ElementDataFile":
            break
    if "ElementDataFile" not in fields or "DimSize" not in fields:
        raise CTReadError(f"{path}: MetaImage header lacks DimSize or ElementDataFile")
    return fields, pos


def _floats(fields: dict[str, str], key: str, n: int, default: list[float], path) -> np.ndarray:
    if key not in fields:
        return np.asarray(default, dtype=np.float64)
    try:
        vals = np.array([float(v) for v in fields[key].split()], dtype=np.float64)
    except ValueError as exc:
        raise CTReadError(f"{path}: bad {key} {fields[key]!r}") from exc
    if vals.size != n:
        raise CTReadError(f"{path}: {key} has {vals.size} values, expected {n}")
    return vals


def _payload(path: Path, fields: dict[str, str], offset: int) -> bytes:
    name = fields["ElementDataFile"]
    if name == "LOCAL":
        return path.read_bytes()[offset:]
    if name.startswith("LIST"):
        rest = path.read_bytes()[offset:].decode("latin-1").split()
        return b"".join((path.parent / f).read_bytes() for f in rest)
    if len(name.split()) > 1:
        raise CTReadError(
            f"{path}: numbered-file ElementDataFile {name!r} is not supported; "
            "convert to a single .mha/.raw"
        )
    target = path.parent / name
    if not target.exists():
        raise CTReadError(f"{path}: its data file {target} does not exist")
    blob = target.read_bytes()
    skip = int(fields.get("HeaderSize", "0"))
    return blob[skip:] if skip > 0 else blob  # -1 (data at the end): handled by the caller


def read(path: str | Path, spacing=None) -> Volume:
    """Read a MetaImage ``.mha``/``.mhd`` volume and reorient it to the closest RAS grid.

    Parameters
    ----------
    path : str or Path
        The header file (``.mha`` with data inline, or ``.mhd`` pointing at the data).
    spacing : ignored
        MetaImage carries ``ElementSpacing``.
    """
    path = Path(path)
    fields, offset = read_header(path)
    src = str(path)
    try:
        ndims = int(fields.get("NDims", "3"))
        dims = [int(v) for v in fields["DimSize"].split()]
    except ValueError as exc:
        raise CTReadError(f"{path}: bad NDims/DimSize") from exc
    if ndims != len(dims):
        raise CTReadError(f"{path}: NDims {ndims} but DimSize has {len(dims)} entries")
    if int(fields.get("ElementNumberOfChannels", "1")) != 1:
        raise CTReadError(f"{path}: multi-channel images are not CT volumes")
    etype = fields.get("ElementType", "")
    if etype not in _TYPES:
        raise CTReadError(f"{path}: ElementType {etype!r} not one of {', '.join(_TYPES)}")
    msb = fields.get("ElementByteOrderMSB", "False").lower() == "true"
    dtype = np.dtype(_TYPES[etype]).newbyteorder(">" if msb else "<")
    count = int(np.prod(dims))
    blob = _payload(path, fields, offset)
    if fields.get("CompressedData", "False").lower() == "true":
        try:
            blob = zlib.decompressobj(zlib.MAX_WBITS | 32).decompress(blob)  # zlib or gzip
        except zlib.error as exc:
            raise CTReadError(f"{path}: corrupt compressed data ({exc})") from exc
    if fields.get("BinaryData", "True").lower() == "false":
        values = np.array(blob.decode("latin-1").split(), dtype=np.float64)
        if values.size < count:
            raise CTReadError(f"{path}: {values.size} ASCII values for {count} voxels")
        flat = values[:count]
    else:
        need = count * dtype.itemsize
        if int(fields.get("HeaderSize", "0")) == -1:
            blob = blob[-need:]
        if len(blob) < need:
            raise CTReadError(f"{path}: data holds {len(blob)} bytes, {need} needed for {dims}")
        flat = np.frombuffer(blob, dtype=dtype, count=count)
    raw = flat.reshape(dims, order="F").astype(dtype.newbyteorder("="))
    data = as_3d(raw, src)
    check_finite(data, src)
    sp = _floats(fields, "ElementSpacing", ndims, [1.0] * ndims, path)[:3]
    origin = _floats(fields, "Offset", ndims, [0.0] * ndims, path)[:3]
    tm = _floats(fields, "TransformMatrix", ndims * ndims, list(np.eye(ndims).ravel()), path)
    direction = tm.reshape(ndims, ndims)[:3, :3].T  # triple i = cosines of image axis i
    affine = np.eye(4)
    affine[:3, :3] = direction * sp
    affine[:3, 3] = origin
    meta = {
        "source": src,
        "format": "metaimage",
        "anatomical_orientation": fields.get("AnatomicalOrientation", ""),
    }
    return to_closest_ras(data, LPS_TO_RAS @ affine, meta, src)


def write(path: str | Path, volume: Volume, *, compress: bool = True) -> Path:
    """Write ``volume`` as a single ``.mha`` (inline data, zlib by default), atomically."""
    path = Path(path)
    inv = {v: k for k, v in _TYPES.items() if k not in ("MET_LONG", "MET_ULONG")}
    data = np.asarray(volume.data)
    code = data.dtype.newbyteorder("<").str.lstrip("<|=")
    if code not in inv:
        data = data.astype(np.float32)
        code = "f4"
    lps = LPS_TO_RAS @ volume.affine
    sp = np.linalg.norm(lps[:3, :3], axis=0)
    direction = lps[:3, :3] / sp
    payload = np.asarray(data, dtype=np.dtype(code).newbyteorder("<")).tobytes(order="F")
    if compress:
        payload = zlib.compress(payload, 6)
    fmt = " ".join
    lines = [
        "ObjectType = Image",
        "NDims = 3",
        "BinaryData = True",
        "BinaryDataByteOrderMSB = False",
        f"CompressedData = {compress}",
        *([f"CompressedDataSize = {len(payload)}"] if compress else []),
        f"TransformMatrix = {fmt(repr(float(v)) for v in direction.T.ravel())}",
        f"Offset = {fmt(repr(float(v)) for v in lps[:3, 3])}",
        f"ElementSpacing = {fmt(repr(float(v)) for v in sp)}",
        f"DimSize = {fmt(str(n) for n in data.shape)}",
        f"ElementType = {inv[code]}",
        "ElementDataFile = LOCAL",
    ]
    with atomic_path(path) as tmp:
        tmp.write_bytes(("\n".join(lines) + "\n").encode("ascii") + payload)
    return path


register_format("metaimage", (".mha", ".mhd"), read, write)
