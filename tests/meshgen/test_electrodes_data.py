"""Electrodes on the real LIDC chest-CT thorax (the issue's acceptance figures)."""

from __future__ import annotations

import numpy as np
import pytest

from eidors_bridge.figures.electrode_render import render_electrodes
from meshgen.electrodes import (
    ElectrodeShape,
    Layout,
    RingSpec,
    add_electrodes,
    default_layout,
    electrode_report,
)
from meshgen.electrodes.tri2d import triangle_min_angles
from meshgen.surface import quick_body_surface
from tests.meshgen.electrode_surfaces import is_closed_oriented

pytestmark = [pytest.mark.data, pytest.mark.slow]


@pytest.fixture(scope="module")
def thorax(shared_data_module):
    return quick_body_surface(shared_data_module("ct", "lidc_chest_ct_3mm.nii.gz"))


@pytest.fixture(scope="module")
def shared_data_module():
    from tests.conftest import data_file

    return data_file


def _check(surface, out, infos):
    rep = electrode_report(out, infos)
    assert rep.spacing_max_rel_dev < 0.01  # centre spacing equal within 1 %
    assert rep.area_max_rel_error < 0.02  # within 2 % of the requested area
    assert rep.area_cv < 0.01  # and within 1 % of each other
    assert rep.centre_max_distance < 1e-4  # centres on the surface (< 0.1 mm)
    assert rep.shared_vertices == 0 and rep.min_gap > 0  # no overlaps
    assert rep.all_simply_connected
    assert is_closed_oriented(out)
    ang = triangle_min_angles(out.points, out.faces)
    assert ang.min() >= triangle_min_angles(surface.points, surface.faces).min() - 1.0
    return rep


def test_two_rings_of_sixteen(thorax, tmp_path):
    out, infos = add_electrodes(thorax, default_layout(2, 16))
    rep = _check(thorax, out, infos)
    assert rep.n_electrodes == 32 and len(rep.spacing) == 2
    assert rep.area_max_rel_error < 1e-3 and rep.area_cv < 1e-3  # in fact much better
    # Electrode 1 on the anterior midline, electrode 2 towards the patient's right.
    c = np.array([i.centre for i in infos])
    assert c[0, 1] > c[:16, 1].mean() + 0.05 and c[1, 0] > c[0, 0]
    png = render_electrodes(out, tmp_path / "lidc_2x16.png", infos)
    assert png.stat().st_size > 50_000


def test_one_ring_of_thirty_two(thorax):
    out, infos = add_electrodes(thorax, default_layout(1, 32))
    rep = _check(thorax, out, infos)
    assert rep.n_electrodes == 32 and len(rep.spacing) == 1


def test_rectangular_zigzag_belt(thorax):
    lay = Layout(
        rings=(RingSpec(16, z_fraction=0.5, z_offsets_mm=(-25, 25)),),
        shape=ElectrodeShape.rect_mm(20, 30),
    )
    out, infos = add_electrodes(thorax, lay)
    _check(thorax, out, infos)


def test_pipeline_meshes_keep_quality_with_electrodes(shared_data_module):
    """segment_ct -> extract_surfaces -> electrodes -> TetGen (+ improvement), both meshes."""
    from meshgen.electrodes import electrodes_from_mesh, imprint_thorax_surfaces
    from meshgen.electrodes import mesh_electrode_infos as measure
    from meshgen.io import read_ct
    from meshgen.quality import quality_report
    from meshgen.segment.pipeline import segment_ct
    from meshgen.tetra.mesh import mesh_labels

    labels = segment_ct(read_ct(shared_data_module("ct", "lidc_chest_ct_3mm.nii.gz"))).labels
    elec = {}

    def imprint(surfaces):
        out, elec["fwd"], elec["inv"] = imprint_thorax_surfaces(surfaces, default_layout(2, 16))
        return out

    meshes = mesh_labels(labels, "default", prepare_surfaces=imprint)
    for mesh, infos in ((meshes.forward, elec["fwd"]), (meshes.inverse, elec["inv"])):
        q = quality_report(mesh)  # the meshing issue's bounds
        assert q.dihedral_in_band >= 0.999 and q.n_aspect_gt10 <= 0.001 * q.n_tets
        measured = measure(mesh, infos)
        a = np.array([m.area for m in measured])
        assert np.abs(a / np.array([i.shape.area for i in infos]) - 1).max() < 0.02
        assert a.std() / a.mean() < 0.01
        elecs = electrodes_from_mesh(mesh, infos=measured)
        assert len(elecs) == 32 and all(e.faces.shape[0] >= 6 for e in elecs)
    # The sizes with the default electrodes in: graded skin around 13-gon
    # electrodes (forward), hexagons (inverse).
    assert 45_000 <= meshes.forward.elems.shape[0] <= 60_000
    assert 6_000 <= meshes.inverse.elems.shape[0] <= 9_000
    assert all(i.n_faces >= 20 for i in elec["fwd"])
