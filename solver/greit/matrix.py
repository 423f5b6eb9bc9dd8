"""The GREIT reconstruction matrix and model (EIDORS ``calc_GREIT_RM``, ``mk_GREIT_model``)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from solver.checks import check_finite_array
from solver.errors import ModelError
from solver.greit.desired import desired_images
from solver.greit.grids import PixelGrid, VoxelGrid, pixel_grid, voxel_grid
from solver.greit.noise import choose_weight, noise_figure
from solver.greit.options import GreitOptions
from solver.greit.planes import check_3d, electrode_plane, half_widths
from solver.greit.targets import training_targets
from solver.greit.training import difference_data, simulate_kept
from solver.linearise import select_measurements
from solver.model import ForwardModel

log = logging.getLogger(__name__)

__all__ = ["GreitModel", "greit_matrix", "greit_model"]


def greit_matrix(y: np.ndarray, d: sp.spmatrix | np.ndarray, weight: float) -> np.ndarray:
    """``RM = D Y^T (Y Y^T + (weight mean|Y|)^2 I)^-1`` (EIDORS ``calc_GREIT_RM``).

    Parameters
    ----------
    y : ndarray of shape (n_meas, n_targets)
        Difference data of the training targets.
    d : sparse matrix or ndarray of shape (n_pixels, n_targets)
        Their desired images.
    weight : float
        Noise weighting.

    Returns
    -------
    ndarray of shape (n_pixels, n_meas)
    """
    lam = weight * np.mean(np.abs(y))
    m = y @ y.T + lam**2 * np.eye(y.shape[0])
    pjt = np.asarray(d @ y.T)
    # M is symmetric positive definite: RM = PJt M^-1 = (M^-1 PJt^T)^T
    return sla.solve(m, pjt.T, assume_a="pos").T


@dataclass(frozen=True, eq=False)
class GreitModel:
    """A GREIT reconstruction (the EIDORS ``inv_model`` with ``solve_use_matrix``).

    Attributes
    ----------
    rm : ndarray of shape (n_pixels, n_meas)
        Reconstruction matrix (``solve_use_matrix.RM``).
    grid : PixelGrid or VoxelGrid
        Image grid; ``grid.image(rm @ dv)`` gives EIDORS-layout images.
    model : ForwardModel
        Forward model it was trained on.
    weight : float
        Noise weighting used (EIDORS ``hyperparameter.value``).
    noise_figure : float
        Noise figure of the central target with this weight.
    targets : ndarray of shape (4, n)
        Training targets used (``x, y, z, r``).
    vh : ndarray of shape (n_meas,)
        Reference data of the training.
    options : GreitOptions
    seconds : float
        Build time.
    """

    rm: np.ndarray
    grid: PixelGrid | VoxelGrid
    model: ForwardModel
    weight: float
    noise_figure: float
    targets: np.ndarray
    vh: np.ndarray
    options: GreitOptions
    seconds: float = 0.0

    def solve(self, v_ref: np.ndarray, v_data: np.ndarray) -> np.ndarray:
        """Pixel values ``RM dv`` of difference frames, shape (n_pixels, n_frames).

        ``v_ref`` is one reference (vector) or one per frame; ``v_data`` a vector or
        ``(n_meas, n_frames)``; either may hold the full set before ``meas_select``.
        """
        fm = self.model
        ref = np.asarray(v_ref)
        dat = np.asarray(v_data)
        ref = select_measurements(fm, ref[:, None] if ref.ndim == 1 else ref, "v_ref")
        dat = select_measurements(fm, dat[:, None] if dat.ndim == 1 else dat, "v_data")
        check_finite_array(ref, "v_ref (reference data)")
        check_finite_array(dat, "v_data (data)")
        if fm.normalize_measurements and np.any(ref == 0):
            raise ModelError("v_ref has zero measurements: normalised differences are undefined")
        dv = dat / ref - 1.0 if fm.normalize_measurements else dat - ref
        return self.rm @ dv

    def images(self, v_ref: np.ndarray, v_data: np.ndarray) -> np.ndarray:
        """:meth:`solve` as images in EIDORS's pixel layout, shape (ny, nx, n_frames)."""
        return self.grid.image(self.solve(v_ref, v_data))


def _nf_target(model: ForwardModel, level: float, target_size: float) -> np.ndarray:
    ext = model.nodes[:, :2].max(axis=0) - model.nodes[:, :2].min(axis=0)
    ctr = model.nodes.mean(axis=0)
    return np.array([[ctr[0]], [ctr[1]], [level], [target_size * 0.5 * ext.max()]])


def greit_model(model: ForwardModel, options: GreitOptions | None = None) -> GreitModel:
    """Build a GREIT reconstruction matrix for ``model`` (EIDORS ``mk_GREIT_model``).

    Parameters
    ----------
    model : ForwardModel
        3D model with electrodes and stimulation; ``normalize_measurements`` selects
        normalised difference imaging as in EIDORS.
    options : GreitOptions, optional
        Defaults: 32 x 32 pixels, about 1000 targets of size 0.05 at the electrode plane,
        radius 0.2, noise figure 0.5.

    Returns
    -------
    GreitModel

    Raises
    ------
    ModelError
        2D model, no electrodes, targets outside the mesh, or an unreachable noise figure.

    Examples
    --------
    >>> from solver.examples import box_ring_model
    >>> g = greit_model(box_ring_model(), GreitOptions(imgsz=(8, 8), n_sim=50))
    >>> g.rm.shape[0] == g.grid.n_pixels, round(g.noise_figure, 2)
    (True, 0.5)
    """
    opt = options or GreitOptions()
    check_3d(model)
    t0 = time.perf_counter()
    level = electrode_plane(model) if opt.target_plane is None else float(opt.target_plane)
    zlo, zhi = model.nodes[:, 2].min(), model.nodes[:, 2].max()
    if not zlo <= level <= zhi:
        raise ModelError(
            f"GREIT target plane z = {level:g} is outside the model (z {zlo:g}..{zhi:g})"
        )
    _, maxx, maxy = half_widths(model)
    targets = opt.targets
    if opt.z_edges is not None:
        grid: PixelGrid | VoxelGrid = voxel_grid(model, opt.z_edges, opt.imgsz)
        if targets is None:  # GREIT3D_distribution: the voxel centres
            targets = grid.centres.T
    else:
        grid = pixel_grid(model, level, opt.imgsz, opt.square_pixels)
    if targets is not None:
        r = opt.target_size * ((maxx + maxy) / 2)
        xyzr = np.vstack([targets, np.full((1, targets.shape[1]), r)])
    else:
        xyzr = training_targets(model, opt.n_sim, opt.target_size, level, opt.region)
    # the noise-figure target rides along: one factorisation for all simulations
    both = np.hstack([xyzr, _nf_target(model, level, opt.target_size)])
    vh, vi, keep = simulate_kept(model, both, opt.background)
    if not keep[-1]:
        raise ModelError("the GREIT noise-figure target lies outside the mesh")
    vi, vi_nf, xyzr = vi[:, :-1], vi[:, -1], both[:, :-1][:, keep[:-1]]
    if xyzr.shape[1] == 0:
        raise ModelError("every GREIT training target lies outside the mesh")
    normalize = bool(model.normalize_measurements)
    y = difference_data(vh, vi, normalize)
    d = desired_images(grid, xyzr, opt.radius)
    if opt.noise_figure is not None:
        weight, _ = choose_weight(y, d, vh, vi_nf, normalize, grid.cell_sizes, opt.noise_figure)
    else:
        weight = float(opt.weight)
    rm = greit_matrix(y, d, weight)
    nf = noise_figure(rm, vh, vi_nf, normalize, grid.cell_sizes)
    if not np.all(np.isfinite(rm)):
        raise ModelError("the GREIT matrix is not finite (degenerate training data)")
    seconds = time.perf_counter() - t0
    log.info(
        "GREIT %d pixels x %d meas from %d targets: weight %.4g, NF %.3f, %.2f s",
        rm.shape[0],
        rm.shape[1],
        xyzr.shape[1],
        weight,
        nf,
        seconds,
    )
    return GreitModel(rm, grid, model, weight, nf, xyzr, vh, opt, seconds)
