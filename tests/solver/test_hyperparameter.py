"""L-curve and GCV hyperparameter selection."""

from __future__ import annotations

import numpy as np
import pytest

from solver import InverseModel, ModelError, forward
from solver.examples import box_ring_model
from solver.hyperparameter import lcurve_corner, select_hyperparameter
from solver.inverse import reconstruct


@pytest.fixture(scope="module")
def setup():
    m = box_ring_model()
    sig = np.ones(m.n_elems)
    ctr = m.nodes[m.elems].mean(axis=1)
    sig[np.linalg.norm(ctr[:, :2] - [0.3, 0.6], axis=1) < 0.2] = 2.0
    vh, vi = forward(m, 1.0).meas, forward(m, sig).meas
    noise = np.random.default_rng(0).standard_normal(vi.size) * np.abs(vi - vh).max()
    return m, vh, vi, noise


@pytest.mark.parametrize("method", ["lcurve", "gcv"])
def test_more_noise_needs_more_regularisation(setup, method):
    m, vh, vi, noise = setup
    imdl = InverseModel(m, prior="noser")
    low = select_hyperparameter(imdl, vh, vi + 1e-4 * noise, method=method)
    high = select_hyperparameter(imdl, vh, vi + 3e-2 * noise, method=method)
    assert low.hps[0] < low.hp < low.hps[-1]
    assert high.hp > low.hp


def test_curve_is_monotone_and_choice_consistent(setup):
    m, vh, vi, noise = setup
    imdl = InverseModel(m, prior="laplace")
    c = select_hyperparameter(imdl, vh, vi + 1e-3 * noise, method="gcv")
    assert np.all(np.diff(c.residual) >= -1e-12 * c.residual.max())  # residual grows with hp
    assert np.all(np.diff(c.seminorm) <= 1e-12 * c.seminorm.max())  # ||R x|| shrinks
    assert c.hp == c.hps[np.argmin(c.gcv)]
    x = reconstruct(imdl, vh, vi + 1e-3 * noise, hyperparameter="gcv")
    np.testing.assert_allclose(x, reconstruct(imdl, vh, vi + 1e-3 * noise, hyperparameter=c.hp))


def test_lcurve_corner_of_a_synthetic_l():
    t = np.linspace(-4, 2, 61)
    res = 1 + 10.0 ** np.maximum(t + 1, 0) - 1
    semi = 1 + 10.0 ** np.maximum(-(t + 1), 0) - 1
    k, kappa = lcurve_corner(10.0**t, res + 1e-3, semi + 1e-3)
    assert abs(t[k] + 1) <= 0.2 and kappa[k] > 0


def test_bad_arguments(setup):
    m, vh, vi, _ = setup
    imdl = InverseModel(m, prior="noser")
    with pytest.raises(ModelError, match="method"):
        select_hyperparameter(imdl, vh, vi, method="aic")
    with pytest.raises(ModelError, match="hp_range"):
        select_hyperparameter(imdl, vh, vi, hp_range=(1.0, 0.1))
