"""Electrode layouts: shapes, JSON files, height resolution, command-line options."""

from __future__ import annotations

import argparse
import json
import math

import pytest

from eidors_bridge.commands._electrode_options import (
    add_electrode_arguments,
    layout_from_args,
    mesh_size_from_args,
    parse_height,
)
from meshgen.electrodes import (
    ElectrodeShape,
    Layout,
    PointSpec,
    RingSpec,
    default_layout,
    read_layout,
    write_layout,
)
from meshgen.electrodes.layout import resolve_z
from meshgen.errors import ElectrodeError


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_electrode_arguments(p)
    return p.parse_args(list(argv))


def test_shapes_areas_and_extent():
    c = ElectrodeShape.circle_mm(10)
    r = ElectrodeShape.rect_mm(20, 30)
    assert c.area == pytest.approx(math.pi * 1e-4)
    assert r.area == pytest.approx(6e-4)
    assert r.extent_along_ring == pytest.approx(0.02)
    assert r.circumradius == pytest.approx(0.5 * math.hypot(0.02, 0.03))
    with pytest.raises(ElectrodeError, match="radius"):
        ElectrodeShape.circle_mm(0)
    with pytest.raises(ElectrodeError, match="'circle' or 'rect'"):
        ElectrodeShape("hexagon", radius=1.0)


def test_default_layout_is_two_rings_of_sixteen():
    lay = default_layout()
    assert lay.n_elec == 32
    assert [r.z_fraction for r in lay.rings] == [0.45, 0.70]
    assert lay.shape.kind == "circle" and lay.shape.radius == pytest.approx(0.01)
    assert lay.z_contact == pytest.approx(0.01)


def test_layout_json_round_trip_zigzag_and_points(tmp_path):
    lay = Layout(
        rings=(
            RingSpec(
                16, z_fraction=0.5, z_offsets_mm=(-20, 20), start_angle_deg=5, direction="left"
            ),
        ),
        points=(
            PointSpec(xyz_mm=(1.0, 2.0, 3.0), shape=ElectrodeShape.rect_mm(10, 20)),
            PointSpec(angle_deg=90, z_mm=120, reference="bottom", z_contact=0.02),
        ),
        shape=ElectrodeShape.circle_mm(8),
    )
    path = tmp_path / "layout.json"
    write_layout(path, lay)
    back = read_layout(path)
    assert back == lay
    assert back.n_elec == 18
    assert [p.name for p in tmp_path.iterdir()] == ["layout.json"]  # no temp file left


def test_layout_json_rejects_unknown_keys_and_bad_counts(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"rings": [{"n_electrodes": 8, "z_fractoin": 0.5}]}))
    with pytest.raises(ElectrodeError, match="unknown key"):
        read_layout(path)
    path.write_text(
        json.dumps(
            {"rings": [{"n_electrodes": 8, "z_fraction": 0.5}], "contact_impedances": [0.01, 0.02]}
        )
    )
    with pytest.raises(ElectrodeError, match="2 contact impedances for 8"):
        read_layout(path)
    path.write_text("{not json")
    with pytest.raises(ElectrodeError, match="not valid JSON"):
        read_layout(path)
    with pytest.raises(ElectrodeError, match="does not exist"):
        read_layout(tmp_path / "missing.json")


def test_resolve_z_fraction_reference_and_landmark():
    zr = (-0.34, -0.01)
    assert resolve_z(0.0, None, "absolute", zr) == pytest.approx(-0.34)
    assert resolve_z(None, 30.0, "top", zr) == pytest.approx(0.02)
    assert resolve_z(None, -20.0, "carina", zr, {"carina": -120.0}) == pytest.approx(-0.14)
    with pytest.raises(ElectrodeError, match="unknown height reference 'xiphoid'"):
        resolve_z(None, 0.0, "xiphoid", zr)
    with pytest.raises(ElectrodeError, match=r"\[0, 1\]"):
        resolve_z(1.5, None, "absolute", zr)


def test_parse_height_forms_and_errors():
    assert parse_height("top-80mm") == {"z_mm": -80.0, "reference": "top"}
    assert parse_height("carina+12.5mm") == {"z_mm": 12.5, "reference": "carina"}
    with pytest.raises(ElectrodeError, match="fraction"):
        parse_height("120")
    with pytest.raises(ElectrodeError, match="in mm"):
        parse_height("bottom+120")
    with pytest.raises(ElectrodeError, match="not understood"):
        parse_height("high")


def test_cli_defaults_and_options(tmp_path):
    lay = layout_from_args(_args())
    assert lay == default_layout()
    lay = layout_from_args(
        _args(
            "--rings",
            "1",
            "--electrodes-per-ring",
            "32",
            "--ring-z",
            "bottom+150mm",
            "--electrode-shape",
            "rect",
            "--electrode-size",
            "15",
            "40",
            "--contact-impedance",
            "0.02",
            "--numbering",
            "left",
            "--start-angle",
            "11.25",
        )
    )
    assert lay.n_elec == 32
    r = lay.rings[0]
    assert (r.z_mm, r.reference, r.direction, r.start_angle_deg) == (150.0, "bottom", "left", 11.25)
    assert lay.shape == ElectrodeShape.rect_mm(15, 40)
    assert lay.z_contacts == (0.02,) * 32
    assert mesh_size_from_args(_args("--electrode-mesh-size", "2.5")) == pytest.approx(0.0025)


def test_cli_layout_file_and_conflicts(tmp_path):
    path = tmp_path / "belt.json"
    write_layout(path, Layout(rings=(RingSpec(8, z_fraction=0.4, z_offsets_mm=(0, 30)),)))
    lay = layout_from_args(_args("--layout", str(path), "--contact-impedance", "0.05"))
    assert lay.n_elec == 8 and lay.z_contacts == (0.05,) * 8
    with pytest.raises(ElectrodeError, match="drop --rings"):
        layout_from_args(_args("--layout", str(path), "--rings", "2"))
    with pytest.raises(ElectrodeError, match="2 heights for 1 rings"):
        layout_from_args(_args("--rings", "1", "--ring-z", "0.3", "0.6"))
    with pytest.raises(ElectrodeError, match="one radius"):
        layout_from_args(_args("--electrode-size", "10", "20"))
    with pytest.raises(ElectrodeError, match="3 contact impedances for 32"):
        layout_from_args(_args("--contact-impedance", "0.01", "0.02", "0.03"))
