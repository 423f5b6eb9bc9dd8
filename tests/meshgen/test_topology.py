"""Genus of surfaces and masks, and the repair of lung tunnels (issue 14, topology)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from skimage.measure import euler_number, marching_cubes

from meshgen import labels as L
from meshgen.errors import SegmentationError
from meshgen.segment.topology import (
    euler_characteristic,
    fill_handles,
    keep_topology,
    mask_topology,
)
from meshgen.surface.extract import extract_surfaces
from meshgen.surface.genus import region_genus, topology_record
from meshgen.surface.topology import component_genus
from meshgen.tetra.mesh import mesh_labels
from meshgen.thorax import load_labels
from tests.meshgen.synthetic_labels import ellipsoid_labels


def _grid(n: int = 64, half: float = 1.6):
    ax = np.linspace(-half, half, n)
    return np.meshgrid(ax, ax, np.linspace(-0.8, 0.8, n // 2), indexing="ij")


def _torus(x, y, z, cx: float = 0.0) -> np.ndarray:
    """Inside-positive field of a torus of radii 0.6 / 0.25 around (cx, 0, 0)."""
    return 0.25**2 - (np.hypot(x - cx, y) - 0.6) ** 2 - z**2


def _double_torus(x, y, z) -> np.ndarray:
    """Two tori side by side, fused where they meet: genus 2."""
    return np.maximum(_torus(x, y, z, -0.65), _torus(x, y, z, 0.65))


def _surface_genus(field: np.ndarray) -> list[int]:
    _, faces, _, _ = marching_cubes(np.pad(field, 1, constant_values=-1.0), 0.0)
    return component_genus(faces).tolist()


def test_genus_of_sphere_torus_double_torus():
    x, y, z = _grid()
    assert _surface_genus(0.7**2 - x**2 - y**2 - (2 * z) ** 2) == [0]
    assert _surface_genus(_torus(x, y, z)) == [1]
    assert _surface_genus(_double_torus(x, y, z)) == [2]
    # two separate pieces: one genus per piece
    two = np.maximum(_torus(x, y, z, -0.8), 0.2**2 - (x - 1.0) ** 2 - y**2 - z**2)
    assert sorted(_surface_genus(two)) == [0, 1]


def test_genus_refuses_open_surface():
    with pytest.raises(ValueError, match="closed surface"):
        component_genus(np.array([[0, 1, 2], [0, 2, 3]]))


def test_mask_topology_matches_skimage_and_counts_handles():
    x, y, z = _grid()
    torus, double = _torus(x, y, z) > 0, _double_torus(x, y, z) > 0
    assert mask_topology(torus).handles == 1
    assert mask_topology(double).handles == 2
    hollow = (x**2 + y**2 + (2 * z) ** 2 < 0.7**2) & (x**2 + y**2 + (2 * z) ** 2 > 0.3**2)
    t = mask_topology(hollow)
    assert (t.components, t.handles, t.cavities) == (1, 0, 1)
    rng = np.random.default_rng(3)
    noise = rng.random((14, 12, 10)) > 0.55
    assert euler_characteristic(noise) == euler_number(np.pad(noise, 1), connectivity=3)


def _drilled_ellipsoid(radius: int = 2):
    g = np.mgrid[-22:23, -16:17, -26:27]
    solid = (g[0] / 20.0) ** 2 + (g[1] / 14.0) ** 2 + (g[2] / 24.0) ** 2 < 1
    drilled = solid.copy()
    drilled[g[0] ** 2 + g[2] ** 2 <= radius**2] = False  # a channel along y, through it
    return solid, drilled


def test_fill_handles_plugs_a_drilled_tunnel():
    solid, drilled = _drilled_ellipsoid()
    assert mask_topology(drilled).handles == 1
    out, repairs = fill_handles(drilled, name="left_lung")
    assert mask_topology(out).handles == 0
    assert len(repairs) == 1
    # the plug lies in the channel, at the centre, and adds at most the channel back
    assert np.allclose(repairs[0].index, (22, 16, 26), atol=1.5)
    added = out & ~drilled
    assert 0 < added.sum() <= (solid & ~drilled).sum()
    assert not (added & ~solid).any()
    # a mask without handles comes back unchanged
    same, none = fill_handles(solid)
    assert none == [] and np.array_equal(same, solid)


def test_fill_handles_refuses_a_wide_tunnel_naming_region_and_place():
    _, drilled = _drilled_ellipsoid(radius=9)

    def where(ijk):
        return ijk * 2.0 - 40.0

    with pytest.raises(SegmentationError, match=r"left_lung mask has 1 tunnel.*closing of 2"):
        fill_handles(drilled, name="left_lung", max_radius=2, where=where)
    # not strict: what the closings could do, the tunnel still there
    out, _ = fill_handles(drilled, max_radius=2, strict=False)
    assert mask_topology(out).handles == 1 and not (drilled & ~out).any()


def test_keep_topology_undoes_an_opening_that_pierces_a_sheet():
    sheet = np.zeros((30, 30, 12), bool)
    sheet[3:27, 3:27, 3:6] = True  # a plate
    sheet[3:6, 3:6, 6:9] = True  # and a knob an opening may remove (no topology change)
    after = sheet.copy()
    after[10:20, 10:20, 3:6] = False  # a window through the plate: a handle
    after[3:6, 3:6, 6:9] = False
    assert mask_topology(sheet).handles == 0 and mask_topology(after).handles == 1
    out, back = keep_topology(sheet, after)
    assert mask_topology(out).handles == 0
    assert [b.voxels for b in back] == [300]  # the window is put back, the knob stays off
    assert not out[3:6, 3:6, 6:9].any()


def test_drilled_lung_label_is_repaired_in_the_surfaces_and_mesh():
    lab = ellipsoid_labels(spacing=4.0)
    data = np.asarray(lab.data).copy()
    # a 12 mm channel from front to back through the left lung (centre x = -65 mm)
    ijk = np.indices(data.shape)
    x = lab.affine[0, 0] * ijk[0] + lab.affine[0, 3]
    z = lab.affine[2, 2] * ijk[2] + lab.affine[2, 3]
    channel = ((x + 65.0) ** 2 + (z - 5.0) ** 2 <= 6.0**2) & (data == L.LEFT_LUNG)
    data[channel] = L.SOFT_TISSUE
    labels = lab.with_data(data)
    assert mask_topology(data == L.LEFT_LUNG).handles == 1
    meshes = mesh_labels(labels, "coarse", improve=False)
    topo = meshes.surfaces.topology
    assert topo["left_lung"]["genus"] == [0] and topo["right_lung"]["genus"] == [0]
    rep = topo["left_lung"]["repairs"]
    assert rep and rep[0]["stage"] == "mask"
    # the plug is in the channel (x -65, z 5 mm)
    assert abs(rep[0]["location_mm"][0] + 65.0) < 12 and abs(rep[0]["location_mm"][2] - 5.0) < 12
    genus = region_genus(meshes.forward)
    assert genus["left_lung"] == [0] and genus["right_lung"] == [0]
    record = json.loads(json.dumps(topology_record(meshes.surfaces, meshes.forward)))
    assert record["forward_regions"]["left_lung"] == [0]
    assert record["surfaces"]["left_lung"]["repairs"][0]["volume_ml"] > 0


@pytest.mark.slow
def test_phantom_lungs_are_genus_zero():
    """The phantom's left lung had genus 1 (``demo``, coarse) from the lung opening."""
    labels = load_labels(None).labels
    surfaces = extract_surfaces(labels, "coarse")
    assert surfaces.topology["right_lung"]["genus"] == [0]
    assert surfaces.topology["left_lung"]["genus"] == [0]


@pytest.mark.data
@pytest.mark.slow
def test_lidc_3mm_lungs_are_genus_zero(shared_data):
    labels = load_labels(shared_data("ct", "lidc_chest_ct_3mm.nii.gz")).labels
    meshes = mesh_labels(labels, "default", improve=False)
    for name in ("right_lung", "left_lung"):
        assert meshes.surfaces.topology[name]["genus"] == [0]
    genus = region_genus(meshes.forward)
    assert genus["left_lung"] == [0] and genus["right_lung"] == [0]
