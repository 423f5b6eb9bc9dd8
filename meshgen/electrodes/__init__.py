"""Electrodes on arbitrary 3D thorax surfaces.

Stages: a :class:`Layout` (rings at equal arc-length spacing, explicit positions, JSON
files) is turned into :class:`ElectrodeSite` s on a closed surface by
:func:`place_electrodes` (plane cut, periodic spline, clinical numbering); the sites are
imprinted into the surface as whole marked triangles by :func:`imprint_electrodes`
(conforming re-meshing, areas exact to ``area_tol``); after TetGen,
:func:`electrodes_from_mesh` turns the marked boundary faces into solver electrodes.
"""

from meshgen.electrodes.imprint import ElectrodeInfo, imprint_electrodes
from meshgen.electrodes.layout import (
    DEFAULT_CONTACT_IMPEDANCE,
    ElectrodeShape,
    Layout,
    PointSpec,
    RingSpec,
    default_layout,
    read_layout,
    write_layout,
)
from meshgen.electrodes.perimeter import Perimeter, perimeter_at, ring_centres
from meshgen.electrodes.placement import ElectrodeSite, place_electrodes, project_sites

__all__ = [
    "DEFAULT_CONTACT_IMPEDANCE",
    "ElectrodeInfo",
    "ElectrodeShape",
    "ElectrodeSite",
    "Layout",
    "Perimeter",
    "PointSpec",
    "RingSpec",
    "default_layout",
    "imprint_electrodes",
    "perimeter_at",
    "place_electrodes",
    "project_sites",
    "read_layout",
    "ring_centres",
    "write_layout",
]
