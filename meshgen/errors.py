"""Exceptions raised by :mod:`meshgen`; messages name the input and the fix."""

from __future__ import annotations


class MeshgenError(Exception):
    """Base class of every error raised by :mod:`meshgen`."""


class CTReadError(MeshgenError, OSError):
    """A CT file or DICOM folder is missing, unreadable, or not a 3D volume."""


class SegmentationError(MeshgenError, ValueError):
    """Segmentation failed: empty or constant volume, no body, no lungs found."""


class SurfaceError(MeshgenError, ValueError):
    """A surface could not be extracted, repaired or nested."""


class TetgenError(MeshgenError, RuntimeError):
    """TetGen rejected a surface or could not meet the requested sizes."""


class ElectrodeError(MeshgenError, ValueError):
    """Electrodes cannot be placed: ring off the body, overlap, too many for the perimeter."""
