"""Heights of the GREIT image planes: electrode plane, belts, voxel layers over the belts."""

from __future__ import annotations

import numpy as np

from solver.errors import ModelError
from solver.model import ForwardModel

__all__ = ["belt_planes", "belt_z_edges", "check_3d", "electrode_plane", "half_widths"]


def belt_z_edges(model: ForwardModel, n_layers: int) -> np.ndarray:
    """``n_layers`` voxel layers spanning the belts (half a belt spacing beyond each end).

    With a single belt the layers span 20 % of the model height around it.
    """
    planes = belt_planes(model)
    lo, hi = model.nodes[:, 2].min(), model.nodes[:, 2].max()
    pad = 0.5 * (planes[-1] - planes[0]) / (len(planes) - 1) if len(planes) > 1 else 0.1 * (hi - lo)
    return np.linspace(max(lo, planes[0] - pad), min(hi, planes[-1] + pad), int(n_layers) + 1)


def electrode_plane(model: ForwardModel) -> float:
    """Mean height of the electrode centres (EIDORS ``mk_GREIT_model``'s ``target_plane``)."""
    if model.n_elec == 0:
        raise ModelError("GREIT needs electrodes to place the image plane")
    return float(np.mean([model.nodes[e.nodes].mean(axis=0)[2] for e in model.electrodes]))


def belt_planes(model: ForwardModel) -> list[float]:
    """Heights of the electrode belts: mean z of each cluster of electrode centres.

    Electrodes whose centres are within 10 % of the model height of the next one (in z)
    belong to the same belt.

    Parameters
    ----------
    model : ForwardModel

    Returns
    -------
    list of float
        One height per belt, from the lowest.

    Examples
    --------
    >>> from solver.examples import box_ring_model
    >>> [round(z, 3) for z in belt_planes(box_ring_model())]
    [0.25]
    """
    if model.n_elec == 0:
        raise ModelError("GREIT needs electrodes to place the image plane")
    z = np.sort([model.nodes[e.nodes].mean(axis=0)[2] for e in model.electrodes])
    gap = 0.1 * float(np.ptp(model.nodes[:, 2]))
    groups = np.split(z, np.flatnonzero(np.diff(z) > gap) + 1)
    return [float(g.mean()) for g in groups]


def check_3d(model: ForwardModel) -> None:
    """Refuse a model that is not 3D (:class:`ModelError`)."""
    if model.dim != 3:
        raise ModelError(f"GREIT here needs a 3D tetrahedral model, got a {model.dim}D one")


def half_widths(model: ForwardModel) -> tuple[np.ndarray, float, float]:
    """Node centroid and the largest distances from it in x and y (EIDORS ``maxx, maxy``)."""
    ctr = model.nodes.mean(axis=0)
    maxx = float(np.abs(model.nodes[:, 0] - ctr[0]).max())
    maxy = float(np.abs(model.nodes[:, 1] - ctr[1]).max())
    return ctr, maxx, maxy
