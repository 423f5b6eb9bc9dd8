"""Current-density streamlines between two electrodes over a CT slice (cf. Fig. 9c, d).

Streamlines are traced by VTK (``vtkStreamTracer`` through pyvista; no OpenGL needed)
through the per-element current density averaged to the nodes, from seeds just inside
the source electrode, forward along ``J``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from eidors_bridge.figures._compose import ColourBar, Panel, compose, panel_pixels
from eidors_bridge.figures._meshdata import (
    MeshData,
    electrode_frames,
    mesh_data,
)
from eidors_bridge.figures._output import FigureError
from eidors_bridge.figures._scene import VIEWS, Layer, colours, render_many
from eidors_bridge.figures._style import CT_WINDOW, MAGNITUDE_CMAP
from eidors_bridge.figures.forward_mesh import skin_layer
from eidors_bridge.figures.sensitivity import electrode_layers
from meshgen.types import TetMesh, Volume
from solver.model import ForwardModel

__all__ = ["ct_slice_layer", "plot_current_streamlines", "trace_streamlines"]


def _seeds(md: MeshData, electrode: int, n_seeds: int) -> tuple[np.ndarray, np.ndarray]:
    """Points just inside the electrode, on segments from its faces to their tets' centroids,
    and the tet each lies in."""
    ef = md.electrodes[electrode]
    own = md.face_owners(ef)
    ok = own >= 0
    if not ok.any():
        raise FigureError(f"electrode {electrode + 1} has no faces on the mesh boundary")
    p = md.nodes[ef[ok]]  # (f, 3, 3)
    inner = md.centroids[own[ok]]  # (f, 3)
    # Per face: its centroid and the midpoints towards each vertex, moved a third of the
    # way to the owning tet's centroid (so every seed lies inside that tet).
    fc = p.mean(axis=1)
    on_face = np.concatenate([fc[:, None], 0.5 * (p + fc[:, None])], axis=1)  # (f, 4, 3)
    pts = (on_face + (inner[:, None] - fc[:, None]) / 3.0).reshape(-1, 3)
    tets = np.repeat(own[ok], 4)
    if pts.shape[0] > n_seeds:
        pick = np.random.default_rng(0).choice(pts.shape[0], n_seeds, replace=False)
        pts, tets = pts[pick], tets[pick]
    return pts, tets


def trace_streamlines(
    md: MeshData, current_density: np.ndarray, source: int, n_seeds: int = 80
) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """Streamlines of ``J`` from the source electrode.

    Parameters
    ----------
    md : MeshData
    current_density : ndarray of shape (n_elems, 3)
        A/m^2.
    source : int
        0-based electrode index.
    n_seeds : int

    Returns
    -------
    points : ndarray of shape (p, 3)
        Millimetres.
    lines : list of ndarray
        Point indices of each streamline.
    speed : ndarray of shape (p,)
        ``|J|`` at the points, A/m^2.
    """
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    nodes = md.nodes * 1000.0
    cells = np.hstack([np.full((md.elems.shape[0], 1), 4), md.elems]).ravel()
    grid = pv.UnstructuredGrid(cells, np.full(md.elems.shape[0], pv.CellType.TETRA), nodes)
    grid.cell_data["J"] = current_density
    grid = grid.cell_data_to_point_data()
    seeds = pv.PolyData(_seeds(md, source, n_seeds)[0] * 1000.0)
    extent = float(np.ptp(nodes, axis=0).max())
    out = grid.streamlines_from_source(
        seeds, vectors="J", integration_direction="forward", max_length=3.0 * extent,
        initial_step_length=0.2, max_step_length=0.5, max_steps=4000,
        compute_vorticity=False,
    )  # fmt: skip
    pts = np.asarray(out.points, dtype=np.float64)
    raw = np.asarray(out.lines, dtype=np.int64)
    lines = []
    i = 0
    while i < raw.size:  # VTK's flat [n, ids..., n, ids...] layout; a few dozen lines
        n = int(raw[i])
        if n > 1:
            lines.append(raw[i + 1 : i + 1 + n])
        i += n + 1
    speed = np.linalg.norm(np.asarray(out.point_data["J"]), axis=1) if pts.size else np.zeros(0)
    return pts, lines, speed


def ct_slice_layer(
    ct: Volume,
    z_mm: float,
    bounds_mm: tuple[np.ndarray, np.ndarray],
    window: tuple[float, float] = CT_WINDOW,
    max_pixels: int = 512,
) -> Layer:
    """The axial CT slice nearest ``z_mm`` as a grey picture on a rectangle (RAS mm).

    Cropped to ``bounds_mm`` (x-y lower and upper corner) and subsampled to at most
    ``max_pixels`` per side; an ``"image"`` layer (one textured quadrilateral: a mesh
    with a vertex per voxel cost more to render than the rest of the figure).
    """
    aff = ct.affine
    z = aff[2, 3] + aff[2, 2] * np.arange(ct.shape[2])
    k = int(np.argmin(np.abs(z - z_mm)))
    x = aff[0, 3] + aff[0, 0] * np.arange(ct.shape[0])
    y = aff[1, 3] + aff[1, 1] * np.arange(ct.shape[1])
    lo, hi = bounds_mm
    ix = np.flatnonzero((x >= lo[0]) & (x <= hi[0]))
    iy = np.flatnonzero((y >= lo[1]) & (y <= hi[1]))
    if ix.size < 2 or iy.size < 2:
        raise FigureError("the CT does not cover the mesh in x-y; are both in the same RAS frame?")
    ix = ix[:: max(1, -(-ix.size // max_pixels))]
    iy = iy[:: max(1, -(-iy.size // max_pixels))]
    hu = np.asarray(ct.data[np.ix_(ix, iy, [k])], dtype=np.float64)[:, :, 0]
    # rows along y, columns along x; the corners half a sample beyond the outer centres
    rgb = colours(hu.T.ravel(), "gray", window).reshape(iy.size, ix.size, 3)
    dx = 0.5 * (x[ix[-1]] - x[ix[0]]) / (ix.size - 1)
    dy = 0.5 * (y[iy[-1]] - y[iy[0]]) / (iy.size - 1)
    x0, x1 = x[ix[0]] - dx, x[ix[-1]] + dx
    y0, y1 = y[iy[0]] - dy, y[iy[-1]] + dy
    corners = np.array([[x0, y0, z[k]], [x1, y0, z[k]], [x1, y1, z[k]], [x0, y1, z[k]]])
    return Layer("image", corners, texture=rgb, lit=False)


def plot_current_streamlines(
    mesh: TetMesh | ForwardModel,
    current_density: np.ndarray,
    path: str | os.PathLike,
    *,
    source: int,
    sink: int,
    ct: Volume | None = None,
    z_slice: float | None = None,
    n_seeds: int = 80,
    size: tuple[int, int] = (1400, 650),
    backend: str = "auto",
) -> Path:
    """Streamlines of the current density from ``source`` to ``sink``, side and dorsal views.

    Parameters
    ----------
    mesh : TetMesh or ForwardModel
        Metres.
    current_density : ndarray of shape (n_elems, 3)
        Per-element ``J`` in A/m^2 for the pattern driving ``source`` -> ``sink`` (e.g.
        ``ForwardResult.current_density()[:, :, k]``).
    path : path-like
        Output PNG, written atomically.
    source, sink : int
        0-based electrode indices (labelled 1-based).
    ct : Volume, optional
        CT in HU in the mesh's RAS frame (mm); its axial slice at ``z_slice`` is drawn.
    z_slice : float, optional
        Height of the CT slice in metres; default the mean height of the two electrodes.
    n_seeds : int
        Number of streamline seeds at the source.
    size : (int, int)
    backend : {"auto", "pyvista", "matplotlib"}

    Returns
    -------
    Path

    Raises
    ------
    FigureError
        Wrong array shape, bad electrode index, no streamline traced.
    """
    md = mesh_data(mesh)
    j = np.asarray(current_density, dtype=np.float64)
    if j.shape != (md.elems.shape[0], 3):
        raise FigureError(f"current density must be (n_elems, 3) = ({md.elems.shape[0]}, 3), "
                          f"got {j.shape}")  # fmt: skip
    n_el = len(md.electrodes)
    for name, e in (("source", source), ("sink", sink)):
        if not 0 <= e < n_el or md.electrodes[e].size == 0:
            raise FigureError(f"{name} electrode {e} is not a 0-based index of an electrode "
                              f"with faces (0..{n_el - 1})")  # fmt: skip
    _, normals, _ = electrode_frames(md)
    # J is constant per tet and every seed lies in a known tet: no point location needed
    _, near = _seeds(md, source, 200)
    j_in = np.nan_to_num(j)[near]
    if float(np.nanmean(j_in @ normals[source])) > 0:
        raise FigureError(f"the current leaves the body at electrode {source + 1}, so it is the "
                          f"sink: swap source and sink (source={sink}, sink={source})")  # fmt: skip
    pts, lines, speed = trace_streamlines(md, np.nan_to_num(j), source, n_seeds)
    if not lines:
        raise FigureError("no streamline could be traced from the source electrode; is the "
                          "current density zero there?")  # fmt: skip
    pos = speed[speed > 0]
    lo = float(np.percentile(pos, 2)) if pos.size else 1e-3
    hi = float(np.percentile(pos, 99.5)) if pos.size else 1.0
    clim = (lo, max(hi, lo * 10))
    stream = Layer(
        "lines",
        pts,
        lines=lines,
        size=2.5,
        point_rgb=colours(np.clip(speed, *clim), MAGNITUDE_CMAP, clim, log_scale=True),
        lit=False,
    )
    layers = [skin_layer(md, 0.1), stream,
              *electrode_layers(md, [source, sink], [f"source {source + 1}", f"sink {sink + 1}"],
                                ((0.85, 0.1, 0.1), (0.1, 0.2, 0.85)))]  # fmt: skip
    if ct is not None:
        centres, _, _ = electrode_frames(md)
        zc = float(np.mean(centres[[source, sink], 2])) if z_slice is None else float(z_slice)
        lo, hi = md.nodes.min(axis=0) * 1000.0, md.nodes.max(axis=0) * 1000.0
        layers.insert(0, ct_slice_layer(ct, zc * 1000.0, (lo - 10.0, hi + 10.0)))
    px = panel_pixels(size, 2, bar_columns=1)
    bar = ColourBar(MAGNITUDE_CMAP, clim, "|J| [A/m²]", log_scale=True)
    imgs = render_many([(layers, "left_oblique"), (layers, "posterior_oblique")], px, backend)
    panels = [
        Panel(f"(a) {VIEWS['left_oblique'].caption}", imgs[0]),
        Panel(f"(b) {VIEWS['posterior_oblique'].caption}", imgs[1], colourbar=bar),
    ]
    title = f"Current streamlines, electrode {source + 1} -> {sink + 1} ({len(lines)} lines)"
    return compose(panels, path, size, title=title, ncols=2, layout="fixed")
