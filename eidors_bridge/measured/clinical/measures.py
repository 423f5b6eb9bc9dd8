"""The TREND measures over one scope (TIV, EELI, CoV, GI, RVD, silent spaces, shares)."""

from __future__ import annotations

from typing import Any

import numpy as np

from eidors_bridge.errors import FormatError
from eidors_bridge.measured.clinical.indices import global_inhomogeneity, regional_delay
from eidors_bridge.measured.clinical.scopes import Scope

__all__ = ["measure_scope"]


def _fractions(pos: np.ndarray, sc: Scope, dim: int) -> tuple[float, float]:
    lo, hi = sc.extent[0], sc.extent[1]
    # x: RAS +x is the patient's right, so 0 = right edge; y: +y anterior, 0 = ventral
    fx = (hi[0] - pos[0]) / (hi[0] - lo[0])
    fy = (hi[1] - pos[1]) / (hi[1] - lo[1])
    return float(fx), float(fy)


def _shares(vent: np.ndarray, w: np.ndarray, masks: dict[str, np.ndarray]) -> dict | None:
    tot = float((vent * w).sum())
    if tot <= 0:
        return None
    return {k: float((vent * w * m).sum() / tot) for k, m in masks.items()}


def measure_scope(
    dz: np.ndarray,
    sc: Scope,
    centroid: np.ndarray,
    pairs: np.ndarray,
    *,
    inflation: tuple[int, int] | None = None,
    inflation_why: str = "",
    dependent: str = "posterior",
    silent: float = 0.1,
    unit_scale: float = 1e6,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The TREND measures over one scope.

    Parameters
    ----------
    dz : ndarray of shape (n_cells, n_frames)
        Impedance change (``-image``).
    sc : Scope
    centroid : ndarray of shape (n_cells, dim)
        Cell centroids, m.
    pairs : ndarray of shape (n_breaths, 2)
        (end-expiration, end-inspiration) frames (:func:`breath_pairs`).
    inflation : (int, int), optional
        Start and end frame of a slow inflation (for the RVD).
    inflation_why : str
        Why there is none (written as the RVD's reason).
    dependent : {"posterior", "anterior"}
        Which side of the ventilation horizon is dependent (supine: posterior).
    silent : float
        Silent-space threshold as a share of the maximal cell ventilation.
    unit_scale : float
        Factor from m^3 (m^2) to the reported unit (mL: 1e6; cm^2: 1e4).

    Returns
    -------
    measures : dict
        JSON-ready (see the module docstring), with ``undefined`` naming each measure
        that is None and why.
    maps : dict
        Per-cell ``ventilation`` (tidal dZ clipped at 0) and ``rvd`` (% or -1) when defined,
        ``silent`` (1 dependent, 2 non-dependent silent cell, 0 otherwise).
    """
    if dependent not in ("posterior", "anterior"):
        raise FormatError(f"dependent side {dependent!r}: posterior (supine) or anterior (prone)")
    dim = centroid.shape[1]
    why: dict[str, str] = {}
    res: dict[str, Any] = {"breaths": int(pairs.shape[0])}
    maps: dict[str, np.ndarray] = {}
    lung = sc.lung
    if lung is not None and not (lung > 0).any():
        lung = None
    no_lung = "the model has no lung cells in this scope (no right_lung / left_lung regions)"
    g = (sc.weight @ dz) * unit_scale
    if pairs.shape[0] >= 1:
        tiv = g[pairs[:, 1]] - g[pairs[:, 0]]
        eeli = g[pairs[:, 0]]
        res["tiv"] = {"per_breath": tiv.tolist(), "mean": float(tiv.mean())}
        res["eeli"] = {"per_breath": eeli.tolist()}
        if pairs.shape[0] >= 2:
            res["tiv"]["sd"] = float(tiv.std(ddof=1))
            res["eeli"]["change_last_minus_first"] = float(eeli[-1] - eeli[0])
        else:
            res["tiv"]["sd"] = None
            res["eeli"]["change_last_minus_first"] = None
            why["tiv.sd"] = why["eeli.change_last_minus_first"] = "fewer than 2 breaths"
        tidal = (dz[:, pairs[:, 1]] - dz[:, pairs[:, 0]]).mean(axis=1)
    else:
        tidal = None
        reason = "no breath (end-expiration followed by end-inspiration) in the data frames"
        for k in ("tiv", "eeli", "cov", "gi", "silent_spaces", "ventilation_shares"):
            res[k] = None
            why[k] = reason
    if tidal is not None:
        vent = np.maximum(tidal, 0.0)
        maps["ventilation"] = vent
        wv = vent * sc.weight
        lo, hi = sc.extent
        mid = 0.5 * (lo + hi)
        if wv.sum() > 0:
            pos = (wv @ centroid) / wv.sum()
            fx, fy = _fractions(pos, sc, dim)
            cov: dict[str, Any] = {
                "x_right_to_left": fx,
                "y_ventral_to_dorsal": fy,
                "x_mm": float(pos[0] * 1000),
                "y_mm": float(pos[1] * 1000),
                "thorax_width_mm": float((hi[0] - lo[0]) * 1000),
                "thorax_depth_mm": float((hi[1] - lo[1]) * 1000),
            }
            if dim == 3:
                cov["z_mm"] = float(pos[2] * 1000)
                if sc.plane_z is not None:
                    cov["z_above_plane_mm"] = float((pos[2] - sc.plane_z) * 1000)
                if sc.lung_z is not None:
                    zb, za = sc.lung_z
                    cov["z_base_to_apex"] = float((pos[2] - zb) / (za - zb)) if za > zb else None
            res["cov"] = cov
        else:
            res["cov"] = None
            why["cov"] = "no cell of the scope gains impedance over the breaths"
            pos = None
        ant = centroid[:, 1] >= mid[1]
        left = centroid[:, 0] < mid[0]
        quad = {
            "ventral_right": ant & ~left,
            "ventral_left": ant & left,
            "dorsal_right": ~ant & ~left,
            "dorsal_left": ~ant & left,
        }
        shares = _shares(vent, sc.weight, {k: m.astype(float) for k, m in quad.items()})
        if lung is not None:
            res["gi"] = global_inhomogeneity(tidal, lung)
            if res["gi"] is None:
                why["gi"] = "the lungs hold no net tidal impedance increase"
            inl = lung > 0
            top = float(vent[inl].max())
            if top > 0 and pos is not None:
                sil = inl & (vent < silent * top)
                below = centroid[:, 1] < pos[1]
                dep = below if dependent == "posterior" else ~below
                tot = float(lung.sum())
                res["silent_spaces"] = {
                    "dependent_pct": float(100 * (lung * (sil & dep)).sum() / tot),
                    "non_dependent_pct": float(100 * (lung * (sil & ~dep)).sum() / tot),
                    "horizon_y_mm": float(pos[1] * 1000),
                    "dependent_side": dependent,
                    "threshold": silent,
                }
                maps["silent"] = np.where(sil, np.where(dep, 1, 2), 0).astype(np.int32)
            else:
                res["silent_spaces"] = None
                why["silent_spaces"] = "no ventilated lung cell"
            vr, vl = float(vent @ sc.lung_right), float(vent @ sc.lung_left)
            if shares is not None and vr + vl > 0:
                shares = {"right_lung": vr / (vr + vl), "left_lung": vl / (vr + vl), **shares}
        else:
            for k in ("gi", "silent_spaces"):
                res[k] = None
                why[k] = no_lung
        res["ventilation_shares"] = shares
        if shares is None:
            why["ventilation_shares"] = "no ventilation in the scope"
    if lung is None:
        res["rvd"] = None
        why["rvd"] = no_lung
    elif inflation is None:
        res["rvd"] = None
        why["rvd"] = inflation_why or "no slow inflation in the data frames"
    else:
        r = regional_delay(dz, inflation[0], inflation[1], lung, silent=silent)
        if r["cells"]:
            res["rvd"] = {"mean_pct": r["mean_pct"], "rvdi_pct": r["rvdi_pct"],
                          "cells": r["cells"]}  # fmt: skip
            maps["rvd"] = r["rvd"]
        else:
            res["rvd"] = None
            why["rvd"] = "no lung cell changes over the inflation"
    res["undefined"] = why
    return res, maps
