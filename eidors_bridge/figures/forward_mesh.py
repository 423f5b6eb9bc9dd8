"""The forward mesh with its organs (cf. the paper's Fig. 7).

Panels: (a) surface view from the front, translucent thorax and opaque lungs; (b) the
same from the patient's left; (c) a cut: the tets below an axial plane, their exposed
faces coloured by region, with edges.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from eidors_bridge.figures._compose import Panel, compose, panel_pixels
from eidors_bridge.figures._meshdata import MeshData, mesh_data, subset_boundary
from eidors_bridge.figures._output import FigureError
from eidors_bridge.figures._scene import VIEWS, Layer, render_many
from eidors_bridge.figures._style import region_colour, region_name
from meshgen import labels as L
from meshgen.types import TetMesh
from solver.model import ForwardModel

__all__ = ["organ_layers", "plot_forward_mesh", "skin_layer"]


def skin_layer(md: MeshData, opacity: float = 0.2) -> Layer:
    """The outer boundary, translucent, in millimetres."""
    return Layer("mesh", md.nodes * 1000.0, md.boundary, color=region_colour(L.SOFT_TISSUE),
                 opacity=opacity, smooth=True)  # fmt: skip


def organ_layers(md: MeshData, opacity: float = 1.0) -> list[Layer]:
    """One opaque surface per region other than soft tissue (lungs, airways, ...)."""
    out = []
    for r in np.unique(md.regions):
        if r == L.SOFT_TISSUE:
            continue
        faces, _ = subset_boundary(md.elems, md.regions == r)
        out.append(Layer("mesh", md.nodes * 1000.0, faces, color=region_colour(int(r)),
                         opacity=opacity, smooth=True))  # fmt: skip
    return out


def plot_forward_mesh(
    mesh: TetMesh | ForwardModel,
    path: str | os.PathLike,
    *,
    cut_z: float | None = None,
    views: tuple[str, str] = ("anterior", "left"),
    size: tuple[int, int] = (1650, 620),
    backend: str = "auto",
) -> Path:
    """Surface, side and cut views of a tet mesh with regions.

    Parameters
    ----------
    mesh : TetMesh or ForwardModel
        Regions from ``elem_regions`` (label ids) or ``regions`` (names such as
        ``"right_lung"`` or ``"region_2"``); metres.
    path : path-like
        Output PNG, written atomically.
    cut_z : float, optional
        Height of the axial cut, metres; default the middle of the non-soft-tissue regions
        (the lungs), else of the mesh.
    views : (str, str)
        Cameras of panels (a) and (b), names in :data:`~eidors_bridge.figures.VIEWS`.
    size : (int, int)
        Image size in pixels.
    backend : {"auto", "pyvista", "matplotlib"}
        3D renderer; ``"auto"`` falls back to matplotlib without OpenGL.

    Returns
    -------
    Path

    Raises
    ------
    FigureError
        Not a 3D tet mesh, or no OpenGL with ``backend="pyvista"``.
    """
    md = mesh_data(mesh)
    cen = md.centroids
    organs = md.regions != L.SOFT_TISSUE
    if cut_z is None:
        zz = cen[organs, 2] if organs.any() else cen[:, 2]
        cut_z = 0.5 * float(zz.min() + zz.max())
    px = panel_pixels(size, 3)
    skin = skin_layer(md)
    inner = organ_layers(md)
    below = cen[:, 2] <= cut_z
    faces, owner = subset_boundary(md.elems, below)
    rgb = np.array([region_colour(int(r)) for r in md.regions[owner]]).reshape(-1, 3)
    cut = Layer("mesh", md.nodes * 1000.0, faces, face_rgb=rgb, show_edges=True)
    present = np.unique(md.regions)
    legend = tuple((region_name(int(r)), region_colour(int(r))) for r in present)
    va, vb = views
    for v in views:
        if v not in VIEWS:
            raise FigureError(f"unknown view {v!r}; choose one of {', '.join(VIEWS)}")
    imgs = render_many([([skin, *inner], va), ([skin, *inner], vb), ([cut], "cut")], px, backend)
    panels = [
        Panel(f"(a) surface, {VIEWS[va].caption}", imgs[0], legend=legend),
        Panel(f"(b) {VIEWS[vb].caption}", imgs[1]),
        Panel(f"(c) tets below z = {cut_z * 1000:.0f} mm, coloured by region", imgs[2]),
    ]
    title = (f"Forward mesh: {md.nodes.shape[0]} nodes, {md.elems.shape[0]} tets, "
             f"{md.boundary.shape[0]} boundary faces")  # fmt: skip
    return compose(panels, path, size, title=title, ncols=3, layout="fixed")
