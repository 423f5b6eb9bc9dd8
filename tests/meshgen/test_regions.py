"""Heart and bone as forward-mesh regions (``--regions``), tissue conductivities."""

from __future__ import annotations

import json

import numpy as np
import pytest

from meshgen import labels as L
from meshgen.conductivity import (
    BOUNDS,
    GABRIEL_1996,
    ConductivityError,
    conductivities,
    read_conductivities,
)
from meshgen.phantom import make_phantom
from meshgen.regions import (
    RegionError,
    check_regions_present,
    drop_small_pieces,
    label_counts,
    parse_regions,
)
from meshgen.sizes import get_sizes
from meshgen.surface.check import closest_distance
from meshgen.tetra.mesh import mesh_labels, volume_comparison
from meshgen.types import Volume
from tests.meshgen.organ_labels import phantom_labels_with_heart

MM = 1e-3


# ------------------------------------------------------------------ option parsing
def test_parse_regions_always_has_the_lungs_in_a_fixed_order():
    assert parse_regions(None) == (L.RIGHT_LUNG, L.LEFT_LUNG)
    assert parse_regions("lungs") == (L.RIGHT_LUNG, L.LEFT_LUNG)
    assert parse_regions("bone,heart") == (L.RIGHT_LUNG, L.LEFT_LUNG, L.HEART, L.BONE)
    assert parse_regions(["vessels"]) == (L.RIGHT_LUNG, L.LEFT_LUNG, L.GREAT_VESSELS)


def test_unknown_region_is_refused_with_the_choices():
    with pytest.raises(RegionError, match=r"unknown region 'liver'.*lungs, heart, vessels, bone"):
        parse_regions("lungs,liver")


def test_missing_organ_is_refused_by_name():
    lab = make_phantom(spacing_mm=8.0).labels
    # the phantom's truth has a heart: take it out
    lab = lab.with_data(np.where(lab.data == L.HEART, L.SOFT_TISSUE, lab.data).astype(np.uint8))
    with pytest.raises(RegionError, match=r"heart \(label 6\)"):
        check_regions_present(lab, parse_regions("heart"))
    # a label beyond the known ones is missing too (not an index error)
    with pytest.raises(RegionError, match=r"label 9"):
        check_regions_present(lab, [2, 9])
    check_regions_present(lab, parse_regions("lungs"))


def test_label_counts_equal_a_bincount():
    rng = np.random.default_rng(3)
    data = rng.integers(0, 8, size=(21, 17, 9)).astype(np.uint8)
    full = np.bincount(data.ravel(), minlength=8)
    assert label_counts(data, [2, 3, 6]) == {2: full[2], 3: full[3], 6: full[6]}
    assert label_counts(data.astype(np.int16), {7, 200}) == {7: full[7], 200: 0}


def test_small_bone_pieces_become_soft_tissue():
    data = np.ones((30, 30, 30), dtype=np.uint8)
    data[2:12, 2:12, 2:12] = L.BONE  # 1 mL at 1 mm voxels
    data[20:23, 20:23, 20:23] = L.BONE  # 27 uL
    data[25, 25, 25] = L.BONE
    lab = Volume(data, np.eye(4))
    out, stats = drop_small_pieces(lab, parse_regions("bone"), min_ml=0.5)
    d = np.asarray(out.data)
    assert (d == L.BONE).sum() == 1000
    assert d[21, 21, 21] == L.SOFT_TISSUE and d[25, 25, 25] == L.SOFT_TISSUE
    assert stats["bone"] == {"pieces": 3, "dropped": 2, "dropped_ml": 0.028}
    # nothing to drop: the same volume back
    same, _ = drop_small_pieces(out, parse_regions("bone"), min_ml=0.5)
    assert same is out


def test_sizes_give_heart_and_bone_their_own_edges_and_volumes():
    s = get_sizes("default")
    assert s.edge_of(L.HEART) == s.heart_edge and s.edge_of(L.BONE) == s.bone_edge
    assert s.volume_of(L.BONE) == s.bone_volume and s.volume_of(L.RIGHT_LUNG) == s.lung_volume
    with pytest.raises(Exception, match="organ_gap"):
        s.with_(organ_gap=0.0)
    with pytest.raises(Exception, match="organ_gap_ratio"):
        s.with_(organ_gap_ratio=-0.1)
    # bone as tets by default, with a lattice finer in the finer presets
    assert get_sizes("ultra-fine").bone_spacing < s.bone_spacing < get_sizes("coarse").bone_spacing
    with pytest.raises(Exception, match="bone_spacing"):
        s.with_(bone_spacing=-1.0)
    # the heart's gap to the lungs grows with its edge (flat tets in a thin gap)
    assert s.gap_of(L.HEART) == pytest.approx(s.organ_gap_ratio * s.heart_edge)
    assert s.with_(organ_gap=5.0).gap_of(L.HEART) == 5.0


# ------------------------------------------------------------------ conductivities
def test_default_conductivities_are_the_cited_table():
    c = conductivities()
    assert c == GABRIEL_1996
    assert c["heart"] == 0.7 and c["bone"] == 0.02 and c["lung_inflated"] < c["left_lung"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"liver": 0.2}', "unknown conductivity name 'liver'"),
        ('{"heart": 0}', "must be a positive number"),
        ('{"heart": -0.7}', "must be a positive number"),
        ('{"heart": NaN}', "JSON has no NaN"),
        ('{"heart": "0.7"}', "must be a number"),
        ('{"heart": true}', "must be a number"),
        ('{"heart": 500}', f"outside {BOUNDS[0]:g}..{BOUNDS[1]:g}"),
        ('{"heart": 0.7, "heart": 0.6}', "given twice"),
        ("[0.7]", "a JSON object"),
        ('{"heart": 0.7', "not valid JSON"),
    ],
)
def test_conductivity_file_errors_name_the_problem(tmp_path, text, message):
    path = tmp_path / "c.json"
    path.write_text(text)
    with pytest.raises(ConductivityError, match=message):
        read_conductivities(path)


def test_conductivity_file_overrides_only_what_it_names(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"heart": 0.6, "bone": 0.015}))
    c = read_conductivities(path)
    assert c["heart"] == 0.6 and c["bone"] == 0.015
    assert c["soft_tissue"] == GABRIEL_1996["soft_tissue"]
    with pytest.raises(ConductivityError, match="does not exist"):
        read_conductivities(tmp_path / "missing.json")


# ------------------------------------------------------------------ meshing
@pytest.fixture(scope="module")
def organ_meshes():
    lab = phantom_labels_with_heart()
    return lab, mesh_labels(lab, "coarse", organs=parse_regions("heart,bone"))


@pytest.mark.slow
def test_heart_and_bone_become_regions_with_their_volumes(organ_meshes):
    lab, m = organ_meshes
    regions = set(np.unique(m.forward.elem_regions).tolist())
    assert regions == {L.SOFT_TISSUE, L.RIGHT_LUNG, L.LEFT_LUNG, L.HEART, L.BONE}
    assert set(np.unique(m.inverse.elem_regions).tolist()) == {L.SOFT_TISSUE}
    vol = volume_comparison(m)
    counts = np.bincount(np.asarray(lab.data).ravel(), minlength=8) * lab.voxel_volume_ml
    assert vol["heart"]["segmented_ml"] == pytest.approx(counts[L.HEART], rel=1e-6)
    assert abs(vol["heart"]["relative"]) < 0.03
    # bone as tets (sizes.bone_spacing): the labels' volume in the soft tissue, which is
    # nearly all of it (what lies outside the smooth skin or in the lungs is not)
    assert abs(vol["bone"]["relative_cleared"]) < 0.01
    assert abs(vol["bone"]["relative"]) < 0.03
    assert vol["bone"]["cleared_ml"] <= vol["bone"]["segmented_ml"]
    assert m.organ_volumes["bone"]["dice"] > 0.7
    # the lungs are not changed by the extra organs
    for lung in ("right_lung", "left_lung"):
        assert abs(vol[lung]["relative"]) < 0.03


@pytest.mark.slow
def test_bone_keeps_its_gap_to_skin_and_lungs():
    # bone as a closed surface (bone_spacing 0)
    sizes = get_sizes("coarse").with_(bone_spacing=0.0)
    m = mesh_labels(phantom_labels_with_heart(), sizes, organs=parse_regions("bone"))
    s = m.surfaces
    bone = next(o for o, r in zip(s.organs, s.organ_regions, strict=True) if r == L.BONE)
    # the gap holds between the smooth surfaces; each triangulation may give up a fraction
    # of a mm of it (volume-restoring offset, chords), so half of it is what is checked
    to_skin = closest_distance(bone.points, s.thorax.points, s.thorax.faces) / MM
    assert to_skin.min() >= 0.5 * max(sizes.organ_gap, 0.25 * sizes.thorax_edge)
    for lung in s.lungs:
        to_lung = closest_distance(bone.points, lung.points, lung.faces) / MM
        assert to_lung.min() >= 0.5 * sizes.gap_of(L.BONE)
