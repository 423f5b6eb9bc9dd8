"""``report.html`` of a model folder: the build, and the reconstruction once there is one.

The page is assembled from what the folder holds (``build.json``, its PNGs,
``reconstruction/recovery.json`` and PNGs), so ``build``, ``reconstruct`` and ``demo`` can
each refresh it and it always shows the whole folder.
"""

from __future__ import annotations

import datetime
import json
import shlex
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from eidors_bridge.report.html import write_report
from eidors_bridge.report.measured import measured_results
from meshgen.version import distribution_version

__all__ = ["GREIT_FIGURES", "RECONSTRUCTION_FIGURES", "write_folder_report"]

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


def _run_rows(build: Mapping[str, Any], now: datetime.datetime) -> dict[str, str]:
    """When the page was written, by which version, and the recorded command line."""
    rows = {
        "report written (UTC)": now.astimezone(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
        "thoraxmesh version": distribution_version(),
    }
    built = build.get("versions", {}).get("thoraxmesh")
    if built and built != rows["thoraxmesh version"]:
        rows["model built with thoraxmesh"] = str(built)
    cmd = build.get("command")
    if cmd:
        # The program's own path says nothing; its name and the arguments do.
        rows["command"] = shlex.join([Path(str(cmd[0])).name, *map(str, cmd[1:])])
    return rows


def _flatten(options: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested option records as ``a.b`` rows; lists of records as compact JSON."""
    rows: dict[str, Any] = {}
    for key, value in options.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            rows.update(_flatten(value, f"{name}.") if value else {name: "—"})
        elif isinstance(value, list | tuple) and any(isinstance(v, Mapping) for v in value):
            rows[name] = json.dumps(value, separators=(", ", ": "))
        else:
            rows[name] = value
    return rows


def _recovery_rows(rec: dict[str, Any]) -> dict[str, str]:
    rows = {
        "prior": str(rec.get("prior")),
        "hyperparameter": f"{rec.get('hyperparameter', float('nan')):.4g} ({rec.get('method')})",
        "solver": str(rec.get("solver", "—")),
        "frames": str(rec.get("frames")),
    }
    for rule, r in rec.get("recovery", {}).items():
        rows[f"lungs ({rule})"] = (
            f"recovered {100 * r['recovered_share']:.1f} % of {r['true_volume_ml']:.0f} mL, "
            f"Dice {r['dice']:.3f}, centre-of-mass error right {r['com_error_right_mm']:.1f} mm,"
            f" left {r['com_error_left_mm']:.1f} mm"
        )
    return rows


#: PNGs of ``reconstruct --method greit`` (``DIR/greit``), with titles and captions.
GREIT_FIGURES = (
    (
        "greit_images.png",
        "GREIT images",
        "GREIT reconstruction (Adler et al. 2009) on the pixel grid of each belt plane.",
    ),
    (
        "greit_figures_of_merit.png",
        "GREIT figures of merit",
        "Amplitude response, position error, resolution, shape deformation and ringing of "
        "small training-size targets against their radial position (eval_GREIT_fig_merit).",
    ),
)

#: Figure-of-merit keys of ``greit.json`` and how the report names them.
_MERIT_NAMES = {
    "amplitude": "amplitude response (AR)",
    "position_error": "position error (PE, m)",
    "resolution": "resolution (RES)",
    "shape_deformation": "shape deformation (SD)",
    "ringing": "ringing (RNG)",
}


def _greit_results(greit_dir: Path) -> tuple[dict[str, Any], list[tuple[str, Path, str]]]:
    """Tables and PNGs of a GREIT run in ``greit_dir`` (nothing without ``greit.json``)."""
    record_file = greit_dir / "greit.json"
    if not record_file.exists():
        return {}, []
    record = json.loads(record_file.read_text())
    tables: dict[str, Any] = {}
    for k, plane in enumerate(record.get("planes", []), start=1):
        label = f"GREIT plane {k} (z = {1000 * plane['z']:.0f} mm)"
        rows = {
            "pixels / training targets": f"{plane['n_pixels']} / {plane['n_targets']}",
            "noise figure / weight": f"{plane['noise_figure']:.3f} / {plane['weight']:.4g}",
            "built in": f"{plane['build_s']:.2f} s",
            "real-time": f"{plane['frames_per_second']:.0f} frames/s",
        }
        for key, name in _MERIT_NAMES.items():
            m = plane.get("figures_of_merit", {}).get(key)
            if m is not None:
                rows[name] = (
                    f"{m['mean']:.3g} ± {m['std']:.2g} (range {m['min']:.3g} to {m['max']:.3g})"
                )
        tables[label] = rows
    figures = [(t, greit_dir / f, c) for f, t, c in GREIT_FIGURES if (greit_dir / f).exists()]
    return tables, figures


def write_folder_report(folder: str | Path, *, now: datetime.datetime | None = None) -> Path:
    """(Re)write ``folder/report.html`` from the folder's records and pictures.

    Only what the folder holds now is shown: a figure whose PNG is gone is left out, and
    the reconstruction section comes from ``reconstruction/recovery.json`` as it is, so
    call this after every change to the folder (also after ``--no-figures`` runs).

    Parameters
    ----------
    folder : path
        A ``thoraxmesh build`` folder (with ``build.json``).
    now : datetime, optional
        The time stamped on the page (default: now); shown in UTC.

    Returns
    -------
    Path
        ``folder/report.html``.
    """
    folder = Path(folder)
    build = json.loads((folder / "build.json").read_text())
    figures = [(t, folder / f, c) for t, f, c in build.get("figures", []) if (folder / f).exists()]
    now = now or datetime.datetime.now(datetime.timezone.utc)
    tables: dict[str, Any] = {
        "Run": _run_rows(build, now),
        "Summary": build.get("summary", {}),
        "Options": _flatten(build.get("options", {})),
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
    greit_tables, greit_figures = _greit_results(folder / "greit")
    tables.update(greit_tables)
    figures += greit_figures
    # GREIT on recordings: its measured.json (TREND per GREIT plane), apart from GN's
    greit_tables, greit_figures = measured_results(folder / "greit", label="GREIT: ")
    tables.update(greit_tables)
    figures += greit_figures
    # measured recordings: their own tables and PNGs (nothing without measured.json)
    measured_tables, measured_figures = measured_results(rec_dir)
    tables.update(measured_tables)
    figures += measured_figures
    source = str(build.get("source", {}).get("input", ""))
    stamp = f"thoraxmesh {distribution_version()}, {tables['Run']['report written (UTC)']} UTC"
    return write_report(
        folder / "report.html",
        figures,
        tables,
        title="thoraxmesh",
        subtitle=" — ".join(v for v in (source, stamp) if v),
    )
