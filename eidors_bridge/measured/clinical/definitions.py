"""What the TREND measures in ``measured.json`` mean (with their sources), and the record
that holds them."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["DEFINITIONS", "MIN_INFLATION_FRAMES", "measures_record"]

#: Fewest frames a slow inflation must span for the RVD.
MIN_INFLATION_FRAMES = 8

#: What each measure in ``measured.json`` means, with its source.
DEFINITIONS = {
    "source": "Frerichs I et al. Thorax 2017;72:83-93 (TREND consensus statement)",
    "sign": "dZ = -delta sigma (impedance change, positive on inspiration); ventilation = "
    "tidal dZ clipped at 0",
    "weights": "cell volume (area in 2D) x lung fraction for lung measures: 3D cells differ "
    "in size",
    "tiv": "tidal impedance variation: global dZ at end-inspiration minus the end-expiration "
    "before it, per breath (Frerichs 2017); unit image unit x mL (3D) or x cm^2 (2D)",
    "eeli": "end-expiratory lung impedance: global dZ at each end-expiration (Frerichs 2017)",
    "cov": "centre of ventilation: ventilation-weighted mean position; x 0 = right, 1 = left "
    "edge of the thorax; y 0 = ventral, 1 = dorsal edge; z mm above the plane or fraction of "
    "the lung height (0 base, 1 apex) (Frerichs 2017)",
    "gi": "global inhomogeneity index: sum_lung w|DZ - median DZ| / sum_lung w DZ "
    "(Zhao Z et al. Intensive Care Med 2009;35:1900-6)",
    "rvd": "regional ventilation delay: time to 40 % of a cell's maximal dZ during a slow "
    "inflation as % of the inflation time; rvdi = weighted SD over ventilated lung cells "
    "(Muders T et al. Crit Care Med 2012;40:903-11)",
    "silent_spaces": "lung cells with < 10 % of the maximal cell ventilation, % of the lung "
    "volume, dependent / non-dependent of the ventilation horizon through the CoV "
    "(Ukere A et al. Br J Anaesth 2016;117:228-35)",
    "ventilation_shares": "shares of the summed ventilation per lung and per quadrant "
    "(ventral/dorsal x right/left, split at the middle of the thorax)",
}


def measures_record(pairs: np.ndarray, infl: tuple[int, int] | None, unit: str) -> dict[str, Any]:
    """The top of ``measured.json``'s ``clinical`` record, with no scope yet.

    Parameters
    ----------
    pairs : ndarray of shape (n_breaths, 2)
        (end-expiration, end-inspiration) frames.
    infl : (int, int) or None
        Frames of the slow inflation.
    unit : str
        Unit of TIV and EELI.

    Returns
    -------
    dict
        ``definitions``, ``breaths``, ``breath_frames``, ``inflation_frames``,
        ``tiv_unit`` and an empty ``scopes``.
    """
    return {
        "definitions": DEFINITIONS,
        "breaths": int(pairs.shape[0]),
        "breath_frames": pairs.tolist(),
        "inflation_frames": list(infl) if infl else None,
        "tiv_unit": unit,
        "scopes": {},
    }
