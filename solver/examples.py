"""Small synthetic models for tests, doctests and examples (no data files needed)."""

from __future__ import annotations

import itertools

import numpy as np

from solver.model import Electrode, ForwardModel, boundary_faces
from solver.stim import mk_stim_patterns, stim_meas_list

__all__ = ["box_ring_model", "cube_resistor", "grid_mesh"]


def grid_mesh(*axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Structured simplex mesh on a tensor grid (triangles in 2D, tetrahedra in 3D).

    Every square / cube is split along its main diagonal (Kuhn subdivision: 2 triangles or
    6 tetrahedra), which gives a conforming mesh.

    Parameters
    ----------
    *axes : 1-D arrays
        Grid coordinates along x, y (and z), in metres.

    Returns
    -------
    nodes : ndarray of shape (n_nodes, dim)
        Node ``i + nx * (j + ny * k)`` sits at ``(x[i], y[j], z[k])``.
    elems : ndarray of shape (n_elems, dim + 1)

    Examples
    --------
    >>> nodes, elems = grid_mesh(np.linspace(0, 1, 3), np.linspace(0, 1, 3), [0, 1])
    >>> nodes.shape, elems.shape
    ((18, 3), (24, 4))
    """
    axes = [np.asarray(a, dtype=np.float64) for a in axes]
    dim = len(axes)
    if dim not in (2, 3):
        raise ValueError("grid_mesh needs 2 or 3 axes")
    shape = [a.size for a in axes]
    grids = np.meshgrid(*axes, indexing="ij")
    nodes = np.stack([g.ravel(order="F") for g in grids], axis=1)
    strides = np.cumprod([1, *shape[:-1]])
    cells = np.stack(
        np.meshgrid(*[np.arange(s - 1) for s in shape], indexing="ij"), axis=-1
    ).reshape(-1, dim)
    base = cells @ strides
    elems = []
    for perm in itertools.permutations(range(dim)):
        offs = [0]
        for ax in perm:
            offs.append(offs[-1] + strides[ax])
        elems.append(base[:, None] + np.array(offs)[None, :])
    return nodes, np.concatenate(elems, axis=0).astype(np.int64)


def cube_resistor(z_contact: complex = 0.01, n: int = 2) -> ForwardModel:
    """Unit cube with plate electrodes on its bottom (electrode 0) and top (electrode 1).

    One pattern drives 1 A into electrode 0 and out of electrode 1 and measures
    ``V0 - V1``; at 1 S/m that is ``1 ohm + 2 * z_contact`` volts.

    Examples
    --------
    >>> cube_resistor().n_elec
    2
    """
    ax = np.linspace(0.0, 1.0, n + 1)
    nodes, elems = grid_mesh(ax, ax, ax)
    bdy = boundary_faces(elems)
    z = nodes[:, 2][bdy]
    bottom = bdy[np.all(z == 0.0, axis=1)]
    top = bdy[np.all(z == 1.0, axis=1)]

    return ForwardModel(
        nodes=nodes,
        elems=elems,
        electrodes=[
            Electrode([], bottom, z_contact, "bottom"),
            Electrode([], top, z_contact, "top"),
        ],
        stimulation=stim_meas_list([[0, 1, 0, 1]], 2),
        gnd_node=0,
        name="cube resistor",
    )


def box_ring_model(
    n_cells: int = 9,
    n_layers: int = 3,
    height: float = 0.5,
    z_contact: complex = 0.01,
    inj: str = "{ad}",
    meas: str = "{ad}",
    options: tuple[str, ...] = (),
    amplitude: float = 1.0,
) -> ForwardModel:
    """A box ``[0,1] x [0,1] x [0,height]`` with one ring of 16 CEM electrodes.

    Each side wall carries 4 square electrodes (one grid cell each, on cells 1, 3, 5, 7 of
    ``n_cells = 9``) in the middle layer, numbered counter-clockwise seen from +z starting
    on the ``y = 0`` wall.

    Examples
    --------
    >>> m = box_ring_model()
    >>> m.n_elec, m.n_meas
    (16, 208)
    """
    if n_cells < 9:
        raise ValueError("box_ring_model needs n_cells >= 9 (4 electrodes per wall)")
    ax = np.linspace(0.0, 1.0, n_cells + 1)
    nodes, elems = grid_mesh(ax, ax, np.linspace(0.0, height, n_layers + 1))
    bdy = boundary_faces(elems)
    ctr = nodes[bdy].mean(axis=1)
    h = 1.0 / n_cells
    zlo, zhi = height * (n_layers // 2) / n_layers, height * (n_layers // 2 + 1) / n_layers
    in_band = (ctr[:, 2] > zlo) & (ctr[:, 2] < zhi)
    spots = [(2 * k + 1) * h for k in range(4)]
    walls = [  # (coordinate axis fixed, its value, running axis, running direction)
        (1, 0.0, 0, +1),
        (0, 1.0, 1, +1),
        (1, 1.0, 0, -1),
        (0, 0.0, 1, -1),
    ]
    electrodes = []
    for fixed, val, run, direction in walls:
        on_wall = in_band & np.isclose(nodes[bdy][:, :, fixed], val).all(axis=1)
        for s in spots if direction > 0 else [1.0 - s - h for s in spots]:
            sel = on_wall & (ctr[:, run] > s) & (ctr[:, run] < s + h)
            electrodes.append(Electrode([], bdy[sel], z_contact, f"e{len(electrodes) + 1}"))
    stim, sel = mk_stim_patterns(16, 1, inj, meas, options, amplitude)
    centre = np.argmin(np.linalg.norm(nodes - [0.5, 0.5, height / 2], axis=1))
    return ForwardModel(
        nodes=nodes,
        elems=elems,
        electrodes=electrodes,
        stimulation=stim,
        gnd_node=int(centre),
        meas_select=sel,
        name="box ring",
    )
