"""Electrodes on arbitrary 3D thorax surfaces.

Stages: a :class:`Layout` (rings at equal arc-length spacing, explicit positions, JSON
files) is turned into :class:`ElectrodeSite` s on a closed surface by
:func:`place_electrodes` (plane cut, periodic spline, clinical numbering); the sites are
imprinted into the surface as whole marked triangles by :func:`imprint_electrodes`
(conforming re-meshing, areas exact to ``area_tol``); after TetGen,
:func:`electrodes_from_mesh` turns the marked boundary faces into solver electrodes.
:func:`add_electrodes` does placement and imprinting in one call, and
:func:`imprint_thorax_surfaces` the forward and inverse skins of a thorax.

Modules: ``layout`` / ``layout_file`` (specs, JSON), ``perimeter`` (plane cuts, ring
centres), ``placement`` (sites, fit and overlap checks), ``patch`` / ``tri2d`` / ``cdt`` /
``remesh`` / ``imprint`` (imprinting), ``model`` (TetMesh to solver electrodes), ``io``
(``electrodes.vtu`` / ``.json``), ``report`` (figures of merit), ``pipeline``. The PNG render
lives in :mod:`eidors_bridge.figures.electrode_render` and the command-line options in
:mod:`eidors_bridge.commands._electrode_options`.
"""

from meshgen.electrodes.imprint import ElectrodeInfo, imprint_electrodes
from meshgen.electrodes.io import (
    read_electrodes_json,
    write_electrodes_json,
    write_electrodes_vtu,
    write_mesh_electrodes,
)
from meshgen.electrodes.layout import (
    DEFAULT_CONTACT_IMPEDANCE,
    ElectrodeShape,
    Layout,
    PointSpec,
    RingSpec,
    default_layout,
)
from meshgen.electrodes.layout_file import read_layout, write_layout
from meshgen.electrodes.model import electrodes_from_mesh, mesh_electrode_infos
from meshgen.electrodes.perimeter import Perimeter, perimeter_at, ring_centres
from meshgen.electrodes.pipeline import add_electrodes, imprint_thorax_surfaces
from meshgen.electrodes.placement import ElectrodeSite, place_electrodes, project_sites
from meshgen.electrodes.report import ElectrodeReport, electrode_report

__all__ = [
    "DEFAULT_CONTACT_IMPEDANCE",
    "ElectrodeInfo",
    "ElectrodeReport",
    "ElectrodeShape",
    "ElectrodeSite",
    "Layout",
    "Perimeter",
    "PointSpec",
    "RingSpec",
    "add_electrodes",
    "default_layout",
    "electrode_report",
    "electrodes_from_mesh",
    "imprint_electrodes",
    "imprint_thorax_surfaces",
    "mesh_electrode_infos",
    "perimeter_at",
    "place_electrodes",
    "project_sites",
    "read_electrodes_json",
    "read_layout",
    "ring_centres",
    "write_electrodes_json",
    "write_electrodes_vtu",
    "write_layout",
    "write_mesh_electrodes",
]
