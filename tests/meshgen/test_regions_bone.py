"""Bone surfaces stay bounded: specks and folded pieces are dropped or refused by name."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage as ndi
from scipy.spatial import cKDTree

from meshgen.errors import SurfaceError, TetgenError
from meshgen.surface.check import intersecting_pairs
from meshgen.surface.extract import _big_fold_spots, _drop_folded_pieces, surface_from_implicit
from meshgen.surface.field import ImplicitSurface, smoothed_mask
from meshgen.surface.levels import keep_piece_volumes
from meshgen.surface.remesh import guarded_move
from meshgen.surface.topology import component_volumes, face_components
from meshgen.tetra.bone import assign_label_region, bone_lattice, label_fractions, region_dice
from meshgen.tetra.mesh import tetrahedralize
from meshgen.types import TriSurface, Volume
from solver.topology import face_adjacency

pv = pytest.importorskip("pyvista")


def _sphere(radius: float, centre=(0.0, 0.0, 0.0), nsub: int = 3):
    s = pv.Icosphere(radius=radius, center=centre, nsub=nsub)
    return np.asarray(s.points, dtype=np.float64), s.faces.reshape(-1, 4)[:, 1:].astype(np.int64)


def _join(*surfs):
    pts, faces, off = [], [], 0
    for p, f in surfs:
        pts.append(p)
        faces.append(f + off)
        off += p.shape[0]
    return np.concatenate(pts), np.concatenate(faces)


def _folded(radius: float, centre):
    """A sphere with one vertex pushed through the far side (self-intersecting)."""
    p, f = _sphere(radius, centre, nsub=2)
    top = int(np.argmax(p[:, 2]))
    # off the axis, so that the spike crosses faces, not vertices
    p[top] = np.asarray(centre) + radius * np.array([0.25, 0.075, -1.5])
    return p, f


def test_component_volumes_of_two_spheres():
    pts, faces = _join(_sphere(10.0), _sphere(5.0, (40.0, 0.0, 0.0)))
    vol = component_volumes(pts, faces, face_components(faces))
    assert vol == pytest.approx([4 / 3 * np.pi * 1000, 4 / 3 * np.pi * 125], rel=0.02)


def test_a_small_folded_piece_is_dropped_and_the_rest_kept():
    pts, faces = _join(_sphere(20.0), _folded(4.0, (60.0, 0.0, 0.0)))
    assert intersecting_pairs(pts, faces).size
    p2, f2 = _drop_folded_pieces(pts, faces, "bone", max_ml=1.0)
    assert intersecting_pairs(p2, f2).size == 0
    assert np.unique(face_components(f2)).size == 1
    assert f2.shape[0] == _sphere(20.0)[1].shape[0]


def test_a_large_folded_piece_is_refused_naming_it():
    pts, faces = _join(_sphere(5.0), _folded(20.0, (60.0, 0.0, 0.0)))
    with pytest.raises(SurfaceError, match=r"bone surface still self-intersects.*RAS \(6"):
        _drop_folded_pieces(pts, faces, "bone", max_ml=1.0)


def test_folds_of_large_pieces_are_located_for_carving():
    pts, faces = _join(_sphere(5.0), _folded(20.0, (60.0, 0.0, 0.0)))
    spots = _big_fold_spots(pts, faces, max_ml=1.0)
    assert spots.shape[0] >= 1
    # on the folded (large) piece, not on the small sound one at the origin
    assert np.all(np.linalg.norm(spots - [60.0, 0.0, 0.0], axis=1) < 20.0)
    assert _big_fold_spots(pts, faces, max_ml=1e4).shape[0] == 0


def test_specks_below_the_piece_volume_are_dropped_after_remeshing():
    # a 20 mm ball and a 0.3 mL speck 40 mm away, as one label
    n, h = 48, 2.0
    idx = np.indices((n, 2 * n, n)).reshape(3, -1).T * h
    big = np.linalg.norm(idx - [48.0, 48.0, 48.0], axis=1) <= 20.0
    speck = np.linalg.norm(idx - [48.0, 130.0, 48.0], axis=1) <= 4.2
    data = (big | speck).reshape(n, 2 * n, n).astype(np.uint8)
    lab = Volume(data, np.diag([h, h, h, 1.0]))
    mask = smoothed_mask(lab, [1], sigma=1.0, work_spacing=h, keep_largest=False)
    implicit = ImplicitSurface([(mask, 1.0, 0.0)], name="bone")
    kept = surface_from_implicit(implicit, 7.0, "bone", keep="all", min_edge=3.5)
    dropped = surface_from_implicit(
        implicit, 7.0, "bone", keep="all", min_edge=3.5, min_piece_ml=1.0
    )
    assert np.unique(face_components(kept.faces)).size == 2
    assert np.unique(face_components(dropped.faces)).size == 1
    # what is left is the 20 mm ball (33.5 mL)
    assert abs(dropped.enclosed_volume) * 1e6 == pytest.approx(33.5, rel=0.05)


def test_intersecting_pairs_among_faces_is_the_full_answer_restricted():
    pts, faces = _join(_folded(10.0, (0.0, 0.0, 0.0)), _folded(6.0, (40.0, 0.0, 0.0)))
    full = intersecting_pairs(pts, faces)
    assert full.shape[0] > 2
    among = np.zeros(faces.shape[0], dtype=bool)
    among[full[0, 0]] = True
    among[faces.shape[0] // 2 :] = True  # the whole second sphere
    part = intersecting_pairs(pts, faces, among=among)
    want = full[among[full[:, 0]] | among[full[:, 1]]]
    assert want.shape[0] < full.shape[0]
    assert np.array_equal(part, want)
    with pytest.raises(ValueError, match="mask of the"):
        intersecting_pairs(pts, faces, among=among[:-1])


def test_guarded_move_undoes_the_move_that_folds_the_surface():
    pts, faces = _sphere(10.0, nsub=2)
    top = int(np.argmax(pts[:, 2]))
    new = pts * 1.01  # a harmless move of every vertex
    new[top] = [2.5, 0.75, -15.0]  # through the far side
    out = guarded_move(pts, faces, new, min_cos=-1.0, check=np.ones(faces.shape[0], bool))
    assert np.array_equal(out[top], pts[top])
    # the faces the spike crossed are put back too; the rest keeps its move
    kept = np.all(out == new, axis=1)
    assert kept.mean() > 0.8
    assert intersecting_pairs(out, faces).size == 0


def _rib_labels(h: float = 0.75):
    """A thin curved rib (a 7 x 4.4 mm elliptical hoop of 60 mm radius, half round) and a
    14 mm ball 40 mm away, as label 4 on a grid of ``h`` mm."""
    shape = (int(160 / h), int(100 / h), int(40 / h))
    x, y, z = (np.indices(shape) + 0.5) * h
    x, y, z = x - 80.0, y - 20.0, z - 20.0
    r = np.hypot(x, y)
    rib = (((r - 60.0) / 3.5) ** 2 + (z / 2.2) ** 2 <= 1.0) & (y > 0)
    ball = np.linalg.norm(np.stack([x, y - 10.0, z]), axis=0) <= 7.0
    data = np.where(rib | ball, 4, 0).astype(np.uint8)
    return Volume(data, np.diag([h, h, h, 1.0])), rib, ball


def _piece_volumes(mask, labels, pieces):
    """Volume (mL) of the mask's 0.5 level within 6 mm of each boolean label piece."""
    idx = np.argwhere(mask.values > 0.5).astype(np.float64)
    pts = idx @ mask.affine[:3, :3].T + mask.affine[:3, 3]
    ijk = np.rint((pts - labels.affine[:3, 3]) / np.diag(labels.affine)[:3]).astype(int)
    ijk = np.clip(ijk, 0, np.asarray(labels.shape) - 1)
    wvox = abs(np.linalg.det(mask.affine[:3, :3])) / 1000.0
    out = []
    for p in pieces:
        near = ndi.binary_dilation(p, iterations=int(6.0 / labels.spacing[0]))
        out.append(float(near[tuple(ijk.T)].sum()) * wvox)
    return out


def test_each_bone_piece_keeps_its_label_volume():
    labels, rib, ball = _rib_labels()
    vox = labels.voxel_volume_ml
    want = [rib.sum() * vox, ball.sum() * vox]
    # the build's bone smoothing at 7 mm edges: a 1.75 mm opening and a 1.5 mm Gaussian
    mask = smoothed_mask(
        labels, [4], sigma=1.5, work_spacing=1.5, keep_largest=False, open_radius=1.75
    )
    before = _piece_volumes(mask, labels, [rib, ball])
    assert before[0] < 0.8 * want[0]  # the thin rib loses most of its volume
    kept, stats = keep_piece_volumes(mask, labels, (4,), max_shift=2.25, name="bone")
    after = _piece_volumes(kept, labels, [rib, ball])
    assert stats["pieces"] == 2 and stats["capped"] == 0
    assert after[0] == pytest.approx(want[0], rel=0.03)
    assert after[1] == pytest.approx(want[1], rel=0.03)
    assert stats["after_ml"] == pytest.approx(sum(want), rel=0.03)
    # the grid, smoothing and cleaned volume are the mask's own
    assert kept.values.shape == mask.values.shape and kept.sigma == mask.sigma
    assert np.array_equal(kept.affine, mask.affine)


def test_piece_level_shift_is_capped():
    labels, _, _ = _rib_labels()
    mask = smoothed_mask(
        labels, [4], sigma=1.5, work_spacing=1.5, keep_largest=False, open_radius=1.75
    )
    small, stats = keep_piece_volumes(mask, labels, (4,), max_shift=0.2, name="bone")
    full, _ = keep_piece_volumes(mask, labels, (4,), max_shift=2.25, name="bone")
    assert stats["capped"] >= 1 and stats["max_shift_mm"] == pytest.approx(0.2)
    v0, v1, v2 = (ImplicitSurface([(m, 1.0, 0.0)]).volume() for m in (mask, small, full))
    assert v0 < v1 < v2
    with pytest.raises(ValueError, match="max_shift must be positive"):
        keep_piece_volumes(mask, labels, (4,), max_shift=0.0)


def test_a_thin_rib_keeps_its_volume_through_the_surface():
    labels, rib, ball = _rib_labels()
    want = np.array([rib.sum(), ball.sum()]) * labels.voxel_volume_ml
    mask = smoothed_mask(
        labels, [4], sigma=1.5, work_spacing=1.5, keep_largest=False, open_radius=1.75
    )
    kept, _ = keep_piece_volumes(mask, labels, (4,), max_shift=2.25, name="bone")
    implicit = ImplicitSurface([(kept, 1.0, 0.0)], name="bone")
    got = []
    for own in (False, True):
        s = surface_from_implicit(
            implicit, 5.0, "bone", keep="all", min_edge=2.5, retries=0, refine_levels=1,
            piece_volumes=own,
        )  # fmt: skip
        assert intersecting_pairs(s.points, s.faces).size == 0
        comp = face_components(s.faces)
        vol = component_volumes(s.points * 1e3, s.faces, comp) / 1000.0
        # pieces in the order rib (larger), ball
        got.append(np.sort(vol)[::-1])
    # one offset per piece: each within 3 % of its labels; one common offset (the chords
    # of the coarse ball cut deeper than the rib's finer ones) misses the ball by 8 %
    assert got[1] == pytest.approx(want, rel=0.03)
    assert np.abs(got[0] / want - 1).max() > 0.05


# ------------------------------------------------------------------ bone as tets
BALL = np.array([65.0, 0.0, 0.0])


def _ball_in_sphere(h: float = 2.0, centre: np.ndarray = BALL):
    """Labels on a grid of ``h`` mm: a 30 mm bone ball (label 4), by default 5 mm under the
    skin of a 100 mm body (label 1); the skin a sphere surface of the body's radius (metres)."""
    n = int(220 / h)
    x = (np.indices((n, n, n)).reshape(3, -1).T + 0.5) * h - 110.0
    r_body = np.linalg.norm(x, axis=1)
    ball = np.linalg.norm(x - centre, axis=1) <= 30.0
    data = np.where(ball, 4, np.where(r_body <= 100.0, 1, 0)).astype(np.uint8).reshape(n, n, n)
    affine = np.diag([h, h, h, 1.0])
    affine[:3, 3] = -110.0 + 0.5 * h
    p, f = _sphere(0.1, nsub=4)
    return Volume(data, affine), TriSurface(p, f, name="thorax")


class _Sphere:
    """An implicit surface stand-in: signed distance (mm, inside positive) to a sphere."""

    def __init__(self, radius_mm: float):
        self.r = radius_mm

    def value(self, x):
        return self.r - np.linalg.norm(x, axis=1)


def test_the_bone_lattice_covers_the_bone_and_keeps_off_the_skin():
    labels, skin = _ball_in_sphere()
    pts = bone_lattice(labels, 4, 6.0, [(skin, _Sphere(99.0), True)]) / 1e-3
    r = np.linalg.norm(pts - BALL, axis=1)
    # a body-centred cubic lattice: 2 points per 6 mm cube over the 30 mm ball and its
    # 1.5 mm margin (a quarter of the spacing; the half voxel diagonal adds up to 1.7 mm)
    assert r.max() <= 30.0 + 1.5 + 1.8
    assert pts.shape[0] == pytest.approx(2 * 4 / 3 * np.pi * 32.0**3 / 6.0**3, rel=0.15)
    # 3 mm (half the spacing) from the skin at least, where the ball comes within 5 mm
    assert np.linalg.norm(pts, axis=1).max() <= 97.0 + 1e-9
    assert np.linalg.norm(pts, axis=1).max() > 94.0
    assert bone_lattice(labels, 9, 6.0, []).shape == (0, 3)
    with pytest.raises(TetgenError, match="spacing"):
        bone_lattice(labels, 4, 0.0, [])


def test_bone_tets_take_the_labels_volume_and_shape():
    labels, skin = _ball_in_sphere()
    pts = bone_lattice(labels, 4, 6.0, [(skin, _Sphere(99.0), True)])
    mesh, _ = tetrahedralize(skin, max_volume={1: 20e-6}, interior_points=pts)
    # TetGen keeps every lattice point as a vertex
    assert cKDTree(mesh.nodes).query(pts)[0].max() < 1e-12
    out, stats = assign_label_region(mesh, labels, 4)
    bone_ml = np.abs(out.volumes[out.elem_regions == 4]).sum() * 1e6
    assert stats["mesh_ml"] == pytest.approx(bone_ml, abs=1e-3)
    assert stats["labels_ml"] == pytest.approx(4 / 3 * np.pi * 30.0**3 / 1000.0, rel=0.02)
    # the ball lies inside the skin: every labelled mL is meshable, and meshed
    assert stats["meshable_ml"] == pytest.approx(stats["labels_ml"], rel=0.01)
    assert bone_ml == pytest.approx(stats["meshable_ml"], rel=0.01)
    assert stats["dice"] > 0.9
    assert region_dice(out, labels, 4) == pytest.approx(stats["dice"], abs=1e-4)
    assert np.array_equal(out.elems, mesh.elems)
    # only soft tissue changes hands
    assert set(np.unique(out.elem_regions).tolist()) == {1, 4}
    with pytest.raises(TetgenError, match="no tet of region 1 overlaps label 9"):
        assign_label_region(mesh, labels, 9)


def test_bone_tets_keep_off_the_skin_and_still_take_the_volume():
    # the ball reaches through the skin: tets on the skin share its bone
    labels, skin = _ball_in_sphere(centre=np.array([75.0, 0.0, 0.0]))
    mesh, _ = tetrahedralize(skin, max_volume={1: 20e-6})
    on_skin = (face_adjacency(mesh.elems).neighbor < 0).any(axis=1)
    near, _ = assign_label_region(mesh, labels, 4, off_skin=False)
    assert np.count_nonzero(on_skin & (near.elem_regions == 4)) > 0
    out, stats = assign_label_region(mesh, labels, 4)
    assert not np.any(on_skin & (out.elem_regions == 4))
    bone_ml = np.abs(out.volumes[out.elem_regions == 4]).sum() * 1e6
    assert bone_ml == pytest.approx(stats["meshable_ml"], rel=0.03)


def test_label_fractions_are_shares_of_each_tet():
    labels, skin = _ball_in_sphere()
    mesh, _ = tetrahedralize(skin, max_volume={1: 2e-6})
    frac = label_fractions(mesh, labels, 4)
    r = np.linalg.norm(mesh.nodes[mesh.elems] / 1e-3 - BALL, axis=2)
    assert frac.min() >= 0 and frac.max() <= 1
    # tets inside the ball (their corners are) are all bone
    assert np.all(frac[r.max(axis=1) < 29.0] == 1.0)
    assert np.all(frac[r.min(axis=1) > 60.0] == 0.0)
    # the shares weigh up to the ball's volume
    vol = np.dot(np.abs(mesh.volumes), frac) * 1e6
    assert vol == pytest.approx(4 / 3 * np.pi * 30.0**3 / 1000.0, rel=0.03)
