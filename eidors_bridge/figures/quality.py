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
from matplotlib.collections import PolyCollection
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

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


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _decade(value: float, _pos=None) -> str:
    """A count axis label: ``1``, ``10``, ``100``, then ``10³``, ``10⁴``... in plain text
    (matplotlib's default labels are mathtext, parsed anew for every tick)."""
    if value <= 0:
        return ""
    e = round(np.log10(value))
    if not np.isclose(value, 10.0**e):
        return f"{value:g}"
    return f"{10**e:g}" if -1 <= e <= 2 else "10" + str(e).translate(_SUPERSCRIPT)


def _bars(ax, x: np.ndarray, counts: np.ndarray, width: float, bottom: float, **kw) -> None:
    """Bars of the positive counts as one collection (``ax.bar`` makes an artist each)."""
    keep = counts > 0
    x0, x1, top = x[keep] - 0.5 * width, x[keep] + 0.5 * width, counts[keep]
    verts = np.stack([np.column_stack([x0, np.full(x0.size, bottom)]),
                      np.column_stack([x0, top]), np.column_stack([x1, top]),
                      np.column_stack([x1, np.full(x0.size, bottom)])], axis=1)  # fmt: skip
    ax.add_collection(PolyCollection(verts, linewidths=0, **kw), autolim=False)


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
        all_counts = []
        for name in names:
            counts = np.asarray(reps[name][hkey], dtype=np.float64)
            if counts.size != len(labels):
                raise FigureError(f"{name}: {hkey} has {counts.size} bins but {len(labels)} "
                                  "labels")  # fmt: skip
            all_counts.append(counts)
        positive = np.concatenate(all_counts)
        positive = positive[positive > 0]
        # the limits autoscaling gave the bars: a margin of a tenth of the decades shown
        lo, hi = (positive.min(), positive.max()) if positive.size else (1.0, 10.0)
        pad = 0.1 * max(np.log10(hi / lo), 0.5)
        ylim = (lo / 10**pad, hi * 10**pad)
        ax.set_yscale("log")
        for m, (name, counts) in enumerate(zip(names, all_counts, strict=True)):
            n = int(reps[name].get("n_tets", 0)) or None
            lab = name if n is None else f"{name} ({n} tets)"
            _bars(ax, x + (m - (len(names) - 1) / 2) * width, counts, width, ylim[0],
                  label=lab, facecolors=_COLOURS[m % len(_COLOURS)])  # fmt: skip
        ax.set_xlim(-0.5, len(labels) - 0.5)
        ax.set_ylim(*ylim)
        # minor grid at 2 and 5 of each decade: eight minor ticks a decade made most of
        # the figure's cost (every tick is a line, a marker and a text)
        ax.yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
        ax.yaxis.set_major_formatter(FuncFormatter(_decade))
        ax.yaxis.set_minor_formatter(NullFormatter())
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
