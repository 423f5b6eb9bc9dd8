"""A small synthetic label volume for fast meshing tests: ellipsoids, known volumes."""

from __future__ import annotations

import numpy as np

from meshgen.types import Volume

#: Semi-axes (mm) and centres (mm) of the thorax and the two lungs.
THORAX = ((150.0, 110.0, 100.0), (0.0, 0.0, 0.0))
RIGHT = ((55.0, 60.0, 75.0), (65.0, 0.0, 5.0))
LEFT = ((50.0, 55.0, 70.0), (-65.0, 0.0, 5.0))


def ellipsoid_labels(spacing: float = 4.0, airway: bool = False) -> Volume:
    """Thorax (label 1) with a right (2) and a left (3) lung, RAS grid, ``spacing`` mm.

    With ``airway`` a tube of label 5 runs down the middle (it must stay soft tissue
    in the meshes, never lung).
    """
    axes = [np.arange(-170.0, 170.0 + 1e-9, spacing), np.arange(-130.0, 130.0 + 1e-9, spacing),
            np.arange(-120.0, 120.0 + 1e-9, spacing)]  # fmt: skip
    x, y, z = np.meshgrid(*axes, indexing="ij")
    lab = np.zeros(x.shape, dtype=np.uint8)

    def inside(spec):
        (a, b, c), (cx, cy, cz) = spec
        return ((x - cx) / a) ** 2 + ((y - cy) / b) ** 2 + ((z - cz) / c) ** 2 <= 1.0

    lab[inside(THORAX)] = 1
    lab[inside(RIGHT)] = 2
    lab[inside(LEFT)] = 3
    if airway:
        lab[(x**2 + y**2 <= 8.0**2) & (z > 0) & (lab == 1)] = 5
    affine = np.diag([spacing, spacing, spacing, 1.0])
    affine[:3, 3] = [a[0] for a in axes]
    return Volume(lab, affine, meta={"source": "synthetic ellipsoids"})


def ellipsoid_volume_ml(spec) -> float:
    (a, b, c), _ = spec
    return 4.0 / 3.0 * np.pi * a * b * c / 1000.0
