"""Forward solver: analytic resistors, invariants, EIDORS references, error messages."""

from __future__ import annotations

import copy
import importlib
import pickle

import numpy as np
import pytest
import scipy.sparse as sp

from solver import ConductivityError, Electrode, ModelError, Stimulation, forward, pardiso
from solver.cem import resolve_electrodes
from solver.examples import box_ring_model, cube_resistor, grid_mesh
from solver.forward import cem_system, cem_transfer_impedance, sensitivity, solve_fields
from solver.linsolve import HAVE_CHOLMOD, factorize
from solver.model import ForwardModel, boundary_faces
from solver.stim import stim_meas_list


def _rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b))


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("z", [0.1, 0.05 + 0.02j])
def test_cube_resistor_analytic(n, z):
    sigma = 0.4 + 2j * np.pi * 10 if np.iscomplexobj(z) else 2.0
    r = forward(cube_resistor(z_contact=z, n=n), sigma)
    expected = 1.0 / sigma + 2 * z  # unit cube, 1 A
    assert r.meas[0] == pytest.approx(expected, rel=1e-12)
    # the potential is linear in z, the current density uniform 1 A/m^2 along -z ... +z
    jd = r.current_density()[:, :, 0]
    np.testing.assert_allclose(jd, np.broadcast_to([0.0, 0.0, 1.0], jd.shape), atol=1e-10)


def test_resistor_2d():
    nodes, elems = grid_mesh(np.linspace(0, 3, 4), np.linspace(0, 12, 5))
    bdy = boundary_faces(elems)
    y = nodes[:, 1][bdy]
    z = 0.1
    el = [
        Electrode([], bdy[np.all(y == 0, axis=1)], z),
        Electrode([], bdy[np.all(y == 12, axis=1)], z),
    ]
    m = ForwardModel(nodes, elems, el, stim_meas_list([[0, 1, 0, 1]], 2, amplitude=4.0))
    r = forward(m, 0.4)
    assert r.meas[0] == pytest.approx(4.0 * (12 / 3 / 0.4 + 2 * z / 3), rel=1e-12)


def test_nodes_only_electrodes_equal_face_electrodes():
    m = box_ring_model()
    nodes_only = [Electrode(e.nodes, [], e.z_contact) for e in m.electrodes]
    m2 = m.with_(electrodes=nodes_only)
    assert all(e.kind == "cem" for e in resolve_electrodes(m2))
    np.testing.assert_allclose(forward(m2, 1.0).meas, forward(m, 1.0).meas, rtol=1e-13)


def test_reciprocity_and_ground_independence():
    m = box_ring_model()
    pairs = [[0, 5, 9, 12], [9, 12, 0, 5], [2, 3, 7, 14], [7, 14, 2, 3]]
    mm = m.with_(stimulation=stim_meas_list(pairs, 16))
    sig = np.random.default_rng(0).uniform(0.5, 2.0, m.n_elems)
    v = forward(mm, sig).meas
    assert v[0] == pytest.approx(v[1], rel=1e-10)
    assert v[2] == pytest.approx(v[3], rel=1e-10)
    v2 = forward(mm.with_(gnd_node=0), sig).meas
    np.testing.assert_allclose(v2, v, rtol=1e-10)


def test_electrode_currents_sum_to_pattern():
    m = box_ring_model(z_contact=0.02)
    r = forward(m, 1.0)
    # current through electrode e = (1/z) * integral over e of (V_e - u)
    from solver.cem import face_areas

    stim = m.stim_matrix
    for k, e in enumerate(m.electrodes[:4]):
        a = face_areas(m.nodes, e.faces)
        u_face = r.node_voltages[e.faces].mean(axis=1)  # P1 mean over a face is exact
        cur = (a[:, None] * (r.elec_voltages[k] - u_face)).sum(axis=0) / e.z_contact
        np.testing.assert_allclose(cur, stim[k], atol=1e-10)


def test_point_electrodes():
    m = box_ring_model()
    pts = [Electrode([int(e.nodes[0])], [], 0.0) for e in m.electrodes]
    mp = m.with_(electrodes=pts)
    r = forward(mp, 1.0)
    idx = [int(e.nodes[0]) for e in m.electrodes]
    np.testing.assert_allclose(r.elec_voltages, r.node_voltages[idx], atol=1e-14)
    assert r.cem_voltages.shape == (0, len(m.stimulation))


def test_set_of_point_electrodes_weights():
    m = box_ring_model()
    bdy = m.boundary
    # two nodes that share no boundary face -> a weighted set of point electrodes
    e0 = m.electrodes[0].faces
    n1, n2 = int(e0[0, 0]), int(m.electrodes[8].faces[0, 0])
    el = list(m.electrodes)
    el[0] = Electrode([n1, n2], [], 0.01)
    res = resolve_electrodes(m.with_(electrodes=el))[0]
    assert res.kind == "point" and res.weights.sum() == pytest.approx(1.0)
    assert np.all(np.isin(res.nodes, bdy))


def test_sensitivity_density_scales_with_volume():
    m = box_ring_model()
    s = sensitivity(m, 1.0, (0, 1), (4, 5))
    d = sensitivity(m, 1.0, (0, 1), (4, 5), density=True)
    from solver.assembly import elem_volumes

    # the two calls factorise with different orderings (AMD, then METIS): round-off only
    atol = 1e-12 * np.abs(s).max()
    np.testing.assert_allclose(s, d * elem_volumes(m.nodes, m.elems), rtol=1e-12, atol=atol)


# --- errors ---------------------------------------------------------------------------


def test_bad_conductivity():
    m = cube_resistor()
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ConductivityError):
            forward(m, bad)
    with pytest.raises(ConductivityError, match="shape"):
        forward(m, np.ones(m.n_elems + 1))
    sig = np.ones(m.n_elems)
    sig[3] = -2
    with pytest.raises(ConductivityError, match="element 3"):
        forward(m, sig)


def test_unbalanced_stimulation():
    m = cube_resistor()
    bad = [Stimulation([1.0, 0.0], sp.csr_matrix([[1.0, -1.0]]))]
    with pytest.raises(ModelError, match="sum to zero"):
        forward(m.with_(stimulation=bad), 1.0)


def test_faces_not_on_boundary():
    m = cube_resistor(n=2)
    # any face through the centre node is interior
    centre = int(np.argmin(np.linalg.norm(m.nodes - 0.5, axis=1)))
    tet = m.elems[np.any(m.elems == centre, axis=1)][0]
    face = np.array([sorted(tet[:3])]) if centre in tet[:3] else np.array([sorted(tet[1:])])
    el = [Electrode([], face, 0.01), m.electrodes[1]]
    with pytest.raises(ModelError, match="not boundary faces"):
        forward(m.with_(electrodes=el), 1.0)


def test_floating_electrode():
    m = cube_resistor()
    nodes = np.vstack([m.nodes, [[5.0, 5.0, 5.0]]])
    el = [m.electrodes[0], Electrode([nodes.shape[0] - 1], [], 0.01)]
    mm = ForwardModel(nodes, m.elems, el, m.stimulation, gnd_node=0)
    with pytest.raises(ModelError, match="floating"):
        forward(mm, 1.0)


def test_mixed_electrode_rejected():
    m = box_ring_model()
    nodes = np.concatenate([m.electrodes[0].nodes, [m.electrodes[5].nodes[0]]])
    el = list(m.electrodes)
    el[0] = Electrode(nodes, [], 0.01)
    with pytest.raises(ModelError, match="stray"):
        forward(m.with_(electrodes=el), 1.0)


def test_zero_contact_impedance_rejected():
    m = cube_resistor(z_contact=0.0)
    with pytest.raises(ModelError, match="z_contact"):
        forward(m, 1.0)


# --- EIDORS references ----------------------------------------------------------------


@pytest.mark.data
def test_n3r2_against_eidors(n3r2):
    fwd, ref = n3r2["fwd"], n3r2["ref"]
    vh = forward(fwd, 1.0)
    assert _rel(vh.meas, ref["vh"]) <= 1e-9
    vi = forward(fwd, ref["sigma"])
    assert _rel(vi.meas, ref["vi"]) <= 1e-9
    assert _rel(vi.node_voltages, ref["volt"]) <= 1e-9


@pytest.mark.data
def test_extruded_thorax_against_eidors(thorax):
    fwd, ref = thorax["fwd"], thorax["ref"]
    assert _rel(forward(fwd, 1.0).meas, ref["vh"]) <= 1e-8
    sig = np.ones(fwd.n_elems)
    sig[thorax["lungs"]] = float(ref["lung_conductivity"][0])
    assert _rel(forward(fwd, sig).meas, ref["vi"]) <= 1e-8


def test_disconnected_mesh_piece_rejected():
    m = cube_resistor()
    far = m.nodes[m.elems[:6]].reshape(-1, 3) + 10.0  # six detached tetrahedra
    nodes = np.vstack([m.nodes, far])
    extra = np.arange(24).reshape(6, 4) + m.n_nodes
    mm = ForwardModel(nodes, np.vstack([m.elems, extra]), m.electrodes, m.stimulation)
    with pytest.raises(ModelError, match="unconnected"):
        forward(mm, 1.0)


# --- contact impedances per call (pattern and symbolic analysis kept) -----------------


def test_z_contact_override_equals_model_with_those_impedances():
    m = box_ring_model()
    z = np.linspace(0.005, 0.05, m.n_elec)
    m2 = m.with_(
        electrodes=[
            Electrode([], e.faces, zi, e.name) for e, zi in zip(m.electrodes, z, strict=True)
        ]
    )
    ref = forward(m2, 1.0).meas
    forward(m, 1.0)
    forward(m, 2.0)  # the second solve settles the (METIS) analysis
    sym = cem_system(m).symbolic.symbolic
    got = forward(m, 1.0, z_contact=z).meas
    assert _rel(got, ref) <= 1e-12
    assert cem_system(m).symbolic.symbolic is sym  # numeric refactorisation only
    # a scalar applies to every CEM electrode; the model's own value gives the plain result
    assert _rel(forward(m, 1.0, z_contact=0.01).meas, forward(m, 1.0).meas) <= 1e-13
    assert _rel(forward(m, 1.0, z_contact=0.02).meas, ref) > 1e-3


def test_z_contact_complex_override_matches_cube_resistor():
    r = forward(cube_resistor(z_contact=0.1), 2.0, z_contact=[0.05 + 0.02j, 0.05 + 0.02j])
    assert r.meas[0] == pytest.approx(0.5 + 2 * (0.05 + 0.02j), rel=1e-12)


@pytest.mark.parametrize(
    ("z", "match"),
    [([0.01, 0.02, 0.03], "3 values"), (-0.01, "positive real part"), (np.nan, "finite")],
)
def test_z_contact_override_rejected(z, match):
    with pytest.raises(ModelError, match=match):
        forward(cube_resistor(), 1.0, z_contact=z)


def test_unused_node_rejected():
    m = cube_resistor()
    mm = ForwardModel(np.vstack([m.nodes, [[5.0, 5.0, 5.0]]]), m.elems, m.electrodes, m.stimulation)
    with pytest.raises(ModelError, match="used by no element"):
        forward(mm, 1.0)


@pytest.mark.parametrize("z", [0.01, 0.01 + 0.004j])
def test_lazy_node_voltages_equal_full_solve(z):
    # all electrodes CEM: measurements from the transfer impedance, node voltages solved
    # when read - with the result's own factorisation, or afresh after later solves
    m = box_ring_model(z_contact=z)
    sigma = np.random.default_rng(3).uniform(0.5, 2.0, m.n_elems)
    v, _ = solve_fields(m, sigma, m.stim_matrix)
    sys = cem_system(m)
    v_el = np.asarray(sys.n2e @ v)
    meas = np.asarray(sys.v2meas @ v_el.reshape(-1, order="F")).ravel()
    first = forward(m, sigma)
    later = forward(m, sigma)
    forward(m, 2.0 * sigma)  # replaces the factorisation `later` could reuse
    assert _rel(first.meas, meas) < 1e-12
    assert _rel(first.elec_voltages, v_el) < 1e-12
    assert _rel(first.cem_voltages, v[m.n_nodes :]) < 1e-12
    assert _rel(first.node_voltages, v[: m.n_nodes]) < 1e-12
    assert _rel(later.node_voltages, v[: m.n_nodes]) < 1e-12
    assert first.node_voltages is first.node_voltages  # solved once
    sent = pickle.loads(pickle.dumps(forward(m, sigma)))  # no factor travels along
    assert _rel(sent.node_voltages, v[: m.n_nodes]) < 1e-12


@pytest.mark.parametrize("method", ["cholmod", "superlu"])
def test_cem_transfer_impedance_is_block_of_inverse(method):
    if method == "cholmod" and not HAVE_CHOLMOD:
        pytest.skip("scikit-sparse missing")
    m = box_ring_model()
    sys = cem_system(m)
    a = sys.matrix(np.ones(m.n_elems))
    k = sys.n_cem
    z = cem_transfer_impedance(factorize(a, method=method), k)
    inv = np.linalg.inv(a.toarray())[-k:, -k:]
    assert z.shape == (k, k)
    assert _rel(z, inv) < 1e-11


@pytest.mark.parametrize("one_shot", ["pardiso", "cholmod"])
def test_first_solve_backends_agree(one_shot, monkeypatch):
    # the first forward of a model may use PARDISO's Schur complement (when MKL is
    # installed), later ones CHOLMOD: same measurements and node voltages either way
    if one_shot == "pardiso" and not pardiso.available():
        pytest.skip("MKL PARDISO not installed")
    if one_shot == "cholmod":
        monkeypatch.setattr(pardiso, "available", lambda: False)
    m = box_ring_model()
    sigma = np.random.default_rng(5).uniform(0.5, 2.0, m.n_elems)
    v, _ = solve_fields(m, sigma, m.stim_matrix)
    fresh = m.with_()  # a new model object: nothing analysed yet
    first = forward(fresh, sigma, z_contact=0.02)
    second = forward(fresh, sigma, z_contact=0.02)
    ref = forward(m.with_(electrodes=[Electrode([], e.faces, 0.02) for e in m.electrodes]), sigma)
    assert _rel(first.meas, ref.meas) < 1e-12
    assert _rel(second.meas, ref.meas) < 1e-12
    assert _rel(first.node_voltages, ref.node_voltages) < 1e-12
    assert _rel(forward(fresh, sigma).node_voltages, v[: m.n_nodes]) < 1e-12
    eager = forward(m.with_(), sigma, node_voltages=True)
    assert "node_voltages" not in eager.__dict__ and isinstance(eager._nodes, np.ndarray)
    assert _rel(eager.node_voltages, v[: m.n_nodes]) < 1e-12
    assert _rel(eager.meas, forward(m, sigma).meas) < 1e-12
    if HAVE_CHOLMOD:
        sym = cem_system(fresh).symbolic.symbolic
        assert sym.ordering == "metis"
        forward(fresh, 2.0 * sigma)
        assert cem_system(fresh).symbolic.symbolic is sym  # one-shot only once
    else:
        assert cem_system(fresh).recent["factor"] is not None


def test_later_solves_refactorise_with_the_kept_pardiso_analysis(monkeypatch):
    # after a PARDISO one-shot, new conductivities on the same model pay PARDISO's numeric
    # factorisation alone: no second analysis, and the bits of a fresh model's one-shot
    if not pardiso.available():
        pytest.skip("MKL PARDISO not installed")
    m = box_ring_model()
    rng = np.random.default_rng(11)
    s1, s2 = (rng.uniform(0.5, 2.0, m.n_elems) for _ in range(2))
    model = m.with_()
    forward(model, s1)
    ps = cem_system(model).recent["pardiso"]
    made = []
    init = pardiso.PardisoSystem.__init__

    def counting(self, *a, **kw):
        made.append(1)
        init(self, *a, **kw)

    monkeypatch.setattr(pardiso.PardisoSystem, "__init__", counting)
    got = forward(model, s2)
    assert made == [] and cem_system(model).recent["pardiso"] is ps
    fresh = m.with_(electrodes=[copy.copy(e) for e in m.electrodes])  # a system of its own
    assert np.array_equal(got.meas, forward(fresh, s2).meas)
    assert len(made) == 1  # the fresh model's own analysis
    v, _ = solve_fields(m, s2, m.stim_matrix)
    assert _rel(got.meas, forward(m.with_(), s2, node_voltages=True).meas) < 1e-12
    assert _rel(got.node_voltages, v[: m.n_nodes]) < 1e-12
    # complex contact impedances need a complex factorisation: not PARDISO's real one
    z = forward(model, s2, z_contact=0.02 + 0.01j)
    assert np.iscomplexobj(z.meas) and len(made) == 1


@pytest.mark.skipif(not HAVE_CHOLMOD, reason="needs scikit-sparse")
def test_derived_model_shares_system_and_factorisations(monkeypatch):
    fwd_mod = importlib.import_module("solver.forward")  # the package exports forward()
    m = box_ring_model()
    sig = np.linspace(0.5, 1.5, m.n_elems)
    want = forward(m, sig, node_voltages=True)
    derived = m.with_(name="derived", coarse2fine=sp.identity(m.n_elems, format="csr"))
    assert cem_system(derived) is cem_system(m)
    made = []
    real_factorize = fwd_mod.factorize

    def counting(a, **kw):
        made.append(a.shape)
        return real_factorize(a, **kw)

    monkeypatch.setattr(fwd_mod, "factorize", counting)
    got = forward(derived, sig)
    v, _ = solve_fields(derived, sig, m.stim_matrix)
    assert made == []  # the factorisation of the same conductivity was kept
    np.testing.assert_allclose(got.meas, want.meas, rtol=1e-12, atol=0)
    np.testing.assert_allclose(v[: m.n_nodes], want.node_voltages, rtol=1e-10, atol=1e-14)
    # another conductivity (or contact impedance) is factorised afresh, and right
    other = forward(derived, 2.0 * sig)
    fresh = forward(box_ring_model(), 2.0 * sig)  # a model of its own: nothing shared
    np.testing.assert_allclose(other.meas, fresh.meas, rtol=1e-10)
    z = forward(derived, sig, z_contact=0.02)
    assert len(made) == 2
    assert not np.allclose(z.meas, want.meas)


def test_other_mesh_gets_its_own_system():
    m = box_ring_model()
    moved = m.with_(nodes=m.nodes * 1.5)
    assert cem_system(moved) is not cem_system(m)
    r1, r2 = forward(m, 1.0), forward(moved, 1.0)
    # the same shape 1.5 times larger: voltages scale by 1 / 1.5 in the bulk
    assert not np.allclose(r1.meas, r2.meas)
