"""Options of a GREIT reconstruction, named and defaulted as EIDORS ``mk_GREIT_model``'s."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from solver.checks import check_finite_array, check_number
from solver.errors import ModelError

__all__ = ["GreitOptions"]


@dataclass(frozen=True)
class GreitOptions:
    """Options of :func:`greit_model`, named and defaulted as ``mk_GREIT_model``'s.

    Attributes
    ----------
    radius : float
        Radius of the desired image of a target, as a fraction of the half-width of the
        image grid (EIDORS ``radius``; 0.2 recommended for 16 electrodes).
    noise_figure : float or None
        Noise figure to reach by choosing the weight (EIDORS default 0.5); ``None`` uses
        ``weight`` as given.
    weight : float or None
        Noise weighting ``w``; required when ``noise_figure`` is ``None``.
    imgsz : (int, int)
        Pixels in x and y.
    square_pixels : bool
        Widen the grid in one direction so that pixels are square.
    n_sim : int
        Approximate number of training targets (EIDORS ``Nsim``).
    target_size : float
        Training sphere radius as a fraction of the mean model half-width in x and y.
    target_plane : float or None
        Height of the image plane and of the targets; ``None``: mean electrode height.
    targets : ndarray of shape (3, n) or None
        Explicit target centres (EIDORS ``opt.distr`` as a matrix); overrides ``n_sim``.
    region : str or None
        Place the grid targets only inside this region of the model (e.g. ``"lungs"``).
    background : float
        Conductivity about which the data are linearised, S/m.
    z_edges : ndarray or None
        Voxel layer boundaries: a 3D voxel grid (EIDORS GREIT3D, ``mk_voxel_volume``) with
        targets at the voxel centres (``GREIT3D_distribution``) instead of a pixel plane;
        see :func:`belt_z_edges`.
    """

    radius: float = 0.2
    noise_figure: float | None = 0.5
    weight: float | None = None
    imgsz: tuple[int, int] = (32, 32)
    square_pixels: bool = False
    n_sim: int = 1000
    target_size: float = 0.05
    target_plane: float | None = None
    targets: np.ndarray | None = field(default=None, compare=False)
    region: str | None = None
    background: float = 1.0
    z_edges: np.ndarray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        check_number(self.radius, "GREIT radius", gt=0)
        if self.noise_figure is None and self.weight is None:
            raise ModelError("GREIT needs a noise_figure to reach or an explicit weight")
        if self.noise_figure is not None:
            check_number(self.noise_figure, "GREIT noise figure", gt=0)
        if self.weight is not None:
            check_number(self.weight, "GREIT weight", gt=0)
        nx, ny = (int(v) for v in self.imgsz)
        if nx < 2 or ny < 2:
            raise ModelError(f"GREIT imgsz {self.imgsz} needs at least 2 x 2 pixels")
        object.__setattr__(self, "imgsz", (nx, ny))
        check_number(self.n_sim, "GREIT n_sim", ge=1)
        check_number(self.target_size, "GREIT target_size", gt=0, lt=1)
        check_number(self.background, "GREIT background conductivity", gt=0, unit="S/m")
        if self.targets is not None:
            t = np.asarray(self.targets, dtype=float)
            if t.ndim != 2 or t.shape[0] != 3 or t.shape[1] == 0:
                raise ModelError(f"GREIT targets must have shape (3, n), got {t.shape}")
            check_finite_array(t, "GREIT targets")
            object.__setattr__(self, "targets", t)
        if self.z_edges is not None:
            z = np.asarray(self.z_edges, dtype=float).ravel()
            check_finite_array(z, "GREIT z_edges")
            object.__setattr__(self, "z_edges", z)
