"""The electrode layout file (JSON, version 1; format in :mod:`meshgen.electrodes.layout`).

Reading and writing, with strict keys (a typo is an error, not a silently ignored
option) and atomic writes.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from meshgen.electrodes.layout import (
    DEFAULT_CONTACT_IMPEDANCE,
    DEFAULT_RADIUS_MM,
    ElectrodeShape,
    Layout,
    PointSpec,
    RingSpec,
)
from meshgen.errors import ElectrodeError

__all__ = ["atomic_write_text", "layout_from_json", "layout_to_json", "read_layout", "write_layout"]


def layout_to_json(layout: Layout) -> dict[str, Any]:
    """The JSON form of a layout (see :mod:`meshgen.electrodes.layout`)."""
    rings = []
    for r in layout.rings:
        d: dict[str, Any] = {"n_electrodes": r.n_elec}
        if r.z_fraction is not None:
            d["z_fraction"] = r.z_fraction
        else:
            d["z_mm"], d["reference"] = r.z_mm, r.reference
        d.update(
            start_angle_deg=r.start_angle_deg,
            direction=r.direction,
            z_offsets_mm=list(r.z_offsets_mm),
        )
        if r.shape is not None:
            d["shape"] = r.shape.to_json()
        if r.z_contact is not None:
            d["contact_impedance"] = r.z_contact
        rings.append(d)
    pts = []
    for p in layout.points:
        d = {}
        if p.xyz_mm is not None:
            d["xyz_mm"] = list(p.xyz_mm)
        else:
            d["angle_deg"] = p.angle_deg
            if p.z_fraction is not None:
                d["z_fraction"] = p.z_fraction
            else:
                d["z_mm"], d["reference"] = p.z_mm, p.reference
        if p.shape is not None:
            d["shape"] = p.shape.to_json()
        if p.z_contact is not None:
            d["contact_impedance"] = p.z_contact
        pts.append(d)
    out: dict[str, Any] = {
        "version": 1,
        "shape": layout.shape.to_json(),
        "contact_impedance": layout.z_contact,
        "rings": rings,
        "electrodes": pts,
    }
    if layout.z_contacts is not None:
        out["contact_impedances"] = list(layout.z_contacts)
    return out


def layout_from_json(d: Mapping[str, Any]) -> Layout:
    """Parse the JSON form; unknown keys are an error (they are usually typos)."""
    _check_keys(
        d,
        {"version", "shape", "contact_impedance", "contact_impedances", "rings", "electrodes"},
        "layout",
    )
    if int(d.get("version", 1)) != 1:
        raise ElectrodeError(f"layout version {d.get('version')} is not supported (use 1)")
    shape = (
        ElectrodeShape.from_json(d["shape"])
        if "shape" in d
        else ElectrodeShape.circle_mm(DEFAULT_RADIUS_MM)
    )
    rings = []
    for i, r in enumerate(d.get("rings", [])):
        _check_keys(
            r,
            {
                "n_electrodes",
                "z_fraction",
                "z_mm",
                "reference",
                "start_angle_deg",
                "direction",
                "z_offsets_mm",
                "shape",
                "contact_impedance",
            },
            f"ring {i + 1}",
        )
        if "n_electrodes" not in r:
            raise ElectrodeError(f"ring {i + 1} of the layout lacks 'n_electrodes'")
        rings.append(
            RingSpec(
                n_elec=int(r["n_electrodes"]),
                z_fraction=r.get("z_fraction"),
                z_mm=r.get("z_mm"),
                reference=r.get("reference", "absolute"),
                start_angle_deg=float(r.get("start_angle_deg", 0.0)),
                direction=r.get("direction", "right"),
                z_offsets_mm=tuple(r.get("z_offsets_mm", (0.0,))),
                shape=ElectrodeShape.from_json(r["shape"]) if "shape" in r else None,
                z_contact=r.get("contact_impedance"),
            )
        )
    pts = []
    for i, p in enumerate(d.get("electrodes", [])):
        _check_keys(
            p,
            {
                "xyz_mm",
                "angle_deg",
                "z_fraction",
                "z_mm",
                "reference",
                "shape",
                "contact_impedance",
            },
            f"explicit electrode {i + 1}",
        )
        pts.append(
            PointSpec(
                xyz_mm=tuple(p["xyz_mm"]) if "xyz_mm" in p else None,
                angle_deg=p.get("angle_deg"),
                z_fraction=p.get("z_fraction"),
                z_mm=p.get("z_mm"),
                reference=p.get("reference", "absolute"),
                shape=ElectrodeShape.from_json(p["shape"]) if "shape" in p else None,
                z_contact=p.get("contact_impedance"),
            )
        )
    zcs = d.get("contact_impedances")
    return Layout(
        rings=tuple(rings),
        points=tuple(pts),
        shape=shape,
        z_contact=float(d.get("contact_impedance", DEFAULT_CONTACT_IMPEDANCE)),
        z_contacts=tuple(zcs) if zcs is not None else None,
    )


def _check_keys(d: Mapping[str, Any], allowed: set[str], what: str) -> None:
    if not isinstance(d, Mapping):
        raise ElectrodeError(f"{what} must be a JSON object, got {type(d).__name__}")
    extra = sorted(set(d) - allowed)
    if extra:
        raise ElectrodeError(f"{what}: unknown key(s) {extra}; allowed: {sorted(allowed)}")


def read_layout(path: str | os.PathLike) -> Layout:
    """Read a layout JSON file (see the module docstring)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ElectrodeError(f"layout file {path} does not exist") from None
    except json.JSONDecodeError as exc:
        raise ElectrodeError(f"layout file {path} is not valid JSON: {exc}") from None
    return Layout.from_json(data)


def write_layout(path: str | os.PathLike, layout: Layout) -> None:
    """Write a layout JSON file atomically."""
    atomic_write_text(Path(path), json.dumps(layout.to_json(), indent=2) + "\n")


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
