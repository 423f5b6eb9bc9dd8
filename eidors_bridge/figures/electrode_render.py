"""PNG pictures of electrodes on a thorax surface (cf. the paper's Fig. 6).

Panels (a) and (b) show the whole surface from the front and the back with every
electrode coloured and numbered; panel (c) zooms on electrode 1 with the triangle edges, to
show that an electrode is a set of whole, small triangles. Rendering uses pyvista/VTK off
screen through EGL (``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` is set before VTK
loads); if that fails, matplotlib's 3D axes draw a front view and the zoom.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from meshgen.electrodes.imprint import ElectrodeInfo
from meshgen.io.atomic import atomic_path
from meshgen.types import TriSurface

__all__ = ["render_electrodes"]

log = logging.getLogger(__name__)


def _colours(n: int) -> np.ndarray:
    from matplotlib import colormaps

    cmap = colormaps["tab20"]
    return np.array([cmap(i % 20)[:3] for i in range(n)])


def _render_pyvista(
    surface: TriSurface, infos: Sequence[ElectrodeInfo], path: Path, size: tuple[int, int]
) -> None:
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pts = surface.points * 1000.0
    cells = np.hstack([np.full((surface.faces.shape[0], 1), 3), surface.faces]).ravel()
    mesh = pv.PolyData(pts, cells)
    mesh.cell_data["electrode"] = surface.markers
    skin = mesh.extract_cells(np.flatnonzero(surface.markers == 0))
    n = int(surface.markers.max(initial=0))
    cols = _colours(max(n, 1))
    pl = pv.Plotter(off_screen=True, shape=(1, 3), window_size=size)
    centre = pts.mean(axis=0)
    extent = float(np.ptp(pts, axis=0).max())
    for col in range(3):
        pl.subplot(0, col)
        pl.set_background("white")
        zoom = col == 2
        pl.add_mesh(
            skin,
            color=(0.93, 0.86, 0.80),
            show_edges=zoom,
            edge_color=(0.55, 0.5, 0.45),
            line_width=0.5,
            smooth_shading=not zoom,
        )
        for k in range(1, n + 1):
            ids = np.flatnonzero(surface.markers == k)
            if ids.size:
                pl.add_mesh(
                    mesh.extract_cells(ids),
                    color=cols[k - 1],
                    show_edges=zoom,
                    edge_color="black",
                    line_width=0.8,
                )
    for col, (side, title) in enumerate(((1.0, "(a) anterior view"), (-1.0, "(b) posterior view"))):
        pl.subplot(0, col)
        if infos:
            c = np.array([i.centre for i in infos]) * 1000.0
            nrm = np.array([i.normal for i in infos])
            front = nrm[:, 1] * side > -0.2
            pl.add_point_labels(
                c[front] + 12.0 * nrm[front],
                [str(i.number) for i, f in zip(infos, front, strict=True) if f],
                font_size=14,
                point_size=1,
                shape_opacity=0.6,
            )
        pl.add_text(title, font_size=10, color="black")
        eye = (centre[0], centre[1] + side * 3.2 * extent, centre[2] + 0.6 * extent)
        pl.camera_position = [eye, tuple(centre), (0.0, 0.0, 1.0)]
    pl.subplot(0, 2)
    if infos:
        i1 = infos[0]
        c1 = i1.centre * 1000.0
        r = max(i1.shape.circumradius * 1000.0, 5.0)
        pl.camera_position = [
            tuple(c1 + i1.normal * 9.0 * r),
            tuple(c1),
            tuple(np.cross(i1.normal, i1.tangent)),
        ]
        pl.add_text(
            f"(c) electrode {i1.number}: {i1.n_faces} triangles, {i1.area * 1e6:.1f} mm^2",
            font_size=10,
            color="black",
        )
    try:
        with atomic_path(path, suffix=".png") as tmp:
            pl.screenshot(str(tmp))
    finally:
        pl.close()


def _render_matplotlib(
    surface: TriSurface, infos: Sequence[ElectrodeInfo], path: Path, size: tuple[int, int]
) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    pts = surface.points * 1000.0
    n = int(surface.markers.max(initial=0))
    cols = np.vstack([[0.93, 0.86, 0.80], _colours(max(n, 1))])
    fc = cols[np.clip(surface.markers, 0, n)]
    fig = plt.figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    for col in range(2):
        ax = fig.add_subplot(1, 2, col + 1, projection="3d")
        tri = pts[surface.faces]
        if col == 1 and infos:
            c1 = infos[0].centre * 1000.0
            r = max(infos[0].shape.circumradius * 1000.0, 5.0) * 3
            keep = np.linalg.norm(tri.mean(axis=1) - c1, axis=1) < r
            tri, f = tri[keep], fc[keep]
            ax.set_xlim(c1[0] - r, c1[0] + r)
            ax.set_ylim(c1[1] - r, c1[1] + r)
            ax.set_zlim(c1[2] - r, c1[2] + r)
            view = infos[0].normal
        else:
            f = fc
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_zlim(lo[2], hi[2])
            view = np.array([0.0, 1.0, 0.3])
        ax.add_collection3d(
            Poly3DCollection(
                tri, facecolors=f, edgecolors=(0, 0, 0, 0.3) if col == 1 else "none", linewidths=0.3
            )
        )
        ax.view_init(
            elev=float(np.degrees(np.arcsin(view[2] / np.linalg.norm(view)))),
            azim=float(np.degrees(np.arctan2(view[1], view[0]))),
        )
        ax.set_axis_off()
        ax.set_title("(a) electrodes, anterior view" if col == 0 else "(b) zoom on electrode 1")
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)


def render_electrodes(
    surface: TriSurface,
    path: str | os.PathLike,
    infos: Sequence[ElectrodeInfo] = (),
    size: tuple[int, int] = (2100, 700),
    backend: str = "auto",
) -> Path:
    """Write a PNG of the electrodes on the surface.

    Parameters
    ----------
    surface : TriSurface
        Imprinted surface (markers ``k`` on electrode ``k``), metres.
    path : path-like
        Output PNG (written atomically).
    infos : sequence of ElectrodeInfo
        For the number labels and the zoom panel.
    size : (int, int)
        Image size in pixels.
    backend : {"auto", "pyvista", "matplotlib"}
        ``"auto"`` tries pyvista (EGL) and falls back to matplotlib.

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if backend in ("auto", "pyvista"):
        try:
            _render_pyvista(surface, infos, path, size)
            return path
        except Exception as exc:  # any VTK/EGL failure: draw with matplotlib instead
            if backend == "pyvista":
                raise
            log.warning("pyvista rendering failed (%s); using matplotlib", exc)
    _render_matplotlib(surface, infos, path, size)
    return path
