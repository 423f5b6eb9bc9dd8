"""PNG pictures of electrodes on a thorax surface (cf. the paper's Fig. 6).

Panels (a)-(d) show the whole surface from the front, the patient's left, the back and
the patient's right, every electrode coloured; panel (e) zooms on electrode 1 with the
triangle edges, to show that an electrode is a set of whole, small triangles.

Labels: in each of (a)-(d) every electrode that faces the camera (outward normal within
about 75 degrees of the view direction, i.e. it shows at least a quarter of its width;
edge-on slivers at the silhouette are not counted as seen) and is not hidden behind
another part of the surface (a ray from its centre towards the camera hits no triangle)
is numbered; hidden electrodes never are. Four views 90 degrees apart show every
electrode face-on to within about 45 degrees, so each one is numbered at least once.
Labels are placed in the picture's pixels
(:func:`eidors_bridge.figures._labels.place_labels`): beside their electrode, outwards,
never over another label or electrode, with a leader line when pushed away.

All views use one parallel projection computed here (:func:`view_frame`), so the label
positions and both renderers agree: pyvista/VTK off screen through EGL
(``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` is set before VTK loads) or, if that
fails, matplotlib polygons drawn back to front.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.collections import PolyCollection
from matplotlib.patches import Rectangle

from eidors_bridge.figures._labels import PlacedLabel, place_labels, text_box_size
from eidors_bridge.figures._output import new_figure, save_figure
from eidors_bridge.figures._scene import off_screen_plotter
from meshgen.electrodes.imprint import ElectrodeInfo
from meshgen.types import TriSurface

__all__ = [
    "ElectrodePanel",
    "electrode_panels",
    "render_electrodes",
    "view_frame",
    "visible_electrodes",
]

log = logging.getLogger(__name__)

#: The whole-surface views: name, direction from the model to the camera, caption.
_VIEWS = (
    ("anterior", (0.0, 1.0, 0.0), "(a) anterior view"),
    ("left", (-1.0, 0.0, 0.0), "(b) patient's left side"),
    ("posterior", (0.0, -1.0, 0.0), "(c) posterior view"),
    ("right", (1.0, 0.0, 0.0), "(d) patient's right side"),
)
#: Smallest cosine between an electrode's normal and the view for it to count as seen.
_MIN_FACING = 0.25
_TITLE_PX = 30
_SKIN = np.array([0.93, 0.86, 0.80])


@dataclass(frozen=True)
class ViewFrame:
    """A parallel projection: model point ``p`` -> pixel ``(x, y)`` (y down) and depth."""

    centre: np.ndarray
    direction: np.ndarray  # from the model towards the camera
    right: np.ndarray
    up: np.ndarray
    scale: float  # half the picture height in model units (VTK's parallel scale)
    size: tuple[int, int]

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(n, 2)`` and depth ``(n,)`` (larger is nearer the camera)."""
        q = np.asarray(p, dtype=float).reshape(-1, 3) - self.centre
        k = 0.5 * self.size[1] / self.scale
        xy = np.column_stack([0.5 * self.size[0] + k * (q @ self.right),
                              0.5 * self.size[1] - k * (q @ self.up)])  # fmt: skip
        return xy, q @ self.direction

    @property
    def pixels_per_unit(self) -> float:
        return 0.5 * self.size[1] / self.scale


def view_frame(
    points: np.ndarray,
    direction,
    up,
    size: tuple[int, int],
    margin: float = 0.14,
    centre: np.ndarray | None = None,
    half_extent: float | None = None,
) -> ViewFrame:
    """The parallel projection that fits ``points`` (or ``half_extent`` around ``centre``)
    into a picture of ``size`` pixels with ``margin`` (a fraction) free on every side.
    """
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    u = np.asarray(up, dtype=float)
    u = u - (u @ d) * d
    u /= np.linalg.norm(u)
    r = np.cross(-d, u)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if centre is None:
        centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    centre = np.asarray(centre, dtype=float)
    if half_extent is None:
        q = pts - centre
        half_w = float(np.abs(q @ r).max())
        half_h = float(np.abs(q @ u).max())
        half = max(half_h, half_w * size[1] / size[0], 1e-9)
    else:
        half = float(half_extent) * max(1.0, size[1] / size[0])
    return ViewFrame(centre, d, r, u, half / (1.0 - 2.0 * margin), size)


def _ray_hits(origins: np.ndarray, d: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Whether each ray ``origin + t d`` (``t > 0``) crosses any triangle (Moller-Trumbore)."""
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    pvec = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    ok = np.abs(det) > 1e-18
    e1, e2, pvec, det, v0 = e1[ok], e2[ok], pvec[ok], det[ok], tri[ok, 0]
    inv = 1.0 / det
    hits = np.zeros(len(origins), dtype=bool)
    for i, o in enumerate(origins):
        tvec = o - v0
        a = np.einsum("ij,ij->i", tvec, pvec) * inv
        qvec = np.cross(tvec, e1)
        b = (qvec @ d) * inv
        t = np.einsum("ij,ij->i", e2, qvec) * inv
        hits[i] = bool(np.any((a >= 0) & (b >= 0) & (a + b <= 1) & (t > 0)))
    return hits


def visible_electrodes(
    surface: TriSurface, infos: Sequence[ElectrodeInfo], direction
) -> np.ndarray:
    """Which electrodes a camera far away in ``direction`` sees.

    Seen: the outward normal within ``acos(0.25)`` (75.5 degrees) of ``direction`` and
    nothing of the surface between the electrode centre and the camera.

    Returns
    -------
    ndarray of bool, shape (len(infos),)
    """
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    if not infos:
        return np.zeros(0, dtype=bool)
    c = np.array([i.centre for i in infos], dtype=float)
    n = np.array([i.normal for i in infos], dtype=float)
    facing = n @ d > _MIN_FACING
    seen = facing.copy()
    if facing.any():
        # Start outside the skin so the electrode's own (curved) triangles are not hit:
        # half its radius clears the bulge of a disc on any thorax-sized curvature.
        lift = np.array([0.5 * i.shape.circumradius for i in infos])[facing, None]
        origins = c[facing] + lift * n[facing]
        seen[facing] = ~_ray_hits(origins, d, surface.points[surface.faces])
    return seen


@dataclass(frozen=True)
class ElectrodePanel:
    """One whole-surface panel: its view, projection and the labels placed in it."""

    name: str
    title: str
    frame: ViewFrame
    visible: np.ndarray
    labels: tuple[PlacedLabel, ...]


def _colours(n: int) -> np.ndarray:
    cmap = colormaps["tab20"]
    return np.array([cmap(i % 20)[:3] for i in range(max(n, 1))])


def _label_fontsize(panel: tuple[int, int]) -> float:
    return float(np.clip(min(panel) / 48.0, 6.0, 10.0))


def electrode_panels(
    surface: TriSurface, infos: Sequence[ElectrodeInfo], panel: tuple[int, int]
) -> list[ElectrodePanel]:
    """The four whole-surface panels of :func:`render_electrodes`, with label placement.

    Parameters
    ----------
    surface : TriSurface
        Imprinted surface, metres.
    infos : sequence of ElectrodeInfo
    panel : (int, int)
        Pixel size of one panel's picture.

    Returns
    -------
    list of ElectrodePanel
        Anterior, left, posterior, right.
    """
    pts = surface.points * 1000.0
    fs = _label_fontsize(panel)
    frames = [view_frame(pts, d, (0.0, 0.0, 1.0), panel, margin=0.1) for _, d, _ in _VIEWS]
    # One scale for all four views, so that sizes compare between them.
    scale = max(f.scale for f in frames)
    out = []
    for (name, d, title), frame in zip(_VIEWS, frames, strict=True):
        frame = replace(frame, scale=scale)
        vis = visible_electrodes(surface, infos, d)
        idx = np.flatnonzero(vis)
        labels: tuple[PlacedLabel, ...] = ()
        if idx.size:
            centres = np.array([infos[i].centre for i in idx]) * 1000.0
            normals = np.array([infos[i].normal for i in idx])
            xy, _ = frame.project(centres)
            radii = np.array([infos[i].shape.circumradius for i in idx]) * 1000.0
            radii = radii * frame.pixels_per_unit
            # Outwards on screen: the projected normal, plus away from the other rings
            # (up for the upper half of the electrodes, down for the lower half).
            n2 = np.column_stack([normals @ frame.right, -(normals @ frame.up)])
            away = np.sign(xy[:, 1] - np.median(xy[:, 1]) + 1e-9)
            pref = n2 + np.column_stack([np.zeros(idx.size), 0.7 * np.where(away == 0, -1, away)])
            texts = [str(infos[i].number) for i in idx]
            sizes = [text_box_size(t, fs) for t in texts]
            labels = tuple(place_labels(texts, xy, radii, pref, sizes, panel))
        out.append(ElectrodePanel(name, title, frame, vis, labels))
    return out


def _zoom_frame(surface: TriSurface, info: ElectrodeInfo, panel: tuple[int, int]) -> ViewFrame:
    r = max(info.shape.circumradius * 1000.0, 5.0)
    up = np.cross(info.normal, info.tangent)
    return view_frame(surface.points * 1000.0, info.normal, up, panel, margin=0.0,
                      centre=info.centre * 1000.0, half_extent=2.6 * r)  # fmt: skip


def _pyvista_pictures(
    surface: TriSurface, frames: list[ViewFrame], edges: list[bool], size: tuple[int, int]
) -> list[np.ndarray]:
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv  # after the variable: VTK picks its window class on import

    pts = surface.points * 1000.0
    cells = np.hstack([np.full((surface.faces.shape[0], 1), 3), surface.faces]).ravel()
    mesh = pv.PolyData(pts, cells)
    n = int(surface.markers.max(initial=0))
    # One actor with a colour per face: every actor costs a full software render pass.
    rgb = np.vstack([_SKIN, _colours(n)])[np.clip(surface.markers, 0, n)]
    mesh.cell_data["rgb"] = (rgb * 255).astype(np.uint8)
    out = []
    with off_screen_plotter(size) as pl:
        actor = None
        for frame, show_edges in zip(frames, edges, strict=True):
            if actor is not None:
                pl.remove_actor(actor, render=False)
            actor = pl.add_mesh(mesh, scalars="rgb", rgb=True, show_edges=show_edges,
                                edge_color=(0.3, 0.3, 0.3), line_width=0.6,
                                smooth_shading=not show_edges, render=False)  # fmt: skip
            # set first: else the first render resets the camera to fit all, and reading
            # pl.camera of an unset camera renders the scene to reset it
            pl.camera_set = True
            cam = pl.camera
            cam.parallel_projection = True
            cam.focal_point = tuple(frame.centre)
            cam.position = tuple(frame.centre + 10.0 * frame.scale * frame.direction)
            cam.up = tuple(frame.up)
            cam.parallel_scale = frame.scale
            pl.renderer.ResetCameraClippingRange()
            pl.render()
            out.append(np.asarray(pl.screenshot(return_img=True))[..., :3])
    return out


def _draw_polygons(ax, surface: TriSurface, frame: ViewFrame, show_edges: bool) -> None:
    """The surface as 2D polygons, far to near (the painter's algorithm), shaded."""
    pts = surface.points * 1000.0
    tri = pts[surface.faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    facing = nrm @ frame.direction
    keep = facing > 0  # closed, outward surface: back faces are hidden anyway
    xy, depth = frame.project(tri[keep].reshape(-1, 3))
    xy = xy.reshape(-1, 3, 2)
    depth = depth.reshape(-1, 3).mean(axis=1)
    n = int(surface.markers.max(initial=0))
    cols = np.vstack([_SKIN, _colours(n)])[np.clip(surface.markers[keep], 0, n)]
    shade = 0.45 + 0.55 * facing[keep][:, None]
    order = np.argsort(depth, kind="stable")
    ax.add_collection(PolyCollection(
        xy[order], facecolors=np.clip(cols[order] * shade[order], 0, 1),
        edgecolors=(0.3, 0.3, 0.3, 0.6) if show_edges else "face", linewidths=0.3))  # fmt: skip


def render_electrodes(
    surface: TriSurface,
    path: str | os.PathLike,
    infos: Sequence[ElectrodeInfo] = (),
    size: tuple[int, int] = (2500, 600),
    backend: str = "auto",
) -> Path:
    """Write a PNG of the electrodes on the surface: four numbered views and a zoom.

    Parameters
    ----------
    surface : TriSurface
        Imprinted surface (markers ``k`` on electrode ``k``), metres.
    path : path-like
        Output PNG (written atomically).
    infos : sequence of ElectrodeInfo
        For the number labels and the zoom panel (on ``infos[0]``).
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
    n_panels = len(_VIEWS) + (1 if infos else 0)
    col_w = size[0] / n_panels
    panel = (max(int(col_w) - 8, 32), max(size[1] - _TITLE_PX - 6, 32))
    panels = electrode_panels(surface, infos, panel)
    frames = [p.frame for p in panels]
    titles = [p.title for p in panels]
    if infos:
        i1 = infos[0]
        frames.append(_zoom_frame(surface, i1, panel))
        titles.append(f"(e) electrode {i1.number}: {i1.n_faces} triangles, "
                      f"{i1.area * 1e6:.1f} mm²")  # fmt: skip
    edges = [False] * len(panels) + [True] * (len(frames) - len(panels))
    pictures = None
    if backend in ("auto", "pyvista"):
        try:
            pictures = _pyvista_pictures(surface, frames, edges, panel)
        except Exception as exc:  # any VTK/EGL failure: draw with matplotlib instead
            if backend == "pyvista":
                raise
            log.warning("pyvista rendering failed (%s); using matplotlib", exc)
    fig = new_figure(size)
    fs = _label_fontsize(panel)
    beneath: list[tuple[np.ndarray, int, int]] = []
    for j, (frame, title) in enumerate(zip(frames, titles, strict=True)):
        # Axes of exactly the panel's pixels: one picture pixel is one figure pixel, so
        # the label boxes computed in pixels are the boxes drawn.
        x0 = j * col_w + 0.5 * (col_w - panel[0])
        ax = fig.add_axes((x0 / size[0], 3 / size[1], panel[0] / size[0], panel[1] / size[1]))
        ax.set_xlim(0, panel[0])
        ax.set_ylim(panel[1], 0)
        ax.set_axis_off()
        if pictures is not None:
            # copied into the figure's pixels beneath the labels (save_figure): cheaper
            # than matplotlib's image path for a picture shown one to one
            beneath.append((pictures[j], round(x0), size[1] - 3 - panel[1]))
        else:
            _draw_polygons(ax, surface, frame, edges[j])
        fig.text((x0 + 2) / size[0], 1 - 4 / size[1], title, ha="left", va="top", fontsize=11)
        if j < len(panels):
            for lab in panels[j].labels:
                bx = lab.box
                if lab.leader:
                    cx = min(max(lab.anchor[0], bx[0]), bx[2])
                    cy = min(max(lab.anchor[1], bx[1]), bx[3])
                    ax.plot([lab.anchor[0], cx], [lab.anchor[1], cy], color="0.25",
                            linewidth=0.8)  # fmt: skip
                ax.add_patch(Rectangle((bx[0], bx[1]), bx[2] - bx[0], bx[3] - bx[1],
                                       facecolor="white", edgecolor="0.35", linewidth=0.6,
                                       alpha=0.9))  # fmt: skip
                ax.text(0.5 * (bx[0] + bx[2]), 0.5 * (bx[1] + bx[3]), lab.text, fontsize=fs,
                        ha="center", va="center_baseline", color="black")  # fmt: skip
    return save_figure(fig, path, pictures=beneath)
