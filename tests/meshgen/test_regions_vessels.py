"""Heart and great vessels as two touching regions (``--regions lungs,heart,vessels``)."""

from __future__ import annotations

import numpy as np
import pytest

from meshgen import labels as L
from meshgen.io import read_ct
from meshgen.regions import parse_regions
from meshgen.segment.pipeline import segment_ct
from meshgen.sizes import get_sizes
from meshgen.surface.check import closest_distance, intersecting_pairs
from meshgen.surface.extract import _grow_to_volume, _lining_order, extract_surfaces
from meshgen.surface.field import ImplicitSurface, smoothed_mask
from meshgen.tetra.mesh import mesh_labels, volume_comparison
from meshgen.types import Volume
from tests.meshgen.organ_labels import phantom_labels_with_heart

MM = 1e-3


def _phantom_with_vessel() -> Volume:
    """The phantom with its heart and a vessel (label 7) rising out of the heart's top."""
    lab = phantom_labels_with_heart()
    data = np.asarray(lab.data).copy()
    idx = np.indices(data.shape).reshape(3, -1).T
    x, y, z = (idx @ lab.affine[:3, :3].T + lab.affine[:3, 3]).T
    # the vessel's root sits inside the heart, which wraps around it (the aortic root)
    tube = ((x + 20) ** 2 + (y - 25) ** 2 <= 12.0**2) & (z > 12.0) & (z < 60.0)
    tube = tube.reshape(data.shape) & np.isin(data, (L.SOFT_TISSUE, L.HEART))
    data[tube] = L.GREAT_VESSELS
    return lab.with_data(data)


def _surface(surfaces, region):
    return next(
        s for s, r in zip(surfaces.organs, surfaces.organ_regions, strict=True) if r == region
    )


def test_vessels_take_the_whole_gap_from_the_heart():
    s = get_sizes("coarse")
    pair = max(s.gap_of(L.HEART), s.gap_of(L.GREAT_VESSELS))
    assert s.pair_gap(L.GREAT_VESSELS, L.HEART) == pair
    assert s.pair_gap(L.HEART, L.GREAT_VESSELS) == 0.0
    # other pairs still split the gap
    assert s.pair_gap(L.HEART, L.BONE) == pytest.approx(
        0.5 * max(s.gap_of(L.HEART), s.gap_of(L.BONE))
    )
    assert s.pair_gap(L.BONE, L.GREAT_VESSELS) == s.pair_gap(L.GREAT_VESSELS, L.BONE)


def _ball_and_slab() -> tuple[Volume, float]:
    """A ball of heart (label 6) pressed against a slab of lung (2): its volume (mm^3)."""
    d = np.ones((60, 60, 60), np.uint8)
    i, j, k = np.indices(d.shape)
    d[(i - 30) ** 2 + (j - 30) ** 2 + (k - 30) ** 2 <= 15**2] = L.HEART
    d[:, :, 42:] = L.RIGHT_LUNG
    return Volume(d, np.eye(4)), float(np.count_nonzero(d == L.HEART))


def test_grow_to_volume_gives_back_the_gap_and_keeps_it():
    lab, target = _ball_and_slab()
    kw = dict(sigma=1.5, work_spacing=1.0)
    heart = smoothed_mask(lab, [L.HEART], **kw)
    lung = smoothed_mask(lab, [L.RIGHT_LUNG], **kw)
    gapped = ImplicitSurface([(heart, 1.0, 0.0), (lung, -1.0, 3.0)], name="heart")
    assert gapped.volume() < 0.97 * target  # the cap the gap cut off
    grown, d = _grow_to_volume(gapped, target, 3.0)
    assert 0.0 < d < 3.0
    assert grown.volume() == pytest.approx(target, rel=0.01)
    # it grew into soft tissue only: nowhere inside it is nearer the lung than the gap
    pts = np.argwhere(np.ones(lab.shape, bool)).astype(float)
    inside = grown.value(pts) > 0
    assert inside.sum() > np.count_nonzero(gapped.value(pts) > 0)
    assert (-lung.distance(pts[inside])).min() >= 3.0 - 1e-9
    # the sampled grid covers the grown surface (its box is that of the grown level)
    values, _ = grown.sample_grid(1.0, margin=1.0)
    assert (values > 0).sum() == pytest.approx(inside.sum(), rel=0.02)
    # at most max_grow; an organ already large enough is left alone
    assert _grow_to_volume(gapped, 2.0 * target, 1.0)[1] == 1.0
    assert _grow_to_volume(gapped, 0.5 * target, 3.0) == (gapped, 0.0)


def test_growing_organs_are_lined_first():
    s = get_sizes("default")
    organs = (L.BONE, L.HEART, L.GREAT_VESSELS)
    # the vessels are lined against where the heart grew to, bone against both
    assert _lining_order(organs, s) == [L.HEART, L.GREAT_VESSELS, L.BONE]
    assert _lining_order((L.BONE,), s) == [L.BONE]


@pytest.mark.slow
def test_touching_heart_and_vessel_keep_the_pair_gap_and_their_volumes():
    lab = _phantom_with_vessel()
    sizes = get_sizes("coarse")
    both = extract_surfaces(lab, sizes, organs=parse_regions("heart,vessels"))
    heart, vessel = _surface(both, L.HEART), _surface(both, L.GREAT_VESSELS)
    for a, b in ((heart, vessel), (vessel, heart)):
        pts = np.vstack([a.points, b.points])
        faces = np.vstack([a.faces, b.faces + a.points.shape[0]])
        assert intersecting_pairs(pts, faces).shape[0] == 0
    # the smooth surfaces are the pair gap apart; the heart's chords over the concave root
    # and the vessel's volume-restoring offset give up part of it, each way round
    for a, b in ((vessel, heart), (heart, vessel)):
        gap = closest_distance(a.points, b.points, b.faces) / MM
        assert gap.min() >= 0.5 * sizes.organ_gap
    # the heart is not lined against the vessel: the same implicit surface as without it
    heart_alone = extract_surfaces(lab, sizes, organs=parse_regions("heart"))
    assert len(both.implicit["heart"].terms) == len(heart_alone.implicit["heart"].terms)
    # both grow back into soft tissue to the volume of their labels
    counts = np.bincount(np.asarray(lab.data).ravel(), minlength=8) * lab.voxel_volume_ml
    assert both.segmented_volumes["great_vessels"] == pytest.approx(counts[L.GREAT_VESSELS])
    for surf, region in ((heart, L.HEART), (vessel, L.GREAT_VESSELS)):
        assert surf.enclosed_volume / MM**3 / 1000.0 == pytest.approx(counts[region], rel=0.03)


@pytest.mark.data
@pytest.mark.slow
def test_lidc_heart_and_vessels_mesh_as_two_regions(shared_data):
    # the case that failed: heart and tracked vessels crossed at the valve planes
    ct = read_ct(shared_data("ct", "lidc_chest_ct_3mm.nii.gz"))
    lab = segment_ct(ct, heart=True).labels
    m = mesh_labels(lab, "coarse", organs=parse_regions("heart,vessels"))
    regions = set(np.unique(m.forward.elem_regions).tolist())
    assert {L.HEART, L.GREAT_VESSELS} <= regions
    vol = volume_comparison(m)
    # grown back into soft tissue at coarse sizes: the heart to within 3 % of its labels
    # (-3.8 % before), the vessels to -6.8 % (-30 % before; their growth is capped at the
    # 4.8 mm gap they give up, and most of their surface lies against heart and lungs)
    assert abs(vol["heart"]["relative"]) < 0.03
    assert -0.1 < vol["great_vessels"]["relative"] < 0.03
