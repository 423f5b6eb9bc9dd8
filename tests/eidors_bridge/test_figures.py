"""Figures: every PNG exists at its size and is not blank; the slice sampler is exact."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
from pathlib import Path

import numpy as np
import pytest

from eidors_bridge.figures import (
    FigureError,
    TetLocator,
    _scene,
    animate_time_series,
    axial_slice,
    interpolate_nodes,
    plot_current_streamlines,
    plot_electrodes,
    plot_forward_mesh,
    plot_lcurve,
    plot_quality_histograms,
    plot_reconstruction,
    plot_segmentation,
    plot_sensitivity,
    plot_time_series,
    rendering_backend,
    sample_elements,
)
from eidors_bridge.figures._labels import boxes_overlap
from eidors_bridge.figures._meshdata import electrode_frames, mesh_data, subset_boundary
from eidors_bridge.figures._scene import render, render_many
from eidors_bridge.figures.electrode_render import (
    _pyvista_pictures,
    electrode_panels,
    render_electrodes,
    visible_electrodes,
)
from eidors_bridge.figures.electrodes import electrode_surface
from meshgen.electrodes import add_electrodes, default_layout
from meshgen.phantom import make_phantom
from meshgen.surface import quick_body_surface
from meshgen.types import TetMesh
from solver.examples import grid_mesh
from solver.model import Electrode, ForwardModel, boundary_faces
from solver.stim import mk_stim_patterns

PIL = pytest.importorskip("PIL.Image")

A, B, H = 0.15, 0.10, 0.2  # thorax semi-axes and height, metres
LUNGS = ((0.06, 0.0, 0.0), (-0.06, 0.0, 0.0))  # right (+x), left lung centres
LUNG_AXES = (0.04, 0.06, 0.07)


def _thorax_mesh(maxvol: float = 6e-6, n_elec: int = 16) -> TetMesh:
    """An elliptic cylinder with two ellipsoidal lungs (regions 2, 3), a ring of electrodes."""
    import pyvista as pv
    import tetgen

    nt, nz = 48, 9
    t = 2 * np.pi * np.arange(nt) / nt
    z = np.linspace(-H / 2, H / 2, nz)
    ring = np.column_stack([A * np.cos(t), B * np.sin(t)])
    pts = np.vstack([np.column_stack([np.tile(ring, (nz, 1)), np.repeat(z, nt)]),
                     [[0, 0, -H / 2], [0, 0, H / 2]]])  # fmt: skip
    i, k = np.meshgrid(np.arange(nt), np.arange(nz - 1), indexing="ij")
    a, b = (k * nt + i).ravel(), (k * nt + (i + 1) % nt).ravel()
    side = np.concatenate([np.column_stack([a, b, b + nt]), np.column_stack([a, b + nt, a + nt])])
    bot = np.column_stack([np.full(nt, nz * nt), (np.arange(nt) + 1) % nt, np.arange(nt)])
    top = np.column_stack([np.full(nt, nz * nt + 1), (nz - 1) * nt + np.arange(nt),
                           (nz - 1) * nt + (np.arange(nt) + 1) % nt])  # fmt: skip
    outer = pv.PolyData(pts, np.hstack([np.full((len(side) + 2 * nt, 1), 3),
                                        np.vstack([side, bot, top])]).ravel())  # fmt: skip
    surf = outer
    for c in LUNGS:
        s = pv.Sphere(radius=1.0, theta_resolution=14, phi_resolution=10)
        s.points[:] = s.points * LUNG_AXES + c
        surf = surf.merge(s)
    tg = tetgen.TetGen(np.asarray(surf.points, float), surf.faces.reshape(-1, 4)[:, 1:])
    tg.add_region(1, (0.0, 0.085, 0.0), maxvol)
    tg.add_region(2, LUNGS[0], maxvol)
    tg.add_region(3, LUNGS[1], maxvol)
    nodes, elems, attr, _ = tg.tetrahedralize(switches=f"pq1.4Aa{maxvol}Q")
    elems = np.asarray(elems, np.int64)
    bdy = boundary_faces(elems)
    c = np.asarray(nodes)[bdy].mean(axis=1)
    ang = np.arctan2(c[:, 1] / B, c[:, 0] / A)
    band = (np.abs(c[:, 2]) < 0.02) & (np.abs(np.hypot(c[:, 0] / A, c[:, 1] / B) - 1) < 0.05)
    markers = np.zeros(len(bdy), np.int64)
    for k in range(n_elec):
        d = np.angle(np.exp(1j * (ang - (np.pi / 2 - 2 * np.pi * k / n_elec))))
        markers[band & (np.abs(d) < 0.12)] = k + 1
    return TetMesh(nodes, elems, np.asarray(attr).astype(np.int64).ravel(), bdy, markers)


def _model(tm: TetMesh) -> ForwardModel:
    n = int(tm.boundary_markers.max())
    el = [Electrode([], tm.boundary[tm.boundary_markers == k]) for k in range(1, n + 1)]
    stim, sel = mk_stim_patterns(n, 1, "{ad}", "{ad}", (), 1.0)
    regions = {"soft_tissue": np.flatnonzero(tm.elem_regions == 1),
               "right_lung": np.flatnonzero(tm.elem_regions == 2),
               "region_3": np.flatnonzero(tm.elem_regions == 3)}  # fmt: skip
    return ForwardModel(tm.nodes, tm.elems, el, stim, regions=regions, boundary=tm.boundary,
                        meas_select=sel)  # fmt: skip


@pytest.fixture(scope="module")
def thorax():
    tm = _thorax_mesh()
    assert set(np.unique(tm.elem_regions)) == {1, 2, 3}
    assert tm.boundary_markers.max() == 16
    return tm, _model(tm)


@pytest.fixture(scope="module")
def phantom():
    return make_phantom(spacing_mm=8.0)


def assert_picture(path, size, min_colours=8, min_std=8.0):
    """The PNG exists, has ``size`` (w, h), and is not blank."""
    assert path.is_file()
    with PIL.open(path) as im:
        assert im.size == tuple(size)
        rgb = np.asarray(im.convert("RGB"))
    assert rgb.std() > min_std
    assert np.unique(rgb.reshape(-1, 3), axis=0).shape[0] >= min_colours
    assert not list(path.parent.glob(".*.tmp*")), "temporary file left behind"


# ---------------------------------------------------------------- sampling


def _box(n=4):
    ax = np.linspace(0.0, 1.0, n + 1)
    return grid_mesh(ax, ax * 0.8, ax * 0.6)


def test_interpolate_linear_field_is_exact():
    nodes, elems = _box()
    rng = np.random.default_rng(0)
    nodes = nodes + rng.normal(0, 0.01, nodes.shape) * (nodes > 0) * (nodes < [1, 0.8, 0.6])
    grad, c0 = np.array([2.0, -3.0, 0.5]), 1.25
    pts = rng.uniform([0.05, 0.05, 0.05], [0.95, 0.75, 0.55], (2000, 3))
    got = interpolate_nodes(nodes, elems, nodes @ grad + c0, pts)
    np.testing.assert_allclose(got, pts @ grad + c0, atol=1e-12)


def test_located_tets_contain_the_points_and_match_brute_force():
    nodes, elems = _box(3)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.2, 1.2, (600, 3))
    elem, bary = TetLocator.from_mesh(nodes, elems).locate(pts)
    p = nodes[elems]
    # Brute force: barycentric coordinates of every point in every tet.
    t = np.linalg.inv(np.transpose(p[:, 1:] - p[:, :1], (0, 2, 1)))
    b = np.einsum("mij,pmj->pmi", t, pts[:, None] - p[None, :, 0])
    b = np.concatenate([1 - b.sum(axis=2, keepdims=True), b], axis=2)
    inside_any = (b.min(axis=2) >= -1e-9).any(axis=1)
    np.testing.assert_array_equal(elem >= 0, inside_any)
    hit = elem >= 0
    assert hit.sum() > 100 and (~hit).sum() > 100
    np.testing.assert_allclose(np.einsum("pk,pkd->pd", bary[hit], p[elem[hit]]), pts[hit],
                               atol=1e-12)  # fmt: skip
    assert bary[hit].min() >= -1e-9


def test_non_convex_mesh_leaves_the_notch_empty():
    nodes, elems = grid_mesh(*(np.linspace(0, 1, 5),) * 3)
    cen = nodes[elems].mean(axis=1)
    keep = ~((cen[:, 0] > 0.5) & (cen[:, 1] > 0.5))  # an L-shaped prism
    elems = elems[keep]
    pts = np.array([[0.75, 0.75, 0.5], [0.25, 0.75, 0.5], [0.75, 0.25, 0.5], [0.6, 0.6, 0.1]])
    v = sample_elements(nodes, elems, np.arange(len(elems), dtype=float), pts)
    assert np.isnan(v[0]) and np.isnan(v[3])
    assert np.isfinite(v[1]) and np.isfinite(v[2])


def test_axial_slice_of_a_linear_field():
    nodes, elems = _box(8)
    cen = nodes[elems].mean(axis=1)
    f = lambda x, y: 3.0 * x - 2.0 * y  # noqa: E731
    sl = axial_slice(nodes, elems, f(cen[:, 0], cen[:, 1]), 0.3, n_pixels=50)
    gx, gy = np.meshgrid(sl.x, sl.y)
    assert sl.data.shape == (40, 50) and np.isfinite(sl.data).all()
    # Piecewise-constant element values: error at most |grad| times a tet's size.
    h = 1.0 / 8 * np.sqrt(3)
    assert np.abs(sl.data - f(gx, gy)).max() <= np.hypot(3, 2) * h
    assert np.abs(sl.data - f(gx, gy)).mean() < 0.25 * np.hypot(3, 2) * h
    frames = np.stack([f(cen[:, 0], cen[:, 1]), -f(cen[:, 0], cen[:, 1])], axis=1)
    sl2 = axial_slice(nodes, elems, frames, 0.3, n_pixels=50)
    np.testing.assert_allclose(sl2.data[..., 1], -sl.data)


def test_sample_elements_rejects_wrong_length():
    nodes, elems = _box(2)
    with pytest.raises(FigureError, match="element values"):
        sample_elements(nodes, elems, np.zeros(3), np.zeros((1, 3)))


# ---------------------------------------------------------------- mesh helpers


def test_mesh_data_agrees_for_tetmesh_and_model(thorax):
    tm, fm = thorax
    a, b = mesh_data(tm), mesh_data(fm)
    np.testing.assert_array_equal(a.regions, b.regions)
    assert len(a.electrodes) == len(b.electrodes) == 16
    ka = {tuple(sorted(f)): m for f, m in zip(a.boundary.tolist(), a.markers, strict=True)}
    kb = {tuple(sorted(f)): m for f, m in zip(b.boundary.tolist(), b.markers, strict=True)}
    assert ka == kb
    centres, normals, areas = electrode_frames(b)
    # Outward normals on a cylinder around the z axis point away from it.
    assert np.all(np.einsum("ij,ij->i", normals[:, :2], centres[:, :2]) > 0)
    assert np.all(areas > 0)


def test_subset_boundary_of_whole_mesh_is_the_boundary(thorax):
    tm, _ = thorax
    faces, owner = subset_boundary(tm.elems)
    assert {tuple(sorted(f)) for f in faces.tolist()} == {
        tuple(sorted(f)) for f in tm.boundary.tolist()
    }
    assert np.all(np.isin(faces, tm.elems[owner]).all(axis=1))


def _centre(img, rgb):
    near = np.all(np.abs(img.astype(int) - np.array(rgb) * 255) < 60, axis=2)
    assert near.sum() > 10, f"colour {rgb} not in the picture"
    r, c = np.nonzero(near)
    return r.mean() / img.shape[0], c.mean() / img.shape[1]


@pytest.mark.parametrize("backend", ["pyvista", "matplotlib"])
def test_views_follow_ras(backend):
    """Patient's right (+x) where each view's caption says; the anterior (+y) side up in the
    axial views; the head (+z) up otherwise."""
    from eidors_bridge.figures._scene import Layer

    if backend == "pyvista" and rendering_backend("auto") != "pyvista":
        pytest.skip("no off-screen OpenGL here")
    red, green, blue = (1.0, 0.0, 0.0), (0.0, 0.8, 0.0), (0.0, 0.0, 1.0)
    box = np.array(np.meshgrid(*[[-150.0, 150.0]] * 3)).reshape(3, -1).T
    layers = [
        Layer("points", box, color=(1.0, 1.0, 1.0), size=1),
        Layer("points", np.array([[100.0, 0, 0]]), color=red, size=25, lit=False),
        Layer("points", np.array([[0, 100.0, 0]]), color=green, size=25, lit=False),
        Layer("points", np.array([[0, 0, 100.0]]), color=blue, size=25, lit=False),
    ]
    views = ("anterior", "posterior", "superior", "inferior", "left")
    imgs = dict(zip(views, render_many([(layers, v) for v in views], (160, 160), backend),
                    strict=True))  # fmt: skip
    right = {"anterior": "left", "posterior": "right", "superior": "right", "inferior": "left"}
    for view, side in right.items():
        col = _centre(imgs[view], red)[1]
        assert (col < 0.45) if side == "left" else (col > 0.55), view
    for view in ("superior", "inferior"):
        assert _centre(imgs[view], green)[0] < 0.45, view
    for view in ("anterior", "posterior", "left"):
        assert _centre(imgs[view], blue)[0] < 0.45, view
    # Left lateral: anterior on the image left.
    assert _centre(imgs["left"], green)[1] < 0.45


def test_no_opengl_falls_back_or_raises(monkeypatch, caplog):
    from eidors_bridge.figures import _scene

    monkeypatch.setattr(_scene, "_probe_opengl", lambda: "exit code 1: no EGL device")
    with caplog.at_level("WARNING"):
        assert rendering_backend("auto") == "matplotlib"
    assert "no EGL device" in caplog.text
    with pytest.raises(FigureError, match="VTK_DEFAULT_OPENGL_WINDOW"):
        rendering_backend("pyvista")


def test_opengl_probe_started_early_runs_once_and_forked_children_inherit_it(monkeypatch):
    # a build starts the probe while it meshes; its figure children must not probe again
    monkeypatch.setattr(_scene, "_PROBE_RUN", {})
    monkeypatch.setattr(_scene, "_PROBE", "import sys; sys.exit(3)")
    _scene.start_opengl_probe()
    proc = _scene._PROBE_RUN["proc"]
    _scene.start_opengl_probe()  # idempotent: the same process
    assert _scene._PROBE_RUN["proc"] is proc
    assert _scene._probe_opengl() == "exit code 3: "
    assert "proc" not in _scene._PROBE_RUN and proc.returncode == 3

    def child(conn):
        conn.send((_scene._probe_opengl(), "proc" in _scene._PROBE_RUN))

    ctx = mp.get_context("fork")
    parent, end = ctx.Pipe(duplex=False)
    p = ctx.Process(target=child, args=(end,))
    p.start()
    assert parent.recv() == ("exit code 3: ", False)
    p.join()


def test_face_keys_ignore_vertex_order_at_any_mesh_size():
    from solver.topology import face_keys

    f = np.array([[3, 1, 2], [0, 1, 2], [2, 3, 1]])
    for n in (4, 10**7):  # int64 keys, and byte-string keys past ~1.6 M nodes
        k = face_keys(f, n)
        assert k[0] == k[2] and k[0] != k[1] and np.unique(k).size == 2


def test_backend_and_view_errors():
    with pytest.raises(FigureError, match="backend"):
        rendering_backend("opengl")
    with pytest.raises(FigureError, match="unknown view"):
        render([], "sideways", backend="matplotlib")


# ---------------------------------------------------------------- figures


def test_segmentation(tmp_path, phantom):
    out = plot_segmentation(phantom.ct, phantom.labels, tmp_path / "seg.png", size=(900, 360))
    assert_picture(out, (900, 360))
    bad = phantom.labels.with_data(phantom.labels.data[:-1])
    with pytest.raises(FigureError, match="grid"):
        plot_segmentation(phantom.ct, bad, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_forward_mesh_both_inputs_and_backends(tmp_path, thorax):
    tm, fm = thorax
    assert_picture(plot_forward_mesh(tm, tmp_path / "a.png", size=(900, 340)), (900, 340))
    out = plot_forward_mesh(fm, tmp_path / "b.png", size=(600, 260), backend="matplotlib")
    assert_picture(out, (600, 260))


def test_electrodes(tmp_path, thorax):
    _, fm = thorax
    assert_picture(plot_electrodes(fm, tmp_path / "e.png", size=(640, 320)), (640, 320))
    out = plot_electrodes(fm, tmp_path / "m.png", size=(900, 300), backend="matplotlib")
    assert_picture(out, (900, 300))


PANEL = (492, 560)  # one panel of the default 2500 x 600 picture


def assert_labels_sound(surface, infos, panels):
    """Each panel numbers exactly the electrodes it sees, in boxes inside the panel that
    overlap no other box; every electrode is numbered in some panel."""
    numbered = set()
    for p in panels:
        seen = {infos[i].number for i in np.flatnonzero(p.visible)}
        texts = [lab.text for lab in p.labels]
        assert sorted(texts, key=int) == sorted(map(str, seen), key=int), p.name
        d = p.frame.direction
        assert all(infos[i].normal @ d > 0.25 for i in np.flatnonzero(p.visible))  # facing
        for a, lab in enumerate(p.labels):
            x0, y0, x1, y1 = lab.box
            assert 0 <= x0 < x1 <= PANEL[0] and 0 <= y0 < y1 <= PANEL[1]
            for other in p.labels[a + 1 :]:
                assert not boxes_overlap(lab.box, other.box), (p.name, lab.text, other.text)
        numbered |= seen
    assert numbered == {i.number for i in infos}


def test_electrode_labels_on_the_cylinder(thorax):
    surface, infos = electrode_surface(thorax[1])
    panels = electrode_panels(surface, infos, PANEL)
    assert [p.name for p in panels] == ["anterior", "left", "posterior", "right"]
    assert_labels_sound(surface, infos, panels)
    # electrode 1 sits on the anterior midline: seen from the front only
    assert [bool(p.visible[0]) for p in panels] == [True, False, False, False]


@pytest.fixture(scope="module")
def phantom_electrodes(phantom):
    hu = np.where(phantom.labels.data > 0, 0.0, -1000.0).astype(np.float32)
    body = dataclasses.replace(phantom.labels, data=hu)  # the body, without its lungs
    return add_electrodes(quick_body_surface(body), default_layout(2, 16))


@pytest.mark.slow
def test_electrode_labels_on_the_phantom(phantom_electrodes):
    surface, infos = phantom_electrodes
    assert len(infos) == 32
    panels = electrode_panels(surface, infos, PANEL)
    assert_labels_sound(surface, infos, panels)
    for number in (22, 30, 5, 13):  # side electrodes the old render left unnamed or hid
        assert any(lab.text == str(number) for p in panels for lab in p.labels)
    # occlusion, not only the normal: a posterior electrode turned to face the front is
    # still behind the body
    back = next(i for i in infos if i.normal[1] < -0.9)
    turned = dataclasses.replace(back, normal=np.array([0.0, 1.0, 0.0]))
    assert not visible_electrodes(surface, [turned], (0.0, 1.0, 0.0))[0]
    front = next(i for i in infos if i.normal[1] > 0.9)
    assert visible_electrodes(surface, [front], (0.0, 1.0, 0.0))[0]


@pytest.mark.slow
def test_electrode_render_puts_each_electrode_where_its_label_points(tmp_path, phantom_electrodes):
    surface, infos = phantom_electrodes
    if rendering_backend("auto") != "pyvista":
        pytest.skip("no off-screen OpenGL")
    panels = electrode_panels(surface, infos, PANEL)
    front = panels[0]
    img = _pyvista_pictures(surface, [front.frame], [False], PANEL)[0].astype(float)
    skin = np.array([0.93, 0.86, 0.80])
    tab20 = {1: (31, 119, 180), 2: (174, 199, 232)}  # colours of electrodes 1 and 2

    def hue(v):  # direction of the colour: shading scales it
        return np.asarray(v, float) / np.linalg.norm(v)

    for k in (0, 1):  # electrodes 1 and 2 face the front
        assert front.visible[k]
        xy, _ = front.frame.project(infos[k].centre[None] * 1000.0)
        px = img[round(xy[0, 1]), round(xy[0, 0])]
        want = hue(tab20[infos[k].number])
        assert np.linalg.norm(hue(px) - want) < np.linalg.norm(hue(px) - hue(skin))
    out = render_electrodes(surface, tmp_path / "phantom.png", infos)
    assert_picture(out, (2500, 600))


def test_sensitivity(tmp_path, thorax):
    from solver.forward import sensitivity

    _, fm = thorax
    s = sensitivity(fm, 1.0, (5, 6), (13, 14))
    out = plot_sensitivity(fm, s, tmp_path / "s.png", drive=(5, 6), pickup=(13, 14),
                           size=(700, 320))  # fmt: skip
    assert_picture(out, (700, 320))
    with pytest.raises(FigureError, match="two different"):
        plot_sensitivity(fm, s, tmp_path / "x.png", drive=(5, 5), pickup=(13, 14))
    with pytest.raises(FigureError, match="values for"):
        plot_sensitivity(fm, s[:-1], tmp_path / "x.png", drive=(5, 6), pickup=(13, 14))


def test_current_streamlines(tmp_path, thorax, phantom):
    from solver.forward import forward

    _, fm = thorax
    j = forward(fm, 1.0).current_density()[:, :, 5]  # pattern 6: into electrode 7, out of 6
    out = plot_current_streamlines(fm, j, tmp_path / "j.png", source=6, sink=5, ct=phantom.ct,
                                   size=(700, 320))  # fmt: skip
    assert_picture(out, (700, 320))
    with pytest.raises(FigureError, match="swap source and sink"):
        plot_current_streamlines(fm, j, tmp_path / "x.png", source=5, sink=6)
    with pytest.raises(FigureError, match=r"\(n_elems, 3\)"):
        plot_current_streamlines(fm, j[:, :2], tmp_path / "x.png", source=6, sink=5)


def test_lcurve(tmp_path):
    lam = np.logspace(-6, 1, 25)
    r = 1e-3 * np.sqrt(1 + (lam / 1e-2) ** 2)
    s = 1e2 / (1 + lam / 1e-4)
    assert_picture(plot_lcurve(r, s, lam, 11, tmp_path / "l.png", size=(500, 400)), (500, 400))
    # a choice at an end of the range is drawn (and said) as a bound, not a corner
    out = plot_lcurve(r, s, lam, 0, tmp_path / "end.png", size=(500, 400), at_range_limit=True,
                      curvature=np.sin(np.log(lam)))  # fmt: skip
    assert_picture(out, (500, 400))
    with pytest.raises(FigureError, match="curvature"):
        plot_lcurve(r, s, lam, 3, tmp_path / "x.png", curvature=np.zeros(3))
    with pytest.raises(FigureError, match="outside"):
        plot_lcurve(r, s, lam, 25, tmp_path / "x.png")
    with pytest.raises(FigureError, match="> 0"):
        plot_lcurve(r - 1, s, lam, 3, tmp_path / "x.png")


def _lung_image(tm: TetMesh) -> np.ndarray:
    cen = tm.nodes[tm.elems].mean(axis=1)
    d = ((np.abs(cen[:, 0]) - 0.06) / 0.04) ** 2 + (cen[:, 1] / 0.06) ** 2 + (cen[:, 2] / 0.07) ** 2
    return -np.exp(-d) + 0.02 * np.random.default_rng(0).normal(size=len(cen))


def test_reconstruction_with_truth_mesh_and_mask(tmp_path, thorax):
    tm, fm = thorax
    img = _lung_image(tm)
    out = plot_reconstruction(fm, img, tmp_path / "r.png", true_lungs=tm, size=(900, 600))
    assert_picture(out, (900, 600))
    mask = np.isin(tm.elem_regions, (2, 3))
    out = plot_reconstruction(tm, img, tmp_path / "r2.png", true_lungs=mask, z_slices=[0.0],
                              threshold=-0.4, size=(900, 330), backend="matplotlib")  # fmt: skip
    assert_picture(out, (900, 330))
    with pytest.raises(FigureError, match="threshold"):
        plot_reconstruction(tm, img, tmp_path / "x.png", threshold=-5.0)


def test_quality_histograms(tmp_path, thorax):
    from meshgen.quality import quality_report

    tm, _ = thorax
    reps = {"forward": quality_report(tm), "inverse": quality_report(tm).to_dict(), "note": 1}
    out = plot_quality_histograms(reps, tmp_path / "q.png", size=(900, 320))
    assert_picture(out, (900, 320))
    with pytest.raises(FigureError, match="no quality report"):
        plot_quality_histograms({"x": {"aspect_hist": [1]}}, tmp_path / "x.png")


def test_time_series_png_and_gif(tmp_path, thorax):
    tm, fm = thorax
    img = _lung_image(tm)
    frames = [img * np.sin(np.pi * k / 6) for k in range(6)]
    out = plot_time_series(fm, frames, tmp_path / "t.png", z=[-0.03, 0.0], tile_px=120)
    assert_picture(out, (6 * 120 + 120, int(2 * 120 * 0.8 + 60)))
    gif = animate_time_series(fm, np.array(frames), tmp_path / "t.gif", tile_px=150)
    with PIL.open(gif) as im:
        assert im.n_frames == 6
    with pytest.raises(FigureError, match="labels"):
        plot_time_series(fm, frames, tmp_path / "x.png", labels=["a"])


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    written = Path.write_bytes

    def broken(self, data):
        written(self, data[:12])  # a partial PNG, then the disk is full
        raise OSError("disk full")

    monkeypatch.setattr(Path, "write_bytes", broken)
    lam = np.logspace(-3, 0, 5)
    with pytest.raises(OSError, match="disk full"):
        plot_lcurve(1 + lam, 1 / lam, lam, 2, tmp_path / "l.png")
    assert list(tmp_path.iterdir()) == []


def test_every_view_of_one_plotter_is_fitted():
    """Each view of a multi-view render fills its picture (the box fit of ``_set_camera``),
    not only the first: later views are rendered after their camera is set."""
    from eidors_bridge.figures._scene import Layer

    if rendering_backend("auto") != "pyvista":
        pytest.skip("no off-screen OpenGL here")
    # a flat box, 200 x 20 x 100 mm: each view sees a different rectangle
    corners = np.array(np.meshgrid([0.0, 200.0], [0.0, 20.0], [0.0, 100.0], indexing="ij"))
    pts = corners.reshape(3, -1).T
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    layers = [Layer("mesh", pts, faces, color=(0.2, 0.2, 0.8), lit=False)]
    views = ("anterior", "superior", "left")
    imgs = render_many([(layers, v) for v in views], (200, 160), "pyvista")
    for view, img in zip(views, imgs, strict=True):
        drawn = np.any(img < 200, axis=2)
        rows, cols = np.flatnonzero(drawn.any(axis=1)), np.flatnonzero(drawn.any(axis=0))
        fill = max(np.ptp(rows) / img.shape[0], np.ptp(cols) / img.shape[1])
        assert fill > 0.9, (view, fill)
    assert not np.array_equal(imgs[0], imgs[1]) and not np.array_equal(imgs[1], imgs[2])


def test_one_plotter_per_session_resized_and_closed():
    """Inside a plotter session every picture comes from one plotter, at its own size,
    with nothing left of the picture before; the session closes it."""
    from eidors_bridge.figures._scene import Layer, plotter_session

    if rendering_backend("auto") != "pyvista":
        pytest.skip("no off-screen OpenGL here")
    pts = np.array([[0.0, 0, 0], [100, 0, 0], [0, 0, 100], [100, 0, 100]])
    red = [Layer("mesh", pts, np.array([[0, 1, 3], [0, 3, 2]]), color=(1.0, 0, 0), lit=False)]
    blue = [Layer("mesh", pts + np.array([300.0, 0, 0]), np.array([[0, 1, 3], [0, 3, 2]]),
                  color=(0.0, 0, 1.0), lit=False)]  # fmt: skip
    with plotter_session():
        a = render(red, "anterior", (120, 90))
        first = _scene._SESSION["plotter"]
        b = render(blue, "anterior", (80, 140))
        assert _scene._SESSION["plotter"] is first
    assert _scene._SESSION == {}
    assert a.shape == (90, 120, 3) and b.shape == (140, 80, 3)
    assert (a[..., 0] > 200).mean() > 0.5 and (a[..., 2] > 200).mean() < 0.5
    assert not np.any((b[..., 0] > 200) & (b[..., 1] < 60) & (b[..., 2] < 60))  # no red left


@pytest.mark.parametrize("backend", ["pyvista", "matplotlib"])
def test_image_layer_rows_run_from_the_first_edge(backend):
    """An ``"image"`` layer: row 0 of the texture on the edge points[0] -> points[1]."""
    from eidors_bridge.figures._scene import Layer

    if backend == "pyvista" and rendering_backend("auto") != "pyvista":
        pytest.skip("no off-screen OpenGL here")
    tex = np.zeros((8, 12, 3))
    tex[:4, :, 0] = 1.0  # rows 0-3 red
    tex[4:, :, 2] = 1.0  # rows 4-7 blue
    # an axial rectangle: row 0 at y = 0 (posterior), the last row at y = 80 (anterior)
    corners = np.array([[0.0, 0, 0], [120, 0, 0], [120, 80, 0], [0, 80, 0]])
    img = render([Layer("image", corners, texture=tex, lit=False)], "superior", (120, 80), backend)
    # the top view has anterior up: the blue rows above the red ones
    c = img.astype(int)
    red = np.flatnonzero(((c[..., 0] - c[..., 2]) > 100).any(axis=1))
    blue = np.flatnonzero(((c[..., 2] - c[..., 0]) > 100).any(axis=1))
    assert red.size and blue.size
    assert blue.max() <= red.min() + 2


def test_pictures_are_copied_beneath_the_artists(tmp_path):
    from eidors_bridge.figures._output import new_figure, save_figure

    fig = new_figure((60, 40))
    fig.text(0.5, 0.5, "X", fontsize=20, ha="center", va="center", color="black")
    pic = np.zeros((20, 30, 3), np.uint8)
    pic[..., 1] = 255
    out = np.asarray(PIL.open(save_figure(fig, tmp_path / "p.png", pictures=[(pic, 5, 3)])))
    assert out.shape == (40, 60, 3)
    assert np.array_equal(out[3:23, 5:8], pic[:, :3])  # the picture's left edge, untouched
    assert np.all(out[30:, :] == 255)  # the white background elsewhere
    centre = out[12:28, 22:38]
    assert (centre.max(axis=2) < 80).any()  # the text is drawn over the picture


def test_quality_count_labels_are_plain_text():
    from eidors_bridge.figures.quality import _decade

    assert [_decade(v) for v in (1, 10, 100, 1e3, 1e5, 0.1, 20)] == [
        "1", "10", "100", "10³", "10⁵", "0.1", "20"
    ]  # fmt: skip


def test_segmentation_legend_finds_labels_outside_the_slices():
    from eidors_bridge.figures.segmentation import _labels_present

    lab = np.zeros((6, 6, 6), np.uint8)
    lab[1:5, 1:5, 1:5] = 1
    lab[0, 0, 5] = 4  # bone in one voxel none of the slices shows
    assert _labels_present(lab, [lab[:, :, 2], lab[:, 3, :]]) == [1, 4]
    assert _labels_present(lab.astype(np.int32) * 40, [lab[:, :, 2]]) == [40, 160]
