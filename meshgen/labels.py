"""Label values of a thoraxmesh segmentation (fixed for the whole project).

Values 0-5 are what the CT segmentation has always given (the paper's thorax and lungs,
plus bone and the central airways). The heart and the great vessels (aorta, pulmonary
trunk, venae cavae) came later, for the anatomy beyond the paper's minimum; they are new
values so that label files written before keep their meaning.
"""

from __future__ import annotations

OUTSIDE = 0
SOFT_TISSUE = 1
RIGHT_LUNG = 2
LEFT_LUNG = 3
BONE = 4
AIRWAY = 5
HEART = 6
GREAT_VESSELS = 7

NAMES: dict[int, str] = {
    OUTSIDE: "outside",
    SOFT_TISSUE: "soft_tissue",
    RIGHT_LUNG: "right_lung",
    LEFT_LUNG: "left_lung",
    BONE: "bone",
    AIRWAY: "airway",
    HEART: "heart",
    GREAT_VESSELS: "great_vessels",
}
