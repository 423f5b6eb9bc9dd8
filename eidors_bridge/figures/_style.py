"""One look for every figure: region colours, colour maps, units, view names.

Colour maps are fixed per quantity so that figures of different runs compare by eye:
CT in grey, tissue labels in :data:`REGION_COLOURS`, signed quantities (sensitivity,
conductivity change) on a diverging map centred on zero, magnitudes on a sequential map.
"""

from __future__ import annotations

import numpy as np

from meshgen import labels as L

__all__ = [
    "CT_CMAP",
    "CT_WINDOW",
    "DIVERGING_CMAP",
    "MAGNITUDE_CMAP",
    "REGION_COLOURS",
    "region_colour",
    "region_name",
]

#: Grey scale and default window (HU) for CT slices.
CT_CMAP = "gray"
CT_WINDOW = (-1000.0, 400.0)
#: Signed quantities (sensitivity, conductivity change): blue negative, red positive.
DIVERGING_CMAP = "RdBu_r"
#: Non-negative magnitudes (current density).
MAGNITUDE_CMAP = "plasma"
#: Absolute conductivity (S/m).
CONDUCTIVITY_CMAP = "viridis"

#: RGB in 0..1 per label of :mod:`meshgen.labels`.
REGION_COLOURS: dict[int, tuple[float, float, float]] = {
    L.OUTSIDE: (0.0, 0.0, 0.0),
    L.SOFT_TISSUE: (0.93, 0.72, 0.60),
    L.RIGHT_LUNG: (0.20, 0.45, 0.85),
    L.LEFT_LUNG: (0.10, 0.70, 0.55),
    L.BONE: (0.97, 0.95, 0.75),
    L.AIRWAY: (0.80, 0.25, 0.75),
    L.HEART: (0.85, 0.15, 0.20),
    L.GREAT_VESSELS: (0.55, 0.05, 0.15),
}

_FALLBACK = np.array(
    [(0.6, 0.6, 0.6), (0.9, 0.5, 0.1), (0.5, 0.3, 0.7), (0.3, 0.6, 0.2), (0.7, 0.2, 0.2)]
)


def region_colour(label: int) -> tuple[float, float, float]:
    """Colour of a region id (labels of :mod:`meshgen.labels`; others cycle a palette)."""
    label = int(label)
    if label in REGION_COLOURS:
        return REGION_COLOURS[label]
    return tuple(float(c) for c in _FALLBACK[label % len(_FALLBACK)])  # type: ignore[return-value]


def region_name(label: int) -> str:
    """Human name of a region id, e.g. ``2`` -> ``"right lung"``."""
    return L.NAMES.get(int(label), f"region {int(label)}").replace("_", " ")
