"""The whole pipeline: build, simulate, reconstruct, demo, and the all-or-nothing folders."""

from __future__ import annotations

import argparse
import importlib
import io
import json
from html.parser import HTMLParser

import numpy as np
import pytest

from eidors_bridge import read_mat
from eidors_bridge.cli import main
from eidors_bridge.commands._mesh_options import SIZE_OPTIONS, sizes_from_args
from eidors_bridge.errors import BridgeError
from eidors_bridge.figures.build import FIGURE_TITLES
from eidors_bridge.mat.matfile import read_forward_model, read_inverse_model
from eidors_bridge.pipeline.build import STAGES
from eidors_bridge.pipeline.models import BuildOptions
from eidors_bridge.pipeline.outdir import atomic_directory
from eidors_bridge.pipeline.progress import Stages
from eidors_bridge.pipeline.recovery import lung_recovery
from meshgen.sizes import get_sizes
from solver.assembly import elem_volumes
from solver.forward import FILL_ORDER_KEY


# ------------------------------------------------------------------ small parts
def test_atomic_directory_leaves_nothing_when_the_block_fails(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError), atomic_directory(out) as work:
        (work / "half.mat").write_text("x")
        raise RuntimeError("stage failed")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_directory_refuses_a_full_folder_unless_overwrite(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(BridgeError, match="not a thoraxmesh output"):
        with atomic_directory(out, command="build", overwrite=True):
            pass  # never someone else's folder
    (out / "old.txt").unlink()
    with atomic_directory(out, command="build") as work:
        (work / "old.txt").write_text("old")
    with pytest.raises(BridgeError, match="--overwrite"), atomic_directory(out, command="build"):
        pass
    with atomic_directory(out, command="build", overwrite=True) as work:
        (work / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == [".thoraxmesh-output.json", "new.txt"]
    assert oct(out.stat().st_mode & 0o777) != oct(0o700)


def test_stage_failure_names_the_stage():
    buf = io.StringIO()
    s = Stages(["a", "b"], stream=buf)
    with s.stage("a"):
        pass
    with pytest.raises(ValueError), s.stage("b"):
        raise ValueError("boom")
    text = buf.getvalue()
    assert "1/2 a" in text and "b FAILED" in text
    assert list(s.timings) == ["a"]


def test_fine_and_coarse_presets_split_the_sizes():
    ns = argparse.Namespace(
        preset="default", fine="coarse", coarse="ultra-fine", **dict.fromkeys(SIZE_OPTIONS)
    )
    s = sizes_from_args(ns)
    c, u = get_sizes("coarse"), get_sizes("ultra-fine")
    assert s.thorax_edge == c.thorax_edge and s.tissue_volume == c.tissue_volume
    assert s.inverse_edge == u.inverse_edge and s.inverse_volume == u.inverse_volume
    ns.thorax_edge = 17.0
    assert sizes_from_args(ns).thorax_edge == 17.0


def test_lung_recovery_of_a_perfect_image_is_perfect():
    from solver import coarse2fine
    from solver.examples import box_ring_model

    fine = box_ring_model(n_cells=9)
    c = fine.nodes[fine.elems].mean(axis=1)
    right = np.flatnonzero((c[:, 0] > 0.6) & (c[:, 1] > 0.3) & (c[:, 1] < 0.7))
    left = np.flatnonzero((c[:, 0] < 0.4) & (c[:, 1] > 0.3) & (c[:, 1] < 0.7))
    fine = fine.with_(
        regions={"soft_tissue": np.arange(fine.n_elems), "right_lung": right, "left_lung": left}
    )
    c2f = coarse2fine(fine, fine)
    x = np.zeros(fine.n_elems)
    x[np.r_[right, left]] = -0.7
    r = lung_recovery(x, fine, fine, c2f, threshold=0.5)
    assert r.recovered_share == pytest.approx(1.0)
    assert r.dice == pytest.approx(1.0)
    assert r.com_error_right_mm < 1e-9 and r.com_error_left_mm < 1e-9
    # Half the lungs found: half the volume, Dice 2/3.
    x[right] = 0.0
    r = lung_recovery(x, fine, fine, c2f, threshold=0.5)
    v = elem_volumes(fine.nodes, fine.elems)
    assert r.recovered_share == pytest.approx(v[left].sum() / v[np.r_[right, left]].sum())
    assert r.dice == pytest.approx(
        2 * v[left].sum() / (v[left].sum() + v[np.r_[right, left]].sum())
    )


# ------------------------------------------------------------------ end to end
class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.src: list[str] = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.src.append(dict(attrs)["src"])


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "run"
    assert main(["-q", "demo", "--out", str(out), "--preset", "coarse"]) == 0
    return out


@pytest.mark.slow
def test_demo_writes_every_promised_file(demo_dir):
    for name in (
        "fwd_model.mat",
        "inv_model.mat",
        "fwd_mesh.vtu",
        "inv_mesh.vtu",
        "labels.nii.gz",
        "quality.json",
        "build.json",
        "report.html",
        "electrodes.json",
        "inv_electrodes.json",
        "sim_ref.mat",
        "sim_data.mat",
        "reconstruction/image.mat",
        "reconstruction/image.vtu",
        "reconstruction/recovery.json",
    ):
        assert (demo_dir / name).is_file(), name
    parser = _Links()
    parser.feed((demo_dir / "report.html").read_text())
    assert len(parser.src) >= 6
    assert all((demo_dir / s).is_file() for s in parser.src)
    record = json.loads((demo_dir / "build.json").read_text())
    assert record["options"]["preset"] == "coarse"
    assert record["sizes"]["n_elec"] == 32 and record["sizes"]["n_meas"] == 928
    assert set(record["timings_s"]) >= {"read and segment", "meshes and electrodes"}
    assert "numpy" in record["versions"]


@pytest.mark.slow
def test_demo_figures_of_every_child_in_report_order_with_stage_cpu(demo_dir):
    # the figures render in children (segmentation, then the model figures): the report
    # keeps one order regardless
    record = json.loads((demo_dir / "build.json").read_text())
    titles = [row[0] for row in record["figures"]]
    assert set(FIGURE_TITLES) - {"Segmentation"} <= set(titles)
    assert titles == [t for t in FIGURE_TITLES if t in titles]
    assert set(STAGES) <= set(record["cpu_s"])
    assert all(v >= 0 for v in record["cpu_s"].values())
    assert record["cpu_s"]["meshes and electrodes"] > 0


@pytest.mark.slow
def test_demo_models_are_a_consistent_dual_model(demo_dir):
    fwd = read_forward_model(demo_dir / "fwd_model.mat")
    imdl = read_inverse_model(demo_dir / "inv_model.mat")
    assert fwd.n_elec == 32 and fwd.n_meas == 928
    assert set(fwd.regions) == {"soft_tissue", "right_lung", "left_lung"}
    c2f = imdl.fwd_model.coarse2fine
    assert c2f.shape == (fwd.n_elems, imdl.rec_model.n_elems)
    np.testing.assert_allclose(np.asarray(c2f.sum(axis=1)).ravel(), 1.0, atol=1e-9)
    assert imdl.rec_model.n_elems < fwd.n_elems / 3
    # Same electrode layout on both meshes: centres within a few mm.
    cf = np.array([fwd.nodes[e.nodes].mean(axis=0) for e in fwd.electrodes])
    cc = np.array([imdl.rec_model.nodes[e.nodes].mean(axis=0) for e in imdl.rec_model.electrodes])
    assert np.max(np.linalg.norm(cf - cc, axis=1)) < 0.012
    # the build stores a fill-reducing node ordering for the first forward solve
    for model in (fwd, imdl.fwd_model):
        order = np.ravel(model.extra[FILL_ORDER_KEY])
        assert np.array_equal(np.sort(order), np.arange(fwd.n_nodes))


@pytest.mark.slow
def test_demo_recovers_the_lungs(demo_dir):
    rec = json.loads((demo_dir / "reconstruction" / "recovery.json").read_text())
    assert rec["method"] == "lcurve" and rec["frames"] == 1
    r = next(iter(rec["recovery"].values()))
    assert r["mean_change_lungs"] < r["mean_change_outside"] - 0.3
    assert 0.6 < r["recovered_share"] < 1.6 and r["dice"] > 0.6
    img = read_mat(demo_dir / "reconstruction" / "image.mat")["img"]
    assert img.elem_data.shape == (
        read_inverse_model(demo_dir / "inv_model.mat").rec_model.n_elems,
    )


@pytest.mark.slow
def test_reconstruct_folder_with_fixed_hyperparameter_and_prior(demo_dir, tmp_path):
    out = tmp_path / "rec"
    assert (
        main(
            [
                "-q",
                "reconstruct",
                str(demo_dir),
                "--out",
                str(out),
                "--prior",
                "noser",
                "--hyperparameter",
                "0.003",
                "--no-figures",
            ]
        )
        == 0
    )
    rec = json.loads((out / "recovery.json").read_text())
    assert rec["prior"] == "noser" and rec["hyperparameter"] == pytest.approx(0.003)
    assert rec["method"] == "fixed"


@pytest.mark.slow
@pytest.mark.octave
def test_octave_accepts_the_built_models(demo_dir):
    from eidors_bridge.octave.runner import check_file

    assert check_file(demo_dir / "fwd_model.mat") == []
    assert check_file(demo_dir / "inv_model.mat") == []


def test_build_of_a_missing_file_fails_cleanly(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["build", str(tmp_path / "nope.nii.gz"), "--out", str(out)]) == 2
    assert "nope.nii.gz" in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_build_of_labels_without_lungs_fails_cleanly(tmp_path, capsys):
    from meshgen.io import write_labels
    from meshgen.types import Volume

    lab = np.zeros((40, 40, 30), np.uint8)
    lab[5:35, 5:35, 3:27] = 1  # a body with no lungs
    src = tmp_path / "labels.nii.gz"
    write_labels(src, Volume(lab, np.diag([4.0, 4.0, 4.0, 1.0])))
    out = tmp_path / "out"
    assert main(["build", str(src), "--out", str(out), "--preset", "coarse"]) == 2
    assert "lung" in capsys.readouterr().err.lower()
    assert not out.exists()


def test_simulate_and_reconstruct_need_a_build_folder(tmp_path, capsys):
    assert main(["simulate", str(tmp_path)]) == 2
    assert "thoraxmesh build" in capsys.readouterr().err
    assert main(["reconstruct", str(tmp_path)]) == 2
    assert "thoraxmesh build" in capsys.readouterr().err


@pytest.mark.slow
def test_nonlinear_difference_images_keep_the_lung_contrast(demo_dir, tmp_path):
    out = tmp_path / "gn"
    assert (
        main(
            [
                "-q",
                "reconstruct",
                str(demo_dir),
                "--out",
                str(out),
                "--iterations",
                "4",
                "--no-figures",
            ]
        )
        == 0
    )
    rec = json.loads((out / "recovery.json").read_text())
    one_step = json.loads((demo_dir / "reconstruction" / "recovery.json").read_text())
    assert rec["solver"].startswith("difference Gauss-Newton")
    half, half_1 = rec["recovery"]["0.5 x minimum"], one_step["recovery"]["0.5 x minimum"]
    # The truth is -0.7 S/m in the lungs: the iterated image is not far below it, the
    # one-step image is, and the half-minimum rule then finds most of the lung volume.
    x = read_mat(out / "image.mat")["img"].elem_data
    assert -1.2 < x.min() < -0.5
    assert half["recovered_share"] > max(0.6, half_1["recovered_share"])
    assert half["dice"] > 0.65


@pytest.mark.slow
def test_failing_file_writer_child_fails_the_build_and_leaves_nothing(tmp_path, monkeypatch):
    # the files that need no inverse model are written by a forked child (which inherits
    # this patch): its error reaches the build, and the half-made folder is removed
    build_mod = importlib.import_module("eidors_bridge.pipeline.build")

    def full_disk(path, volume):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(build_mod, "write_labels", full_disk)
    out = tmp_path / "b"
    options = BuildOptions(sizes="coarse", figures=False, hyperparameter=0.03)
    with pytest.raises(BridgeError, match=r"labels\.nii\.gz: No space left"):
        build_mod.build(None, out, options, progress=False)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
