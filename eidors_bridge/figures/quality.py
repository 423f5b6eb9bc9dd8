"""Mesh-quality histograms of the paper's Tables 1 and 2 as bar charts.

Reads the reports of :mod:`meshgen.quality` (``QualityReport`` objects or their
``to_dict()`` form, as stored in ``quality.json``), one or more meshes side by side.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.ticker import LogLocator

from eidors_bridge.figures._output import FigureError, new_figure, save_figure
from meshgen import quality as q

__all__ = ["HISTOGRAMS", "plot_quality_histograms", "quality_entries"]

#: (histogram key, bin-label key, title) in the order of the panels.
HISTOGRAMS = (
    ("aspect_hist", "aspect_bins", "aspect ratio (longest edge / smallest height)"),
    ("face_angle_hist", "face_angle_bins", "face angles [°]"),
    ("dihedral_hist", "dihedral_bins", "dihedral angles [°]"),
)
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red")


def _default_bins(key: str) -> tuple[str, ...]:
    return {"aspect_bins": q.ASPECT_LABELS, "face_angle_bins": q.FACE_LABELS,
            "dihedral_bins": q.DIHEDRAL_LABELS}[key]  # fmt: skip


def quality_entries(reports: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The mesh reports of a mapping, as dicts; other entries (e.g. notes) are skipped.

    Raises
    ------
    FigureError
        When no entry holds the three histograms.
    """
    out = {}
    for name, rep in reports.items():
        d = rep.to_dict() if hasattr(rep, "to_dict") else rep
        if isinstance(d, Mapping) and all(h in d for h, _, _ in HISTOGRAMS):
            out[str(name)] = dict(d)
    if not out:
        raise FigureError(
            "no quality report found: expected {name: report} with 'aspect_hist', "
            "'face_angle_hist' and 'dihedral_hist' (meshgen.quality.QualityReport.to_dict())"
        )
    return out


def plot_quality_histograms(
    reports: Mapping[str, Any],
    path: str | os.PathLike,
    *,
    size: tuple[int, int] = (1650, 520),
) -> Path:
    """Aspect-ratio, face-angle and dihedral-angle histograms, meshes as grouped bars.

    Parameters
    ----------
    reports : mapping of str to QualityReport or dict
        E.g. ``{"forward": report_fwd, "inverse": report_inv}`` or the parsed
        ``quality.json``. Bin labels come from ``*_bins`` keys when present, else from
        :mod:`meshgen.quality`.
    path : path-like
        Output PNG, written atomically.
    size : (int, int)

    Returns
    -------
    Path

    Raises
    ------
    FigureError
        No reports, or histograms whose lengths differ from their bin labels.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> rep = {"aspect_hist": [1] * 12, "face_angle_hist": [2] * 18, "dihedral_hist": [3] * 18}
    >>> out = plot_quality_histograms({"fwd": rep}, pathlib.Path(tempfile.mkdtemp()) / "q.png")
    >>> out.suffix
    '.png'
    """
    reps = quality_entries(reports)
    names = list(reps)
    fig = new_figure(size)
    width = 0.8 / len(names)
    for p, (hkey, bkey, title) in enumerate(HISTOGRAMS):
        ax = fig.add_subplot(1, 3, p + 1)
        labels = list(reps[names[0]].get(bkey) or _default_bins(bkey))
        x = np.arange(len(labels))
        for m, name in enumerate(names):
            counts = np.asarray(reps[name][hkey], dtype=np.float64)
            if counts.size != len(labels):
                raise FigureError(f"{name}: {hkey} has {counts.size} bins but {len(labels)} "
                                  "labels")  # fmt: skip
            n = int(reps[name].get("n_tets", 0)) or None
            lab = name if n is None else f"{name} ({n} tets)"
            ax.bar(x + (m - (len(names) - 1) / 2) * width, np.where(counts > 0, counts, np.nan),
                   width, label=lab, color=_COLOURS[m % len(_COLOURS)])  # fmt: skip
        ax.set_yscale("log")
        # minor grid at 2 and 5 of each decade: eight minor ticks a decade made most of
        # the figure's cost (every tick is a line, a marker and a text)
        ax.yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=60, ha="right", fontsize=7)
        ax.set_ylabel("count")
        # a plain text, not set_title: placing a title measures the axis's every tick
        ax.text(0.5, 1.015, title, transform=ax.transAxes, ha="center", va="bottom", fontsize=10)
        ax.grid(True, axis="y", which="both", alpha=0.3)
        if hkey == "dihedral_hist":
            band = [f"{n}: {100 * float(reps[n]['dihedral_in_band']):.2f} %" for n in names
                    if "dihedral_in_band" in reps[n]]  # fmt: skip
            if band:
                lo, hi = reps[names[0]].get("dihedral_band_deg", (10.7, 164.8))
                ax.text(0.02, 0.98, f"in [{lo}, {hi}]°\n" + "\n".join(band),
                        transform=ax.transAxes, va="top", fontsize=7,
                        bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "0.7"})  # fmt: skip
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("Tetrahedral mesh quality (TetGen -V bins)", fontsize=12)
    # fixed margins (room for the rotated bin labels and the count label): tight_layout
    # measured every tick text and cost two more draws of the figure
    fig.subplots_adjust(left=0.04, right=0.995, bottom=0.18, top=0.88, wspace=0.14)
    return save_figure(fig, path)
