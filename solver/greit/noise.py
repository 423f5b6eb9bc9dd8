"""GREIT noise figure (``calc_noise_figure``) and the weight that reaches a given one
(EIDORS's bounded search, Octave's ``fminbnd``)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from solver.errors import ModelError
from solver.greit.training import difference_data

__all__ = ["choose_weight", "fminbnd", "image_noise_figure", "noise_figure", "noise_parts"]


def noise_parts(
    vh: np.ndarray, vi_nf: np.ndarray, normalize: bool
) -> tuple[np.ndarray, np.ndarray, float]:
    """Data side of the noise figure: signal, 1 % channel noise and the data SNR.

    Parameters
    ----------
    vh : ndarray of shape (n_meas,)
        Reference data.
    vi_nf : ndarray of shape (n_meas,)
        Data with the noise-figure target.
    normalize : bool
        Normalised difference data.

    Returns
    -------
    sig_y : ndarray of shape (n_meas, 1)
    noise_y : ndarray of shape (n_meas, n_meas)
        One column per channel carrying the noise.
    snr_y : float
    """
    sig_y = difference_data(vh, vi_nf.reshape(-1, 1), normalize)
    noise = 0.01 * np.std(vh, ddof=1)
    vhn = vh[:, None] + noise * np.eye(vh.size)
    noise_y = difference_data(vh, vhn, normalize)
    snr_y = np.mean(np.abs(sig_y)) / np.mean(np.std(noise_y, axis=0, ddof=1))
    return sig_y, noise_y, float(snr_y)


def image_noise_figure(
    sig_x: np.ndarray, noise_x: np.ndarray, area: np.ndarray, snr_y: float
) -> float:
    """Noise figure from the images of :func:`noise_parts`' signal and noise (area-weighted).

    Parameters
    ----------
    sig_x, noise_x : ndarray of shape (n_pixels, k)
        Images of the signal and of the noise columns.
    area : ndarray of shape (n_pixels,)
    snr_y : float
        SNR of the data.

    Returns
    -------
    float
    """
    sx = np.mean(np.abs(area[:, None] * sig_x))
    nx = np.mean(np.std(area[:, None] * noise_x, axis=0, ddof=1))
    return float(snr_y / (sx / nx))


def noise_figure(
    rm: np.ndarray,
    vh: np.ndarray,
    vi: np.ndarray,
    normalize: bool,
    pixel_area: np.ndarray | None = None,
) -> float:
    """Noise figure of a linear reconstruction (EIDORS ``calc_noise_figure``, linear case).

    SNR of the data (``mean |dv|`` over the standard deviation of 1 % channel noise, one
    channel at a time) divided by the SNR of the images (area-weighted).

    Parameters
    ----------
    rm : ndarray of shape (n_pixels, n_meas)
    vh : ndarray of shape (n_meas,)
    vi : ndarray of shape (n_meas,)
        Data with the target.
    normalize : bool
        Normalised difference data (``vi / vh - 1``).
    pixel_area : ndarray of shape (n_pixels,), optional

    Returns
    -------
    float
    """
    area = np.ones(rm.shape[0]) if pixel_area is None else np.asarray(pixel_area)
    sig_y, noise_y, snr_y = noise_parts(vh, np.asarray(vi), normalize)
    return image_noise_figure(rm @ sig_y, rm @ noise_y, area, snr_y)


def fminbnd(
    f: Callable[[float], float], a: float, b: float, tolx: float = 1e-4, maxiter: int = 500
) -> tuple[float, float]:
    """Bounded scalar minimum ``(x, f(x))`` by golden section and parabolic steps (Brent).

    The steps and stopping rule are those of Octave's ``fminbnd`` with its defaults (TolX
    1e-4, ``tol = 2 eps |x| + TolX / 3``), so the iterates are EIDORS-on-Octave's.
    """
    c = 0.5 * (3.0 - math.sqrt(5.0))
    eps = np.finfo(float).eps
    v = w = x = a + c * (b - a)
    e = d = 0.0
    fv = fw = fx = f(x)
    for _ in range(maxiter):
        xm = 0.5 * (a + b)
        tol = 2 * eps * abs(x) + tolx / 3
        if abs(x - xm) <= 2 * tol - 0.5 * (b - a):
            break
        golden = True
        if abs(e) > tol:
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2 * (q - r)
            p *= -np.sign(q)
            q = abs(q)
            r, e = e, d
            if abs(p) < abs(0.5 * q * r) and q * (a - x) < p < q * (b - x):
                golden = False
                d = p / q
                u = x + d
                if min(u - a, b - u) < 2 * tol:
                    d = tol * (np.sign(xm - x) + (xm == x))
        if golden:
            e = a - x if x >= xm else b - x
            d = c * e
        u = x + max(abs(d), tol) * (np.sign(d) + (d == 0))
        fu = f(u)
        if fu < fx:
            if u < x:
                b = x
            else:
                a = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return float(x), float(fx)


def choose_weight(
    y: np.ndarray,
    d: sp.spmatrix,
    vh: np.ndarray,
    vi_nf: np.ndarray,
    normalize: bool,
    area: np.ndarray,
    target: float,
) -> tuple[float, float]:
    """The weight whose noise figure is ``target``: EIDORS's ``bounded_search``.

    Parameters
    ----------
    y : ndarray of shape (n_meas, n_targets)
        Training difference data.
    d : sparse matrix of shape (n_pixels, n_targets)
        Desired images.
    vh, vi_nf : ndarray of shape (n_meas,)
        Reference data and data of the noise-figure target.
    normalize : bool
    area : ndarray of shape (n_pixels,)
        Pixel areas or voxel volumes.
    target : float
        Noise figure to reach.

    Returns
    -------
    weight, noise_figure : float

    Raises
    ------
    ModelError
        No weight reaches ``target`` within 1 %.
    """
    # One eigendecomposition of Y Y^T makes every trial weight two small products.
    lam_e, q = np.linalg.eigh(y @ y.T)
    a = np.asarray(d @ y.T) @ q
    sig_y, noise_y, snr_y = noise_parts(vh, vi_nf, normalize)
    qs, qn = q.T @ sig_y, q.T @ noise_y
    mean_abs = np.mean(np.abs(y))

    def nf(weight: float) -> float:
        g = 1.0 / (lam_e + (weight * mean_abs) ** 2)
        return image_noise_figure(a @ (g[:, None] * qs), a @ (g[:, None] * qn), area, snr_y)

    lo, hi = -2.0, 2.0
    for _ in range(50):
        x, _f = fminbnd(lambda t: (nf(10.0**t) - target) ** 2, lo, hi)
        if abs(x - hi) < 0.1:
            hi += 2
        elif abs(x - lo) < 0.1:
            lo -= 2
        else:
            break
    else:
        raise ModelError(f"no GREIT weight reaches noise figure {target:g}")
    weight = 10.0**x
    got = nf(weight)
    if abs(got - target) / target >= 0.01:
        raise ModelError(
            f"GREIT: the closest noise figure found is {got:.4g}, not {target:g}; "
            "try another noise figure"
        )
    return weight, got
