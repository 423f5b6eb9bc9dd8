"""Heart and great vessels as two touching regions (``--regions lungs,heart,vessels``): one
blood surface, its tets split between them by the labels (:mod:`meshgen.tetra.split`)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import pyvista as pv
from scipy import ndimage as ndi

from eidors_bridge.figures.sampling import TetLocator
from meshgen import labels as L
from meshgen.errors import SurfaceError, TetgenError
from meshgen.io import read_ct
from meshgen.regions import BLOOD, BLOOD_NAME, parse_regions
from meshgen.segment.evaluate import dice
from meshgen.segment.pipeline import segment_ct
from meshgen.sizes import get_sizes
from meshgen.surface.extract import _grow_to_volume, _lining_order, extract_surfaces
from meshgen.surface.field import ImplicitSurface, SmoothedMask, smoothed_mask
from meshgen.surface.genus import check_genus, region_genus
from meshgen.tetra.mesh import mesh_labels, volume_comparison
from meshgen.tetra.split import split_region
from meshgen.types import TetMesh, TriSurface, Volume
from solver.topology import face_adjacency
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


def test_other_organ_pairs_split_their_gap():
    s = get_sizes("coarse")
    # heart and vessels are one blood surface: no pair gap of theirs is used; any other
    # pair steps apart by half of the larger gap each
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
    assert grown.volume() >= target  # the least growth that holds the labels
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
    # bone is lined against where the heart (the blood surface) or the vessels grew to
    assert _lining_order((L.BONE, L.HEART), s) == [L.HEART, L.BONE]
    assert _lining_order((L.BONE, L.GREAT_VESSELS), s) == [L.GREAT_VESSELS, L.BONE]
    assert _lining_order((L.BONE,), s) == [L.BONE]


def _cube_mesh(n: int = 8, h: float = 2.5) -> TetMesh:
    """A cube of ``n`` x ``n`` x ``n`` cells of ``h`` mm, six tets each, one region (6)."""
    g = np.arange(n + 1)
    nodes = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) * h * MM
    c = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    tets = []
    for p in itertools.permutations(range(3)):
        a = c.copy()
        corners = [a.copy()]
        for axis in p:
            a[:, axis] += 1
            corners.append(a.copy())
        tets.append(
            np.stack([(q[:, 0] * (n + 1) + q[:, 1]) * (n + 1) + q[:, 2] for q in corners], 1)
        )
    elems = np.concatenate(tets)
    e = nodes[elems[:, 1:]] - nodes[elems[:, :1]]
    neg = np.linalg.det(e) < 0
    elems[neg] = elems[neg][:, [0, 2, 1, 3]]
    return TetMesh(nodes, elems, np.full(elems.shape[0], L.HEART), np.zeros((0, 3)), np.zeros(0))


def _half_space_masks(x_cut: float) -> tuple[SmoothedMask, SmoothedMask]:
    """Smoothed masks (1 mm grid) of ``x < x_cut`` and of ``x >= x_cut`` (mm)."""
    x = np.arange(-5, 26, dtype=np.float64)
    right = np.broadcast_to((x >= x_cut)[:, None, None], (x.size,) * 3).astype(np.float32)
    right = ndi.gaussian_filter(right, 1.5)
    aff = np.eye(4)
    aff[:3, 3] = -5.0
    return (
        SmoothedMask(1.0 - right, aff, 1.5, 0.0),
        SmoothedMask(right.astype(np.float32), aff, 1.5, 0.0),
    )


def test_split_region_gives_the_share_where_the_other_mask_is():
    mesh = _cube_mesh()
    left, right = _half_space_masks(14.0)
    out, info = split_region(mesh, L.HEART, left, right, L.GREAT_VESSELS, 0.3)
    vol = np.abs(out.volumes)
    given = out.elem_regions == L.GREAT_VESSELS
    # 30 % of the 20 mm cube by volume, within a cell's layer of tets
    assert vol[given].sum() / vol.sum() == pytest.approx(0.3, abs=0.02)
    assert info["given_ml"] == pytest.approx(vol[given].sum() / 1e-6, abs=1e-3)
    # on the side of the right mask: all given tets beyond x = 13 mm, none kept beyond 16
    x = out.nodes[out.elems].mean(axis=1)[:, 0] / MM
    assert x[given].min() > 12.5 and x[~given].max() < 15.5
    # nodes and tets untouched; both sides closed 2-manifolds
    np.testing.assert_array_equal(out.elems, mesh.elems)
    assert region_genus(out) == {"heart": [0], "great_vessels": [0]}
    with pytest.raises(TetgenError, match=r"share=1.2"):
        split_region(mesh, L.HEART, left, right, L.GREAT_VESSELS, 1.2)
    with pytest.raises(TetgenError, match="no tets of region 4"):
        split_region(mesh, L.BONE, left, right, L.GREAT_VESSELS, 0.3)


@pytest.mark.slow
def test_heart_and_vessel_mesh_as_one_blood_surface_split_by_the_labels():
    lab = _phantom_with_vessel()
    m = mesh_labels(lab, "coarse", organs=parse_regions("heart,vessels"))
    s = m.surfaces
    # one closed blood surface (heart region id) instead of two gapped ones
    assert [o.name for o in s.organs] == ["right_lung", "left_lung", BLOOD_NAME]
    assert s.organ_regions == (L.RIGHT_LUNG, L.LEFT_LUNG, L.HEART)
    f = m.forward
    assert set(np.unique(f.elem_regions).tolist()) == {1, 2, 3, L.HEART, L.GREAT_VESSELS}
    # conformal: heart and vessel tets share faces (no gap of soft tissue between them)
    adj = face_adjacency(f.elems, f.nodes.shape[0]).pairs
    r = f.elem_regions[adj]
    assert np.count_nonzero((r[:, 0] != r[:, 1]) & np.isin(r, BLOOD).all(axis=1)) > 20
    # each within 3 % of its labels (those the crop ends leave: the phantom's own vessel
    # runs through the image's end slices) and of its share of the grown blood surface
    vol = volume_comparison(m)
    for name in ("heart", "great_vessels"):
        v = m.organ_volumes[name]
        meshable = v["labels_ml"] - v["crop_ends_ml"]
        assert vol[name]["mesh_ml"] / meshable == pytest.approx(1.0, abs=0.03), (name, v)
        assert abs(vol[name]["relative_cleared"]) < 0.01, (name, vol[name])
    genus = region_genus(f)
    assert genus["heart"] == [0] and all(isinstance(g, int) for g in genus["great_vessels"])
    # the heart alone keeps its own surface and gaps (no blood surface)
    heart_alone = extract_surfaces(lab, "coarse", organs=parse_regions("heart"))
    assert BLOOD_NAME not in heart_alone.implicit and "heart" in heart_alone.implicit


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
    # one blood surface grown back to its labels, split by them: both within 3 % (the
    # vessels were -6.8 % as a surface of their own, a gap away from the heart)
    assert abs(vol["heart"]["relative"]) < 0.03
    assert abs(vol["great_vessels"]["relative"]) < 0.03
    # and where the labels are: the meshed regions' Dice on the label grid (3 mm CT,
    # coarse sizes: heart 0.905, vessels 0.804 measured)
    f = m.forward
    d = np.asarray(lab.data)
    box = np.argwhere(np.isin(d, BLOOD))
    idx = np.indices(box.max(0) - box.min(0) + 1).reshape(3, -1).T + box.min(0)
    elem, _ = TetLocator.from_mesh(f.nodes, f.elems).locate(
        (idx @ lab.affine[:3, :3].T + lab.affine[:3, 3]) * MM
    )
    meshed = np.where(elem >= 0, f.elem_regions[np.maximum(elem, 0)], 0)
    truth = d[tuple(idx.T)]
    assert dice(meshed == L.HEART, truth == L.HEART) > 0.88
    assert dice(meshed == L.GREAT_VESSELS, truth == L.GREAT_VESSELS) > 0.77


def test_blood_surface_may_have_several_genus_zero_pieces():
    balls = [pv.Icosphere(radius=0.02, center=(x, 0, 0), nsub=2) for x in (0.0, 0.05)]
    faces = [b.faces.reshape(-1, 4)[:, 1:] for b in balls]
    two = TriSurface(
        np.vstack([b.points for b in balls]),
        np.vstack([faces[0], faces[1] + balls[0].n_points]),
        name=BLOOD_NAME,
    )
    # a vessel piece the lungs' gap cut off the heart: allowed for the blood surface only
    assert check_genus([two], [L.HEART], several=(BLOOD_NAME,)) == {
        BLOOD_NAME: {"genus": [0, 0], "repairs": []}
    }
    with pytest.raises(SurfaceError, match="blood surface has 2 pieces"):
        check_genus([two], [L.HEART])
