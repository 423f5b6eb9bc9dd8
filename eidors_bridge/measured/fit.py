"""Fitting the model to a subject: scale, front-back stretch, background conductivity.

* :func:`scale_inverse_model` - multiply every node coordinate by per-axis factors (the
  ``--scale`` option); volume fractions and electrode faces are unchanged.
* :func:`fit_aspect` - the front-back stretch that best explains the shape of a
  reference frame (``--scale fit``). A uniform scale leaves normalised data unchanged,
  so only the depth-to-width ratio can be read from the data.
* :func:`fit_background` - the homogeneous conductivity whose forward solve matches a
  calibrated reference frame in volts (``--background fit``).
"""

from __future__ import annotations

import numpy as np

from eidors_bridge.devices import EITRecording
from eidors_bridge.errors import FormatError
from eidors_bridge.measured.protocol import match_protocol
from solver.forward import forward
from solver.model import InverseModel

__all__ = ["drive_current", "fit_aspect", "fit_background", "scale_inverse_model"]


def scale_inverse_model(imdl: InverseModel, scale) -> InverseModel:
    """The inverse model with every node coordinate multiplied by ``scale`` (x, y, z).

    Volume fractions (``coarse2fine``) and electrode faces are unchanged by the stretch.
    """
    s = np.asarray(scale, dtype=float).ravel()
    if s.size not in (1, 3) or not np.all(s > 0):
        raise FormatError(f"scale must be one or three positive factors, got {scale!r}")
    s = np.broadcast_to(s, (3,)).copy()
    fm = imdl.fwd_model.with_(nodes=imdl.fwd_model.nodes * s)
    rm = imdl.rec_model.with_(nodes=imdl.rec_model.nodes * s) if imdl.rec_model else None
    return imdl.with_(fwd_model=fm, rec_model=rm)


def drive_current(rec: EITRecording) -> float | None:
    """Drive current of a recording in A: its amplitude, else the mean of the currents it
    logged (GoeMF II), else None."""
    if rec.amplitude:
        return float(rec.amplitude)
    cur = rec.meta.get("current_A")
    if cur is not None and np.size(cur):
        return float(np.mean(np.abs(cur)))
    return None


def fit_background(
    imdl: InverseModel, v_ref: np.ndarray, current: float, *, iters: int = 6
) -> tuple[float, float]:
    """Best homogeneous conductivity for a reference frame, by least squares.

    Minimises ``||v_ref - F(sigma) * current / I_model||`` over one scalar ``sigma``
    (secant steps in ``log sigma``; the complete electrode model makes ``F`` not exactly
    ``1 / sigma``).

    Parameters
    ----------
    imdl : InverseModel
        With the device protocol (see :func:`eidors_bridge.measured.protocol.match_inverse_model`).
    v_ref : ndarray of shape (n_meas,)
        Reference measurements in volts.
    current : float
        Drive current of the recording, A.

    Returns
    -------
    sigma : float
        S/m.
    residual : float
        ``||v_ref - fit|| / ||v_ref||`` at ``sigma``.
    """
    fm = imdl.fwd_model
    amp = max(float(np.max(np.abs(s.stim_pattern))) for s in fm.stimulation)
    v = np.abs(np.asarray(v_ref, dtype=float)) * (amp / current)

    def h(log_s: float) -> tuple[float, np.ndarray]:
        m = np.abs(forward(fm, float(np.exp(log_s))).meas)
        return float(np.log(v @ m / (m @ m))), m  # log of the best gain at this sigma

    s0 = 0.0
    h0, m = h(s0)
    s1 = -h0  # the root if F were exactly F(1) / sigma
    for _ in range(iters):
        h1, m = h(s1)
        if abs(h1) < 1e-6 or h1 == h0:
            break
        s0, h0, s1 = s1, h1, s1 - h1 * (s1 - s0) / (h1 - h0)
    _, m = h(s1)
    sigma = float(np.exp(s1))
    return sigma, float(np.linalg.norm(v - m) / np.linalg.norm(v))


def fit_aspect(
    imdl: InverseModel,
    rec: EITRecording,
    emap_for,
    v_ref: np.ndarray,
    *,
    bounds: tuple[float, float] = (0.6, 1.6),
) -> tuple[float, float, float]:
    """Front-back stretch of the model that best explains the shape of a reference frame.

    A uniform scale leaves normalised data unchanged, but the thorax's depth-to-width
    ratio shapes the profile of adjacent measurements. This finds the factor ``s`` on
    the model's y (front-back) axis minimising the spread of ``log|v_ref| - log|F_s|``
    (``F_s`` the homogeneous model's measurements; the spread ignores one overall gain)
    by a bounded scalar search on ``log s``. Electrode gains and contact differences
    add to the spread, so the minimum is shallow; the Montreal data (gains that vary
    per reading) have none worth using.

    Parameters
    ----------
    imdl : InverseModel
    rec : EITRecording
        For the protocol.
    emap_for : callable
        ``model -> ElectrodeMap`` (placements follow the stretched geometry).
    v_ref : ndarray of shape (n_meas,)
    bounds : (float, float)
        Search interval of the factor.

    Returns
    -------
    scale_y : float
    spread : float
        At ``scale_y``.
    spread_unscaled : float
        At 1.
    """
    from scipy.optimize import minimize_scalar

    lv = np.log(np.maximum(np.abs(np.asarray(v_ref, dtype=float)), 1e-300))

    def spread(log_s: float) -> float:
        fm = scale_inverse_model(imdl, (1.0, float(np.exp(log_s)), 1.0)).fwd_model
        fm = fm.with_(coarse2fine=None)
        proto = match_protocol(fm, rec, emap_for(fm))
        m = np.abs(forward(fm.with_(stimulation=proto.stimulation), 1.0).meas)
        return float(np.std(lv - np.log(np.maximum(m, 1e-300))))

    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    r = minimize_scalar(spread, bounds=(lo, hi), method="bounded", options={"xatol": 0.01})
    return float(np.exp(r.x)), float(r.fun), spread(0.0)
