"""One call for the mesh command: layout (or another surface's electrodes) to imprinted
surface.

Forward and inverse meshes share one layout: place the electrodes on the forward
(fine) surface, then pass the returned descriptions for the inverse (coarse) surface,
where the same centres are projected and imprinted again::

    fine_e, infos = add_electrodes(fine_surface, layout)
    coarse_e, inv_infos = add_electrodes(coarse_surface, infos)
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import replace
from typing import Any

from meshgen.childproc import ForkedCall
from meshgen.electrodes.coarsen import GRADING
from meshgen.electrodes.imprint import MESH_RATIO, ElectrodeInfo, imprint_electrodes
from meshgen.electrodes.layout import Layout
from meshgen.electrodes.placement import ElectrodeSite, place_electrodes, project_sites
from meshgen.errors import ElectrodeError
from meshgen.types import TriSurface

__all__ = ["add_electrodes", "imprint_thorax_surfaces"]

log = logging.getLogger(__name__)


def add_electrodes(
    surface: TriSurface,
    layout: Layout | Sequence[ElectrodeSite | ElectrodeInfo],
    *,
    landmarks: Mapping[str, float] | None = None,
    mesh_size: float | None = None,
    max_distance: float = 0.01,
    mesh_ratio: float = MESH_RATIO,
    grading: float | None = GRADING,
    on_placed: Callable[[list[ElectrodeSite]], None] | None = None,
    on_imprinted: Callable[[list[ElectrodeInfo]], None] | None = None,
) -> tuple[TriSurface, list[ElectrodeInfo]]:
    """Place and imprint electrodes.

    Parameters
    ----------
    surface : TriSurface
        Closed, outward thorax surface, metres (RAS), markers 0.
    layout : Layout or sequence of ElectrodeSite / ElectrodeInfo
        A layout to place, or electrodes placed on another surface of the same body
        (their centres are projected onto ``surface``).
    landmarks : mapping of str to float, optional
        Landmark heights in RAS mm for ring heights given relative to them.
    mesh_size : float, optional
        Electrode triangle size in metres (default: ``mesh_ratio`` times the electrode's
        equivalent radius, at most the local surface edge length).
    max_distance : float
        How far (metres) an explicit point or projected centre may be from the surface.
    mesh_ratio : float
        See :func:`imprint_electrodes` (0.5: a circle's outline is a 13-gon).
    grading : float or None
        Size growth of the skin triangles away from an outline (see
        :func:`imprint_electrodes`); ``None`` keeps the imprinted triangles.
    on_placed : callable, optional
        Called with the placed sites before the (slower) imprinting, e.g. to refuse
        a ring on a crop face in seconds.
    on_imprinted : callable, optional
        Called with the final infos before the skin around them is coarsened (see
        :func:`imprint_electrodes`).

    Returns
    -------
    surface : TriSurface
        Electrode ``k``'s triangles carry marker ``k``.
    infos : list of ElectrodeInfo
        Device order.

    Raises
    ------
    ElectrodeError
        See :func:`place_electrodes` and :func:`imprint_electrodes`.
    """
    t0 = time.perf_counter()
    if isinstance(layout, Layout):
        sites = place_electrodes(surface, layout, landmarks=landmarks, max_distance=max_distance)
    else:
        if not len(layout):
            raise ElectrodeError("no electrodes given")
        sites = project_sites(surface, [_as_site(s) for s in layout], max_distance)
    if on_placed is not None:
        on_placed(list(sites))
    t1 = time.perf_counter()
    out, infos = imprint_electrodes(
        surface,
        sites,
        mesh_size=mesh_size,
        mesh_ratio=mesh_ratio,
        grading=grading,
        on_imprinted=on_imprinted,
    )
    log.info(
        "electrodes on %s: placed %d in %.2f s, imprinted in %.2f s",
        surface.name or "surface",
        len(infos),
        t1 - t0,
        time.perf_counter() - t1,
    )
    return out, infos


def _as_site(s: ElectrodeSite | ElectrodeInfo) -> ElectrodeSite:
    if isinstance(s, ElectrodeSite):
        return s
    return ElectrodeSite(
        number=s.number,
        ring=s.ring,
        centre=s.centre,
        normal=s.normal,
        tangent=s.tangent,
        shape=s.shape,
        z_contact=s.z_contact,
        arc_fraction=s.arc_fraction,
        start_angle_deg=s.start_angle_deg,
        direction=s.direction,
        plane_z=s.plane_z,
    )


def imprint_thorax_surfaces(
    surfaces: Any,
    layout: Layout,
    *,
    landmarks: Mapping[str, float] | None = None,
    mesh_size: float | None = None,
    inverse_mesh_size: float | None = None,
    on_placed: Callable[[list[ElectrodeSite]], None] | None = None,
) -> tuple[Any, list[ElectrodeInfo], list[ElectrodeInfo]]:
    """The same electrode layout on the forward and the inverse skin of a thorax.

    Parameters
    ----------
    surfaces : meshgen.surface.extract.ThoraxSurfaces
        ``thorax`` (forward skin) and ``inverse_thorax`` are imprinted; the rest is kept.
    layout : Layout
        Placed on the forward skin; the inverse skin gets the same rings (heights, start
        angle, arc fractions) and explicit points.
    landmarks : mapping of str to float, optional
        Landmark heights in RAS mm.
    mesh_size : float, optional
        Electrode triangle size on the forward skin, metres. Default: the preset's
        ``electrode_ratio`` (``surfaces.sizes``, see :class:`~meshgen.sizes.MeshSizes`)
        times the electrode's equivalent radius.
    inverse_mesh_size : float, optional
        Electrode triangle size on the inverse skin, metres. Default: 1.5 times the
        largest electrode's equivalent radius (a circle becomes a hexagon of 6
        triangles), so the coarse inverse mesh stays coarse; areas are exact either way.
    on_placed : callable, optional
        Called with the sites placed on the forward skin, before any imprinting.

    Returns
    -------
    surfaces : ThoraxSurfaces
        With electrode markers on ``thorax`` and ``inverse_thorax``.
    forward, inverse : list of ElectrodeInfo

    Notes
    -----
    The inverse skin needs only the sites placed on the forward skin (ring electrodes are
    placed again from their ring height, start angle and arc fraction; explicit ones move
    to the closest point of the inverse skin): it is imprinted in a forked child
    (:class:`~meshgen.childproc.ForkedCall`) from the moment they are placed, while this
    process imprints and coarsens the forward skin. The result is the one of imprinting
    the two skins one after the other.
    """
    sizes = getattr(surfaces, "sizes", None)
    ratio = sizes.electrode_ratio if sizes is not None else MESH_RATIO
    with ExitStack() as stack:
        inverse: list[ForkedCall] = []

        def start_inverse(sites: list[ElectrodeSite]) -> None:
            if on_placed is not None:
                on_placed(sites)  # a refusal comes before any imprinting
            size = inverse_mesh_size
            if size is None:
                size = 1.5 * max(math.sqrt(s.shape.area / math.pi) for s in sites)
            job = ForkedCall(add_electrodes, surfaces.inverse_thorax, sites, mesh_size=size)
            inverse.append(stack.enter_context(job))

        thorax, fwd = add_electrodes(
            surfaces.thorax,
            layout,
            landmarks=landmarks,
            mesh_size=mesh_size,
            mesh_ratio=ratio,
            on_placed=start_inverse,
        )
        inv_thorax, inv = inverse[0].result()
    return replace(surfaces, thorax=thorax, inverse_thorax=inv_thorax), fwd, inv
