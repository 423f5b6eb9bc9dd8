"""3D-3D against 3D-2D (2½-D) dual models on the LIDC thorax (the paper's section 4.3).

Run ``python benchmarks/bench_inverse2d.py`` (``--models DIR`` holds or receives the two
build folders ``3d`` and ``2d``, default ``/tmp/thoraxmesh_bench_inverse2d``; ``--skip
simulated|measured|eidors`` leaves a section out; ``--eidors-timeout S`` bounds EIDORS's
exact map, default 600 s).

Sections:

1. *models*: ``thoraxmesh build lidc_chest_ct.nii.gz --rings 1 --electrodes-per-ring 16
   --ring-z ics56 --no-figures``, once as it is (3D-3D) and once with ``--inverse 2d``
   (the belt-plane section, default slab: one inverse edge thick); reused when present.
2. *simulated*: ``thoraxmesh simulate`` (lungs at 0.3 S/m in 1 S/m, noise-free, on the fine
   mesh) and ``thoraxmesh reconstruct`` (L-curve, one-step GN): lung recovery and Dice
   (for 3D-2D against the lungs inside the slab), the time to build the reconstruction
   matrix and the frames/s of applying it (float32, 2000 frames).
3. *measured*: the adult TLC-RC recording (``vivo150905_t1_002.get``, 13 frames/s,
   reference ``auto-min``, electrode 1 on the sternum numbering to the right), Montreal
   ``zc_resp`` (``spine-left``, ``auto-min``) and the ten pig recordings (five pigs,
   control and lung injury; ``spine-left``, reference ``auto-ee``, one L-curve
   hyperparameter per model from pig 1 control for all ten) through
   :func:`reconstruct_measured` on each model: the share of the inspiration image's change
   (volume-weighted absolute change) that lies in the lungs, the TREND measures of the
   belt plane (TIV, CoV, GI, silent spaces, lung shares) and the time of each run; the
   tidal images of both models side by side in ``docs/results/bench_inverse2d_images.png``.
4. *eidors*: EIDORS's slab maps of the same 2D dual model in Octave, ``mk_approx_c2f``
   (sampled) and ``mk_analytic_c2f`` (exact, bounded by ``--eidors-timeout``), their times
   against thoraxmesh's exact map, and their agreement with it; EIDORS's ``inv_solve`` of
   the written dual model on the simulated data against thoraxmesh's ``reconstruct``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from _common import DATA_DIR as DATA
from _common import run_recorded

from eidors_bridge.devices import read_eit
from eidors_bridge.errors import OctaveError
from eidors_bridge.figures._output import new_figure, save_figure
from eidors_bridge.figures.measured import plane_slice
from eidors_bridge.figures.sampling import axial_slice
from eidors_bridge.mat.matfile import read_inverse_model, read_plain
from eidors_bridge.mat.slab_struct import slab_of
from eidors_bridge.measured.breathing import global_signal
from eidors_bridge.measured.outputs import derived_images
from eidors_bridge.measured.reconstruct import DeviceOptions, reconstruct_measured
from eidors_bridge.measured.stats import cell_weights
from eidors_bridge.octave.runner import run_script
from solver.c2f_slab import slab_coarse2fine
from solver.forward import forward
from solver.inverse import reconstruct, reconstruction_matrix

CT = DATA / "ct" / "lidc_chest_ct.nii.gz"
GET = DATA / "eit" / "adult_single_plane" / "vivo150905_t1_002.get"
MONTREAL = DATA / "eit" / "montreal_data_1995.mat"
PIGS = DATA / "eit" / "pig_lung_injury"
FIGURE = Path(__file__).resolve().parent.parent / "docs" / "results" / "bench_inverse2d_images.png"
BUILD = ["--no-figures", "--rings", "1", "--electrodes-per-ring", "16", "--ring-z", "ics56"]
KINDS = {"3d": [], "2d": ["--inverse", "2d"]}
N_FRAMES = 2000


def _run(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(["thoraxmesh", "-q", *argv], check=True)
    return time.perf_counter() - t0


def build(models: Path) -> dict:
    print("== models: LIDC, 1 ring of 16 at ics56 ==")
    out = {}
    for kind, extra in KINDS.items():
        folder = models / kind
        if not (folder / "inv_model.mat").exists():
            _run(["build", str(CT), "--out", str(folder), *BUILD, *extra])
        rec = json.loads((folder / "build.json").read_text())
        t = rec["timings_s"]
        imdl = read_inverse_model(folder / "inv_model.mat")
        rm = imdl.rec_model
        out[kind] = {"timings_s": t, "n_coarse": rm.n_elems, "hp": imdl.hyperparameter}
        what = f"{rm.n_elems} {'triangles' if rm.dim == 2 else 'tets'}"
        slab = rec["source"].get("inverse_2d")
        if slab:
            what += f" at z = {slab['z0_mm']:.1f} mm, slab {slab['slab_mm']:.1f} mm"
        print(
            f"3D-{kind.upper()}: fine {rec['sizes']['fwd_tets']} tets, coarse {what}; "
            f"models and coarse2fine {t['models and coarse2fine']:.1f} s, "
            f"hp {imdl.hyperparameter:.3g}"
        )
    return out


def simulated(models: Path) -> dict:
    print("\n== simulated lungs (0.3 S/m in 1 S/m), one-step GN, L-curve ==")
    print(f"{'model':6s} {'rule':14s} {'true mL':>8s} {'recov %':>8s} {'Dice':>6s} "
          f"{'COM R mm':>8s} {'COM L mm':>8s} {'RM s':>6s} {'frames/s':>10s}")  # fmt: skip
    out = {}
    rng = np.random.default_rng(0)
    for kind in KINDS:
        folder = models / kind
        _run(["simulate", str(folder), "--overwrite"])
        _run(["reconstruct", str(folder), "--no-figures", "--overwrite"])
        rec = json.loads((folder / "reconstruction" / "recovery.json").read_text())
        imdl = read_inverse_model(folder / "inv_model.mat")
        t0 = time.perf_counter()
        rm = reconstruction_matrix(imdl, hyperparameter=rec["hyperparameter"])
        t_rm = time.perf_counter() - t0
        r32 = rm.astype(np.float32)
        dv = rng.standard_normal((imdl.fwd_model.n_meas, N_FRAMES)).astype(np.float32)
        r32.solve(dv[:, :10])  # warm-up
        t0 = time.perf_counter()
        r32.solve(dv)
        fps = N_FRAMES / (time.perf_counter() - t0)
        out[kind] = {"recovery": rec["recovery"], "rm_build_s": t_rm, "frames_per_s": fps}
        for rule, r in rec["recovery"].items():
            print(
                f"3D-{kind.upper():3s} {rule:14s} {r['true_volume_ml']:8.0f} "
                f"{100 * r['recovered_share']:8.1f} {r['dice']:6.3f} "
                f"{r['com_error_right_mm']:8.1f} {r['com_error_left_mm']:8.1f} "
                f"{t_rm:6.2f} {fps:10.0f}"
            )
    print("(3D-2D: true lungs = lung volume inside the slab; cells are the slab's prisms)")
    return out


def _cases() -> list[tuple[str, str, str, DeviceOptions]]:
    """(name, reference spec, data spec, device options) of every recording."""
    adult = DeviceOptions(frame_rate=13, electrode_order="sternum-right")
    spine = DeviceOptions(electrode_order="spine-left")
    mat = f"{MONTREAL}#zc_resp"
    cases = [("adult TLC-RC", f"{GET}:auto-min", str(GET), adult),
             ("Montreal zc_resp", f"{mat}:auto-min", mat, spine)]  # fmt: skip
    for pig in range(1, 6):
        for cond in ("control", "injury"):
            raw = str(PIGS / f"{pig}-{cond}.RAW")
            cases.append((f"pig {pig} {cond}", f"{raw}:auto-ee", raw, spine))
    return cases


def _num(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _trend(clin: dict) -> dict:
    """The belt plane's TREND numbers (the one scope both models share)."""
    m = clin["scopes"]["plane"]
    cov, ss, vs = m.get("cov") or {}, m.get("silent_spaces") or {}, m.get("ventilation_shares")
    return {
        "breaths": m["breaths"],
        "tiv_mean": (m.get("tiv") or {}).get("mean"),
        "cov_x": cov.get("x_right_to_left"),
        "cov_y": cov.get("y_ventral_to_dorsal"),
        "gi": m.get("gi"),
        "dss_pct": ss.get("dependent_pct"),
        "nss_pct": ss.get("non_dependent_pct"),
        "right_lung": (vs or {}).get("right_lung"),
    }


def _tidal(r, spec: str, variable: str | None) -> np.ndarray:
    """Tidal (or, without breaths, inspiration) image of a run."""
    path = spec.split("#")[0].split(":auto")[0]
    rec = read_eit(path, variable=variable, frame_rate=r.summary["data"]["frame_rate"])
    g = global_signal(rec.selected)[r.data_frames]
    der = derived_images(r.images, g, True)
    return np.asarray(der.get("tidal", der["inspiration"]), dtype=float)


def measured(models: Path) -> dict:
    print("\n== measured recordings: 3D-3D against 3D-2D, one-step GN (normalised, L-curve) ==")
    out: dict = {}
    imdls = {k: read_inverse_model(models / k / "inv_model.mat") for k in KINDS}
    weights = {
        k: cell_weights(m.fwd_model, m.reconstruction_model, m.fwd_model.coarse2fine)
        for k, m in imdls.items()
    }
    for kind, w in weights.items():
        lung = float((w.volume * (w.lung_right + w.lung_left)).sum() / w.volume.sum())
        out.setdefault("lung_volume_share", {})[kind] = lung
        print(f"3D-{kind.upper()}: the lungs are {100 * lung:.1f} % of the imaged volume "
              "(chance level of 'lung %')")  # fmt: skip
    pig_hp: dict[str, float] = {}
    shown: dict[str, dict[str, np.ndarray]] = {}
    header = (f"{'recording':18s} {'model':5s} {'frames':>6s} {'hp':>8s} {'run s':>6s} "
              f"{'lung %':>6s} {'br':>3s} {'TIV':>9s} {'CoVx':>5s} {'CoVy':>5s} {'GI':>5s} "
              f"{'DSS%':>5s} {'NSS%':>5s} {'R/(R+L)':>7s}")  # fmt: skip
    lines = []
    for name, ref, data, dev in _cases():
        out[name] = {}
        for kind in KINDS:
            hp: float | str = "lcurve"
            if name.startswith("pig") and kind in pig_hp:
                hp = pig_hp[kind]
            t0 = time.perf_counter()
            r = reconstruct_measured(
                models / kind, ref, data, device=dev, hyperparameter=hp, figures=False,
                out=models / "runs" / f"{name.replace(' ', '_')}_{kind}", overwrite=True,
            )  # fmt: skip
            seconds = time.perf_counter() - t0
            if name.startswith("pig") and kind not in pig_hp:
                pig_hp[kind] = r.hyperparameter
            w = weights[kind]
            x = np.asarray(r.images, dtype=np.float64)
            ch = np.abs(x) * w.volume[:, None]
            k = int(np.argmax(ch.sum(axis=0)))  # the inspiration frame: largest total change
            lung = w.lung_right + w.lung_left
            share = float((ch[:, k] * lung).sum() / ch[:, k].sum())
            t = _trend(r.summary["clinical"])
            out[name][kind] = {"frames": int(x.shape[1]), "hp": r.hyperparameter,
                               "seconds": seconds, "frames_per_second": r.frames_per_second,
                               "lung_change_share": share, "trend": t}  # fmt: skip
            lines.append(
                f"{name:18s} 3D-{kind.upper():2s} {x.shape[1]:6d} {r.hyperparameter:8.2g} "
                f"{seconds:6.1f} {100 * share:6.1f} {t['breaths']:3d} "
                f"{_num(t['tiv_mean'], '9.3g')} "
                f"{_num(t['cov_x'], '5.3f')} {_num(t['cov_y'], '5.3f')} {_num(t['gi'], '5.3f')} "
                f"{_num(t['dss_pct'], '5.1f')} {_num(t['nss_pct'], '5.1f')} "
                f"{_num(t['right_lung'], '7.3f')}"
            )
            if name in ("adult TLC-RC", "Montreal zc_resp", "pig 1 control", "pig 1 injury"):
                variable = "zc_resp" if name.startswith("Montreal") else None
                shown.setdefault(name, {})[kind] = _tidal(r, data, variable)
    print(
        "lung %: share of the inspiration image's change in the lungs; TREND of the belt "
        "plane: TIV image unit x mL, CoV x right->left, y ventral->dorsal (0..1), GI, "
        "silent spaces DSS/NSS % of the lungs, R/(R+L) right-lung share of the ventilation"
    )
    print(f"pigs: one hyperparameter per model, the L-curve's on pig 1 control: {pig_hp}")
    print(header)
    print("\n".join(lines))
    print(_pig_summary(out))
    _figure(shown, imdls, weights)
    print(f"images: {FIGURE.relative_to(FIGURE.parent.parent.parent)}")
    return out


def _pig_summary(out: dict) -> str:
    """Mean injury - control differences over the five pigs, per model."""
    rows = ["pigs, injury - control (mean over the pigs where both are defined; sd):"]
    for kind in KINDS:
        parts = []
        for key in ("cov_y", "gi", "dss_pct", "tiv_mean"):
            pairs = [
                (out[f"pig {p} injury"][kind]["trend"][key],
                 out[f"pig {p} control"][kind]["trend"][key])
                for p in range(1, 6)
            ]  # fmt: skip
            d = [a - b for a, b in pairs if a is not None and b is not None]
            if d:
                sd = np.std(d, ddof=1) if len(d) > 1 else 0.0
                parts.append(f"{key} {np.mean(d):+.3g} ({sd:.2g}, n={len(d)})")
        rows.append(f"  3D-{kind.upper()}: " + ", ".join(parts))
    return "\n".join(rows)


def _figure(shown: dict, imdls: dict, weights: dict) -> None:
    """Tidal images of both models per recording: rows recordings, columns 3D-3D | 3D-2D."""
    fig = new_figure((620, 250 * len(shown) + 60))
    axes = fig.subplots(len(shown), len(KINDS), squeeze=False)
    for r, (name, imgs) in enumerate(shown.items()):
        for c, kind in enumerate(KINDS):
            ax = axes[r, c]
            coarse = imdls[kind].reconstruction_model
            z = weights[kind].ring_z
            v = imgs[kind]
            if coarse.dim == 2:
                sl = plane_slice(coarse, v, z=z)
            else:
                sl = axial_slice(coarse.nodes, coarse.elems, v, z, n_pixels=120)
            d = np.ma.masked_invalid(sl.data)
            vmax = float(np.percentile(np.abs(d.compressed()), 99)) or 1.0
            ax.imshow(d, origin="lower", extent=tuple(1000.0 * np.asarray(sl.extent)),
                      cmap="RdBu_r", vmin=-vmax, vmax=vmax, interpolation="nearest")  # fmt: skip
            ax.invert_xaxis()
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name}, 3D-{kind.upper()}", fontsize=8)
    fig.suptitle("tidal images (blue: ventilation) at the belt; patient's right on the left",
                 fontsize=9)  # fmt: skip
    save_figure(fig, FIGURE)


def eidors(models: Path, timeout: float) -> dict:
    print("\n== EIDORS slab maps of the 2D dual model (Octave) ==")
    imdl = read_inverse_model(models / "2d" / "inv_model.mat")
    fm, rm = imdl.fwd_model, imdl.rec_model
    z0, d = slab_of(rm)
    t0 = time.perf_counter()
    ours = slab_coarse2fine(fm.with_(coarse2fine=None), rm, z0, d)
    t_ours = time.perf_counter() - t0
    vh = forward(fm.with_(coarse2fine=None), 1.0).meas
    out = {"thoraxmesh_s": t_ours, "z0": z0, "z_depth": d}
    print(f"thoraxmesh exact slab map: {fm.n_elems} x {rm.n_elems}, {t_ours:.2f} s")
    # EIDORS's inv_solve of the written 2D dual model against thoraxmesh's one-step GN
    sim = models / "2d"
    vh_s = np.ravel(read_plain(sim / "sim_ref.mat")["vh"]["meas"])
    vi_s = np.ravel(read_plain(sim / "sim_data.mat")["vi"]["meas"])
    t0 = time.perf_counter()
    x = reconstruct(imdl, vh_s, vi_s)
    t_x = time.perf_counter() - t0
    task = {"vh": vh_s, "vi": vi_s, "c2f": 0.0}
    try:
        res = run_script("thoraxmesh_slab2d", {"inv_model": imdl, "task": task},
                         eidors=True, timeout=timeout).result["res"]  # fmt: skip
        t_e = float(res["t_solve"])
        rel = float(np.abs(np.ravel(res["rec"]) - x).max() / np.abs(x).max())
        out["inv_solve"] = {"eidors_s": t_e, "thoraxmesh_s": t_x, "max_rel": rel}
        print(f"inv_solve (Jacobian, prior, RM, image): EIDORS {t_e:.1f} s, thoraxmesh "
              f"{t_x:.2f} s ({t_e / t_x:.0f} x); image diff {rel:.1e} of the max")  # fmt: skip
    except OctaveError as exc:
        print(f"EIDORS inv_solve: not finished ({str(exc).splitlines()[0][:120]})")
    ours_d = ours.toarray()
    norm = np.linalg.norm(ours_d)
    for mode, name in ((2.0, "mk_approx_c2f"), (1.0, "mk_analytic_c2f")):
        task = {"vh": vh, "vi": vh, "z0": z0, "z_depth": d, "c2f": mode, "solve": 0.0}
        try:
            res = run_script("thoraxmesh_slab2d", {"inv_model": imdl, "task": task},
                             eidors=True, timeout=timeout).result["res"]  # fmt: skip
        except OctaveError as exc:
            print(f"{name}: not finished ({str(exc).splitlines()[0][:120]})")
            out[name] = {"error": str(exc)[:200]}
            continue
        key = "c2f_analytic" if mode == 1.0 else "c2f_approx"
        t = float(res["t_analytic" if mode == 1.0 else "t_approx"])
        m = sp.csr_matrix(res[key]).toarray()
        rel = float(np.linalg.norm(m - ours_d) / norm)
        mx = float(np.abs(m - ours_d).max())
        out[name] = {"seconds": t, "rel_fro": rel, "max_abs": mx}
        print(f"{name}: {t:.1f} s ({t / t_ours:.0f} x thoraxmesh); ||C - ours||_F / ||ours||_F "
              f"{rel:.2e}, max |C - ours| {mx:.2e}")  # fmt: skip
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="/tmp/thoraxmesh_bench_inverse2d")
    ap.add_argument("--skip", nargs="*", default=[], help="sections to skip")
    ap.add_argument("--eidors-timeout", type=float, default=600.0)
    args = ap.parse_args()
    models = Path(args.models)
    models.mkdir(parents=True, exist_ok=True)
    report = {"models": build(models)}
    if "simulated" not in args.skip:
        report["simulated"] = simulated(models)
    if "measured" not in args.skip:
        report["measured"] = measured(models)
    if "eidors" not in args.skip:
        report["eidors"] = eidors(models, args.eidors_timeout)
    (models / "bench_inverse2d.json").write_text(json.dumps(report, indent=2, default=str))
    print(f"\nwrote {models / 'bench_inverse2d.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
