"""Mesh improvement: never inverts, keeps surfaces/regions/markers, reaches the targets."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv
from scipy.spatial import Delaunay

from meshgen.improve.ops import TetTopology, in_sorted, tet_quality
from meshgen.improve.pipeline import improve_mesh, orient_positive
from meshgen.quality import dihedral_angles, tet_aspect_ratios
from meshgen.surface.topology import manifold_problems
from meshgen.tetra.mesh import tetrahedralize
from meshgen.types import TetMesh, TriSurface
from solver.topology import TET_FACES


def _sphere(radius, center=(0.0, 0.0, 0.0), nsub=3, name=""):
    s = pv.Icosphere(radius=radius, center=center, nsub=nsub)
    return TriSurface(np.asarray(s.points, float), s.faces.reshape(-1, 4)[:, 1:], name=name)


def _face_use(elems):
    tri = np.sort(elems[:, TET_FACES].reshape(-1, 3), axis=1)
    _, counts = np.unique(tri, axis=0, return_counts=True)
    return counts


def _spoiled_tetgen_mesh():
    """A good two-region TetGen mesh with interior nodes pushed into slivers."""
    outer = _sphere(0.1, name="thorax")
    c = outer.points[outer.faces].mean(axis=1)
    outer = TriSurface(outer.points, outer.faces, (c[:, 2] > 0.09).astype(int), name="thorax")
    mesh, _ = tetrahedralize(outer, [_sphere(0.04, (0.02, 0, 0), name="right_lung")],
                             max_volume={1: 3e-6, 2: 2e-6})  # fmt: skip
    topo = TetTopology(mesh.elems, mesh.elem_regions, mesh.nodes.shape[0])
    free = np.flatnonzero(~topo.fixed)
    rng = np.random.default_rng(3)
    nodes = mesh.nodes.copy()
    # Move nodes one at a time towards a random neighbour, keeping every tet positive.
    for v in rng.choice(free, size=60, replace=False):
        tets = topo.incidence[v].indices
        nb = np.setdiff1d(np.unique(mesh.elems[tets]), [v])
        target = nodes[rng.choice(nb)]
        for t in (0.9, 0.8, 0.7):
            trial = nodes.copy()
            trial[v] = nodes[v] + t * (target - nodes[v])
            if np.all(tet_quality(trial[mesh.elems[tets]]) > 0):
                nodes = trial
                break
    return TetMesh(nodes, mesh.elems, mesh.elem_regions, mesh.boundary, mesh.boundary_markers)


def test_improvement_repairs_slivers_and_keeps_everything_else():
    mesh = _spoiled_tetgen_mesh()
    q0 = tet_quality(mesh.nodes[mesh.elems])
    assert (q0 < 1).sum() > 30
    out, stats = improve_mesh(mesh)
    q = tet_quality(out.nodes[out.elems])
    assert stats.bad_before == (q0 < 1).sum()
    assert q.min() >= 1.0 and stats.bad_after == 0
    d = dihedral_angles(out.nodes, out.elems)
    assert d.min() >= 10.7 and d.max() <= 164.8
    assert tet_aspect_ratios(out.nodes, out.elems).max() <= 10.0
    assert np.all(out.volumes > 0)
    # Surfaces untouched: the boundary and interface nodes keep their positions, so the
    # total and region volumes are exact, and the boundary faces and markers are the same.
    topo = TetTopology(mesh.elems, mesh.elem_regions, mesh.nodes.shape[0])
    fixed_before = {tuple(x) for x in mesh.nodes[topo.fixed]}
    assert fixed_before <= {tuple(x) for x in out.nodes}
    assert stats.edge_collapses > 0 and stats.edge_removals > 0
    for r in (1, 2):
        assert np.abs(out.volumes[out.elem_regions == r]).sum() == pytest.approx(
            np.abs(mesh.volumes[mesh.elem_regions == r]).sum(), rel=1e-12
        )

    def faces(m):  # boundary faces by coordinates (node numbers change with collapses)
        return sorted(
            (tuple(sorted(map(tuple, m.nodes[f]))), int(k))
            for f, k in zip(m.boundary, m.boundary_markers, strict=True)
        )

    assert faces(out) == faces(mesh)
    assert _face_use(out.elems).max() == 2


def test_improvement_of_a_raw_delaunay_mesh_is_valid_and_deterministic():
    rng = np.random.default_rng(0)
    pts = rng.random((800, 3))
    elems = orient_positive(pts, Delaunay(pts).simplices.astype(np.int64))
    regions = np.where(pts[elems].mean(axis=1)[:, 0] < 0.5, 1, 2)
    topo = TetTopology(elems, regions, pts.shape[0])
    ti, kk = np.nonzero(topo.neighbor < 0)
    boundary = elems[ti[:, None], TET_FACES[kk]]
    mesh = TetMesh(pts, elems, regions, boundary, np.zeros(boundary.shape[0], dtype=int))
    a, sa = improve_mesh(mesh)
    b, sb = improve_mesh(mesh)
    assert np.array_equal(a.elems, b.elems) and np.array_equal(a.nodes, b.nodes)
    assert sa == sb
    assert np.all(a.volumes > 0)
    assert sa.bad_after < 0.7 * sa.bad_before
    assert sa.edge_removals > 0 and sa.moved_nodes > 0 and sa.caps_removed > 0
    qa = tet_quality(a.nodes[a.elems])
    assert qa.min() >= tet_quality(pts[elems]).min()
    # Still a conforming mesh whose boundary is a closed, oriented surface.
    assert _face_use(a.elems).max() == 2
    assert manifold_problems(a.boundary) == []
    assert set(np.unique(a.elem_regions).tolist()) == {1, 2}


def test_cap_with_two_markers_is_kept():
    """A cap whose two boundary faces carry different markers is an electrode edge."""
    rng = np.random.default_rng(1)
    pts = rng.random((400, 3))
    elems = orient_positive(pts, Delaunay(pts).simplices.astype(np.int64))
    regions = np.ones(elems.shape[0], dtype=int)
    topo = TetTopology(elems, regions, pts.shape[0])
    ti, kk = np.nonzero(topo.neighbor < 0)
    boundary = elems[ti[:, None], TET_FACES[kk]]
    alternating = np.arange(boundary.shape[0]) % 2 + 1
    mesh = TetMesh(pts, elems, regions, boundary, alternating)
    out, stats = improve_mesh(mesh)
    assert stats.bad_after < stats.bad_before
    # Every surviving boundary face keeps its marker; caps only where markers agreed.
    before = dict(zip(map(tuple, np.sort(boundary, axis=1)), alternating, strict=True))
    for f, m in zip(map(tuple, np.sort(out.boundary, axis=1)), out.boundary_markers,
                    strict=True):  # fmt: skip
        if f in before:
            assert before[f] == m
    assert set(np.unique(out.boundary_markers).tolist()) <= {1, 2}
    assert np.all(out.volumes > 0)


def test_orient_positive():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    e = orient_positive(nodes, np.array([[0, 2, 1, 3], [0, 1, 2, 3]]))
    p = nodes[e]
    assert np.all(np.linalg.det(p[:, 1:] - p[:, :1]) > 0)


def test_flat_tet_in_an_interface_pit_joins_the_other_region():
    """A bad tissue tet on two or three faces of a lung interface (a pit of the lung
    surface: all four nodes on it, so smoothing cannot help) becomes lung; good tets and
    tets touching the interface by one face stay."""
    from meshgen.improve.pipeline import _interface_cap_pass

    g = np.linspace(0.0, 1.0, 5)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pts = pts + np.random.default_rng(1).normal(scale=0.01, size=pts.shape)
    elems = orient_positive(pts, Delaunay(pts).simplices.astype(np.int64))
    regions = np.where(pts[elems].mean(axis=1)[:, 0] < 0.5, 2, 1).astype(np.int64)
    topo = TetTopology(elems, regions, pts.shape[0])
    n_con = topo.constrained_face.sum(axis=1)
    interface_only = (topo.neighbor >= 0).all(axis=1)
    caps = np.flatnonzero((n_con >= 2) & interface_only & (regions == 1))
    ones = np.flatnonzero((n_con == 1) & interface_only & (regions == 1))
    assert caps.size and ones.size
    q = np.full(elems.shape[0], 2.0)
    pick = caps[0]
    q[[pick, ones[0]]] = 0.1
    new, k = _interface_cap_pass(pts, elems, regions, topo, q, 1.25)
    changed = np.flatnonzero(new != regions)
    assert k == 1 and changed.tolist() == [pick] and new[pick] == 2


def test_in_sorted_is_isin_for_sorted_keys():
    rng = np.random.default_rng(5)
    keys = np.unique(rng.integers(0, 500, size=120))
    values = rng.integers(-3, 520, size=(40, 4))
    assert np.array_equal(in_sorted(values, keys), np.isin(values, keys))
    assert not in_sorted(values, keys[:0]).any()
