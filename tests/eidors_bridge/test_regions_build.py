"""``build --regions``: organ regions in the EIDORS files, conductivities, the cardiac frame."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io

from eidors_bridge.cli import main
from eidors_bridge.errors import FormatError
from eidors_bridge.mat.matfile import read_forward_model
from eidors_bridge.octave.runner import run_script
from eidors_bridge.pipeline.simulate import CARDIAC_CHANGE, simulate_dir, simulate_lungs
from meshgen.conductivity import GABRIEL_1996
from meshgen.io import write_labels
from tests.meshgen.organ_labels import phantom_labels_with_heart

REGIONS = ["soft_tissue", "right_lung", "left_lung", "heart"]


@pytest.fixture(scope="module")
def heart_build(tmp_path_factory):
    root = tmp_path_factory.mktemp("regions")
    labels = root / "labels.nii.gz"
    write_labels(labels, phantom_labels_with_heart())
    out = root / "build"
    argv = ["-q", "build", str(labels), "--out", str(out), "--preset", "coarse"]
    argv += ["--regions", "heart", "--no-figures", "--hyperparameter", "0.03"]
    assert main(argv) == 0
    return out


@pytest.mark.slow
def test_mat_file_names_a_region_per_organ(heart_build):
    raw = scipy.io.loadmat(heart_build / "fwd_model.mat", squeeze_me=True, struct_as_record=False)[
        "fwd_model"
    ]
    names = [str(n) for n in np.atleast_1d(raw.mat_names)]
    assert names == REGIONS
    n_elems = raw.elems.shape[0]
    idx = [np.atleast_1d(i).astype(int) for i in np.atleast_1d(raw.mat_idx)]
    # one-based element indices, each element in exactly one region
    assert sorted(np.concatenate(idx).tolist()) == list(range(1, n_elems + 1))
    fwd = read_forward_model(heart_build / "fwd_model.mat")
    assert list(fwd.regions) == REGIONS
    q = json.loads((heart_build / "quality.json").read_text())
    assert q["regions"] == "heart"
    assert abs(q["volumes"]["heart"]["relative"]) < 0.03
    rec = json.loads((heart_build / "conductivities.json").read_text())
    assert rec["conductivities_S_per_m"] == GABRIEL_1996 and "Gabriel" in rec["source"]


@pytest.mark.slow
def test_cardiac_frame_changes_only_the_heart(heart_build):
    fwd = read_forward_model(heart_build / "fwd_model.mat")
    sim = simulate_lungs(fwd, conductivities=dict(GABRIEL_1996))
    heart = np.zeros(fwd.n_elems, dtype=bool)
    heart[fwd.regions["heart"]] = True
    changed = sim.sigma_cardiac != sim.sigma_ref
    assert np.array_equal(changed, heart)
    np.testing.assert_allclose(
        sim.sigma_cardiac[heart], GABRIEL_1996["heart"] * (1 + CARDIAC_CHANGE)
    )
    # the lung frame leaves the heart alone, the cardiac frame the lungs
    assert np.array_equal(sim.sigma[heart], sim.sigma_ref[heart])
    rel_c = np.linalg.norm(sim.vc - sim.vh) / np.linalg.norm(sim.vh)
    rel_l = np.linalg.norm(sim.vi - sim.vh) / np.linalg.norm(sim.vh)
    assert 0 < rel_c < rel_l


@pytest.mark.slow
def test_simulate_uses_the_builds_or_the_given_conductivities(heart_build, tmp_path):
    paths = simulate_dir(heart_build, overwrite=True)
    assert paths["cardiac"].exists()
    rec = json.loads(paths["record"].read_text())
    assert rec["reference_S_per_m"]["heart"] == GABRIEL_1996["heart"]
    assert rec["cardiac_change"] == CARDIAC_CHANGE
    own = tmp_path / "c.json"
    own.write_text('{"heart": 0.5}')
    assert (
        main(["-q", "simulate", str(heart_build), "--overwrite", "--conductivities", str(own)]) == 0
    )
    rec = json.loads(paths["record"].read_text())
    assert rec["reference_S_per_m"]["heart"] == 0.5
    assert rec["lung_S_per_m"] == GABRIEL_1996["lung_inflated"]


@pytest.mark.slow
def test_bad_conductivity_file_is_a_clean_error(heart_build, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"heart": -1}')
    assert main(["simulate", str(heart_build), "--overwrite", "--conductivities", str(bad)]) == 2
    assert "heart = -1 S/m; a conductivity must be a positive number" in capsys.readouterr().err


@pytest.mark.slow
def test_cardiac_frame_needs_a_heart(heart_build):
    fwd = read_forward_model(heart_build / "fwd_model.mat")
    lungs_only = fwd.with_(regions={k: v for k, v in fwd.regions.items() if k != "heart"})
    with pytest.raises(FormatError, match="no heart region"):
        simulate_lungs(lungs_only, cardiac_change=0.1)
    assert simulate_lungs(lungs_only).vc is None


def test_unknown_region_option_fails_before_reading(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["build", "--out", str(tmp_path / "o"), "--regions", "lungs,spleen"])
    assert exc.value.code == 2
    assert "unknown region 'spleen'" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.octave
@pytest.mark.eidors
def test_eidors_solves_the_organ_model_with_its_regions(heart_build):
    fwd = read_forward_model(heart_build / "fwd_model.mat")
    sim = simulate_lungs(fwd, conductivities=dict(GABRIEL_1996))
    task = {"sigma_h": sim.sigma_ref, "sigma_i": sim.sigma_cardiac}
    r = run_script("thoraxmesh_eidors_run", {"fwd_model": fwd, "task": task}, eidors=True)
    res = r.result["res"]
    assert res["valid"] == 1.0
    scale = np.abs(sim.vh).max()
    np.testing.assert_allclose(res["vh"], sim.vh, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(res["vi"], sim.vc, rtol=0, atol=1e-6 * scale)
