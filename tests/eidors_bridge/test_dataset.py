"""``thoraxmesh dataset``: scenarios, determinism, resume, store read-back, errors.

Models are small cubes with two "lungs" (a few hundred tets) so that each run of a local
Dask cluster (threads, ``processes=False``) takes seconds.
"""

from __future__ import annotations

import json

import dask
import h5py
import numpy as np
import pytest
import scipy.sparse as sp
import xarray as xr
import zarr

from eidors_bridge.cli import main
from eidors_bridge.dataset import SCENARIOS, DatasetOptions, make_dataset
from eidors_bridge.dataset import run as run_module
from eidors_bridge.dataset.scenarios import GAS, REFERENCE, SCENARIO_VERSION, draw, sample_rng
from eidors_bridge.dataset.simulate import ModelRunner
from eidors_bridge.dataset.store import DatasetStoreError, read_manifest
from eidors_bridge.errors import FormatError
from eidors_bridge.mat.matfile import write_mat
from eidors_bridge.pipeline.cluster import ClusterError, dask_client
from solver.c2f import coarse2fine
from solver.forward import forward
from solver.model import Electrode, ForwardModel, InverseModel
from tests.eidors_bridge.helpers import cube_model


def _lung_cube(n: int = 4, n_elec: int = 8, heart: bool = False) -> ForwardModel:
    m = cube_model(n=n, n_elec=n_elec)
    c = m.nodes[m.elems].mean(axis=1)
    inner = (np.abs(c[:, 2] - 0.5) < 0.3) & (c[:, 1] > 0.2) & (c[:, 1] < 0.8)
    right = np.flatnonzero(inner & (c[:, 0] > 0.55))
    left = np.flatnonzero(inner & (c[:, 0] < 0.45))
    regions = {"right_lung": right, "left_lung": left}
    if heart:
        regions["heart"] = np.flatnonzero(~inner & (c[:, 2] > 0.8))
    rest = np.setdiff1d(np.arange(m.n_elems), np.concatenate(list(regions.values())))
    return m.with_(regions={"soft_tissue": rest, **regions}, name="lung cube")


@pytest.fixture(scope="module")
def model_dirs(tmp_path_factory):
    """Two model folders (different meshes and electrode counts); the first has a coarse
    mesh of its own (exact coarse2fine), the second a heart."""
    base = tmp_path_factory.mktemp("models")
    out = []
    for k, (n, n_elec, heart) in enumerate(((5, 8, False), (3, 6, True))):
        fine = _lung_cube(n, n_elec, heart)
        coarse = ForwardModel(nodes=cube_model(n=2).nodes, elems=cube_model(n=2).elems)
        c2f = coarse2fine(fine, coarse)
        imdl = InverseModel(fwd_model=fine.with_(coarse2fine=c2f), rec_model=coarse)
        d = base / f"m{k}"
        d.mkdir()
        write_mat(d / "inv_model.mat", inv_model=imdl)
        out.append(d)
    return out


def _run(dirs, out, workers=1, **kw):
    opts = DatasetOptions(**{"samples": 13, "seed": 7, "chunk": 3, "snr_db": 40.0, **kw})
    return make_dataset(dirs, out, opts, workers=workers, processes=False, stream=None)


def _arrays(store, group="model_0"):
    g = zarr.open_group(str(store), mode="r")[group]
    names = ("sample", "vh", "vi", "vh_noisy", "vi_noisy", "sigma_fine", "sigma_coarse")
    out = {k: g[k][:] for k in names if k in g}
    out["scenario"] = list(g["scenario"][:])
    out["params"] = list(g["params"][:])
    return out


def _assert_equal_stores(a, b, groups=("model_0", "model_1")):
    for g in groups:
        x, y = _arrays(a, g), _arrays(b, g)
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(np.asarray(x[k]), np.asarray(y[k]), err_msg=k)


# ----------------------------------------------------------------------------- scenarios
def test_every_scenario_stays_in_its_documented_ranges(model_dirs):
    runner = ModelRunner(model_dirs[1])
    a = runner.anatomy
    lung = a.lung_elements("both")
    ref = a.reference
    for name, sc in SCENARIOS.items():
        for i in range(25):
            d = draw(name, a, sample_rng(1, i))
            for k, (lo, hi) in sc.ranges.items():
                assert lo <= d.params[k] <= hi, (name, k, d.params[k])
            if sc.sides:
                assert d.params["side"] in sc.sides
            assert np.all(np.isfinite(d.sigma)) and np.all(d.sigma > 0), name
            ratio = d.sigma / ref
            if name == "atelectasis":
                assert np.all(ratio[lung] >= 1 - 1e-12)
                assert np.all(ratio[lung] <= d.params["factor"] + 1e-12)
                assert ratio[lung].max() > 1  # the dependent layer changed
            elif name == "overdistension":
                assert np.all((ratio[lung] <= 1 + 1e-12) & (ratio[lung] >= d.params["factor"]))
            elif name == "pneumothorax":
                assert d.sigma.min() == pytest.approx(GAS) or d.sigma[lung].min() > GAS
                assert np.all(d.sigma[lung] <= REFERENCE["lung"] + 1e-12)
            elif name == "effusion":
                assert np.all(d.sigma[lung] <= d.params["fluid"] + 1e-12)
                assert np.all(d.sigma[lung] >= REFERENCE["lung"] - 1e-12)
            elif name == "injury":
                side = a.lung_elements(d.params["side"])
                np.testing.assert_allclose(ratio[side], d.params["factor"])
            elif name == "heart":
                np.testing.assert_allclose(ratio[a.heart], 1 + d.params["change"])
            elif name == "breathing":
                lo = 1 - d.params["depth_of_change"] * d.params["tidal"] * 1.6 * 1.2
                assert np.all((ratio[lung] <= 1 + 1e-12) & (ratio[lung] >= lo - 1e-12))
            if name == "contact":
                changed = np.flatnonzero(d.z_scale != 1)
                assert 1 <= changed.size <= 4
                assert np.all(d.z_scale[changed] == d.params["factor"])
            else:
                assert d.z_scale is None
            # tissue outside the lungs and heart only changes in the random field
            if name not in ("random", "heart"):
                outside = np.setdiff1d(np.arange(ref.size), lung)
                np.testing.assert_array_equal(d.sigma[outside], ref[outside])


def test_heart_and_contact_scenarios_only_where_they_apply(model_dirs, tmp_path):
    assert not SCENARIOS["heart"].applies_to(ModelRunner(model_dirs[0]).anatomy)
    assert SCENARIOS["heart"].applies_to(ModelRunner(model_dirs[1]).anatomy)
    # electrodes sharing nodes still vary one by one
    shared = cube_model(n=4, n_elec=8)
    d = tmp_path / "shared"
    d.mkdir()
    c = shared.nodes[shared.elems].mean(axis=1)[:, 0]
    fine = shared.with_(regions={"right_lung": np.flatnonzero(c > 0.5)})
    write_mat(d / "inv_model.mat", inv_model=InverseModel(fwd_model=fine))
    r = ModelRunner(d)
    assert SCENARIOS["contact"].applies_to(r.anatomy)
    scale = np.ones(8)
    scale[2] = 4.0
    els = [
        Electrode(nodes=e.nodes, faces=e.faces, z_contact=e.z_contact * s, name=e.name)
        for e, s in zip(fine.electrodes, scale, strict=True)
    ]
    want = forward(fine.with_(electrodes=els), r.anatomy.reference).meas
    np.testing.assert_allclose(r.measure(r.anatomy.reference, scale), want, rtol=1e-10)
    assert r.n_coarse == 0  # no coarse model: no coarse truth


def test_random_field_is_smooth_and_seeded(model_dirs):
    a = ModelRunner(model_dirs[0]).anatomy
    d1, d2 = (draw("random", a, sample_rng(5, 2)) for _ in range(2))
    np.testing.assert_array_equal(d1.sigma, d2.sigma)
    other = draw("random", a, sample_rng(5, 3))
    # a unit-variance field times the amplitude (averaged over 4 nodes per element)
    sd = np.std(np.log(d1.sigma / a.reference))
    assert 0.2 * d1.params["amplitude"] < sd < 1.5 * d1.params["amplitude"]
    assert not np.array_equal(d1.sigma, other.sigma)


def test_random_field_float32_features_match_float64_ones(model_dirs):
    # version 2 of the scenarios evaluates the same features in float32
    a = ModelRunner(model_dirs[0]).anatomy
    d = draw("random", a, sample_rng(5, 2))
    rng = sample_rng(5, 2)
    choose = {k: rng.uniform(lo, hi) for k, (lo, hi) in SCENARIOS["random"].ranges.items()}
    assert choose == {k: d.params[k] for k in choose}
    omega = rng.standard_normal((3, 128)) / choose["length"]
    phase = rng.uniform(0.0, 2.0 * np.pi, 128)
    amp = rng.standard_normal(128)
    f = (np.cos(a.nodes @ omega + phase) @ amp * np.sqrt(2.0 / 128))[a.elems].mean(axis=1)
    want = a.reference * np.exp(choose["amplitude"] * f)
    np.testing.assert_allclose(d.sigma, want, rtol=1e-5)
    assert d.sigma.dtype == np.float64


def test_runner_measurements_equal_forward_also_with_changed_contacts(model_dirs):
    r = ModelRunner(model_dirs[0])
    sigma = r.anatomy.reference * np.linspace(0.8, 1.2, r.fwd.n_elems)
    np.testing.assert_allclose(r.measure(sigma), forward(r.fwd, sigma).meas, rtol=1e-12)
    scale = np.ones(r.fwd.n_elec)
    scale[[1, 4]] = [3.0, 0.5]
    els = [
        Electrode(nodes=e.nodes, faces=e.faces, z_contact=e.z_contact * s, name=e.name)
        for e, s in zip(r.fwd.electrodes, scale, strict=True)
    ]
    want = forward(r.fwd.with_(electrodes=els), sigma).meas
    got = r.measure(sigma, scale)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12 * np.abs(want).max())
    assert not np.allclose(got, r.measure(sigma))


def test_coarse_truth_is_the_volume_weighted_average(model_dirs):
    r = ModelRunner(model_dirs[0])
    sigma = np.vstack([np.full(r.fwd.n_elems, 0.7), r.anatomy.reference])
    c = r.coarse(sigma)
    np.testing.assert_allclose(c[0], 0.7)
    c2f = sp.csr_matrix(r.fwd.coarse2fine)
    vol = np.abs(np.linalg.det(r.fwd.nodes[r.fwd.elems[:, 1:]] - r.fwd.nodes[r.fwd.elems[:, :1]]))
    w = c2f.multiply(vol[:, None]).tocsc()
    j = 3
    col = w[:, j].toarray().ravel()
    assert c[1, j] == pytest.approx(col @ sigma[1] / col.sum(), rel=1e-12)


# ------------------------------------------------------------------ runs and determinism
def test_same_samples_on_any_number_of_workers_and_chunks(model_dirs, tmp_path):
    one = _run(model_dirs, tmp_path / "one", workers=1)
    two = _run(model_dirs, tmp_path / "two", workers=2)
    assert one.samples_written == two.samples_written == 13
    _assert_equal_stores(tmp_path / "one", tmp_path / "two")
    # chunking is a storage choice: chunk 5 gives the same samples as chunk 3
    _run(model_dirs, tmp_path / "five", chunk=5)
    for g in ("model_0", "model_1"):
        x, y = _arrays(tmp_path / "one", g), _arrays(tmp_path / "five", g)
        np.testing.assert_array_equal(x["vi"], y["vi"])
        assert x["params"] == y["params"]
    a = _arrays(tmp_path / "one")
    # samples 0, 2, 4, ... belong to model 0; noise is at the asked SNR
    np.testing.assert_array_equal(a["sample"], np.arange(0, 13, 2))
    for vi, vh, vin in zip(a["vi"], a["vh"], a["vi_noisy"], strict=True):
        if np.linalg.norm(vi - vh) > 0:
            snr = 20 * np.log10(np.linalg.norm(vi - vh) / np.linalg.norm(vin - vi))
            assert snr == pytest.approx(40.0, rel=1e-9)
    m = read_manifest(tmp_path / "one")
    assert m["complete"] and m["done"] == {"0": [0, 1, 2], "1": [0, 1]}


def test_resume_after_a_failed_task_equals_an_uninterrupted_run(model_dirs, tmp_path, monkeypatch):
    _run(model_dirs, tmp_path / "full")
    real = run_module.simulate_chunk

    def failing(spec):
        if spec.model == 0 and spec.chunk == 1:
            raise RuntimeError("simulated worker failure")
        return real(spec)

    monkeypatch.setattr(run_module, "simulate_chunk", failing)
    with pytest.raises(ClusterError, match=r"simulated worker failure.*--resume"):
        _run(model_dirs, tmp_path / "cut")
    done = read_manifest(tmp_path / "cut")["done"]
    assert 1 not in done.get("0", [])
    monkeypatch.setattr(run_module, "simulate_chunk", real)
    # without --resume the store is refused; with it, only the missing chunks run
    with pytest.raises(DatasetStoreError, match="--resume"):
        _run(model_dirs, tmp_path / "cut")
    opts = DatasetOptions(samples=13, seed=7, chunk=3, snr_db=40.0)
    res = make_dataset(model_dirs, tmp_path / "cut", opts, resume=True, workers=1,
                       processes=False, stream=None)  # fmt: skip
    n_before = sum(len(v) for v in done.values())
    assert res.resumed_chunks == n_before
    assert 0 < res.samples_written < 13
    _assert_equal_stores(tmp_path / "full", tmp_path / "cut")
    # a finished store resumes to nothing
    again = make_dataset(model_dirs, tmp_path / "cut", opts, resume=True, workers=1,
                         processes=False, stream=None)  # fmt: skip
    assert again.samples_written == 0


def test_store_records_its_scenario_version_and_workers_run_quiet(
    model_dirs, tmp_path, monkeypatch
):
    real = run_module.simulate_chunk
    seen = []

    def recording(spec):
        seen.append(dask.config.get("distributed.worker.profile.enabled"))
        return real(spec)

    monkeypatch.setattr(run_module, "simulate_chunk", recording)
    _run(model_dirs[:1], tmp_path / "s", samples=4)
    # the tasks ran under WORKER_CONFIG (no statistical profiler), this process did not
    assert seen and not any(seen)
    assert dask.config.get("distributed.worker.profile.enabled") is True
    root = zarr.open_group(str(tmp_path / "s"), mode="r")
    assert root.attrs["scenario_version"] == SCENARIO_VERSION
    # samples of another scenario version are not mixed into a store
    monkeypatch.setattr(run_module, "SCENARIO_VERSION", SCENARIO_VERSION + 1)
    with pytest.raises(DatasetStoreError, match="scenario_version"):
        opts = DatasetOptions(samples=4, seed=7, chunk=3, snr_db=40.0)
        make_dataset(model_dirs[:1], tmp_path / "s", opts, resume=True, workers=1,
                     processes=False, stream=None)  # fmt: skip
    env = run_module.worker_environment()
    assert env["DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__INTERVAL"] == "5s"
    assert len(env) == len(run_module.WORKER_CONFIG)


def test_xarray_and_hdf5_read_back(model_dirs, tmp_path):
    _run(model_dirs, tmp_path / "z")
    _run(model_dirs, tmp_path / "h", format="hdf5")
    ds = xr.open_zarr(tmp_path / "z", group="model_1", consolidated=False)
    assert ds["vi"].dims == ("sample", "meas")
    assert ds["sigma_fine"].shape == (6, ds.sizes["elem"])
    assert ds["elems"].dtype == np.int64 and int(ds["elems"].max()) < ds.sizes["node"]
    assert set(ds["scenario"].values) <= set(SCENARIOS)
    root = zarr.open_group(str(tmp_path / "z"), mode="r")
    assert root.attrs["seed"] == 7 and root.attrs["complete"] is True
    assert root.attrs["version"]
    with h5py.File(tmp_path / "h" / "dataset.h5", "r") as f:
        g = f["model_1"]
        np.testing.assert_array_equal(g["vi"][:], ds["vi"].values)
        np.testing.assert_array_equal(g["sigma_coarse"][:], ds["sigma_coarse"].values)
        assert [s.decode() for s in g["scenario"][:]] == list(ds["scenario"].values)
        assert json.loads(f.attrs["seed"]) == 7
        assert list(g["vi"].attrs["dims"]) == ["sample", "meas"]
    p = [json.loads(s) for s in ds["params"].values]
    for name, params in zip(ds["scenario"].values, p, strict=True):
        for k, (lo, hi) in SCENARIOS[name].ranges.items():
            assert lo <= params[k] <= hi


# ------------------------------------------------------------------------------- errors
def test_errors(model_dirs, tmp_path, capsys):
    with pytest.raises(FormatError, match="does not exist"):
        _run([tmp_path / "nope"], tmp_path / "a")
    (tmp_path / "empty_model").mkdir()
    with pytest.raises(FormatError, match=r"no inv_model\.mat"):
        _run([tmp_path / "empty_model"], tmp_path / "a")
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter1.tex").write_text("mine")
    for resume in (False, True):
        with pytest.raises(DatasetStoreError, match="thesis"):
            make_dataset(model_dirs, foreign, DatasetOptions(samples=2), resume=resume,
                         workers=1, processes=False, stream=None)  # fmt: skip
    assert (foreign / "chapter1.tex").read_text() == "mine"
    for bad in (0, -3):
        with pytest.raises(FormatError, match="samples"):
            DatasetOptions(samples=bad)
    with pytest.raises(FormatError, match="scenario"):
        DatasetOptions(samples=2, scenarios=("yawning",))
    with pytest.raises(FormatError, match="none of the scenarios"):
        _run(model_dirs[:1], tmp_path / "b", scenarios=("heart",))
    _run(model_dirs[:1], tmp_path / "c", samples=2)
    with pytest.raises(DatasetStoreError, match="seed"):
        make_dataset(model_dirs[:1], tmp_path / "c", DatasetOptions(samples=2, seed=8),
                     resume=True, workers=1, processes=False, stream=None)  # fmt: skip
    argv = ["dataset", str(model_dirs[0]), "--samples", "0", "--out", str(tmp_path / "d")]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert main(["dataset", str(tmp_path / "nope"), "--samples", "2",
                 "--out", str(tmp_path / "d")]) == 2  # fmt: skip
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(ClusterError, match="whole number"):
        with dask_client(0):
            pass
    with pytest.raises(ClusterError, match="--workers and --scheduler"):
        with dask_client(2, "tcp://127.0.0.1:1"):
            pass
