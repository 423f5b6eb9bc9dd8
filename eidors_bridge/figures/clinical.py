"""The clinical-measures figure of a measured reconstruction (``clinical.png``).

Three panels: (a) the ventilation (tidal impedance change) in the electrode plane with the
centre of ventilation (+), the ventilation horizon through it and the silent spaces
(dependent red, non-dependent orange), in the radiological view (patient's right on the
left, anterior up); (b) the plane's global impedance change over time with end-expiration
and end-inspiration frames, TIV as bars; (c) for a 3D model the ventilation of the whole
lungs per height with the cranio-caudal centre of ventilation - what a 3D model adds.

:func:`plot_clinical` draws it for the cells of a 3D model or of a 3D-2D slab model,
:func:`plot_clinical_slice` for images already on a pixel grid (GREIT).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.figures._output import FigureError, new_figure, save_figure
from eidors_bridge.figures.measured import plane_slice
from eidors_bridge.figures.sampling import AxialSlice, TetLocator, axial_slice
from solver.model import ForwardModel

__all__ = ["plot_clinical", "plot_clinical_slice"]


def plot_clinical(
    model: ForwardModel,
    dz: np.ndarray,
    measures: Mapping[str, Any],
    maps: Mapping[str, Mapping[str, np.ndarray]],
    path: str | os.PathLike,
    *,
    weights: np.ndarray,
    lung_weights: np.ndarray | None = None,
    times: np.ndarray | None = None,
    n_pixels: int = 120,
) -> Path:
    """Draw ``clinical.png`` (see the module docstring).

    Parameters
    ----------
    model : ForwardModel
        The reconstruction mesh: 3D, or the 2D mesh of a 3D-2D slab model.
    dz : ndarray of shape (n_cells, n_frames)
        Impedance change (``-image``).
    measures : mapping
        :func:`eidors_bridge.measured.clinical.clinical_measures`'s first result.
    maps : mapping
        Its second result (per-scope ``ventilation`` and ``silent`` maps).
    path : path-like
    weights : ndarray of shape (n_cells,)
        Cell volumes (the global signal of the plane sums over its slab).
    lung_weights : ndarray of shape (n_cells,), optional
        Volume x lung fraction (panel c).
    times : ndarray of shape (n_frames,), optional
        Seconds; frame numbers without.
    n_pixels : int

    Returns
    -------
    Path

    Raises
    ------
    FigureError
        A 2D model that is no slab model, or no plane with a ventilation image.
    """
    plane = _plane_scope(measures, maps)
    m = measures["scopes"][plane]
    if model.dim != 3 and "plane_z_mm" not in m:
        raise FigureError("the clinical figure is drawn for 3D models and 3D-2D slab models")
    vent = np.asarray(maps[plane]["ventilation"], dtype=float)
    silent = np.asarray(maps[plane].get("silent", np.zeros(vent.size)), dtype=float)
    z0 = float(m["plane_z_mm"]) / 1000.0
    both = np.column_stack([vent, silent])
    if model.dim == 3:
        loc = TetLocator.from_mesh(model.nodes, model.elems)
        sl = axial_slice(model.nodes, model.elems, both, z0, n_pixels=n_pixels, locator=loc)
        half = float(measures.get("slab_mm", 50.0)) / 1000.0
        member = np.abs(model.nodes[model.elems].mean(axis=1)[:, 2] - z0) <= half
    else:
        sl = plane_slice(model, both, z=z0, n_pixels=n_pixels)
        member = np.ones(model.n_elems, dtype=bool)
    g = (np.asarray(weights) * member) @ dz * 1e6
    profile = None
    if lung_weights is not None and "whole lungs" in maps and model.dim == 3:
        whole = np.asarray(maps["whole lungs"]["ventilation"], dtype=float)
        profile = (model, np.asarray(lung_weights), whole)
    return _draw(sl, g, measures, plane, path, times=times, profile=profile)


def plot_clinical_slice(
    sl: AxialSlice,
    g: np.ndarray,
    measures: Mapping[str, Any],
    scope: str,
    path: str | os.PathLike,
    *,
    times: np.ndarray | None = None,
) -> Path:
    """Draw ``clinical.png`` for images on a pixel grid (e.g. GREIT's), panels (a) and (b).

    Parameters
    ----------
    sl : AxialSlice
        ``data[:, :, 0]`` the ventilation, ``data[:, :, 1]`` the silent-space codes
        (1 dependent, 2 non-dependent), NaN outside; ``z`` the plane height.
    g : ndarray of shape (n_frames,)
        The plane's global impedance change, in ``measures["tiv_unit"]``.
    measures : mapping
        A TREND record (:func:`eidors_bridge.measured.clinical.pixel_measures`).
    scope : str
        The scope of ``measures`` the image belongs to.
    path : path-like
    times : ndarray of shape (n_frames,), optional

    Returns
    -------
    Path
    """
    if scope not in measures.get("scopes", {}):
        raise FigureError(f"no scope {scope!r} in the measures")
    return _draw(sl, np.asarray(g, dtype=float), measures, scope, path, times=times)


def _plane_scope(measures: Mapping[str, Any], maps: Mapping[str, Any]) -> str:
    """The first electrode-plane scope with a ventilation image."""
    planes = [s for s in measures.get("scopes", {}) if s.startswith("plane")]
    plane = next((s for s in planes if "ventilation" in maps.get(s, {})), None)
    if plane is None:
        raise FigureError("no electrode plane with a ventilation image (no breath found)")
    return plane


def _draw(
    sl: AxialSlice,
    g: np.ndarray,
    measures: Mapping[str, Any],
    plane: str,
    path: str | os.PathLike,
    *,
    times: np.ndarray | None,
    profile: tuple[ForwardModel, np.ndarray, np.ndarray] | None = None,
) -> Path:
    """Panels (a), (b) and, with ``profile`` (3D model, lung weights, whole-lung
    ventilation), (c)."""
    m = measures["scopes"][plane]
    z0 = sl.z
    three = profile is not None
    fig = new_figure((1200 if three else 860, 420))
    axes = fig.subplots(1, 3 if three else 2, gridspec_kw={"width_ratios": [1.1, 1.4, 0.8][
        : 3 if three else 2]})  # fmt: skip
    ax = axes[0]
    ext = tuple(1000.0 * np.asarray(sl.extent))
    img = ax.imshow(np.ma.masked_invalid(sl.data[:, :, 0]), origin="lower", extent=ext,
                    cmap="viridis", interpolation="nearest")  # fmt: skip
    sil = sl.data[:, :, 1]
    xs, ys = 1000.0 * sl.x, 1000.0 * sl.y
    for code, colour in ((1, "red"), (2, "orange")):
        # dependent silent cells are 1, non-dependent 2
        mask = np.where(np.round(np.nan_to_num(sil)) == code, 1.0, 0.0)
        if mask.any():
            ax.contourf(xs, ys, mask, levels=[0.5, 1.5], colors=[colour], alpha=0.45)
    cov = m.get("cov")
    if cov:
        ax.plot(cov["x_mm"], cov["y_mm"], "w+", markersize=14, markeredgewidth=2)
        ax.axhline(cov["y_mm"], color="w", linestyle="--", linewidth=1)
        ax.set_title(
            f"ventilation at z = {z0 * 1000:.0f} mm\nCoV R->L {cov['x_right_to_left']:.2f}, "
            f"V->D {cov['y_ventral_to_dorsal']:.2f}; GI {_num(m.get('gi'))}",
            fontsize=8,
        )
    ax.invert_xaxis()
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.text(0.02, 0.5, "R", transform=ax.transAxes, fontsize=8, va="center", color="w")
    ax.text(0.5, 0.97, "A", transform=ax.transAxes, fontsize=8, ha="center", va="top", color="w")
    bar = fig.colorbar(img, ax=ax, location="bottom", fraction=0.05, pad=0.03)
    bar.ax.tick_params(labelsize=6)
    bar.set_label("tidal dZ (red/orange: dependent / non-dependent silent)", fontsize=7)
    ax = axes[1]
    t = np.arange(g.size, dtype=float) if times is None else np.asarray(times, dtype=float)
    ax.plot(t, g, color="0.3", linewidth=1)
    pairs = np.asarray(measures.get("breath_frames", []), dtype=int).reshape(-1, 2)
    if pairs.size:
        ax.plot(t[pairs[:, 0]], g[pairs[:, 0]], "bv", markersize=5, label="end-expiration (EELI)")
        ax.plot(t[pairs[:, 1]], g[pairs[:, 1]], "r^", markersize=5, label="end-inspiration")
        ax.vlines(t[pairs[:, 1]], g[pairs[:, 0]], g[pairs[:, 1]], colors="r", alpha=0.4,
                  linewidth=3, label="TIV")  # fmt: skip
        ax.legend(fontsize=7, loc="best")
    infl = measures.get("inflation_frames")
    if infl:
        ax.axvspan(t[infl[0]], t[infl[1]], color="g", alpha=0.12)
        rvd = m.get("rvd") or {}
        ax.text(t[infl[0]], ax.get_ylim()[1], f" slow inflation: RVD {_num(rvd.get('mean_pct'))} "
                f"%, RVDI {_num(rvd.get('rvdi_pct'))} %", fontsize=7, va="top")  # fmt: skip
    ax.set_xlabel("time [s]" if times is not None else "frame", fontsize=8)
    ax.set_ylabel(f"global dZ of the plane [{measures.get('tiv_unit', '')}]", fontsize=8)
    tiv = m.get("tiv") or {}
    ax.set_title(f"{m['breaths']} breaths, TIV {_num(tiv.get('mean'))} +- {_num(tiv.get('sd'))}",
                 fontsize=8)  # fmt: skip
    ax.tick_params(labelsize=7)
    if profile is not None:
        model, lung_weights, whole = profile
        ax = axes[2]
        wv = whole * lung_weights
        zc = model.nodes[model.elems].mean(axis=1)[:, 2] * 1000.0
        inl = np.asarray(lung_weights) > 0
        edges = np.linspace(zc[inl].min(), zc[inl].max(), 25)
        prof, _ = np.histogram(zc, bins=edges, weights=wv)
        mid = 0.5 * (edges[1:] + edges[:-1])
        ax.barh(mid, prof / max(prof.max(), 1e-300), height=np.diff(edges), color="tab:blue")
        ax.axhline(z0 * 1000, color="k", linewidth=1, label="electrode plane")
        wc = measures["scopes"]["whole lungs"].get("cov")
        if wc:
            ax.axhline(wc["z_mm"], color="r", linestyle="--", label="CoV z (whole lungs)")
        ax.set_xlabel("ventilation per height (max 1)", fontsize=8)
        ax.set_ylabel("z [mm]", fontsize=8)
        ax.set_title("whole lungs, cranio-caudal", fontsize=8)
        ax.legend(fontsize=7, loc="lower right")
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def _num(v) -> str:
    return "-" if v is None else f"{v:.3g}"
