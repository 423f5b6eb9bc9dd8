"""Sensitivity of one drive / pick-up pair at the tet centroids (cf. the paper's Fig. 8)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eidors_bridge.figures._compose import ColourBar, Panel, compose, panel_pixels
from eidors_bridge.figures._meshdata import MeshData, electrode_frames, mesh_data
from eidors_bridge.figures._output import FigureError
from eidors_bridge.figures._scene import VIEWS, Layer, colours, render_many
from eidors_bridge.figures._style import DIVERGING_CMAP
from eidors_bridge.figures.forward_mesh import skin_layer
from meshgen.types import TetMesh
from solver.model import ForwardModel

__all__ = ["electrode_layers", "plot_sensitivity"]

_PAIR_COLOURS = ((0.0, 0.0, 0.0), (0.45, 0.45, 0.45), (0.95, 0.75, 0.0), (0.65, 0.5, 0.0))


def electrode_layers(
    md: MeshData,
    electrodes: Sequence[int],
    texts: Sequence[str],
    colours_: Sequence[tuple[float, float, float]] = _PAIR_COLOURS,
    offset_mm: float = 12.0,
) -> list[Layer]:
    """Opaque patches and text labels for some electrodes (0-based indices)."""
    centres, normals, _ = electrode_frames(md)
    out, pts, labels = [], [], []
    for i, (e, txt) in enumerate(zip(electrodes, texts, strict=True)):
        if not 0 <= e < len(md.electrodes):
            raise FigureError(f"electrode index {e} out of range 0..{len(md.electrodes) - 1}")
        if md.electrodes[e].size:
            out.append(Layer("mesh", md.nodes * 1000.0, md.electrodes[e],
                             color=colours_[i % len(colours_)]))  # fmt: skip
            pts.append(centres[e] * 1000.0 + offset_mm * normals[e])
            labels.append(txt)
    if pts:
        out.append(Layer("labels", np.array(pts), texts=labels, size=14))
    return out


def _pair(p: Sequence[int], what: str) -> tuple[int, int]:
    if len(p) != 2 or int(p[0]) == int(p[1]):
        raise FigureError(f"{what} must be two different electrode indices, got {tuple(p)}")
    return int(p[0]), int(p[1])


def plot_sensitivity(
    mesh: TetMesh | ForwardModel,
    values: np.ndarray,
    path: str | os.PathLike,
    *,
    drive: Sequence[int],
    pickup: Sequence[int],
    unit: str = "V/(S/m)",
    fraction: float = 0.35,
    clip_percentile: float = 98.0,
    max_points: int = 80_000,
    size: tuple[int, int] = (1400, 650),
    backend: str = "auto",
) -> Path:
    """Per-element sensitivity as coloured points at the tet centroids, front and top views.

    Parameters
    ----------
    mesh : TetMesh or ForwardModel
    values : ndarray of shape (n_elems,)
        Sensitivity of the measurement to each element's conductivity, e.g.
        :func:`solver.forward.sensitivity` (``V/(S/m)``, or per m^3 with ``density``).
    path : path-like
        Output PNG, written atomically.
    drive, pickup : pair of int
        0-based electrode indices (source, sink) and (+, -); labelled 1-based, as in EIDORS.
    unit : str
        Unit of ``values`` for the colour bar.
    fraction : float
        Share of the elements drawn, those of largest ``|value|`` (the rest would hide the
        interior).
    clip_percentile : float
        The symmetric colour range is ``±`` this percentile of ``|value|``.
    max_points : int
        At most this many points (an even, seeded subsample of the drawn share).
    size : (int, int)
        Image size in pixels.
    backend : {"auto", "pyvista", "matplotlib"}

    Returns
    -------
    Path

    Raises
    ------
    FigureError
        Wrong number of values, bad electrode pairs, no finite values.
    """
    md = mesh_data(mesh)
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size != md.elems.shape[0]:
        raise FigureError(f"{v.size} sensitivity values for {md.elems.shape[0]} elements")
    finite = np.isfinite(v)
    if not finite.any():
        raise FigureError("sensitivity values are all NaN or infinite")
    d, p = _pair(drive, "drive"), _pair(pickup, "pickup")
    if not 0 < fraction <= 1:
        raise FigureError(f"fraction must be in (0, 1], got {fraction}")
    mag = np.abs(np.where(finite, v, 0.0))
    vmax = float(np.percentile(mag[finite], clip_percentile)) or float(mag.max()) or 1.0
    n_show = max(round(fraction * int(finite.sum())), 1)
    show = np.argsort(-mag, kind="stable")[:n_show]
    if show.size > max_points:
        rng = np.random.default_rng(0)
        show = np.sort(rng.choice(show, max_points, replace=False))
    cen = md.centroids[show] * 1000.0
    px = panel_pixels(size, 2, bar_columns=1)
    pts = Layer(
        "points",
        cen,
        point_rgb=colours(v[show], DIVERGING_CMAP, (-vmax, vmax)),
        size=float(np.clip(1.2 * px[0] / np.sqrt(show.size), 2.0, 10.0)),
        lit=False,
    )
    texts = [f"I+ {d[0] + 1}", f"I- {d[1] + 1}", f"V+ {p[0] + 1}", f"V- {p[1] + 1}"]
    elec = electrode_layers(md, [*d, *p], texts)
    layers = [skin_layer(md, 0.08), pts, *elec]
    bar = ColourBar(DIVERGING_CMAP, (-vmax, vmax), f"sensitivity [{unit}]")
    imgs = render_many([(layers, "anterior"), (layers, "superior")], px, backend)
    panels = [
        Panel(f"(a) frontal: {VIEWS['anterior'].caption}", imgs[0]),
        Panel(f"(b) top: {VIEWS['superior'].caption}", imgs[1], colourbar=bar),
    ]
    title = (f"Sensitivity, drive {d[0] + 1}-{d[1] + 1}, pick-up {p[0] + 1}-{p[1] + 1} "
             f"(largest {100 * fraction:.0f} % of |S| shown)")  # fmt: skip
    return compose(panels, path, size, title=title, ncols=2, layout="fixed")
