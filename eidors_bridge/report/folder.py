"""``report.html`` of a model folder: the build, and the reconstruction once there is one.

The page is assembled from what the folder holds (``build.json``, its PNGs,
``reconstruction/recovery.json`` and PNGs), so ``build``, ``reconstruct`` and ``demo`` can
each refresh it and it always shows the whole folder.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from eidors_bridge.report.html import write_report

__all__ = ["RECONSTRUCTION_FIGURES", "write_folder_report"]

#: PNGs a reconstruction folder may hold, with titles and captions.
RECONSTRUCTION_FIGURES = (
    (
        "reconstruction.png",
        "Reconstruction",
        "Conductivity change on the coarse mesh, its thresholded volume against the true "
        "lungs, and axial slices (paper Fig. 11).",
    ),
    (
        "lcurve.png",
        "L-curve",
        "Semi-norm against residual over the hyperparameter, with "
        "the chosen corner (paper Fig. 9b).",
    ),
    ("time_series.png", "Time series", "Axial slices of each frame on one colour scale."),
)


def _recovery_rows(rec: dict[str, Any]) -> dict[str, str]:
    rows = {
        "prior": str(rec.get("prior")),
        "hyperparameter": f"{rec.get('hyperparameter', float('nan')):.4g} ({rec.get('method')})",
        "frames": str(rec.get("frames")),
    }
    for rule, r in rec.get("recovery", {}).items():
        rows[f"lungs ({rule})"] = (
            f"recovered {100 * r['recovered_share']:.1f} % of {r['true_volume_ml']:.0f} mL, "
            f"Dice {r['dice']:.3f}, centre-of-mass error right {r['com_error_right_mm']:.1f} mm,"
            f" left {r['com_error_left_mm']:.1f} mm"
        )
    return rows


def write_folder_report(folder: str | Path) -> Path:
    """(Re)write ``folder/report.html`` from the folder's records and pictures."""
    folder = Path(folder)
    build = json.loads((folder / "build.json").read_text())
    figures = [(t, folder / f, c) for t, f, c in build.get("figures", []) if (folder / f).exists()]
    tables: dict[str, Any] = {
        "Summary": build.get("summary", {}),
        "Timings (s)": build.get("timings_s", {}),
    }
    sim = folder / "sim.json"
    if sim.exists():
        s = json.loads(sim.read_text())
        tables["Simulated data"] = {
            "lung / background conductivity": f"{s['lung_S_per_m']} / "
            f"{s['background_S_per_m']} S/m",
            "noise": "none" if s["noise_db"] is None else f"{s['noise_db']} dB SNR",
            "relative change ||vi - vh|| / ||vh||": f"{s['relative_change_norm']:.4f}",
        }
    rec_dir = folder / "reconstruction"
    if (rec_dir / "recovery.json").exists():
        tables["Reconstruction"] = _recovery_rows(
            json.loads((rec_dir / "recovery.json").read_text())
        )
        figures += [
            (t, rec_dir / f, c) for f, t, c in RECONSTRUCTION_FIGURES if (rec_dir / f).exists()
        ]
    return write_report(
        folder / "report.html",
        figures,
        tables,
        title="thoraxmesh",
        subtitle=str(build.get("source", {}).get("input", "")),
    )
