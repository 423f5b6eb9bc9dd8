"""L-curve and GCV hyperparameter selection."""

from __future__ import annotations

import numpy as np
import pytest

from solver import InverseModel, ModelError, forward, regularised
from solver.examples import box_ring_model
from solver.hyperparameter import lcurve_corner, select_hyperparameter
from solver.inverse import reconstruct
from solver.linearise import prepare_linearisation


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


def _svd_curve(hps):
    """Standard-form Tikhonov on singular values 10**(-i/4) with data coefficients
    ``sig**1.2`` plus a flat noise level: residual, semi-norm and the exact slope
    ``d log ||x|| / d log hp`` from the filter factors."""
    sig = 10.0 ** (-np.arange(40) / 4)
    beta = sig**1.2 + 1e-4 * (-1.0) ** np.arange(40)
    f = sig**2 / (sig**2 + hps[:, None] ** 2)
    res2 = (((1 - f) * beta) ** 2).sum(1)
    eta = ((f * beta / sig) ** 2).sum(1)
    # d f / d log hp = -2 f (1 - f)
    deta = (2 * f * (-2 * f * (1 - f)) * (beta / sig) ** 2).sum(1)
    return np.sqrt(res2), np.sqrt(eta), 0.5 * deta / eta


def _geometric_corner(hps, res, semi):
    """Maximum signed curvature by second differences on a very fine grid."""
    t, x, y = np.log(hps), np.log(res), np.log(semi)
    dx, dy = np.gradient(x, t), np.gradient(y, t)
    kappa = (dx * np.gradient(dy, t) - dy * np.gradient(dx, t)) / (dx * dx + dy * dy) ** 1.5
    return hps[5 + np.argmax(kappa[5:-5])], kappa


def test_lcurve_corner_of_a_synthetic_tikhonov_curve():
    fine = np.logspace(-6, 1, 14001)
    truth, _ = _geometric_corner(fine, *_svd_curve(fine)[:2])
    assert 1e-5 < truth < 1  # an interior corner
    hps = np.logspace(-6, 1, 71)  # 0.1 decade steps
    res, semi, slope = _svd_curve(hps)
    for given in (slope, None):  # exact slope, and the grid's own first difference
        k, kappa = lcurve_corner(hps, res, semi, given)
        assert abs(np.log10(hps[k] / truth)) <= 0.1 + 1e-9
        assert kappa[k] > 0


def test_closed_form_curvature_matches_the_sampled_curve(setup):
    m, vh, vi, noise = setup
    imdl = InverseModel(m, prior="laplace")
    c = select_hyperparameter(imdl, vh, vi + 1e-3 * noise, hp_range=(1e-5, 1e-1), n=801)
    _, kappa = _geometric_corner(c.hps, c.residual, c.seminorm)
    inner = slice(5, -5)
    scale = np.abs(c.curvature).max()
    np.testing.assert_allclose(c.curvature[inner], kappa[inner], atol=0.02 * scale)
    # the coarse default grid picks the fine grid's corner within one of its steps
    coarse = select_hyperparameter(imdl, vh, vi + 1e-3 * noise)
    assert abs(np.log10(coarse.hp / c.hp)) <= 0.1 + 1e-9


@pytest.mark.parametrize("method", ["lcurve", "gcv"])
def test_range_is_extended_and_a_limit_is_flagged(setup, method, caplog):
    m, vh, vi, noise = setup
    imdl = InverseModel(m, prior="noser")
    data = vi + 1e-3 * noise
    wide = select_hyperparameter(imdl, vh, data, method=method)
    assert not wide.at_range_limit and wide.hps[0] < wide.hp < wide.hps[-1]
    assert wide.hps[wide.index] == wide.hp
    lo = wide.hp * 10**1.5  # the optimum lies 1.5 decades below this range
    with caplog.at_level("WARNING", logger="solver.hyperparameter"):
        stuck = select_hyperparameter(imdl, vh, data, method=method, hp_range=(lo, 100 * lo),
                                      max_extensions=0)  # fmt: skip
    assert stuck.at_range_limit and stuck.hp in (stuck.hps[0], stuck.hps[-1])
    assert stuck.hps[0] == pytest.approx(lo) and stuck.hps.size == 61  # not extended
    assert "the scanned range" in caplog.text and "only a bound" in caplog.text
    grown = select_hyperparameter(imdl, vh, data, method=method, hp_range=(lo, 100 * lo))
    assert not grown.at_range_limit and grown.hps[0] < lo
    assert grown.hp == pytest.approx(wide.hp, rel=0.3)
    again = select_hyperparameter(imdl, vh, data, method=method, hp_range=(lo, 100 * lo))
    assert again.hp == grown.hp and np.array_equal(again.hps, grown.hps)  # deterministic


def test_bad_arguments(setup):
    m, vh, vi, _ = setup
    imdl = InverseModel(m, prior="noser")
    with pytest.raises(ModelError, match="method"):
        select_hyperparameter(imdl, vh, vi, method="aic")
    with pytest.raises(ModelError, match="hp_range"):
        select_hyperparameter(imdl, vh, vi, hp_range=(1.0, 0.1))
    with pytest.raises(ModelError, match="n must"):
        select_hyperparameter(imdl, vh, vi, n=3)
    with pytest.raises(ModelError, match="max_extensions"):
        select_hyperparameter(imdl, vh, vi, max_extensions=-1)


@pytest.mark.parametrize("method", ["lcurve", "gcv"])
def test_no_change_is_flagged_not_nan(setup, method):
    m, vh, _, _ = setup
    c = select_hyperparameter(InverseModel(m, prior="noser"), vh, vh.copy(), method=method)
    assert c.at_range_limit and np.isfinite(c.hp) and np.all(np.isfinite(c.curvature))


def test_prepared_linearisation_gives_the_same_choice(setup):
    """The build's ahead-of-time pieces (factorisation, pattern basis) change nothing."""
    m, vh, vi, noise = setup
    regularised._BASES.clear()
    plain = select_hyperparameter(InverseModel(m, prior="laplace"), vh, vi + 1e-3 * noise)
    regularised._BASES.clear()
    fresh = m.with_()  # the same CEM system, a new model (no cached linearisation)
    prepare_linearisation(fresh)
    assert len(regularised._BASES) == 1  # the pattern basis is made ahead
    ahead = select_hyperparameter(InverseModel(fresh, prior="laplace"), vh, vi + 1e-3 * noise)
    assert ahead.hp == plain.hp
    np.testing.assert_allclose(ahead.curvature, plain.curvature, rtol=1e-10, atol=1e-14)
