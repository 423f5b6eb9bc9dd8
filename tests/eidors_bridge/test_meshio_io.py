"""Meshes from other tools through meshio: regions, electrodes, orientation, errors."""

from __future__ import annotations

import meshio
import numpy as np
import pytest

from eidors_bridge import FormatError, read_mat, write_mat
from eidors_bridge.meshes.meshio_io import mesh_to_forward_model, read_mesh, write_model_vtu
from tests.eidors_bridge.helpers import cube_model


def _face_sets(model):
    return [sorted(map(tuple, np.sort(e.faces, axis=1))) for e in model.electrodes]


def test_vtu_round_trip_keeps_regions_and_electrodes(tmp_path):
    m = cube_model()
    sigma = np.linspace(0.5, 1.5, m.n_elems)
    write_model_vtu(tmp_path / "m.vtu", m, cell_data={"conductivity": sigma})
    mesh = read_mesh(tmp_path / "m.vtu")
    np.testing.assert_array_equal(mesh.nodes, m.nodes)
    assert (mesh.volumes > 0).all()
    back = mesh_to_forward_model(mesh, region_names={1: "background", 2: "top"})
    assert list(back.regions) == ["background", "top"]
    for k in m.regions:
        np.testing.assert_array_equal(back.regions[k], m.regions[k])
    assert _face_sets(back) == _face_sets(m)
    assert meshio.read(tmp_path / "m.vtu").cell_data["conductivity"][0].tolist() == sigma.tolist()


def test_gmsh_physical_ids_and_boundary_offset(tmp_path):
    m = cube_model()
    regions = np.where(np.isin(np.arange(m.n_elems), m.regions["top"]), 7, 3)
    tri = np.concatenate([e.faces for e in m.electrodes])
    phys_tri = 100 + np.repeat(np.arange(1, m.n_elec + 1), [e.faces.shape[0] for e in m.electrodes])
    # Nodes in mm and an extra unused point, as other tools write them.
    pts = np.vstack([m.nodes * 1000.0, [[5e3, 5e3, 5e3]]])
    mm = meshio.Mesh(
        pts,
        [("tetra", m.elems), ("triangle", tri)],
        cell_data={"gmsh:physical": [regions, phys_tri], "gmsh:geometrical": [regions, phys_tri]},
    )
    meshio.write(tmp_path / "m.msh", mm, file_format="gmsh22", binary=False)
    mesh = read_mesh(tmp_path / "m.msh", scale=1e-3)
    assert mesh.nodes.shape[0] == m.n_nodes  # the unused point is dropped
    np.testing.assert_allclose(mesh.nodes, m.nodes, atol=1e-12)
    model = mesh_to_forward_model(mesh)
    assert list(model.regions) == ["region_3", "region_7"]
    assert model.regions["region_7"].tolist() == sorted(m.regions["top"].tolist())
    assert _face_sets(model) == _face_sets(m)


def test_negative_tets_are_reoriented(tmp_path):
    m = cube_model(n=2)
    flipped = m.elems.copy()
    flipped[::2] = flipped[::2][:, [1, 0, 2, 3]]
    meshio.write(tmp_path / "f.vtu", meshio.Mesh(m.nodes, [("tetra", flipped)]))
    mesh = read_mesh(tmp_path / "f.vtu")
    assert (mesh.volumes > 0).all()
    assert (mesh.elem_regions == 1).all()  # no region data: one region


def test_mesh_to_eidors_file(tmp_path):
    """A foreign mesh gets electrodes from its markers and becomes an EIDORS fwd_model."""
    m = cube_model()
    write_model_vtu(tmp_path / "m.vtu", m)
    model = mesh_to_forward_model(read_mesh(tmp_path / "m.vtu"), z_contact=0.02)
    write_mat(tmp_path / "m.mat", fwd_model=model)
    back = read_mat(tmp_path / "m.mat")["fwd_model"]
    assert back.n_elec == m.n_elec and back.electrodes[0].z_contact == 0.02


def test_errors_name_the_problem(tmp_path):
    meshio.write(
        tmp_path / "tri.vtu", meshio.Mesh(np.eye(3), [("triangle", np.array([[0, 1, 2]]))])
    )
    with pytest.raises(FormatError, match=r"no tetrahedra \(cell types: triangle\)"):
        read_mesh(tmp_path / "tri.vtu")
    write_model_vtu(tmp_path / "m.vtu", cube_model(n=2))
    with pytest.raises(FormatError, match="no cell data 'tissue'"):
        read_mesh(tmp_path / "m.vtu", region_key="tissue")
    (tmp_path / "junk.vtu").write_text("not xml")
    with pytest.raises(FormatError, match="meshio cannot read it"):
        read_mesh(tmp_path / "junk.vtu")
