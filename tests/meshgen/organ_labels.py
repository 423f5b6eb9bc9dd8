"""Label volumes with organs beyond the lungs, for the ``--regions`` tests."""

from __future__ import annotations

import numpy as np

from meshgen import labels as L
from meshgen.phantom import make_phantom
from meshgen.types import Volume


def phantom_labels_with_heart(spacing: float = 3.0) -> Volume:
    """The phantom's true labels with its analytic heart as label 6 (where it is tissue)."""
    lab = make_phantom(spacing_mm=spacing).labels
    data = np.asarray(lab.data).copy()
    if not (data == L.HEART).any():
        idx = np.indices(data.shape).reshape(3, -1).T
        x, y, z = (idx @ lab.affine[:3, :3].T + lab.affine[:3, 3]).T
        heart = ((x + 28) / 68) ** 2 + ((y - 22) / 52) ** 2 + ((z + 35) / 58) ** 2 <= 1.0
        data[(heart.reshape(data.shape)) & (data == L.SOFT_TISSUE)] = L.HEART
    return lab.with_data(data)
