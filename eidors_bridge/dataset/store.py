"""The store of ``thoraxmesh dataset``: a Zarr (v2) folder or an HDF5 file in a folder.

Layout (the same names in both formats)::

    STORE/                      marker .thoraxmesh-output.json (command "dataset")
      manifest.json             run settings and the chunks finished so far
      (dataset.h5)              with --format hdf5: everything below is inside it
      attrs                     software version, seed, samples, scenarios, snr_db, ...
      model_K/                  one group per model folder (sample i -> model i % M)
        attrs                   folder, region names, n_samples
        nodes, elems, elem_region, sigma_ref        fine mesh (RAS metres, 0-based)
        coarse_nodes, coarse_elems, c2f_data, c2f_indices, c2f_indptr   (CSR, fine x coarse)
        elec_faces, elec_face_electrode, z_contact_nominal
        stim_pattern (n_stim, n_elec), meas_pattern (n_meas, n_elec), meas_stim (n_meas,)
        sample (n,)             global sample index
        vh, vi, vh_noisy, vi_noisy (n, n_meas)      volts, EIDORS order
        sigma_fine (n, n_elems), sigma_coarse (n, n_coarse), z_contact (n, n_elec)
        scenario (n,), params (n,)                   names and parameters (JSON)

Every array carries ``_ARRAY_DIMENSIONS`` (Zarr) or dimension names in ``dims`` (HDF5) so
that ``xarray.open_zarr(STORE, group="model_0")`` reads a group as a Dataset. Sample arrays
are chunked along samples by the run's chunk size, so a task fills whole chunks and a
rerun of a chunk rewrites it completely.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numcodecs
import numpy as np
import scipy.sparse as sp
import zarr

from eidors_bridge.errors import BridgeError
from meshgen.io.atomic import atomic_write_text

__all__ = [
    "FORMATS",
    "HDF5_NAME",
    "MANIFEST",
    "DatasetStoreError",
    "Store",
    "geometry_arrays",
    "open_store",
    "read_manifest",
    "store_lock",
    "write_manifest",
]

#: Store formats.
FORMATS = ("zarr", "hdf5")
#: The HDF5 file inside an hdf5 store folder.
HDF5_NAME = "dataset.h5"
#: The manifest of finished chunks.
MANIFEST = "manifest.json"
_LOCK = ".dataset.lock"


class DatasetStoreError(BridgeError):
    """A dataset store cannot be made, continued or written."""


_COMPRESSOR = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)


class Store:
    """Write access to an open store (see :func:`open_store`).

    Attributes
    ----------
    kind : {"zarr", "hdf5"}
    root : zarr.Group or h5py.File
    """

    def __init__(self, kind: str, root: Any) -> None:
        self.kind = kind
        self.root = root

    def group(self, name: str) -> Any:
        """The group ``name``, made if missing."""
        return self.root.require_group(name)

    def create(
        self,
        group: str,
        name: str,
        data: np.ndarray | None = None,
        *,
        shape: tuple[int, ...] | None = None,
        dtype: Any = None,
        chunks: tuple[int, ...] | None = None,
        dims: tuple[str, ...],
    ) -> None:
        """An array with its dimension names, filled with ``data`` or empty (``shape``)."""
        g = self.group(group)
        if data is not None:
            data = np.asarray(data)
            shape, dtype = data.shape, data.dtype
        text = dtype is str or (data is not None and data.dtype.kind in "OU")
        chunks = chunks or shape
        chunks = tuple(max(int(c), 1) for c in chunks)
        if self.kind == "zarr":
            kw: dict[str, Any] = {"compressor": _COMPRESSOR}
            if text:
                kw.update(dtype=object, object_codec=numcodecs.VLenUTF8())
                data = None if data is None else data.astype(object)
            else:
                # no fill value: xarray would read it as missing data (0 -> NaN); unwritten
                # chunks are never read, the manifest says which are written
                kw.update(dtype=dtype, fill_value=None)
            arr = g.create_dataset(name, shape=shape, chunks=chunks, **kw)
            if data is not None:
                arr[...] = data
            arr.attrs["_ARRAY_DIMENSIONS"] = list(dims)
        else:
            h5dtype = h5py.string_dtype() if text else dtype
            big = int(np.prod(shape)) > 0
            arr = g.create_dataset(
                name,
                shape=shape,
                dtype=h5dtype,
                chunks=chunks if big else None,
                compression="gzip" if big else None,
                shuffle=big and not text,
            )
            if data is not None:
                arr[...] = data.astype(object) if text else data
            arr.attrs["dims"] = list(dims)

    def write_rows(self, group: str, arrays: Mapping[str, np.ndarray], start: int) -> None:
        """Rows ``start:start + k`` of each sample array of ``group``."""
        g = self.root[group]
        for name, values in arrays.items():
            values = np.asarray(values)
            if values.dtype.kind in "OU":
                values = values.astype(object)
            g[name][start : start + values.shape[0]] = values

    def set_attrs(self, group: str | None, attrs: Mapping[str, Any]) -> None:
        """JSON-able attributes of the root (``None``) or of a group."""
        target = self.root if group is None else self.group(group)
        for k, v in attrs.items():
            target.attrs[k] = v if self.kind == "zarr" else json.dumps(v)

    def flush(self) -> None:
        """Make the written chunks durable (HDF5; Zarr writes a file per chunk)."""
        if self.kind == "hdf5":
            self.root.flush()

    def close(self) -> None:
        """Close the file (HDF5)."""
        if self.kind == "hdf5":
            self.root.close()


@contextmanager
def open_store(folder: str | os.PathLike, kind: str, *, create: bool = False) -> Iterator[Store]:
    """The store in ``folder`` (Zarr root, or ``folder/dataset.h5``) for writing.

    Raises
    ------
    DatasetStoreError
        Unknown format, or the store does not open.
    """
    folder = Path(folder)
    if kind not in FORMATS:
        raise DatasetStoreError(f"format {kind!r}: choose from {', '.join(FORMATS)}")
    try:
        if kind == "zarr":
            # "w-", not "w": "w" empties the folder, marker included
            root = zarr.open_group(str(folder), mode="w-" if create else "r+")
        else:
            root = h5py.File(folder / HDF5_NAME, "w-" if create else "r+")
    except (
        OSError,
        ValueError,
        KeyError,
        zarr.errors.GroupNotFoundError,
        zarr.errors.ContainsGroupError,
    ) as exc:
        raise DatasetStoreError(f"cannot open the {kind} store {folder}: {exc}") from None
    store = Store(kind, root)
    try:
        yield store
    finally:
        store.close()


def geometry_arrays(inv_model: Any) -> dict[str, tuple[np.ndarray, tuple[str, ...]]]:
    """Mesh, electrode and protocol arrays of a dual model, with their dimension names."""
    fwd = inv_model.fwd_model
    out: dict[str, tuple[np.ndarray, tuple[str, ...]]] = {
        "nodes": (fwd.nodes, ("node", "xyz")),
        "elems": (fwd.elems.astype(np.int64), ("elem", "vertex")),
        "elem_region": (fwd.elem_regions(), ("elem",)),
    }
    faces, owner = [], []
    for i, e in enumerate(fwd.electrodes):
        f = np.asarray(e.faces, dtype=np.int64).reshape(-1, fwd.dim)
        faces.append(f)
        owner.append(np.full(f.shape[0], i, dtype=np.int64))
    out["elec_faces"] = (
        np.concatenate(faces) if faces else np.zeros((0, fwd.dim), np.int64),
        ("elec_face", "face_vertex"),
    )
    out["elec_face_electrode"] = (
        np.concatenate(owner) if owner else np.zeros(0, np.int64),
        ("elec_face",),
    )
    out["z_contact_nominal"] = (
        np.array([np.real(e.z_contact) for e in fwd.electrodes], dtype=float),
        ("electrode",),
    )
    out["stim_pattern"] = (
        np.array([np.real(s.stim_pattern) for s in fwd.stimulation]),
        ("stim", "electrode"),
    )
    meas = [s.meas_pattern.toarray() for s in fwd.stimulation]
    out["meas_pattern"] = (np.vstack(meas), ("meas", "electrode"))
    out["meas_stim"] = (
        np.concatenate([np.full(m.shape[0], j, np.int64) for j, m in enumerate(meas)]),
        ("meas",),
    )
    rec = inv_model.rec_model
    if rec is not None and fwd.coarse2fine is not None:
        c2f = sp.csr_matrix(fwd.coarse2fine)
        out["coarse_nodes"] = (rec.nodes, ("coarse_node", "coarse_xyz"))
        out["coarse_elems"] = (rec.elems.astype(np.int64), ("coarse_elem", "coarse_vertex"))
        out["c2f_data"] = (c2f.data, ("c2f_nnz",))
        out["c2f_indices"] = (c2f.indices.astype(np.int64), ("c2f_nnz",))
        out["c2f_indptr"] = (c2f.indptr.astype(np.int64), ("c2f_row",))
    return out


def read_manifest(folder: str | os.PathLike) -> dict[str, Any]:
    """The manifest of a store folder.

    Raises
    ------
    DatasetStoreError
        Missing or not a manifest.
    """
    path = Path(folder) / MANIFEST
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DatasetStoreError(f"{path}: not a dataset manifest ({exc})") from None
    if not isinstance(rec, dict) or not isinstance(rec.get("done"), dict):
        raise DatasetStoreError(f"{path}: not a dataset manifest (no 'done' table)")
    return rec


def write_manifest(folder: str | os.PathLike, manifest: Mapping[str, Any]) -> None:
    """Replace the manifest atomically (a kill leaves the old or the new one)."""
    atomic_write_text(Path(folder) / MANIFEST, json.dumps(manifest, indent=1) + "\n")


@contextmanager
def store_lock(folder: str | os.PathLike) -> Iterator[None]:
    """Hold the store's write lock for a run (a second run into it fails at once).

    Raises
    ------
    DatasetStoreError
        Another process holds the lock.
    """
    path = Path(folder) / _LOCK
    with open(path, "a", encoding="utf-8") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DatasetStoreError(
                f"{folder} is being written by another thoraxmesh dataset run; wait for it "
                "or choose another --out"
            ) from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
