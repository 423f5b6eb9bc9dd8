"""Label values of a thoraxmesh segmentation (fixed for the whole project)."""

from __future__ import annotations

OUTSIDE = 0
SOFT_TISSUE = 1
RIGHT_LUNG = 2
LEFT_LUNG = 3
BONE = 4
AIRWAY = 5

NAMES: dict[int, str] = {
    OUTSIDE: "outside",
    SOFT_TISSUE: "soft_tissue",
    RIGHT_LUNG: "right_lung",
    LEFT_LUNG: "left_lung",
    BONE: "bone",
    AIRWAY: "airway",
}
