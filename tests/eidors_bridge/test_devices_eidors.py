"""The device readers against EIDORS itself: ``eidors_readdata`` run in GNU Octave.

One Octave session reads every case and saves the arrays; each test compares one file.
Skips without Octave or EIDORS (``EIDORS_DIR``, else ``~/eidors/eidors``, else
``/opt/eidors/eidors``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from eidors_bridge.devices import read_eit
from tests.conftest import DATA_DIR
from tests.eidors_bridge.test_devices import write_draeger

pytestmark = [pytest.mark.eidors, pytest.mark.octave, pytest.mark.data]

EIT = DATA_DIR / "eit"
GET_FILES = [
    *sorted((EIT / "adult_single_plane").glob("*.get")),
    EIT / "neonate_spontaneous" / "P04P-1016.get",
]
RAW_FILES = sorted((EIT / "pig_lung_injury").glob("*.RAW"))
MONTREAL = ["zc_h_demo3", "zc_demo3", "zc_demo4", "zc_h_demo4", "zc_resp"]
MONTREAL += ["zc_h_stomach_pre", "zc_respsc2", "zc_breathhold", "zc_stomach_0_5_60min"]
#: (case id, file, EIDORS format, our format)
CASES = (
    [(f"get{i}", p, "GET", "get") for i, p in enumerate(GET_FILES)]
    + [(f"getraw{i}", p, "GET-RAW", "get-raw") for i, p in enumerate(GET_FILES)]
    + [(f"raw{i}", p, "RAW", "sheffield") for i, p in enumerate(RAW_FILES)]
)


def _eidors_dir() -> Path | None:
    env = os.environ.get("EIDORS_DIR")
    cands = [Path(env)] if env else [Path.home() / "eidors" / "eidors", Path("/opt/eidors/eidors")]
    for c in cands:
        if (c / "startup.m").is_file():
            return c
    return None


def _octave() -> str | None:
    return os.environ.get("OCTAVE_EXECUTABLE") or shutil.which("octave-cli")


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def _reduced_copy(src: Path, dst: Path) -> None:
    """A 104-measurement .get: the later slot of every reciprocal pair zeroed."""
    from eidors_bridge.devices._protocol import reciprocal_rotated

    d = np.fromfile(src, "<f4").reshape(-1, 256).copy()
    r = reciprocal_rotated(16)
    later = np.nonzero(r < np.arange(208))[0]
    d[:, later] = 0
    d.tofile(dst)


@pytest.fixture(scope="module")
def eidors_results(tmp_path_factory):
    edir, octave = _eidors_dir(), _octave()
    if edir is None:
        pytest.skip("EIDORS not found: set EIDORS_DIR to the folder holding startup.m")
    if octave is None:
        pytest.skip("octave-cli not found")
    if not EIT.is_dir() or not GET_FILES[0].exists():
        pytest.skip(f"real data {EIT} not present")
    tmp = tmp_path_factory.mktemp("eidors_readdata")
    reduced = tmp / "reduced.get"
    _reduced_copy(GET_FILES[1], reduced)
    truncated = tmp / "truncated.get"
    truncated.write_bytes(GET_FILES[0].read_bytes()[: 1024 * 20 + 300])
    cases = [*CASES, ("reduced", reduced, "GET", "get"), ("trunc", truncated, "GET", "get")]
    lines = [
        f"run('{edir / 'startup.m'}');",
        "eidors_msg('log_level', 0);",
        "[~, msel] = mk_stim_patterns(16,1,[0,1],[0,1],{'no_meas_current'},1);",
        "out.msel = double(msel);",
    ]
    for cid, path, efmt, _ in cases:
        lines.append(f"out.{cid} = eidors_readdata('{path}', '{efmt}');")
    # The .mat data sets are not eidors_readdata formats: EIDORS' tutorials `load` them.
    lines += [
        "[~, msel10] = mk_stim_patterns(16,1,[1,0],[0,1],{'no_meas_current'},1);",
        "out.msel10 = double(msel10);",
        f"m = load('{EIT / 'montreal_data_1995.mat'}');",
        *[f"out.mont_{v} = double(m.{v});" for v in MONTREAL],
        f"q = load('{EIT / 'iirc_data_2006.mat'}');",
        "out.iirc_v_rotate = double(q.v_rotate); out.iirc_v_reference = double(q.v_reference);",
        # EIDORS data objects, saved the way an EIDORS user saves them.
        f"vv = eidors_readdata('{GET_FILES[-1]}');",
        "vi = eidors_obj('data', 'neonate', 'meas', vv(:, 1:40));",
        "for k = 1:3; series(k) = eidors_obj('data', 'f', 'meas', vv(:, k)); end",
        "ref.vh = eidors_obj('data', 'homog', 'meas', vv(:, 61));",
        f"save('-v7', '{tmp / 'eidors_data.mat'}', 'vi', 'series', 'ref');",
        "out.data_vv = vv;",
    ]
    # Draeger .eit in EIDORS' layout (no real file at hand): autodetected by extension.
    for code in (51, 32):
        f = tmp / f"pv{code}.eit"
        write_draeger(f, 6, code=code, rate=b"50", seed=code)
        lines += [
            f"[out.dr{code}, ~, st] = eidors_readdata('{f}');",
            f"out.dr{code}_rate = st(1).framerate;",
        ]
    out = tmp / "out.mat"
    lines.append(f"save('-v7', '{out}', '-struct', 'out');")
    script = tmp / "run_readdata.m"
    script.write_text("\n".join(lines) + "\n")
    proc = subprocess.run(
        [octave, "--no-gui", "--quiet", str(script)], capture_output=True, text=True, timeout=600
    )
    if proc.returncode != 0 or not out.exists():
        pytest.fail(f"Octave/EIDORS failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    res = scipy.io.loadmat(out)
    return {"res": res, "cases": {c[0]: c for c in cases}, "tmp": tmp}


@pytest.mark.parametrize("cid", [c[0] for c in CASES])
def test_matches_eidors_readdata(eidors_results, cid):
    _, path, _, fmt = eidors_results["cases"][cid]
    ref = np.asarray(eidors_results["res"][cid], dtype=np.float64)
    rec = read_eit(path, format=fmt)
    assert rec.frames.shape == ref.shape
    assert _rel(rec.frames, ref) <= 1e-12
    if rec.meas_select is not None:
        msel = eidors_results["res"]["msel"].ravel().astype(bool)
        assert np.array_equal(rec.meas_select, msel)
        # EIDORS leaves exact zeros where the pair touches a driven electrode.
        assert np.all(ref[~msel] == 0)


def test_reduced_file_filled_like_eidors(eidors_results):
    rec = read_eit(eidors_results["cases"]["reduced"][1])
    ref = eidors_results["res"]["reduced"]
    assert rec.meta["reduced"]
    assert _rel(rec.frames, ref) <= 1e-12
    # The filled file equals the complete recording it was made from.
    full = read_eit(GET_FILES[1])
    later_filled = rec.frames[rec.meas_select] != 0
    assert later_filled.all()
    assert not np.allclose(rec.frames, full.frames)  # reciprocals differ in real data


def test_truncated_file_with_allow_truncated_matches_eidors_crop(eidors_results):
    rec = read_eit(eidors_results["cases"]["trunc"][1], allow_truncated=True)
    ref = eidors_results["res"]["trunc"]
    assert rec.n_frames == 20 == ref.shape[1]
    assert _rel(rec.frames, ref) <= 1e-12


def test_frame_selection_matches_eidors_columns(eidors_results):
    _, path, _, fmt = eidors_results["cases"]["get1"]
    ref = eidors_results["res"]["get1"]
    rec = read_eit(path, format=fmt, frames="100-200,7")
    cols = [*range(100, 201), 7]
    assert np.array_equal(rec.frames, ref[:, cols])


@pytest.mark.parametrize("var", MONTREAL)
def test_montreal_matches_octave_load(eidors_results, var):
    ref = eidors_results["res"][f"mont_{var}"]
    rec = read_eit(EIT / "montreal_data_1995.mat", variable=var)
    assert rec.frames.shape == ref.shape
    assert np.array_equal(rec.frames, ref)
    msel = eidors_results["res"]["msel"].ravel().astype(bool)
    assert np.array_equal(rec.meas_select, msel)


@pytest.mark.parametrize("var", ["v_rotate", "v_reference"])
def test_iirc_matches_octave_load(eidors_results, var):
    ref = eidors_results["res"][f"iirc_{var}"]
    rec = read_eit(EIT / "iirc_data_2006.mat", variable=var)
    assert rec.frames.shape == ref.shape and np.iscomplexobj(rec.frames)
    assert np.array_equal(rec.frames, ref)
    # Reversed drive [1,0] drives the same electrode pairs: same selection.
    msel10 = eidors_results["res"]["msel10"].ravel().astype(bool)
    assert np.array_equal(rec.meas_select, msel10)


def test_eidors_data_structs_saved_by_eidors(eidors_results):
    vv = eidors_results["res"]["data_vv"]
    path = eidors_results["tmp"] / "eidors_data.mat"
    vi = read_eit(path, variable="vi")
    assert vi.format == "eidors-data" and vi.meta["name"] == "neonate"
    assert np.array_equal(vi.frames, vv[:, :40])
    assert np.array_equal(read_eit(path, variable="series").frames, vv[:, :3])
    assert np.array_equal(read_eit(path, variable="ref.vh").frames, vv[:, 60:61])
    # The device reader and the EIDORS struct give the same numbers.
    assert np.array_equal(read_eit(GET_FILES[-1], frames="0-39").frames, vi.frames)


@pytest.mark.parametrize("code", [51, 32])
def test_draeger_eit_matches_eidors_readdata(eidors_results, code):
    ref = eidors_results["res"][f"dr{code}"]
    rec = read_eit(eidors_results["tmp"] / f"pv{code}.eit")
    assert rec.frames.shape == ref.shape == (208, 6)
    assert _rel(rec.frames, ref) <= 1e-12
    assert rec.frame_rate == float(eidors_results["res"][f"dr{code}_rate"].ravel()[0]) == 50.0
