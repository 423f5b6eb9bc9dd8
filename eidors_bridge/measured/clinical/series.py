"""TREND measures of an image time series: cells of a model (per plane and whole lungs)
or pixels of one plane."""

from __future__ import annotations

from typing import Any

import numpy as np

from eidors_bridge.errors import FormatError
from eidors_bridge.measured.clinical.definitions import measures_record
from eidors_bridge.measured.clinical.measures import measure_scope
from eidors_bridge.measured.clinical.scopes import Scope, scopes
from eidors_bridge.measured.clinical.timing import breath_timing
from eidors_bridge.measured.stats import CellWeights
from solver.model import ForwardModel

__all__ = ["clinical_measures", "pixel_measures"]


def clinical_measures(
    images: np.ndarray,
    model: ForwardModel,
    w: CellWeights,
    g: np.ndarray,
    *,
    times: np.ndarray | None = None,
    troughs: np.ndarray | None = None,
    peaks: np.ndarray | None = None,
    contiguous: bool = True,
    dependent: str = "posterior",
    min_inflation_s: float = 3.0,
) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """TREND measures of an image time series, per electrode plane and whole lungs.

    Parameters
    ----------
    images : ndarray of shape (n_cells, n_frames)
        Conductivity change per coarse cell and data frame.
    model : ForwardModel
        The mesh the images live on.
    w : CellWeights
        Volumes, lung fractions, centroids of ``model``'s cells.
    g : ndarray of shape (n_frames,)
        Global signal of the data frames (breath and inflation timing).
    times : ndarray of shape (n_frames,), optional
        Seconds of each frame (RVD needs them).
    troughs, peaks : ndarray of int, optional
        End-expiration / end-inspiration positions among the frames (default: found in
        ``g``).
    contiguous : bool
        The frames follow each other in the recording (else no breaths, no inflation).
    dependent : {"posterior", "anterior"}
        Dependent side (supine: posterior).
    min_inflation_s : float
        Shortest slow inflation for the RVD, s.

    Returns
    -------
    measures : dict
        ``definitions``, ``breaths``, ``frames``, ``scopes`` (name -> measures of
        :func:`measure_scope`).
    maps : dict
        Scope name -> per-cell maps.

    Raises
    ------
    FormatError
        Images or signal of the wrong shape.
    """
    x = np.asarray(images, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] != model.n_elems:
        raise FormatError(f"images must be ({model.n_elems}, n_frames), got {x.shape}")
    g = np.asarray(g, dtype=float).ravel()
    if g.size != x.shape[1]:
        raise FormatError(f"{g.size} global-signal values for {x.shape[1]} frames")
    dz = -x
    pairs, infl, infl_why = breath_timing(g, times, troughs, peaks, contiguous, min_inflation_s)
    # a 3D-2D slab model's cells are prisms (volumes, centroids with the slab height)
    solid = model.dim == 3 or w.centroid.shape[1] == 3
    scale = 1e6 if solid else 1e4
    out = measures_record(pairs, infl, "image unit x mL" if solid else "image unit x cm^2")
    out["slab_mm"] = float(w.slab_mm)
    maps: dict[str, dict[str, np.ndarray]] = {}
    for sc in scopes(model, w):
        res, m = measure_scope(
            dz,
            sc,
            w.centroid[:, : model.dim],
            pairs,
            inflation=infl,
            inflation_why=infl_why,
            dependent=dependent,
            unit_scale=scale,
        )
        if sc.plane_z is not None:
            res["plane_z_mm"] = sc.plane_z * 1000
        out["scopes"][sc.name] = res
        maps[sc.name] = m
    return out, maps


def pixel_measures(
    images: np.ndarray,
    centres: np.ndarray,
    areas: np.ndarray,
    g: np.ndarray,
    *,
    lung_right: np.ndarray | None = None,
    lung_left: np.ndarray | None = None,
    name: str = "image",
    times: np.ndarray | None = None,
    troughs: np.ndarray | None = None,
    peaks: np.ndarray | None = None,
    contiguous: bool = True,
    dependent: str = "posterior",
    min_inflation_s: float = 3.0,
) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """TREND measures of a 2D pixel image series (e.g. GREIT images of one plane).

    The same definitions as :func:`clinical_measures` with the pixels as cells: weights are
    the pixel areas (cm^2 in TIV), the thorax extent is that of the pixels, and the lung
    fractions (e.g. the model's lungs sampled at the pixel centres) weight the lung
    measures.

    Parameters
    ----------
    images : ndarray of shape (n_pixels, n_frames)
        Conductivity change per pixel and frame.
    centres : ndarray of shape (n_pixels, 2)
        Pixel centres (x, y), m, RAS.
    areas : ndarray of shape (n_pixels,)
        m^2.
    g : ndarray of shape (n_frames,)
        Global signal of the data frames.
    lung_right, lung_left : ndarray of shape (n_pixels,), optional
        Lung fraction of each pixel.
    name : str
        Name of the one scope.
    times, troughs, peaks, contiguous, dependent, min_inflation_s
        As for :func:`clinical_measures`.

    Returns
    -------
    measures, maps : dict
        As :func:`clinical_measures`, with the one scope ``name``.

    Raises
    ------
    FormatError
        Arrays of inconsistent sizes.

    Examples
    --------
    >>> c = np.array([[0.1, 0.0], [-0.1, 0.0]])
    >>> a = 0.5 * (1 - np.cos(2 * np.pi * np.arange(30) / 10))
    >>> x = -np.array([[1.0], [3.0]]) * a
    >>> r, _ = pixel_measures(x, c, np.ones(2) * 1e-4, a)
    >>> round(r["scopes"]["image"]["cov"]["x_right_to_left"], 3)  # edges half a pixel out
    0.738
    """
    x = np.asarray(images, dtype=np.float64)
    x = x[:, None] if x.ndim == 1 else x
    c = np.asarray(centres, dtype=float)
    v = np.asarray(areas, dtype=float).ravel()
    if x.ndim != 2 or c.shape != (x.shape[0], 2) or v.shape != (x.shape[0],):
        raise FormatError(
            f"pixel images {x.shape}, centres {c.shape} and areas {v.shape} do not match"
        )
    g = np.asarray(g, dtype=float).ravel()
    if g.size != x.shape[1]:
        raise FormatError(f"{g.size} global-signal values for {x.shape[1]} frames")
    half = 0.5 * np.sqrt(v.max()) if v.size else 0.0
    extent = np.stack([c.min(axis=0) - half, c.max(axis=0) + half])
    if lung_right is not None and lung_left is not None:
        lr, ll = v * np.asarray(lung_right, float), v * np.asarray(lung_left, float)
        sc = Scope(name, v, lr + ll, lr, ll, extent)
    else:
        sc = Scope(name, v, None, None, None, extent)
    pairs, infl, why = breath_timing(g, times, troughs, peaks, contiguous, min_inflation_s)
    out = measures_record(pairs, infl, "image unit x cm^2")
    res, maps = measure_scope(
        -x, sc, c, pairs, inflation=infl, inflation_why=why, dependent=dependent,
        unit_scale=1e4,
    )  # fmt: skip
    out["scopes"][name] = res
    return out, {name: maps}
