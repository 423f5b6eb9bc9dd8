"""Bone: the paper's quantile threshold, guarded against contrast-filled vessels."""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from meshgen.segment_morph import (
    block_reduce_xy,
    component_sizes,
    disk_xy,
    fill_holes_inplane,
    upsample_xy,
)

__all__ = ["bone_mask"]


def bone_mask(
    hu, hu_c, body, body_c, f, sp_c, shape, *, quantile, cortex_hu, guard_mm, min_ml, vox_c
):
    """Bone mask on the CT grid and the threshold used."""
    sub = hu[::2, ::2][body[::2, ::2]]
    if sub.size == 0:
        return np.zeros(shape, dtype=bool), float("nan")
    t_bone = float(np.quantile(sub, quantile))
    bone = (hu > t_bone) & body
    if cortex_hu is not None:
        cortex_c = (
            block_reduce_xy(hu, f, "max") > max(cortex_hu, t_bone)
            if f > 1
            else (hu > max(cortex_hu, t_bone))
        )
        cortex_c &= body_c
        r = guard_mm / min(sp_c[0], sp_c[1])
        near = ndi.binary_dilation(cortex_c, structure=disk_xy(r))
        rz = max(1, round(guard_mm / sp_c[2]))
        near = ndi.maximum_filter1d(near.view(np.uint8), 2 * rz + 1, axis=2).view(bool)
        bone &= upsample_xy(near, f, shape)
    # fill (in-plane) and remove isolated bits on the coarse "any bone in block" grid
    any_c = block_reduce_xy(bone, f, "any") if f > 1 else bone
    # marrow of vertebral bodies and sternum; not a ring of ribs around a lung
    filled_c = fill_holes_inplane(any_c, 2500.0 / (sp_c[0] * sp_c[1]))
    lab, n = ndi.label(filled_c, structure=ndi.generate_binary_structure(3, 3))
    if n:
        sizes = component_sizes(lab, n) * vox_c
        small = sizes < min_ml
        small[0] = True
        filled_c &= ~small[lab]
    holes_c = filled_c & ~any_c
    if f > 1:
        bone = (bone & upsample_xy(filled_c, f, shape)) | upsample_xy(holes_c, f, shape)
    else:
        bone = filled_c
    return bone, t_bone
