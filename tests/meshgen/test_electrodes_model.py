"""Electrodes through TetGen into the solver's model, and the electrode files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eidors_bridge.figures.electrode_render import render_electrodes
from meshgen.electrodes import (
    Layout,
    RingSpec,
    add_electrodes,
    electrodes_from_mesh,
    mesh_electrode_infos,
    read_electrodes_json,
    write_electrodes_json,
    write_mesh_electrodes,
)
from meshgen.electrodes.model import electrode_faces
from meshgen.errors import ElectrodeError
from meshgen.types import TetMesh
from solver.model import boundary_faces
from tests.meshgen.electrode_surfaces import ellipsoid_surface


def _tetrahedralize(surface, switches="pq1.5/20QY"):
    """TetGen with facet markers (marker + 1: TetGen's 0 means 'unmarked')."""
    tetgen = pytest.importorskip("tetgen")
    tg = tetgen.TetGen(
        surface.points, surface.faces.astype(np.int32), (surface.markers + 1).astype(np.int32)
    )
    nodes, elems, *_ = tg.tetrahedralize(switches=switches)
    elems = elems.astype(np.int64)
    tri = np.sort(np.asarray(tg.trifaces, dtype=np.int64), axis=1)
    tmark = np.asarray(tg.triface_markers, dtype=np.int64) - 1
    bdy = boundary_faces(elems)
    n = nodes.shape[0]
    key = (tri[:, 0] * n + tri[:, 1]) * n + tri[:, 2]
    order = np.argsort(key)
    pos = np.searchsorted(key[order], (bdy[:, 0] * n + bdy[:, 1]) * n + bdy[:, 2])
    return TetMesh(nodes, elems, np.ones(len(elems), dtype=np.int64), bdy, tmark[order][pos])


@pytest.fixture(scope="module")
def imprinted():
    s = ellipsoid_surface(subdiv=4)
    lay = Layout(
        rings=(RingSpec(8, z_fraction=0.5),), z_contacts=tuple(0.01 * (k + 1) for k in range(8))
    )
    return add_electrodes(s, lay)


@pytest.fixture(scope="module")
def mesh(imprinted):
    return _tetrahedralize(imprinted[0])


def test_electrodes_survive_tetgen_as_whole_faces(imprinted, mesh):
    _out, infos = imprinted
    measured = mesh_electrode_infos(mesh, infos)
    for a, b in zip(infos, measured, strict=True):
        assert b.area == pytest.approx(a.area, rel=1e-9)  # coplanar splits keep the area
        assert b.n_faces >= a.n_faces
    assert set(np.unique(mesh.boundary_markers)) == set(range(9))


def test_solver_electrodes_from_mesh(imprinted, mesh):
    _, infos = imprinted
    elecs = electrodes_from_mesh(mesh, infos=infos)
    assert len(elecs) == 8
    bdy = {tuple(f) for f in np.sort(mesh.boundary, axis=1)}
    for k, e in enumerate(elecs, start=1):
        assert np.array_equal(e.nodes, np.unique(e.faces))
        assert all(tuple(f) in bdy for f in np.sort(e.faces, axis=1))
        assert e.z_contact == pytest.approx(0.01 * k)
        assert e.name == f"ring 1 electrode {k}"
    plain = electrodes_from_mesh(mesh, z_contact=0.02)
    assert [e.z_contact for e in plain] == [0.02] * 8
    with pytest.raises(ElectrodeError, match="3 contact impedances for 8"):
        electrodes_from_mesh(mesh, z_contact=[0.1, 0.2, 0.3])


def test_missing_electrode_is_an_error():
    b = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4]])
    with pytest.raises(ElectrodeError, match=r"electrode\(s\) \[2\] have no boundary faces"):
        electrode_faces(b, np.array([1, 0, 3]), 3)


def test_vtu_and_json_files(tmp_path, imprinted, mesh):
    meshio = pytest.importorskip("meshio")
    _, infos = imprinted
    vtu, js, measured = write_mesh_electrodes(tmp_path, mesh, infos, prefix="inv_")
    assert (vtu.name, js.name) == ("inv_electrodes.vtu", "inv_electrodes.json")
    m = meshio.read(vtu)
    assert m.points.shape == mesh.nodes.shape  # the mesh's own points
    cells = m.cells_dict["triangle"]
    num = m.cell_data_dict["electrode"]["triangle"]
    assert cells.shape[0] == (mesh.boundary_markers > 0).sum()
    assert set(np.unique(num)) == set(range(1, 9))
    doc = json.loads(js.read_text())
    assert doc["summary"]["n_electrodes"] == 8
    assert doc["summary"]["area_cv"] < 1e-3
    e3 = doc["electrodes"][2]
    assert (e3["number"], e3["ring"], e3["contact_impedance_ohm_m2"]) == (3, 1, 0.03)
    assert e3["n_faces"] == measured[2].n_faces
    back = read_electrodes_json(js)
    assert [b.area for b in back] == pytest.approx([i.area for i in measured])
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "inv_electrodes.json",
        "inv_electrodes.vtu",
    ]


def test_json_complex_contact_impedance_round_trip(tmp_path, imprinted):
    from dataclasses import replace

    _, infos = imprinted
    z = [replace(infos[0], z_contact=complex(0.01, 0.002))]
    back = read_electrodes_json(write_electrodes_json(tmp_path / "e.json", z))
    assert back[0].z_contact == complex(0.01, 0.002)
    with pytest.raises(ElectrodeError, match="malformed"):
        (tmp_path / "bad.json").write_text('{"electrodes": [{}]}')
        read_electrodes_json(tmp_path / "bad.json")


@pytest.mark.parametrize("backend", ["auto", "matplotlib"])
def test_render_png(tmp_path, imprinted, backend):
    import matplotlib.image

    out, infos = imprinted
    path = render_electrodes(
        out, tmp_path / "electrodes.png", infos, size=(800, 400), backend=backend
    )
    img = matplotlib.image.imread(path)
    assert img.shape[:2] == (400, 800)
    rgb = img[..., :3].reshape(-1, 3)
    assert rgb.std(axis=0).max() > 0.05  # not a blank picture
    colours = np.unique(np.round(rgb * 20), axis=0)
    assert len(colours) > 20
    assert sorted(p.name for p in tmp_path.iterdir()) == ["electrodes.png"]
