"""The measured-data part of ``report.html``: recording, images, global signal, TREND table.

:func:`measured_results` reads ``measured.json`` of a reconstruction folder (written by
:mod:`eidors_bridge.measured.outputs`) and gives the tables and figures the folder report
shows. Everything comes from the folder as it is now: a figure whose PNG is not there (a
``--no-figures`` run) is left out, and without ``measured.json`` (a simulated-data
reconstruction, or none) there is no measured section at all, so numbers of an earlier
run never show.  A GREIT run on recordings (``DIR/greit``) writes the same
``measured.json``; ``label="GREIT: "`` keeps its tables and figures apart from the GN ones.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["MEASURED_FIGURES", "clinical_table", "measured_results"]

#: PNGs of a measured reconstruction, with titles and captions.
MEASURED_FIGURES = (
    (
        "global_signal.png",
        "Global signal",
        "Mean relative change of the measurements over the recording, with the reference "
        "and data frames and the end-expiration / end-inspiration frames found.",
    ),
    (
        "ring_images.png",
        "Measured images",
        "Maximum inspiration, tidal (end-inspiration minus end-expiration) and per-cell "
        "standard deviation at three heights around the ring plane.",
    ),
    (
        "clinical.png",
        "Clinical measures",
        "Ventilation (tidal impedance change) in the plane with the centre of ventilation, "
        "the ventilation horizon and the silent spaces; TIV and EELI per breath.",
    ),
    ("time_series.png", "Measured time series", "Axial slices of frames on one colour scale."),
)

#: (row label, path into one scope's measures, format)
_ROWS = (
    ("breaths", ("breaths",), "d"),
    ("TIV mean", ("tiv", "mean"), ".4g"),
    ("TIV SD", ("tiv", "sd"), ".3g"),
    ("EELI change last - first", ("eeli", "change_last_minus_first"), ".3g"),
    ("CoV right -> left (0..1)", ("cov", "x_right_to_left"), ".3f"),
    ("CoV ventral -> dorsal (0..1)", ("cov", "y_ventral_to_dorsal"), ".3f"),
    ("CoV z above the plane (mm)", ("cov", "z_above_plane_mm"), ".1f"),
    ("CoV z base -> apex (0..1)", ("cov", "z_base_to_apex"), ".3f"),
    ("GI index", ("gi",), ".3f"),
    ("RVD mean (% of inflation)", ("rvd", "mean_pct"), ".1f"),
    ("RVDI (SD of RVD, %)", ("rvd", "rvdi_pct"), ".1f"),
    ("silent spaces dependent (%)", ("silent_spaces", "dependent_pct"), ".1f"),
    ("silent spaces non-dependent (%)", ("silent_spaces", "non_dependent_pct"), ".1f"),
    ("ventilation right lung", ("ventilation_shares", "right_lung"), ".3f"),
    ("ventilation left lung", ("ventilation_shares", "left_lung"), ".3f"),
    ("ventilation ventral right", ("ventilation_shares", "ventral_right"), ".3f"),
    ("ventilation ventral left", ("ventilation_shares", "ventral_left"), ".3f"),
    ("ventilation dorsal right", ("ventilation_shares", "dorsal_right"), ".3f"),
    ("ventilation dorsal left", ("ventilation_shares", "dorsal_left"), ".3f"),
)


def _get(d: Any, path: tuple[str, ...]) -> Any:
    for key in path:
        if not isinstance(d, Mapping):
            return None
        d = d.get(key)
    return d


def clinical_table(clinical: Mapping[str, Any]) -> dict[str, dict[str, str]]:
    """The TREND measures as table rows: one row per measure, one column per scope.

    Parameters
    ----------
    clinical : mapping
        ``measured.json``'s ``clinical`` record.

    Returns
    -------
    dict
        ``{measure: {scope: text}}``; "—" where a measure is undefined for a scope (the
        reasons follow in a row ``undefined``).

    Examples
    --------
    >>> t = clinical_table({"scopes": {"plane": {"breaths": 2, "gi": 0.41234,
    ...                                           "undefined": {"rvd": "no slow inflation"}}}})
    >>> t["GI index"]["plane"], t["undefined"]["plane"]
    ('0.412', 'rvd: no slow inflation')
    """
    scopes = dict(clinical.get("scopes", {}))
    rows: dict[str, dict[str, str]] = {}
    for label, path, spec in _ROWS:
        vals = {s: _get(m, path) for s, m in scopes.items()}
        if all(v is None for v in vals.values()) and path[0] == "cov":
            continue  # z rows of the other kind of scope, 2D models
        rows[label] = {s: "—" if v is None else format(v, spec) for s, v in vals.items()}
    unit = clinical.get("tiv_unit")
    if unit:
        rows["TIV / EELI unit"] = dict.fromkeys(scopes, str(unit))
    rows["undefined"] = {
        s: "; ".join(f"{k}: {why}" for k, why in m.get("undefined", {}).items()) or "—"
        for s, m in scopes.items()
    }
    return rows


def measured_results(
    rec_dir: str | Path, label: str = ""
) -> tuple[dict[str, Any], list[tuple[str, Path, str]]]:
    """Tables and figures of a measured reconstruction, for the folder report.

    Parameters
    ----------
    rec_dir : path
        A reconstruction folder (``DIR/reconstruction``, or ``DIR/greit``).
    label : str
        Put before every table and figure title (e.g. ``"GREIT: "``).

    Returns
    -------
    tables : dict
        ``{"Measured data": ..., "Clinical measures (TREND)": ..., "Clinical measure
        definitions": ...}``; empty without ``measured.json``.
    figures : list of (title, path, caption)
        The PNGs that exist.
    """
    rec_dir = Path(rec_dir)
    path = rec_dir / "measured.json"
    if not path.is_file():
        return {}, []
    s = json.loads(path.read_text(encoding="utf-8"))
    ref, data = s.get("reference", {}), s.get("data", {})
    proto = s.get("protocol", {})
    present = [f for f in s.get("files", []) if (rec_dir / f.split(" ")[0]).exists()]
    rows = {
        "data": f"{data.get('spec')} ({data.get('device')}): {data.get('count')} frame(s)",
        "reference": f"{ref.get('spec')}: {ref.get('count')} frame(s)",
        "frame rate (frames/s)": data.get("frame_rate"),
        "protocol": f"{proto.get('device_call')} -> {proto.get('n_meas')} measurements",
        "electrodes": proto.get("electrode_map"),
        "method": s.get("method", "one-step Gauss-Newton"),
        "hyperparameter": f"{s.get('hyperparameter', float('nan')):.4g} "
        f"({s.get('hyperparameter_method')})",
        "real time (frames/s)": s.get("frames_per_second"),
        "files": ", ".join(present),
    }
    tables: dict[str, Any] = {f"{label}Measured data": rows}
    clinical = s.get("clinical")
    if clinical:
        tables[f"{label}Clinical measures (TREND)"] = clinical_table(clinical)
        tables[f"{label}Clinical measure definitions"] = {
            k: v for k, v in clinical.get("definitions", {}).items()
        }
    figures = [
        (label + t, rec_dir / f, c) for f, t, c in MEASURED_FIGURES if (rec_dir / f).exists()
    ]
    return tables, figures
