"""Thorax segmentation of a chest CT (the paper's section 3.1) and its anatomical landmarks.

Stages, one module each: ``body`` (input checks, body without the table), ``threshold``
(per-slice Ridler–Calvard), ``airway`` (trachea and main bronchi), ``lungs`` (right/left
split), ``bone``, ``morph`` (mask helpers), ``topology`` (Euler number, tunnels and their
repair); ``pipeline`` composes them into
:func:`segment_ct`. ``landmarks`` finds the carina, the lung base and apex and the
intercostal heights used to place electrode rings; ``evaluate`` scores a segmentation
(Dice, TotalSegmentator labels).
"""

from meshgen.segment.landmarks import (
    ICS56_FRACTION,
    ICS56_LUNG_FRACTION,
    carina_z,
    lung_extent,
    segmentation_landmarks,
    slice_heights,
)
from meshgen.segment.pipeline import (
    SegmentationResult,
    body_mask,
    label_volumes_ml,
    segment_ct,
)

__all__ = [
    "ICS56_FRACTION",
    "ICS56_LUNG_FRACTION",
    "SegmentationResult",
    "body_mask",
    "carina_z",
    "label_volumes_ml",
    "lung_extent",
    "segment_ct",
    "segmentation_landmarks",
    "slice_heights",
]
