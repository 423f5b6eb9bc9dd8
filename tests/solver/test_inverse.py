"""One-step Gauss-Newton: explicit formula, both forms, dual models, EIDORS at test time."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from solver import InverseModel, ModelError, coarse2fine, forward
from solver.examples import box_ring_model, grid_mesh
from solver.inverse import reconstruct, reconstruction_matrix
from solver.jacobian import jacobian
from solver.model import ForwardModel
from solver.priors import laplace_prior, noser_prior
from tests.conftest import data_file


@pytest.fixture(scope="module")
def box():
    return box_ring_model()


@pytest.fixture(scope="module")
def data(box):
    sig = np.ones(box.n_elems)
    ctr = box.nodes[box.elems].mean(axis=1)
    sig[np.linalg.norm(ctr[:, :2] - [0.3, 0.6], axis=1) < 0.2] = 2.0
    return forward(box, 1.0).meas, forward(box, sig).meas


def _explicit(jac, rtr, hp, w=None):
    w = np.ones(jac.shape[0]) if w is None else w
    jw = jac.T * w
    return np.linalg.solve(jw @ jac + hp**2 * rtr, jw)


@pytest.mark.parametrize("prior", ["noser", "laplace", "tikhonov"])
def test_both_forms_equal_explicit_formula(box, data, prior):
    imdl = InverseModel(box, hyperparameter=0.02, prior=prior)
    jac = jacobian(box, 1.0)
    rtr = {
        "noser": lambda: noser_prior(jac).toarray(),
        "laplace": lambda: laplace_prior(box).toarray(),
        "tikhonov": lambda: np.eye(box.n_elems),
    }[prior]()
    want = _explicit(jac, rtr, 0.02) @ (data[1] - data[0])
    for form in ("parameter", "measurement"):
        x = reconstruct(imdl, *data, form=form)
        assert np.max(np.abs(x - want)) <= 1e-8 * np.max(np.abs(want)), form


def test_matrix_frames_and_meas_select(box, data):
    rm = reconstruction_matrix(InverseModel(box, hyperparameter=0.05, prior="noser"))
    assert rm.form == "measurement" and rm.shape == (box.n_elems, box.n_meas)
    vh, vi = data
    frames = np.column_stack([vi, vh + 0.5 * (vi - vh), vh])
    x = rm(vh, frames)
    tol = 1e-12 * np.abs(x).max()
    np.testing.assert_allclose(x[:, 0], rm.matrix @ (vi - vh), atol=tol)
    np.testing.assert_allclose(x[:, 1], 0.5 * x[:, 0], atol=tol)
    assert np.all(x[:, 2] == 0)
    # full 256-measurement frames are reduced by meas_select
    full_h, full_i = np.zeros(256), np.zeros(256)
    full_h[box.meas_select], full_i[box.meas_select] = vh, vi
    np.testing.assert_allclose(rm(full_h, full_i), x[:, 0], atol=1e-12 * np.abs(x).max())


def test_normalised_measurements_use_vh_weights(box, data):
    norm = box.with_(normalize_measurements=True)
    imdl = InverseModel(norm, hyperparameter=0.01, prior="laplace")
    vh, vi = data
    jac = jacobian(norm, 1.0)
    want = _explicit(jac, laplace_prior(box).toarray(), 0.01, vh**2) @ (vi / vh - 1)
    for form in ("parameter", "measurement"):
        x = reconstruct(imdl, vh, vi, form=form)
        assert np.max(np.abs(x - want)) <= 1e-8 * np.max(np.abs(want))


def test_dual_model_drops_untouched_coarse_cells(box, data):
    ax = np.linspace(-0.5, 1.5, 5)  # coarse grid larger than the box: outer cells empty
    coarse = ForwardModel(*grid_mesh(ax, ax, np.linspace(0, 0.5, 2)))
    c2f = coarse2fine(box, coarse)
    dual = box.with_(coarse2fine=c2f)
    touched = np.asarray(c2f.sum(axis=0)).ravel() > 0
    assert not touched.all()
    for prior in ("noser", "laplace"):
        imdl = InverseModel(dual, rec_model=coarse, hyperparameter=0.05, prior=prior)
        xp = reconstruct(imdl, *data, form="parameter")
        xm = reconstruct(imdl, *data, form="measurement")
        assert xp.shape == (coarse.n_elems,)
        assert np.all(xp[~touched] == 0) and np.any(xp[touched] != 0)
        assert np.max(np.abs(xp - xm)) <= 1e-8 * np.max(np.abs(xp))


def test_errors(box, data):
    imdl = InverseModel(box, prior="noser")
    with pytest.raises(ModelError, match="measurements"):
        reconstruct(imdl, data[0][:100], data[1][:100])
    with pytest.raises(ModelError, match="positive"):
        reconstruct(imdl, *data, hyperparameter=-1.0)
    coarse = ForwardModel(*grid_mesh([0, 1], [0, 1], [0, 0.5]))
    with pytest.raises(ModelError, match="coarse2fine"):
        reconstruct(InverseModel(box, rec_model=coarse), *data)


# --- EIDORS at test time ------------------------------------------------------------

_SCRIPT = """
run('{startup}'); eidors_cache('off');
load('{src}');
img = mk_image(fwd_model, 1); vh = fwd_solve(img);
sig = ones(size(fwd_model.elems, 1), 1);
sig(fwd_model.demo_targ_elems.A) = 1.5; sig(fwd_model.demo_targ_elems.B) = 0.6;
img.elem_data = sig; vi = fwd_solve(img);
imdl = inv_model; imdl.RtR_prior = 'prior_noser'; rn = inv_solve(imdl, vh, vi);
imdl.RtR_prior = 'prior_laplace'; rl = inv_solve(imdl, vh, vi);
rec_noser = rn.elem_data; rec_laplace = rl.elem_data; vh = vh.meas; vi = vi.meas;
save('-v7', '{out}', 'vh', 'vi', 'sig', 'rec_noser', 'rec_laplace');
"""


def _eidors_dir() -> Path | None:
    for d in (os.environ.get("EIDORS_DIR"), "~/eidors/eidors", "/opt/eidors/eidors"):
        if d and (Path(d).expanduser() / "startup.m").exists():
            return Path(d).expanduser()
    return None


@pytest.mark.eidors
@pytest.mark.data
def test_n3r2_reconstructions_against_eidors(n3r2, tmp_path):
    """The shared reference has an unperturbed sigma (its images are all zero), so the
    perturbed case is computed by EIDORS here."""
    edir = _eidors_dir()
    exe = os.environ.get("OCTAVE_EXECUTABLE") or shutil.which("octave-cli")
    if edir is None or exe is None:
        pytest.skip("EIDORS (EIDORS_DIR) or octave-cli not available")
    src = data_file("eidors", "eidors_n3r2_reference.mat")
    out = tmp_path / "rec.mat"
    script = tmp_path / "rec.m"
    script.write_text(_SCRIPT.format(startup=edir / "startup.m", src=src, out=out))
    subprocess.run([exe, "--no-gui", "--quiet", str(script)], capture_output=True, timeout=600)
    if not out.exists():
        pytest.fail("EIDORS produced no output")
    ref = sio.loadmat(out)
    fwd = n3r2["fwd"]
    vh, vi = ref["vh"].ravel(), ref["vi"].ravel()
    assert np.max(np.abs(forward(fwd, ref["sig"].ravel()).meas - vi)) <= 1e-9 * np.abs(vi).max()
    for prior in ("noser", "laplace"):
        imdl = InverseModel(fwd, hyperparameter=0.03, prior=prior)
        want = ref[f"rec_{prior}"].ravel()
        for form in ("parameter", "measurement"):
            x = reconstruct(imdl, vh, vi, form=form)
            assert np.max(np.abs(x - want)) <= 1e-6 * np.max(np.abs(want)), (prior, form)


def test_float32_matrix_for_real_time(box, data):
    rm = reconstruction_matrix(InverseModel(box, hyperparameter=0.05, prior="noser"))
    rm32 = rm.astype(np.float32)
    assert rm32.f1.dtype == np.float32
    dv = data[1] - data[0]
    x64, x32 = rm.solve(dv), rm32.solve(dv)
    assert np.max(np.abs(x32 - x64)) <= 1e-4 * np.max(np.abs(x64))
    np.testing.assert_allclose(
        rm(data[0], data[1]),
        reconstruct(rm.inv_model, *data),
        rtol=1e-9,
        atol=1e-12 * np.abs(x64).max(),
    )
