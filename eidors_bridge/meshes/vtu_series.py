"""A time series of images as VTK files: one ``.vtu`` per frame and a ``.pvd`` collection.

ParaView opens the ``.pvd`` as one data set with a time slider (``timestep`` = seconds
when the frame rate is known, else the frame number). Every ``.vtu`` holds the whole
tetrahedral mesh (points, cells) and the frame's cell data. The mesh part is encoded once
and reused, so writing hundreds of frames costs little more than writing their values
(zlib-compressed base64 binary VTK XML).
"""

from __future__ import annotations

import base64
import os
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from eidors_bridge.errors import FormatError
from meshgen.io.atomic import atomic_write_text
from solver.model import ForwardModel

__all__ = ["write_vtu_series"]

_TYPES = {
    np.dtype(np.float32): "Float32",
    np.dtype(np.float64): "Float64",
    np.dtype(np.int32): "Int32",
    np.dtype(np.int64): "Int64",
    np.dtype(np.uint8): "UInt8",
}


def _array(name: str, values: np.ndarray, ncomp: int = 1) -> str:
    a = np.ascontiguousarray(values)
    raw = a.tobytes()
    packed = zlib.compress(raw, 6)
    # one zlib block: header [n_blocks, block size, last block size, compressed size]
    header = np.array([1, len(raw), len(raw), len(packed)], dtype="<u4").tobytes()
    blob = (base64.b64encode(header) + base64.b64encode(packed)).decode("ascii")
    return (
        f'<DataArray type="{_TYPES[a.dtype]}" Name={quoteattr(name)} '
        f'NumberOfComponents="{ncomp}" format="binary">{blob}</DataArray>'
    )


def _mesh_parts(model: ForwardModel) -> tuple[str, str]:
    n, m = model.n_nodes, model.n_elems
    head = (
        '<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="1.0" '
        'byte_order="LittleEndian" header_type="UInt32" '
        'compressor="vtkZLibDataCompressor">\n<UnstructuredGrid>\n'
        f'<Piece NumberOfPoints="{n}" NumberOfCells="{m}">\n'
        f"<Points>{_array('Points', model.nodes.astype('<f8'), 3)}</Points>\n<Cells>"
        f"{_array('connectivity', model.elems.astype('<i4').ravel())}"
        f"{_array('offsets', (4 * np.arange(1, m + 1)).astype('<i4'))}"
        f"{_array('types', np.full(m, 10, np.uint8))}</Cells>\n"
    )
    tail = "</Piece>\n</UnstructuredGrid>\n</VTKFile>\n"
    return head, tail


def write_vtu_series(
    folder: str | os.PathLike,
    model: ForwardModel,
    frames: np.ndarray,
    *,
    name: str = "delta_sigma",
    times: Sequence[float] | None = None,
    prefix: str = "frame",
    static: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Write ``folder/<prefix>_NNNN.vtu`` per frame and ``folder/<prefix>s.pvd``.

    Parameters
    ----------
    folder : path-like
        Created if missing; files in it are replaced.
    model : ForwardModel
        A 3D tet mesh (the reconstruction mesh).
    frames : ndarray of shape (n_elems, n_frames)
        One column per frame, written as Float32 cell data ``name``.
    name : str
        Cell-data array name.
    times : sequence of float, optional
        Time of each frame (the ``.pvd`` ``timestep``); default ``0, 1, 2, ...``.
    prefix : str
        File name stem.
    static : mapping of str to ndarray of shape (n_elems,), optional
        Cell data repeated in every file (e.g. region numbers, lung fraction).

    Returns
    -------
    Path
        The ``.pvd`` file.

    Raises
    ------
    FormatError
        A 2D model or frames of the wrong size.

    Examples
    --------
    >>> import tempfile
    >>> from solver.examples import box_ring_model
    >>> m = box_ring_model()
    >>> d = tempfile.mkdtemp()
    >>> write_vtu_series(d, m, np.zeros((m.n_elems, 3))).name
    'frames.pvd'
    """
    if model.dim != 3:
        raise FormatError("VTU series are written for 3D tet meshes; this model is 2D")
    x = np.asarray(frames)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] != model.n_elems:
        raise FormatError(
            f"frames must be (n_elems, n_frames) with n_elems = {model.n_elems}, got {x.shape}"
        )
    t = np.arange(x.shape[1], dtype=float) if times is None else np.asarray(times, float)
    if t.shape != (x.shape[1],):
        raise FormatError(f"{t.size} times for {x.shape[1]} frames")
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    head, tail = _mesh_parts(model)
    fixed = ""
    for key, val in (static or {}).items():
        v = np.asarray(val)
        if v.shape != (model.n_elems,):
            raise FormatError(f"static cell data {key!r} has shape {v.shape}")
        v = v.astype("<f4") if v.dtype.kind == "f" else v.astype("<i4")
        fixed += _array(key, v)
    digits = max(4, len(str(x.shape[1] - 1)))
    entries = []
    for k in range(x.shape[1]):
        fname = f"{prefix}_{k:0{digits}d}.vtu"
        body = f"<CellData Scalars={quoteattr(name)}>{_array(name, x[:, k].astype('<f4'))}"
        (out / fname).write_text(head + body + fixed + "</CellData>\n" + tail)
        entries.append(f'<DataSet timestep="{t[k]:.6g}" part="0" file="{fname}"/>')
    pvd = (
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" '
        'byte_order="LittleEndian">\n<Collection>\n' + "\n".join(entries) + "\n</Collection>\n"
        "</VTKFile>\n"
    )
    path = out / f"{prefix}s.pvd"
    atomic_write_text(path, pvd)
    return path
