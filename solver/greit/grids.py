"""GREIT image grids: pixels at a plane (``mk_pixel_slice``), voxels (``mk_voxel_volume``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.errors import ModelError
from solver.greit.planes import check_3d, electrode_plane
from solver.greit.section import in_triangles, plane_section
from solver.model import ForwardModel

__all__ = ["PixelGrid", "VoxelGrid", "pixel_grid", "voxel_grid"]


@dataclass(frozen=True, eq=False)
class PixelGrid:
    """The GREIT image grid at one plane (EIDORS ``rec_model`` of ``mk_pixel_slice``).

    Attributes
    ----------
    x_edges, y_edges : ndarray of shape (nx + 1,), (ny + 1,)
        Pixel boundaries, model units.
    level : float
        Height z of the plane.
    inside : ndarray of bool, shape (nx * ny,)
        Pixels kept (centre inside the model's section), x fastest (EIDORS order).
    """

    x_edges: np.ndarray
    y_edges: np.ndarray
    level: float
    inside: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """``(nx, ny)``."""
        return self.x_edges.size - 1, self.y_edges.size - 1

    @property
    def n_pixels(self) -> int:
        """Number of pixels kept (rows of the reconstruction matrix)."""
        return int(self.inside.sum())

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x_edges, y_edges)``."""
        return self.x_edges, self.y_edges

    @property
    def cell_sizes(self) -> np.ndarray:
        """Area of every kept pixel (the noise figure's weights)."""
        return self.areas

    def _ij(self) -> tuple[np.ndarray, np.ndarray]:
        nx = self.shape[0]
        k = np.flatnonzero(self.inside)
        return k % nx, k // nx

    @property
    def centres(self) -> np.ndarray:
        """Centres of the kept pixels, shape (n_pixels, 2)."""
        i, j = self._ij()
        xc = self.x_edges[:-1] + 0.5 * np.diff(self.x_edges)
        yc = self.y_edges[:-1] + 0.5 * np.diff(self.y_edges)
        return np.column_stack([xc[i], yc[j]])

    @property
    def bounds(self) -> np.ndarray:
        """``[xmin, xmax, ymin, ymax]`` of every kept pixel, shape (n_pixels, 4)."""
        i, j = self._ij()
        x, y = self.x_edges, self.y_edges
        return np.column_stack([x[i], x[i + 1], y[j], y[j + 1]])

    @property
    def areas(self) -> np.ndarray:
        """Area of every kept pixel, shape (n_pixels,)."""
        b = self.bounds
        return (b[:, 1] - b[:, 0]) * (b[:, 3] - b[:, 2])

    def image(self, values: np.ndarray) -> np.ndarray:
        """Pixel values as images in EIDORS's ``calc_slices`` layout.

        Parameters
        ----------
        values : ndarray of shape (n_pixels,) or (n_pixels, n_frames)

        Returns
        -------
        ndarray of shape (ny, nx) or (ny, nx, n_frames)
            Row 0 is the largest y (medical orientation, EIDORS flips ``y_pts``); NaN
            outside the model.
        """
        v = np.asarray(values)
        if v.shape[0] != self.n_pixels:
            raise ModelError(f"{v.shape[0]} pixel values for a grid of {self.n_pixels} pixels")
        nx, ny = self.shape
        frames = v.reshape(self.n_pixels, -1)
        out = np.full((nx * ny, frames.shape[1]), np.nan, dtype=np.result_type(v, float))
        out[self.inside] = frames
        out = out.reshape(ny, nx, -1)[::-1]
        return out[:, :, 0] if v.ndim == 1 else out


@dataclass(frozen=True, eq=False)
class VoxelGrid:
    """A 3D GREIT voxel grid (EIDORS ``mk_voxel_volume``'s ``rec_model``).

    Attributes
    ----------
    x_edges, y_edges, z_edges : ndarray
        Voxel boundaries, model units.
    inside : ndarray of bool, shape (nx * ny * nz,)
        Voxels kept (centre inside the mesh), x fastest, then y, then z.
    """

    x_edges: np.ndarray
    y_edges: np.ndarray
    z_edges: np.ndarray
    inside: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(nx, ny, nz)``."""
        return self.x_edges.size - 1, self.y_edges.size - 1, self.z_edges.size - 1

    @property
    def n_pixels(self) -> int:
        """Number of voxels kept (rows of the reconstruction matrix)."""
        return int(self.inside.sum())

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x_edges, y_edges, z_edges)``."""
        return self.x_edges, self.y_edges, self.z_edges

    @property
    def level(self) -> float:
        """Middle height of the grid."""
        return float(0.5 * (self.z_edges[0] + self.z_edges[-1]))

    def layer_of(self, z: float) -> int:
        """Index of the voxel layer holding height ``z`` (clipped to the grid)."""
        k = int(np.searchsorted(self.z_edges, z, side="right")) - 1
        return min(max(k, 0), self.shape[2] - 1)

    def _ijk(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nx, ny, _ = self.shape
        k = np.flatnonzero(self.inside)
        return k % nx, (k // nx) % ny, k // (nx * ny)

    @property
    def centres(self) -> np.ndarray:
        """Centres of the kept voxels, shape (n_pixels, 3)."""
        idx = self._ijk()
        return np.column_stack(
            [(e[:-1] + 0.5 * np.diff(e))[i] for e, i in zip(self.edges, idx, strict=True)]
        )

    @property
    def bounds(self) -> np.ndarray:
        """``[xmin, xmax, ymin, ymax, zmin, zmax]`` of every kept voxel, (n_pixels, 6)."""
        cols = []
        for e, i in zip(self.edges, self._ijk(), strict=True):
            cols += [e[i], e[i + 1]]
        return np.column_stack(cols)

    @property
    def cell_sizes(self) -> np.ndarray:
        """Volume of every kept voxel (the noise figure's weights)."""
        b = self.bounds
        return (b[:, 1] - b[:, 0]) * (b[:, 3] - b[:, 2]) * (b[:, 5] - b[:, 4])

    def image(self, values: np.ndarray) -> np.ndarray:
        """Voxel values as stacked images, shape (ny, nx, nz[, n_frames]).

        Row 0 is the largest y (medical orientation), layer 0 the lowest z; NaN outside.
        """
        v = np.asarray(values)
        if v.shape[0] != self.n_pixels:
            raise ModelError(f"{v.shape[0]} voxel values for a grid of {self.n_pixels} voxels")
        nx, ny, nz = self.shape
        frames = v.reshape(self.n_pixels, -1)
        out = np.full((nx * ny * nz, frames.shape[1]), np.nan, dtype=np.result_type(v, float))
        out[self.inside] = frames
        out = out.reshape(nz, ny, nx, -1).transpose(1, 2, 0, 3)[::-1]
        return out[..., 0] if v.ndim == 1 else out


def voxel_grid(
    model: ForwardModel, z_edges: np.ndarray, imgsz: tuple[int, int] = (32, 32)
) -> VoxelGrid:
    """A voxel grid over the model's x, y extent and the given z layers.

    Parameters
    ----------
    model : ForwardModel
    z_edges : ndarray of shape (nz + 1,)
        Layer boundaries, increasing, inside the model's z range.
    imgsz : (int, int)
        Voxels in x and y.

    Returns
    -------
    VoxelGrid
        Voxels whose centre lies inside the mesh.
    """
    check_3d(model)
    z = np.asarray(z_edges, dtype=float).ravel()
    if z.size < 2 or np.any(np.diff(z) <= 0):
        raise ModelError(f"GREIT z_edges must increase and hold >= 2 values, got {z.tolist()}")
    lo, hi = model.nodes.min(axis=0), model.nodes.max(axis=0)
    if z[0] < lo[2] or z[-1] > hi[2]:
        raise ModelError(
            f"GREIT z_edges {z[0]:g}..{z[-1]:g} leave the model (z {lo[2]:g}..{hi[2]:g})"
        )
    nx, ny = imgsz
    xg = np.linspace(lo[0], hi[0], nx + 1)
    yg = np.linspace(lo[1], hi[1], ny + 1)
    cx, cy = np.meshgrid(xg[:-1] + 0.5 * np.diff(xg), yg[:-1] + 0.5 * np.diff(yg))
    p = np.column_stack([cx.ravel(), cy.ravel()])
    inside = []
    for zc in z[:-1] + 0.5 * np.diff(z):
        _, tris = plane_section(model.nodes, model.elems, float(zc))
        inside.append(in_triangles(p, tris))
    keep = np.concatenate(inside)
    if not keep.any():
        raise ModelError("no voxel centre of the GREIT grid lies inside the model")
    return VoxelGrid(xg, yg, z, keep)


def pixel_grid(
    model: ForwardModel,
    level: float | None = None,
    imgsz: tuple[int, int] = (32, 32),
    square_pixels: bool = False,
) -> PixelGrid:
    """The image grid of ``mk_pixel_slice`` at height ``level``.

    Parameters
    ----------
    model : ForwardModel
        3D model.
    level : float, optional
        Plane height; default the mean electrode height (``mk_GREIT_model``'s
        ``target_plane``).
    imgsz : (int, int)
        Pixels in x and y.
    square_pixels : bool
        Widen the shorter side so that pixels are square.

    Returns
    -------
    PixelGrid

    Raises
    ------
    ModelError
        2D model, or the plane misses the mesh.
    """
    check_3d(model)
    z = electrode_plane(model) if level is None else float(level)
    pts, tris = plane_section(model.nodes, model.elems, z)
    if pts.shape[0] == 0:
        lo, hi = model.nodes[:, 2].min(), model.nodes[:, 2].max()
        raise ModelError(f"the plane z = {z:g} misses the model (z from {lo:g} to {hi:g})")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    nx, ny = imgsz
    if square_pixels:
        size = hi - lo
        mdl_ar, img_ar = size[0] / size[1], nx / ny
        if mdl_ar < img_ar:
            delta = (size[1] * img_ar - size[0]) / 2
            lo[0], hi[0] = lo[0] - delta, hi[0] + delta
        elif mdl_ar > img_ar:
            delta = (size[0] / img_ar - size[1]) / 2
            lo[1], hi[1] = lo[1] - delta, hi[1] + delta
    xg = np.linspace(lo[0], hi[0], nx + 1)
    yg = np.linspace(lo[1], hi[1], ny + 1)
    xc = xg[:-1] + 0.5 * np.diff(xg)
    yc = yg[:-1] + 0.5 * np.diff(yg)
    cx, cy = np.meshgrid(xc, yc, indexing="xy")  # x fastest when raveled
    inside = in_triangles(np.column_stack([cx.ravel(), cy.ravel()]), tris)
    if not inside.any():
        raise ModelError(f"no pixel centre of the {nx} x {ny} grid lies inside the model")
    return PixelGrid(xg, yg, z, inside)
