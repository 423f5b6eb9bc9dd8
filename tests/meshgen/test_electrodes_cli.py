"""``thoraxmesh mesh`` with electrodes: options, files, markers in both meshes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eidors_bridge.cli import main
from tests.meshgen.synthetic_labels import ellipsoid_labels


@pytest.fixture(scope="module")
def labels_file(tmp_path_factory):
    from meshgen.io import write_labels

    path = tmp_path_factory.mktemp("lab") / "labels.nii.gz"
    write_labels(path, ellipsoid_labels(6.0))
    return path


def test_mesh_command_writes_electrodes_of_both_meshes(labels_file, tmp_path, capsys):
    meshio = pytest.importorskip("meshio")
    out = tmp_path / "out"
    argv = ["mesh", str(labels_file), "--out", str(out), "--preset", "coarse", "--rings", "1",
            "--electrodes-per-ring", "8", "--ring-z", "0.5", "--electrode-size", "12",
            "--contact-impedance", "0.02"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "forward electrodes: 8" in printed and "inverse electrodes: 8" in printed
    for prefix in ("", "inv_"):
        doc = json.loads((out / f"{prefix}electrodes.json").read_text())
        assert doc["summary"]["n_electrodes"] == 8
        assert doc["summary"]["max_area_rel_error"] < 0.02 and doc["summary"]["area_cv"] < 0.01
        e = doc["electrodes"]
        assert [d["number"] for d in e] == list(range(1, 9))
        assert {d["contact_impedance_ohm_m2"] for d in e} == {0.02}
        assert e[0]["requested_area_m2"] == pytest.approx(np.pi * 0.012**2)
        assert e[0]["centre_m"][1] > 0.1  # electrode 1 anterior
        m = meshio.read(out / f"{prefix}electrodes.vtu")
        num = m.cell_data_dict["electrode"]["triangle"]
        assert set(np.unique(num)) == set(range(1, 9))
        assert sum(d["n_faces"] for d in e) == num.size
        mesh = meshio.read(out / ("inv_mesh.vtu" if prefix else "fwd_mesh.vtu"))
        assert m.points.shape == mesh.points.shape  # on the mesh's own points


def test_no_electrodes_and_bad_options(labels_file, tmp_path, capsys):
    out = tmp_path / "plain"
    assert main(["mesh", str(labels_file), "--out", str(out), "--preset", "coarse",
                 "--no-electrodes"]) == 0  # fmt: skip
    assert not (out / "electrodes.json").exists() and (out / "fwd_mesh.vtu").exists()
    bad = tmp_path / "bad"
    assert main(["mesh", str(labels_file), "--out", str(bad), "--rings", "1", "--ring-z",
                 "0.3", "0.6"]) == 2  # fmt: skip
    assert "2 heights for 1 rings" in capsys.readouterr().err
    assert main(["mesh", str(labels_file), "--out", str(bad), "--preset", "coarse",
                 "--electrodes-per-ring", "64"]) == 2  # fmt: skip
    assert "at most" in capsys.readouterr().err
    assert not bad.exists()
