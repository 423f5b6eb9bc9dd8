"""TREND measures and figures of GREIT images of device recordings.

``thoraxmesh reconstruct DIR --method greit`` on device recordings writes, next to the
GREIT files (:mod:`eidors_bridge.pipeline.greit`), the ``measured.json``, ``clinical.png``
and ``global_signal.png`` a Gauss-Newton run writes (:mod:`eidors_bridge.measured.outputs`):
the same recording, protocol and TREND records, here per GREIT plane.

Planes: one per pixel grid (:class:`solver.greit.PixelGrid`, one per belt), or for a 3D
voxel grid (:class:`solver.greit.VoxelGrid`) its voxel layer at each belt.  The cells are
the plane's pixels (areas as weights, TIV in image unit x cm^2); their lung fractions are
the forward model's lungs sampled on ``sub x sub`` points per pixel at the plane height
(:func:`pixel_lung_fractions`), so the lung measures (GI, silent spaces, lung shares, RVD)
use the CT's lungs as the GN measures do.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.errors import BridgeError
from eidors_bridge.figures.clinical import plot_clinical_slice
from eidors_bridge.figures.sampling import AxialSlice, TetLocator, sample_elements
from eidors_bridge.measured.breathing import global_signal
from eidors_bridge.measured.clinical import pixel_measures
from eidors_bridge.measured.outputs import plot_recording_signal, recording_record
from eidors_bridge.measured.reconstruct import PreparedData
from meshgen.io.atomic import atomic_write_text
from meshgen.io.json_text import undefined_as_null
from solver.greit import GreitModel, PixelGrid, VoxelGrid, belt_planes
from solver.model import ForwardModel

__all__ = [
    "GreitPlane",
    "greit_measures",
    "greit_planes",
    "pixel_lung_fractions",
    "write_greit_measured",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class GreitPlane:
    """The pixels of one GREIT plane.

    Attributes
    ----------
    name : str
        Scope name (``plane`` or ``plane k``, as the GN scopes).
    z : float
        Height, m.
    model : int
        Which GREIT model (index into the list) the pixels belong to.
    rows : ndarray of int
        The plane's rows of that model's pixel values.
    bounds : ndarray of shape (n, 4)
        ``[xmin, xmax, ymin, ymax]`` of each pixel, m.
    """

    name: str
    z: float
    model: int
    rows: np.ndarray
    bounds: np.ndarray

    @property
    def centres(self) -> np.ndarray:
        """Pixel centres (x, y), shape (n, 2)."""
        b = self.bounds
        return np.column_stack([0.5 * (b[:, 0] + b[:, 1]), 0.5 * (b[:, 2] + b[:, 3])])

    @property
    def areas(self) -> np.ndarray:
        """Pixel areas, m^2."""
        b = self.bounds
        return (b[:, 1] - b[:, 0]) * (b[:, 3] - b[:, 2])


def greit_planes(models: list[GreitModel]) -> list[GreitPlane]:
    """The planes of GREIT models: each pixel grid, or a voxel grid's layer at each belt.

    Parameters
    ----------
    models : list of GreitModel

    Returns
    -------
    list of GreitPlane
        Named ``plane`` when there is one, else ``plane 1``, ``plane 2``, ... bottom up.
    """
    found: list[tuple[float, int, np.ndarray, np.ndarray]] = []
    for k, g in enumerate(models):
        grid = g.grid
        if isinstance(grid, PixelGrid):
            found.append((grid.level, k, np.arange(grid.n_pixels), grid.bounds))
            continue
        nx, ny, _ = grid.shape
        layer = np.flatnonzero(grid.inside) // (nx * ny)
        for z in belt_planes(g.model):
            rows = np.flatnonzero(layer == grid.layer_of(z))
            if rows.size:
                found.append((float(z), k, rows, grid.bounds[rows, :4]))
    found.sort(key=lambda f: f[0])
    one = len(found) == 1
    return [
        GreitPlane("plane" if one else f"plane {i}", z, k, rows, b)
        for i, (z, k, rows, b) in enumerate(found, start=1)
    ]


def pixel_lung_fractions(
    fine: ForwardModel, bounds: np.ndarray, z: float, sub: int = 3
) -> tuple[np.ndarray, np.ndarray] | None:
    """Right and left lung fraction of each pixel, from ``sub x sub`` samples at height ``z``.

    Parameters
    ----------
    fine : ForwardModel
        3D model with ``right_lung`` / ``left_lung`` regions.
    bounds : ndarray of shape (n, 4)
        ``[xmin, xmax, ymin, ymax]`` of each pixel.
    z : float
    sub : int

    Returns
    -------
    (right, left) : ndarray of shape (n,) each, or None
        None when the model has no lung regions.
    """
    if not all(k in fine.regions for k in ("right_lung", "left_lung")):
        return None
    lab = np.zeros(fine.n_elems)
    lab[fine.regions["right_lung"]], lab[fine.regions["left_lung"]] = 1.0, 2.0
    b = np.asarray(bounds, dtype=float)
    f = (np.arange(sub) + 0.5) / sub
    fx, fy = np.meshgrid(f, f)
    px = b[:, :1] + (b[:, 1:2] - b[:, :1]) * fx.ravel()
    py = b[:, 2:3] + (b[:, 3:4] - b[:, 2:3]) * fy.ravel()
    pts = np.column_stack([px.ravel(), py.ravel(), np.full(px.size, z)])
    v = sample_elements(
        fine.nodes, fine.elems, lab, pts, TetLocator.from_mesh(fine.nodes, fine.elems)
    )
    v = np.nan_to_num(v).reshape(-1, sub * sub)
    return (v == 1).mean(axis=1), (v == 2).mean(axis=1)


def greit_measures(
    models: list[GreitModel],
    images: list[np.ndarray],
    fine: ForwardModel,
    g: np.ndarray,
    *,
    times: np.ndarray | None = None,
    contiguous: bool = True,
) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]], list[GreitPlane]]:
    """TREND measures of GREIT images, one scope per plane (:func:`greit_planes`).

    Parameters
    ----------
    models : list of GreitModel
    images : list of ndarray of shape (n_pixels, n_frames)
        ``models[k].solve(...)`` of the data frames.
    fine : ForwardModel
        The forward model whose lungs weight the lung measures.
    g : ndarray of shape (n_frames,)
        Global signal of the data frames (breath timing).
    times : ndarray of shape (n_frames,), optional
        Seconds (the RVD needs them).
    contiguous : bool
        The frames follow each other in the recording.

    Returns
    -------
    measures : dict
        As :func:`eidors_bridge.measured.clinical.clinical_measures` (``scopes`` per plane,
        each with ``plane_z_mm``).
    maps : dict
        Scope name -> per-pixel maps.
    planes : list of GreitPlane
    """
    planes = greit_planes(models)
    out: dict[str, Any] = {}
    maps: dict[str, dict[str, np.ndarray]] = {}
    for p in planes:
        lungs = pixel_lung_fractions(fine, p.bounds, p.z)
        rec, m = pixel_measures(
            np.asarray(images[p.model])[p.rows],
            p.centres,
            p.areas,
            g,
            lung_right=None if lungs is None else lungs[0],
            lung_left=None if lungs is None else lungs[1],
            name=p.name,
            times=times,
            contiguous=contiguous,
        )
        rec["scopes"][p.name]["plane_z_mm"] = 1000.0 * p.z
        if not out:
            out = rec
        else:
            out["scopes"].update(rec["scopes"])
        maps.update(m)
    out["method"] = "GREIT pixels (areas as weights; lungs sampled from the forward model)"
    return out, maps, planes


def _plane_slice(g: GreitModel, p: GreitPlane, values: np.ndarray) -> AxialSlice:
    """Per-pixel values of plane ``p`` as an axial slice (y increasing, NaN outside)."""
    grid = g.grid
    nx, ny = grid.shape[:2]
    cols = values.reshape(values.shape[0], -1)
    full = np.full((grid.n_pixels, cols.shape[1]), np.nan)
    full[p.rows] = cols
    if isinstance(grid, VoxelGrid):
        nxy = nx * ny
        k = np.flatnonzero(grid.inside)
        flat = np.full((nxy, cols.shape[1]), np.nan)
        flat[k[p.rows] % nxy] = cols
    else:
        flat = np.full((nx * ny, cols.shape[1]), np.nan)
        flat[grid.inside] = full
    x, y = grid.x_edges, grid.y_edges
    return AxialSlice(
        flat.reshape(ny, nx, -1), x[:-1] + 0.5 * np.diff(x), y[:-1] + 0.5 * np.diff(y), p.z
    )


def write_greit_measured(
    work: Path,
    models: list[GreitModel],
    images: list[np.ndarray],
    prep: PreparedData,
    *,
    figures: bool = True,
    frames_per_second: float | None = None,
) -> tuple[dict[str, Any], list[str]]:
    """Write ``measured.json`` (and ``global_signal.png``, ``clinical.png``) into ``work``.

    Parameters
    ----------
    work : Path
        The (temporary) GREIT output folder.
    models : list of GreitModel
    images : list of ndarray
        Pixel values of the data frames per model.
    prep : PreparedData
        The recordings as prepared for the model.
    figures : bool
    frames_per_second : float, optional
        Real-time rate of the GREIT step (recorded).

    Returns
    -------
    summary : dict
        The content of ``measured.json``.
    files : list of str
        Names written.
    """
    ctx = {
        "ref_spec": prep.ref_spec,
        "data_spec": prep.data_spec,
        "ref_rec": prep.ref_rec,
        "data_rec": prep.data_rec,
        "ref_frames": prep.ref_frames,
        "data_frames": prep.data_frames,
        "protocol": prep.protocol,
    }
    drec, didx = prep.data_rec, prep.data_frames
    g = global_signal(drec.selected)[didx]
    contiguous = bool(didx.size > 1 and np.all(np.diff(didx) == 1))
    rate = drec.frame_rate
    times = drec.frame_index[didx] / rate if rate else None
    clinical, maps, planes = greit_measures(
        models, images, prep.imdl.fwd_model, g, times=times, contiguous=contiguous
    )
    first = models[0]
    summary: dict[str, Any] = {
        **recording_record(ctx),
        "method": "GREIT (Adler et al. 2009)",
        "hyperparameter": first.weight,
        "hyperparameter_method": f"GREIT weight for noise figure {first.noise_figure:.3g}",
        "normalized": bool(prep.imdl.fwd_model.normalize_measurements),
        "background_S_per_m": prep.background,
        "fitted": prep.fitted,
        "frames_per_second": frames_per_second,
        "planes": [
            {"scope": p.name, "z_mm": 1000.0 * p.z, "pixels": int(p.rows.size)} for p in planes
        ],
        "clinical": clinical,
    }
    files: list[str] = []
    if figures:
        pairs = np.asarray(clinical.get("breath_frames", []), dtype=int).reshape(-1, 2)
        tr, pk = (didx[pairs[:, 0]], didx[pairs[:, 1]]) if pairs.size else (None, None)
        files += _try(lambda: plot_recording_signal(work / "global_signal.png", ctx, tr, pk))
        files += _try(lambda: _clinical_png(work, models, images, clinical, maps, planes, times))
    summary["files"] = [*files, "measured.json"]
    text = json.dumps(undefined_as_null(summary), indent=2, default=str, allow_nan=False)
    atomic_write_text(work / "measured.json", text)
    return summary, [*files, "measured.json"]


def _clinical_png(work, models, images, clinical, maps, planes, times) -> Path:
    """``clinical.png`` of the first plane with a ventilation image."""
    p = next((p for p in planes if "ventilation" in maps.get(p.name, {})), None)
    if p is None:
        raise BridgeError("no GREIT plane with a ventilation image (no breath found)")
    m = maps[p.name]
    vent = np.asarray(m["ventilation"], dtype=float)
    silent = np.asarray(m.get("silent", np.zeros(vent.size)), dtype=float)
    sl = _plane_slice(models[p.model], p, np.column_stack([vent, silent]))
    # the plane's global impedance change, in the record's unit (image unit x cm^2)
    g_plane = p.areas @ -np.asarray(images[p.model])[p.rows] * 1e4
    return plot_clinical_slice(sl, g_plane, clinical, p.name, work / "clinical.png", times=times)


def _try(make) -> list[str]:
    try:
        return [Path(make()).name]
    except (BridgeError, RuntimeError, ValueError) as exc:
        log.warning("figure skipped: %s", exc)
        return []
