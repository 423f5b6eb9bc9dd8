"""Absolute Gauss-Newton with line search."""

from __future__ import annotations

import numpy as np
import pytest

from solver import InverseModel, forward
from solver.absolute import gauss_newton
from solver.examples import box_ring_model


@pytest.fixture(scope="module")
def case():
    m = box_ring_model()
    sig = np.ones(m.n_elems)
    ctr = m.nodes[m.elems].mean(axis=1)
    blob = np.linalg.norm(ctr[:, :2] - [0.3, 0.6], axis=1) < 0.2
    sig[blob] = 2.0
    return m, blob, forward(m, sig).meas


@pytest.mark.parametrize("form", ["parameter", "measurement"])
@pytest.mark.parametrize("par", ["log", "conductivity"])
def test_recovers_inclusion_and_decreases_objective(case, form, par):
    m, blob, v = case
    imdl = InverseModel(m, prior="noser", hyperparameter=0.01)
    r = gauss_newton(imdl, v, form=form, max_iter=6, parametrization=par)
    assert np.all(np.diff(r.objective) < 0)
    assert r.objective[-1] < 0.01 * r.objective[0]
    assert r.sigma[blob].mean() > 1.5 and abs(np.median(r.sigma[~blob]) - 1) < 0.05
    assert np.all(r.sigma > 0)


def test_homogeneous_level(case):
    m, _, _ = case
    v = forward(m, 0.4).meas
    imdl = InverseModel(m, prior="tikhonov", hyperparameter=1e-4)
    r = gauss_newton(imdl, v, max_iter=10)
    assert r.converged
    assert np.median(r.sigma) == pytest.approx(0.4, rel=1e-2)
    fit = gauss_newton(imdl, v, sigma0="fit", max_iter=3)
    np.testing.assert_allclose(fit.sigma, 0.4, rtol=1e-9)


def test_difference_gauss_newton_keeps_amplitude_where_one_step_overshoots():
    from solver import difference_gauss_newton, reconstruct
    from solver.examples import box_ring_model

    m = box_ring_model()
    c = m.nodes[m.elems].mean(axis=1)
    inside = np.linalg.norm(c[:, :2] - 0.5, axis=1) < 0.2
    sigma = np.where(inside, 0.3, 1.0)
    vh, vi = forward(m, 1.0).meas, forward(m, sigma).meas
    imdl = InverseModel(m, hyperparameter=1e-2, prior="noser")
    lin = reconstruct(imdl, vh, vi)
    assert lin[inside].mean() < -0.85
    nl = difference_gauss_newton(imdl, vh, vi, max_iter=8)
    # The linear image of a -0.7 change over-states it; the iterated one is closer.
    err_lin = abs(lin[inside].mean() + 0.7)
    err_nl = abs(nl[inside].mean() + 0.7)
    assert err_nl < 0.5 * err_lin
    assert nl[inside].mean() < nl[~inside].mean() - 0.2


def test_difference_gauss_newton_cancels_a_common_model_error():
    from solver import difference_gauss_newton
    from solver.examples import box_ring_model

    m = box_ring_model()
    imdl = InverseModel(m, hyperparameter=1e-2, prior="tikhonov")
    # Both frames 3 % off the model (e.g. a gain error): no change, no image.
    v = forward(m, 1.0).meas * 1.03
    x = difference_gauss_newton(imdl, v, v)
    assert np.max(np.abs(x)) < 1e-10
