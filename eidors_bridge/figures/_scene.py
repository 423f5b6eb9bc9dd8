"""A tiny 3D scene description rendered by pyvista (VTK through EGL) or matplotlib.

Figures build :class:`Layer` lists with colours already applied (RGB per face or per
point, via :func:`colours`), pick a :class:`View`, and call :func:`render`, which returns
an RGB image that the figure composes with matplotlib (titles, colour bars, legends).
Keeping colour mapping out of the renderers makes both back ends draw the same picture.

Coordinates in a scene are RAS millimetres. The views are fixed (see :data:`VIEWS`):
the camera direction is where the camera sits, seen from the model centre.
"""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from eidors_bridge.figures._output import FigureError, new_figure

__all__ = [
    "VIEWS",
    "Layer",
    "View",
    "colours",
    "off_screen_plotter",
    "plotter_session",
    "render",
    "render_many",
    "rendering_backend",
    "warm_up",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class View:
    """A fixed camera: ``direction`` from the focal point to the camera, ``up`` on screen."""

    name: str
    direction: tuple[float, float, float]
    up: tuple[float, float, float]
    caption: str


#: Camera set-ups in patient RAS (+x right, +y anterior, +z head).
_RIGHT_LEFT = "patient's right on the left"
VIEWS: dict[str, View] = {
    "anterior": View("anterior", (0, 1, 0), (0, 0, 1), f"anterior view ({_RIGHT_LEFT})"),
    "posterior": View("posterior", (0, -1, 0), (0, 0, 1),
                      "dorsal view (patient's right on the right)"),
    "left": View("left", (-1, 0, 0), (0, 0, 1), "left lateral view (anterior on the left)"),
    "right": View("right", (1, 0, 0), (0, 0, 1), "right lateral view (anterior on the right)"),
    "superior": View("superior", (0, 0, 1), (0, 1, 0),
                     "top view from the head (anterior up, patient's right on the right)"),
    "inferior": View("inferior", (0, 0, -1), (0, 1, 0),
                     f"axial view from the feet (anterior up, {_RIGHT_LEFT})"),
    "oblique": View("oblique", (-0.55, 0.75, 0.37), (0, 0, 1), "oblique view from the front left"),
    "left_oblique": View("left_oblique", (-0.87, 0, 0.5), (0, 0, 1),
                         "side view from the patient's left and above"),
    "posterior_oblique": View("posterior_oblique", (0, -0.87, 0.5), (0, 0, 1),
                              "dorsal view from behind and above"),
    "cut": View("cut", (-0.25, 0.45, 0.86), (0, 0, 1), "oblique view from above and in front"),
}  # fmt: skip


@dataclass(frozen=True, eq=False)
class Layer:
    """One thing to draw.

    ``kind`` is ``"mesh"`` (triangles ``faces``), ``"points"``, ``"lines"`` (polylines
    ``lines``, a list of index arrays into ``points``), ``"labels"`` (``texts`` at
    ``points``) or ``"image"`` (the RGB picture ``texture`` ``(rows, cols, 3)`` on the
    quadrilateral of the four ``points``: row 0 runs from ``points[0]`` to ``points[1]``,
    the last row from ``points[3]`` to ``points[2]``). Colour is one of ``color`` (RGB),
    ``face_rgb`` ``(n_faces, 3)`` or ``point_rgb`` ``(n_points, 3)``, all in 0..1. Data
    colours should be drawn with ``lit=False`` so that shading does not shift them away
    from the colour bar.
    """

    kind: str
    points: np.ndarray
    faces: np.ndarray | None = None
    lines: list[np.ndarray] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    face_rgb: np.ndarray | None = None
    point_rgb: np.ndarray | None = None
    opacity: float = 1.0
    size: float = 3.0
    show_edges: bool = False
    lit: bool = True
    smooth: bool = False
    texture: np.ndarray | None = None


def _image_as_mesh(ly: Layer, max_side: int = 96) -> Layer:
    """An ``"image"`` layer as a mesh with a colour per point (for the matplotlib renderer)."""
    tex = np.asarray(ly.texture, dtype=np.float64)
    step = max(1, -(-max(tex.shape[:2]) // max_side))
    tex = tex[::step, ::step]
    rows, cols = tex.shape[:2]
    # texel centres, bilinear between the four corners
    u = (np.arange(cols) + 0.5) / cols
    v = (np.arange(rows) + 0.5) / rows
    uu, vv = np.meshgrid(u, v)
    c = np.asarray(ly.points, dtype=np.float64)
    w = np.stack([(1 - uu) * (1 - vv), uu * (1 - vv), uu * vv, (1 - uu) * vv], axis=-1)
    pts = (w.reshape(-1, 4) @ c).reshape(-1, 3)
    a = (np.arange(rows - 1)[:, None] * cols + np.arange(cols - 1)[None, :]).ravel()
    quads = np.stack([a, a + 1, a + cols + 1, a + cols], axis=1)
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return Layer("mesh", pts, tri, point_rgb=tex.reshape(-1, 3), opacity=ly.opacity, lit=ly.lit)


def colours(values: np.ndarray, cmap: str, clim: tuple[float, float], log_scale: bool = False):
    """Map values to RGB (``(n, 3)``, 0..1) with a matplotlib colour map; NaN -> light grey."""
    from matplotlib import colormaps
    from matplotlib.colors import LogNorm, Normalize

    v = np.asarray(values, dtype=np.float64)
    norm = LogNorm(*clim) if log_scale else Normalize(*clim)
    rgb = colormaps[cmap](norm(np.where(np.isfinite(v), v, clim[0])))[..., :3]
    rgb[~np.isfinite(v)] = 0.85
    return rgb


#: A red sphere rendered off screen with VTK alone: pyvista's import would triple the cost
#: of the probe (1.3 s instead of 4.2 s of CPU here) and proves nothing more.
_PROBE = """
import os, sys
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
import vtkmodules.vtkRenderingOpenGL2  # the OpenGL render window factories
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkFiltersSources import vtkSphereSource
from vtkmodules.vtkRenderingCore import (vtkActor, vtkPolyDataMapper, vtkRenderer,
                                         vtkRenderWindow, vtkWindowToImageFilter)
sphere = vtkSphereSource()  # kept: VTK does not own a source made inline
mapper = vtkPolyDataMapper()
mapper.SetInputConnection(sphere.GetOutputPort())
actor = vtkActor()
actor.SetMapper(mapper)
actor.GetProperty().SetColor(1, 0, 0)
ren = vtkRenderer()
ren.AddActor(actor)
ren.SetBackground(1, 1, 1)
win = vtkRenderWindow()
win.SetOffScreenRendering(1)
win.SetSize(64, 48)
win.AddRenderer(ren)
win.Render()
grab = vtkWindowToImageFilter()
grab.SetInput(win)
grab.Update()
img = vtk_to_numpy(grab.GetOutput().GetPointData().GetScalars())
sys.exit(0 if img.std() > 1 else 3)
"""


#: The probe of this process: its ``Popen`` while it runs, then its ``result``; ``pid``
#: tells a forked child that a running probe is its parent's (never waited on there).
_PROBE_RUN: dict = {}


def start_opengl_probe() -> None:
    """Start the off-screen OpenGL probe of :func:`rendering_backend` in the background.

    A build calls this early (while it meshes) so that the figure processes it forks later
    inherit the answer instead of each paying the probe's second of CPU. Idempotent.
    """
    if _PROBE_RUN.get("pid") == os.getpid():
        return
    _PROBE_RUN.clear()
    _PROBE_RUN["pid"] = os.getpid()
    env = dict(os.environ)
    env.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    try:
        _PROBE_RUN["proc"] = subprocess.Popen(
            [sys.executable, "-c", _PROBE], env=env, text=True,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )  # fmt: skip
    except OSError as exc:
        _PROBE_RUN["result"] = f"probe failed to run: {exc}"


def _probe_opengl() -> str:
    """Empty string when an off-screen OpenGL context works, else the reason.

    Runs in a child process because a broken EGL/OSMesa set-up can abort the process
    instead of raising; once per process (a forked process inherits a finished answer).
    """
    if "result" in _PROBE_RUN:
        return _PROBE_RUN["result"]
    start_opengl_probe()
    proc = _PROBE_RUN.pop("proc", None)
    if proc is not None:
        try:
            out, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired as exc:
            proc.kill()
            proc.communicate()
            _PROBE_RUN["result"] = f"probe failed to run: {exc}"
        else:
            tail = (err or out).strip().splitlines()[-3:]
            _PROBE_RUN["result"] = (
                "" if proc.returncode == 0 else f"exit code {proc.returncode}: {' | '.join(tail)}"
            )
    return _PROBE_RUN["result"]


def warm_up(failed: str = "") -> str:
    """Open this process's session plotter and draw one small scene of every layer kind.

    A process that will render (the build's figure server) calls this inside
    :func:`plotter_session` while it has nothing else to do: pyvista's import, the OpenGL
    context and the shaders of the later pictures are paid then. The picture it draws
    takes the place of :func:`rendering_backend`'s probe in this process: a failure
    (raised, not an abort of the process) sends the 3D views to matplotlib, as the probe
    would. Matplotlib's fonts are loaded too.

    Parameters
    ----------
    failed : str
        Why OpenGL is known not to work here (e.g. an earlier process died opening a
        context): no context is opened, the 3D views go to matplotlib.

    Returns
    -------
    str
        The back end the pictures of this process will use.
    """
    fig = new_figure((64, 48))
    fig.text(0.5, 0.5, "warm-up 0123456789", fontsize=9)
    fig.canvas.draw()
    why = failed
    if not why:
        tri = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]])
        faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
        layers = [
            Layer("mesh", tri, faces, opacity=0.3, smooth=True),
            Layer("mesh", tri, faces, face_rgb=np.full((4, 3), 0.5), show_edges=True),
            Layer("points", tri, point_rgb=np.full((4, 3), 0.2), size=6.0, lit=False),
            Layer("lines", tri, lines=[np.arange(4)], point_rgb=np.zeros((4, 3)), lit=False),
            Layer("labels", tri[:1], texts=["1"], size=10.0),
            Layer("image", tri[[0, 1, 3, 2]], texture=np.full((4, 4, 3), 0.5), lit=False),
        ]
        try:
            _render_pyvista([(layers, VIEWS["oblique"])], (64, 48))
        except Exception as exc:  # VTK reports context problems as assorted exceptions
            why = f"warm-up picture failed: {exc}"
    _PROBE_RUN.clear()
    _PROBE_RUN.update(pid=os.getpid(), result=why)
    if why and not failed:
        log.warning("off-screen OpenGL rendering with pyvista failed (%s); drawing 3D views "
                    "with matplotlib instead", why)  # fmt: skip
    return "matplotlib" if why else "pyvista"


def rendering_backend(backend: str = "auto") -> str:
    """Resolve ``"auto"`` to ``"pyvista"`` or ``"matplotlib"``.

    Raises
    ------
    FigureError
        ``backend="pyvista"`` without a working off-screen OpenGL context, or an unknown
        name.
    """
    if backend not in ("auto", "pyvista", "matplotlib"):
        raise FigureError(f"backend must be 'auto', 'pyvista' or 'matplotlib', got {backend!r}")
    if backend == "matplotlib":
        return backend
    why = _probe_opengl()
    if not why:
        return "pyvista"
    msg = (
        f"off-screen OpenGL rendering with pyvista failed ({why}); set "
        "VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow (GPU/EGL) or vtkOSMesaRenderWindow "
        "(software), or use backend='matplotlib'"
    )
    if backend == "pyvista":
        raise FigureError(msg)
    log.warning("%s; drawing 3D views with matplotlib instead", msg)
    return "matplotlib"


#: The plotter of this process's open :func:`plotter_session`: ``pid`` (a forked child
#: never uses its parent's OpenGL context) and ``plotter`` once the first picture made it.
_SESSION: dict = {}


@contextlib.contextmanager
def plotter_session() -> Iterator[None]:
    """Render every picture inside with one off-screen pyvista plotter, closed at the end.

    An OpenGL context and its compiled shaders cost about half a second of CPU (software
    rendering) before the first picture; the figures of a build share one. Nested
    sessions are the outer one.
    """
    if _SESSION.get("pid") == os.getpid():
        yield
        return
    _SESSION.clear()
    _SESSION["pid"] = os.getpid()
    try:
        yield
    finally:
        pl = _SESSION.pop("plotter", None)
        _SESSION.clear()
        if pl is not None:
            pl.close()


@contextlib.contextmanager
def off_screen_plotter(size: tuple[int, int]) -> Iterator:
    """An empty off-screen ``pyvista.Plotter`` of ``size`` pixels with a white background.

    The session's plotter (resized, its actors removed) inside :func:`plotter_session`,
    else a new one closed on leaving.
    """
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv  # after the variable: VTK picks its window class on import

    in_session = _SESSION.get("pid") == os.getpid()
    pl = _SESSION.get("plotter") if in_session else None
    if pl is None:
        # the off-screen context is ours to find (rendering_backend's probe): spare pyvista
        # its X server check (a failed `xset` and a test window, a tenth of a second)
        os.environ.setdefault("ALLOW_PLOTTING", "true")
        # no multisampling: pyvista's default of 8 samples doubles the cost of every
        # software-rendered picture, and the pictures are drawn at their shown size
        pl = pv.Plotter(off_screen=True, window_size=list(size))
        pl.render_window.SetMultiSamples(1)  # before the first render makes the buffers
        if in_session:
            _SESSION["plotter"] = pl
    else:
        # clear_actors keeps the light kit (clear() would remove the lights too)
        pl.renderer.clear_actors()
        pl.renderer.RemoveAllViewProps()
        pl.camera_set = False
        # the window itself: pyvista's window_size setter renders the scene once more
        pl.render_window.SetSize(*size)
    pl.set_background("white")
    try:
        yield pl
    finally:
        if not in_session:
            pl.close()


def _bounds(layers: list[Layer]) -> tuple[np.ndarray, np.ndarray]:
    pts = [ly.points for ly in layers if len(ly.points)]
    if not pts:
        raise FigureError("nothing to draw: every layer of the view is empty")
    allp = np.concatenate(pts)
    return allp.min(axis=0), allp.max(axis=0)


def _add_layers(pl, layers: list[Layer]) -> None:
    import pyvista as pv

    for ly in layers:
        if len(ly.points) == 0:
            continue
        kw: dict = {"opacity": ly.opacity, "lighting": ly.lit}
        if ly.kind == "labels":
            pl.add_point_labels(ly.points, ly.texts, font_size=max(int(ly.size), 8),
                                show_points=False, shape_opacity=0.5, always_visible=True,
                                text_color="black", shape_color="white",
                                render=False)  # fmt: skip
            continue
        if ly.kind == "image":
            quad = pv.PolyData(np.asarray(ly.points, dtype=np.float64), np.array([4, 0, 1, 2, 3]))
            quad.active_texture_coordinates = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
            # a pyvista texture reads an array as a picture, its row 0 at the top (v = 1)
            rgb = (np.clip(ly.texture, 0, 1) * 255).astype(np.uint8)[::-1]
            tex = pv.Texture(np.ascontiguousarray(rgb))
            tex.interpolate = True
            pl.add_mesh(quad, texture=tex, render=False, **kw)
            continue
        if ly.kind == "mesh":
            cells = np.hstack([np.full((len(ly.faces), 1), 3), ly.faces]).ravel()
            obj = pv.PolyData(ly.points, cells)
            kw.update(show_edges=ly.show_edges, edge_color=(0.25, 0.25, 0.25),
                      line_width=0.5, smooth_shading=ly.smooth)  # fmt: skip
        elif ly.kind == "points":
            obj = pv.PolyData(ly.points)
            kw.update(point_size=ly.size, render_points_as_spheres=True)
        elif ly.kind == "lines":
            cells = np.concatenate([np.r_[len(ln), ln] for ln in ly.lines]).astype(np.int64)
            obj = pv.PolyData(ly.points, lines=cells)
            kw.update(line_width=ly.size)
        else:
            raise FigureError(f"unknown layer kind {ly.kind!r}")
        if ly.face_rgb is not None:
            obj.cell_data["rgb"] = (np.clip(ly.face_rgb, 0, 1) * 255).astype(np.uint8)
            kw.update(scalars="rgb", rgb=True)
        elif ly.point_rgb is not None:
            obj.point_data["rgb"] = (np.clip(ly.point_rgb, 0, 1) * 255).astype(np.uint8)
            kw.update(scalars="rgb", rgb=True)
        else:  # floats: pyvista reads an all-int tuple such as (1, 0, 0) as 0..255
            kw.update(color=tuple(float(c) for c in ly.color))
        # render=False: every render is a full software pass; only the screenshot needs one
        pl.add_mesh(obj, render=False, **kw)


def _set_camera(pl, layers: list[Layer], view: View, size: tuple[int, int]) -> None:
    lo, hi = _bounds(layers)
    centre = 0.5 * (lo + hi)
    d = np.asarray(view.direction, float)
    d /= np.linalg.norm(d)
    dist = 4.0 * float(np.max(hi - lo)) + 1.0
    pl.camera_position = [tuple(centre + dist * d), tuple(centre), view.up]
    pl.enable_parallel_projection()
    # the renderer's own reset: Plotter.reset_camera renders the scene once more
    pl.renderer.reset_camera(render=False, bounds=(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]))
    # Fit the projected box exactly (reset_camera fits a bounding sphere, too loose).
    up = np.asarray(view.up, float)
    up = up - (up @ d) * d
    up /= np.linalg.norm(up)
    right = np.cross(-d, up)
    ext = hi - lo
    half_w = 0.5 * float(np.abs(right) @ ext)
    half_h = 0.5 * float(np.abs(up) @ ext)
    pl.camera.parallel_scale = 1.04 * max(half_h, half_w * size[1] / size[0], 1e-9)


def _same_layers(a: list[Layer], b: list[Layer]) -> bool:
    """The same layer objects, in the same order (layers are frozen)."""
    return len(a) == len(b) and all(x is y for x, y in zip(a, b, strict=True))


def _render_pyvista(scenes: list[tuple[list[Layer], View]], size: tuple[int, int]):
    out = []
    try:
        # one plotter (one OpenGL context) for all views: contexts are costly
        with off_screen_plotter(size) as pl:
            shown: list[Layer] = []
            for layers, view in scenes:
                # the same layers from another camera: their actors (and the geometry VTK
                # uploaded for them) are kept, only the camera moves
                if not _same_layers(layers, shown):
                    # clear_actors keeps the light kit (clear() would remove the lights too)
                    pl.renderer.clear_actors()
                    pl.renderer.RemoveAllViewProps()
                    _add_layers(pl, layers)
                    shown = list(layers)
                _set_camera(pl, layers, view, size)
                # the one render of this view (a no-op before the first screenshot, which
                # renders itself; later screenshots would return the previous picture)
                pl.render()
                out.append(np.asarray(pl.screenshot(return_img=True))[..., :3])
    except FigureError:
        raise
    except Exception as exc:  # VTK reports context problems as assorted exceptions
        raise FigureError(f"pyvista rendering failed: {exc}") from exc
    return out


def _render_matplotlib(layers: list[Layer], view: View, size: tuple[int, int]) -> np.ndarray:
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    fig = new_figure(size)
    ax = fig.add_axes((0, 0, 1, 1), projection="3d", proj_type="ortho")
    for ly in layers:
        if len(ly.points) == 0:
            continue
        if ly.kind == "image":
            ly = _image_as_mesh(ly)
        if ly.kind == "mesh":
            fc = ly.face_rgb if ly.face_rgb is not None else [ly.color]
            if ly.face_rgb is None and ly.point_rgb is not None:
                fc = ly.point_rgb[ly.faces].mean(axis=1)
            ax.add_collection3d(Poly3DCollection(
                ly.points[ly.faces], facecolors=fc, alpha=ly.opacity, linewidths=0.2,
                edgecolors=(0.25, 0.25, 0.25, 0.5) if ly.show_edges else "none"))  # fmt: skip
        elif ly.kind == "points":
            c = ly.point_rgb if ly.point_rgb is not None else [ly.color]
            ax.scatter(*ly.points.T, c=c, s=ly.size**2 / 2, alpha=ly.opacity, depthshade=False)
        elif ly.kind == "lines":
            segs = [ly.points[ln] for ln in ly.lines if len(ln) > 1]
            cols = [ly.point_rgb[ln].mean(axis=0) for ln in ly.lines if len(ln) > 1] \
                if ly.point_rgb is not None else [ly.color]  # fmt: skip
            ax.add_collection3d(Line3DCollection(segs, colors=cols, linewidths=ly.size / 2,
                                                 alpha=ly.opacity))  # fmt: skip
        elif ly.kind == "labels":
            for p, t in zip(ly.points, ly.texts, strict=True):
                ax.text(*p, t, fontsize=max(ly.size * 0.6, 6), ha="center", va="center")
    lo, hi = _bounds(layers)
    for setter, a, b in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), lo, hi, strict=True):
        setter(a, b if b > a else a + 1e-9)
    ax.set_box_aspect(tuple(np.maximum(hi - lo, 1e-9)))
    d = np.asarray(view.direction, float)
    d /= np.linalg.norm(d)
    elev = float(np.degrees(np.arcsin(np.clip(d[2], -1, 1))))
    if abs(d[2]) > 0.99:  # looking along z: orient by the requested screen-up vector
        up = np.asarray(view.up, float)
        azim = float(np.degrees(np.arctan2(-up[1], -up[0]))) if d[2] > 0 else \
            float(np.degrees(np.arctan2(up[1], up[0])))  # fmt: skip
        ax.view_init(elev=elev, azim=azim)
    else:
        ax.view_init(elev=elev, azim=float(np.degrees(np.arctan2(d[1], d[0]))))
    ax.set_axis_off()
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    return img


def render_many(
    scenes: list[tuple[list[Layer], View | str]],
    size: tuple[int, int] = (600, 600),
    backend: str = "auto",
) -> list[np.ndarray]:
    """Render several ``(layers, view)`` scenes at one size; see :func:`render`."""
    resolved = []
    for layers, view in scenes:
        if isinstance(view, str):
            if view not in VIEWS:
                raise FigureError(f"unknown view {view!r}; choose one of {', '.join(VIEWS)}")
            view = VIEWS[view]
        resolved.append((layers, view))
    if rendering_backend(backend) == "pyvista":
        return _render_pyvista(resolved, size)
    return [_render_matplotlib(layers, view, size) for layers, view in resolved]


def render(
    layers: list[Layer], view: View | str, size: tuple[int, int] = (600, 600), backend: str = "auto"
) -> np.ndarray:
    """Render ``layers`` from a fixed view to an RGB image ``(height, width, 3)`` uint8.

    Parameters
    ----------
    layers : list of Layer
        Points in RAS millimetres.
    view : View or str
        One of :data:`VIEWS` or its name.
    size : (int, int)
        Width and height in pixels.
    backend : {"auto", "pyvista", "matplotlib"}
        See :func:`rendering_backend`.

    Raises
    ------
    FigureError
        Nothing to draw, unknown view, or no OpenGL context with ``backend="pyvista"``.
    """
    return render_many([(layers, view)], size, backend)[0]
