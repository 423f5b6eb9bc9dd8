"""The boxed segmentation helpers (issue 15) give exactly what the code they replaced gave.

The references below are the replaced whole-grid implementations, kept here only to compare
with: the edge-padded block maximum, hole filling on whole slices, the band refinement
dilating the whole coarse grid, the leftover assignment dilating the whole label grid.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi

from meshgen import childproc
from meshgen.phantom import make_phantom
from meshgen.segment.lungs import assign_leftovers
from meshgen.segment.morph import (
    CONN6,
    CROSS_XY,
    block_reduce_xy,
    border_components,
    component_sizes,
    fill_holes_inplane,
    refine_band,
    upsample_xy,
)
from meshgen.segment.pipeline import segment_ct


def _blobs(shape, seed, frac=0.55, sigma=2.0) -> np.ndarray:
    """A random smooth mask away from the border (so boxes really crop something)."""
    rng = np.random.default_rng(seed)
    field = ndi.gaussian_filter(rng.random(shape), sigma)
    m = field > np.quantile(field, frac)
    m[:4] = m[-3:] = False
    m[:, :5] = False
    return m


def _ref_block(a, f, how):
    nx, ny, nz = a.shape
    px, py = (-nx) % f, (-ny) % f
    a = np.pad(a, ((0, px), (0, py), (0, 0)), mode="edge")
    b = a.reshape(a.shape[0] // f, f, a.shape[1] // f, f, nz)
    return b.max(axis=(1, 3)) if how == "max" else b.any(axis=(1, 3))


def _ref_fill(mask, max_area=None):
    inside = ~mask & ~border_components(~mask, structure=CROSS_XY)
    if max_area is None:
        return mask | inside
    lab, n = ndi.label(inside, structure=CROSS_XY)
    if n == 0:
        return mask.copy()
    small = component_sizes(lab, n) <= max_area
    small[0] = False
    return mask | small[lab]


def _ref_refine(mask_c, ok, f, shape):
    out = np.zeros(shape, dtype=bool)
    if not mask_c.any():
        return out
    outer = ndi.binary_dilation(mask_c, structure=CROSS_XY)
    inner = ndi.binary_erosion(mask_c, structure=CROSS_XY)
    bc = ndi.find_objects(outer.view(np.uint8))[0]
    bf = tuple(
        slice(b.start * g, min(b.stop * g, n)) for b, g, n in zip(bc, (f, f, 1), shape, strict=True)
    )
    sub_shape = tuple(b.stop - b.start for b in bf)
    band = upsample_xy((outer & ~inner)[bc], f, sub_shape)
    out[bf] = upsample_xy(inner[bc], f, sub_shape) | (band & ok[bf])
    return out


def _ref_leftovers(cand, right, left, airway, passes=3):
    lab = np.zeros(cand.shape, dtype=np.uint8)
    lab[right], lab[left], lab[airway] = 1, 2, 3
    free = cand & (lab == 0)
    for _ in range(passes):
        if not free.any():
            break
        grown = ndi.grey_dilation(lab, footprint=CONN6)
        take = free & (grown > 0)
        lab[take] = grown[take]
        free &= ~take
    return lab == 1, lab == 2, lab == 3


@pytest.mark.parametrize("shape", [(31, 29, 7), (30, 33, 5), (32, 32, 4)])
@pytest.mark.parametrize("f", [2, 3, 4])
def test_block_max_and_any_match_the_padded_reduction(shape, f):
    rng = np.random.default_rng(f)
    hu = rng.normal(size=shape).astype(np.float32)
    m = hu > 1.2
    assert np.array_equal(block_reduce_xy(hu, f, "max"), _ref_block(hu, f, "max"))
    got = block_reduce_xy(m, f, "any")
    assert got.dtype == bool and np.array_equal(got, _ref_block(m, f, "any"))
    assert np.array_equal(block_reduce_xy(m.astype(np.uint8), f, "any"), got)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("max_area", [None, 3, 40])
def test_boxed_hole_filling_matches_whole_slices(seed, max_area):
    m = _blobs((40, 36, 6), seed)
    m[10:20, 10:20] = True
    m[13:16, 13:16] = False  # a 9-pixel hole in every slice
    m[24:30, 20:26] = True
    m[27, 22] = False  # a 1-pixel hole
    ref = _ref_fill(m, max_area)
    assert np.array_equal(fill_holes_inplane(m, max_area), ref)
    assert ref.sum() > m.sum()  # something was filled, so a wrong box would show
    edge = m.copy()
    edge[0, 10:20, :] = True  # a mask on the volume's border: its box is clipped
    assert np.array_equal(fill_holes_inplane(edge, max_area), _ref_fill(edge, max_area))
    empty = np.zeros_like(m)
    assert not fill_holes_inplane(empty, max_area).any()


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("f", [1, 3])
def test_boxed_band_refinement_matches_the_whole_grid(seed, f):
    m_c = _blobs((20, 18, 5), seed, frac=0.7)
    shape = (20 * f - (f > 1), 18 * f - 2 * (f > 1), 5)
    ok = np.random.default_rng(seed).random(shape) > 0.4
    ref = _ref_refine(m_c, ok, f, shape)
    assert np.array_equal(refine_band(m_c, ok, f, shape), ref)
    assert np.array_equal(refine_band(m_c, lambda b: ok[b], f, shape), ref)
    assert not refine_band(np.zeros_like(m_c), ok, f, shape).any()


@pytest.mark.parametrize("seed", range(4))
def test_boxed_leftovers_match_the_whole_grid(seed):
    rng = np.random.default_rng(seed)
    cand = _blobs((30, 28, 6), seed, frac=0.3)
    lab = rng.integers(0, 6, size=cand.shape)
    right, left, airway = cand & (lab == 1), cand & (lab == 2), cand & (lab == 3)
    ref = _ref_leftovers(cand, right, left, airway)
    got = assign_leftovers(cand, right, left, airway)
    for a, b in zip(got, ref, strict=True):
        assert np.array_equal(a, b)
    assert sum(int(r.sum()) for r in ref) > int((right | left | airway).sum())


def test_bone_in_a_forked_child_gives_the_same_labels(monkeypatch):
    ct = make_phantom(spacing_mm=4.0).ct
    forked = segment_ct(ct)
    monkeypatch.setattr(childproc, "can_fork", lambda: False)
    here = segment_ct(ct)
    assert np.array_equal(forked.labels.data, here.labels.data)
    assert forked.thresholds == here.thresholds
    assert forked.volumes_ml["bone"] > 0
