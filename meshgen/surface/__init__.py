"""Thorax and lung surfaces from a label volume.

``field`` (smooth implicit surfaces from masks), ``remesh`` and ``ops`` (isotropic
remeshing onto the implicit surface and its local operations), ``sizing`` (sizing fields,
volume matching), ``topology`` (edges, adjacency, manifold checks, genus), ``check``
(self-intersections, clearances), ``genus`` (lungs and heart kept genus 0, the genus of
every region); ``extract`` composes them into :func:`extract_surfaces`.
``quick`` gives a marching-cubes body surface straight from CT numbers
(:func:`quick_body_surface`), a stand-in for tests and benchmarks.
"""

from meshgen.surface.extract import (
    ThoraxSurfaces,
    check_surfaces,
    extract_surfaces,
    surface_from_implicit,
)
from meshgen.surface.quick import quick_body_surface

__all__ = [
    "ThoraxSurfaces",
    "check_surfaces",
    "extract_surfaces",
    "quick_body_surface",
    "surface_from_implicit",
]
