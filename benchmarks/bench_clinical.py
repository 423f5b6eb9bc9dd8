"""Clinical EIT measures (TREND) on the CT-derived thorax: two-belt consistency, recordings.

Run ``python benchmarks/bench_clinical.py`` (``--models DIR`` holds or receives the two
built model folders ``ring16`` and ``zigzag``, default ``/tmp/thoraxmesh_bench_clinical``;
``--skip consistency|adult|montreal|pigs|greit`` to leave a section out).

Sections:

1. *models*: ``thoraxmesh build lidc_chest_ct.nii.gz --rings 1 --electrodes-per-ring 16
   --ring-z ics56`` (one ring of 16) and the same with ``--ring-z-offsets -25 25`` (a
   zig-zag belt: two planes of 8 electrodes, 50 mm apart, alternating), both with
   ``--no-figures`` (reused when present).
2. *consistency*: simulated ventilation on each model's own fine mesh (the lungs' conductivity
   falls by up to 50 % over three and a half breaths, more in the dorsal, basal and right
   lung; 50 dB noise), reconstructed on its coarse mesh (normalised one-step GN, L-curve)
   and measured by :func:`eidors_bridge.measured.clinical.clinical_measures`: the centres
   of ventilation of the two belts must agree within 0.05 of the thorax width and depth.
   No measured recording here was made with two belts on one subject, so the check is on
   simulated data only.
3. *TREND table*: the adult TLC-RC recording (``vivo150905_t1_002.get``, 13 frames/s,
   reference ``auto-min``, electrode 1 on the sternum numbering to the right), Montreal
   ``zc_resp`` (``spine-left``, ``auto-min``) through :func:`reconstruct_measured`, and the
   ten pig files (``spine-left``, reference ``auto-ee``; one L-curve hyperparameter from pig
   1 control for all, as in ``bench_realtime``) on the one-ring model.
4. *GREIT*: the same recordings through GREIT (``eidors_bridge.pipeline.greit.build_greit``,
   EIDORS defaults: 32 x 32 pixels at the ring plane, noise figure 0.5) trained with each
   device's protocol, measured by :func:`eidors_bridge.measured.clinical.pixel_measures`
   (pixel areas as weights, the model's lungs sampled in each pixel for the lung measures).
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
from eidors_bridge.mat.matfile import read_inverse_model
from eidors_bridge.measured.breathing import breath_extrema, global_signal, select_auto
from eidors_bridge.measured.clinical import clinical_measures, pixel_measures
from eidors_bridge.measured.greit import pixel_lung_fractions
from eidors_bridge.measured.protocol import electrode_map, match_inverse_model, match_protocol
from eidors_bridge.measured.reconstruct import DeviceOptions, reconstruct_measured
from eidors_bridge.measured.stats import cell_weights
from eidors_bridge.pipeline.greit import build_greit
from eidors_bridge.pipeline.hyperparameter import choose_hyperparameter
from solver.forward import forward
from solver.inverse import reconstruction_matrix
from solver.linearise import difference_data

EIT = DATA / "eit"
CT = DATA / "ct" / "lidc_chest_ct.nii.gz"
BELTS = {
    "ring16": ["--rings", "1", "--electrodes-per-ring", "16", "--ring-z", "ics56"],
    "zigzag": ["--rings", "1", "--electrodes-per-ring", "16", "--ring-z", "ics56",
               "--ring-z-offsets", "-25", "25"],
}  # fmt: skip
#: Frames per simulated breath, breaths, frame rate (frames/s), noise (dB SNR).
SIM_PERIOD, SIM_BREATHS, SIM_RATE, SIM_NOISE_DB = 12, 3.5, 4.0, 50.0
TOLERANCE = 0.05


def build(folder: Path, args: list[str]) -> None:
    if (folder / "inv_model.mat").exists():
        print(f"reusing {folder}")
        return
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "eidors_bridge.cli", "-q", "build", str(CT), "--no-figures",
           "--out", str(folder), *args]  # fmt: skip
    subprocess.run(cmd, check=True)
    print(
        f"built {folder} in {time.perf_counter() - t0:.0f} s: thoraxmesh build ... {' '.join(args)}"
    )


def ventilation_pattern(fine) -> np.ndarray:
    """Relative ventilation of each fine element: 0 outside the lungs, 0.5-1 inside.

    Dorsal, basal and right-lung tissue ventilates more (as in a supine adult), so the
    centre of ventilation lies off the centre of the thorax in every direction.
    """
    c = fine.nodes[fine.elems].mean(axis=1)
    r = np.zeros(fine.n_elems)
    lungs = np.concatenate([fine.regions["right_lung"], fine.regions["left_lung"]])
    p = c[lungs]
    lo, hi = p.min(axis=0), p.max(axis=0)
    dorsal = (hi[1] - p[:, 1]) / (hi[1] - lo[1])
    basal = (hi[2] - p[:, 2]) / (hi[2] - lo[2])
    r[lungs] = (1.0 + 0.8 * dorsal) * (1.0 + 0.4 * basal)
    r[fine.regions["right_lung"]] *= 1.3
    return r / r.max()


def simulate(imdl) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Reference frame, ventilation frames (n_meas x n_frames), their times and the true
    conductivity change on the fine mesh (n_fine x n_frames)."""
    fine = imdl.fwd_model
    r = ventilation_pattern(fine)
    # frames 0..n-1 from end-expiration; 3 frames past the last peak, so that it is found
    n = int(SIM_PERIOD * SIM_BREATHS) + 3
    k = np.arange(n)
    phase = np.round(0.5 * (1 - np.cos(2 * np.pi * k / SIM_PERIOD)), 12)
    bg = float(imdl.jacobian_bkgnd)
    levels, inv = np.unique(phase, return_inverse=True)
    sols = {lv: forward(fine, bg * (1.0 - 0.5 * lv * r)).meas for lv in levels}
    vh = sols[levels[0]]
    clean = np.stack([sols[lv] for lv in levels[inv]], axis=1)
    rng = np.random.default_rng(7)
    scale = np.linalg.norm(clean - vh[:, None], axis=0).max() / 10 ** (SIM_NOISE_DB / 20)
    noise = rng.standard_normal(clean.shape)
    vi = clean + noise * scale / np.sqrt(vh.size)
    truth = -0.5 * bg * r[:, None] * phase[None, :]
    return vh, vi, k / SIM_RATE, truth


def consistency(models: Path) -> dict:
    print("\n== two-belt consistency: simulated ventilation on the LIDC model ==")
    res = {}
    for belt in BELTS:
        t0 = time.perf_counter()
        imdl = read_inverse_model(models / belt / "inv_model.mat")
        vh, vi, times, truth = simulate(imdl)
        m = imdl.with_(fwd_model=imdl.fwd_model.with_(normalize_measurements=True))
        hp = choose_hyperparameter(m, vh, vi, "lcurve", frame="farthest").value
        x = reconstruction_matrix(m, hyperparameter=hp).solve(difference_data(m, vh, vi))
        w = cell_weights(m.fwd_model, m.rec_model, m.fwd_model.coarse2fine)
        g = global_signal(vi)
        tr, pk = breath_extrema(g)
        clin, _ = clinical_measures(x, m.rec_model, w, g, times=times, troughs=tr, peaks=pk)
        # the same measures of the true conductivity change on the fine mesh
        fine = m.fwd_model
        wf = cell_weights(fine, fine, sp.identity(fine.n_elems, format="csr"))
        true, _ = clinical_measures(truth, fine, wf, g, times=times, troughs=tr, peaks=pk)
        res[belt] = {"hyperparameter": hp, "clinical": clin, "truth": true,
                     "seconds": time.perf_counter() - t0}  # fmt: skip
        print(f"{belt}: {vi.shape[1]} frames, {clin['breaths']} breaths, hp {hp:.3g}, "
              f"{res[belt]['seconds']:.0f} s")  # fmt: skip
    res["comparison"] = compare(res["ring16"]["clinical"], res["zigzag"]["clinical"])
    print("against the truth (the same measures of the simulated conductivity change on each "
          "fine mesh):")  # fmt: skip
    res["truth_ring16"] = compare(res["ring16"]["truth"], res["ring16"]["clinical"],
                                  ("truth", "ring16"))  # fmt: skip
    res["truth_zigzag"] = compare(res["zigzag"]["truth"], res["zigzag"]["clinical"],
                                  ("truth", "zigzag"))  # fmt: skip
    return res


def compare(a: dict, b: dict, names: tuple[str, str] = ("ring16", "zigzag")) -> dict:
    """CoV differences between two results, per common scope, as fractions of the thorax."""
    out = {}
    na, nb = names
    print(f"{'scope':12s} {'CoV x ' + na:>12s} {nb:>8s} {'|dx|':>6s} "
          f"{'CoV y ' + na:>12s} {nb:>8s} {'|dy|':>6s}  within {TOLERANCE}")  # fmt: skip
    for scope in a["scopes"]:
        ca, cb = a["scopes"][scope].get("cov"), b["scopes"].get(scope, {}).get("cov")
        if not ca or not cb:
            continue
        dx = abs(ca["x_right_to_left"] - cb["x_right_to_left"])
        dy = abs(ca["y_ventral_to_dorsal"] - cb["y_ventral_to_dorsal"])
        ok = bool(dx <= TOLERANCE and dy <= TOLERANCE)
        out[scope] = {"dx": dx, "dy": dy, "within_tolerance": ok}
        if "z_mm" in ca and "z_mm" in cb:
            out[scope]["dz_mm"] = abs(ca["z_mm"] - cb["z_mm"])
        print(f"{scope:12s} {ca['x_right_to_left']:12.3f} {cb['x_right_to_left']:8.3f} {dx:6.3f} "
              f"{ca['y_ventral_to_dorsal']:12.3f} {cb['y_ventral_to_dorsal']:8.3f} {dy:6.3f}  "
              f"{'yes' if ok else 'NO'}"
              + (f"   (CoV z differs {out[scope]['dz_mm']:.1f} mm)" if "dz_mm" in out[scope]
                 else ""))  # fmt: skip
    return out


def _fmt(v, spec=".3g") -> str:
    return "-" if v is None else format(v, spec)


def trend_row(name: str, clin: dict) -> list[str]:
    rows = []
    for scope, s in clin["scopes"].items():
        cov, ss, vs = s.get("cov") or {}, s.get("silent_spaces") or {}, s.get("ventilation_shares")
        rvd = s.get("rvd") or {}
        tiv = s.get("tiv") or {}
        eeli = s.get("eeli") or {}
        vs = vs or {}
        rows.append(
            f"{name:18s} {scope:11s} {s['breaths']:3d} {_fmt(tiv.get('mean'), '9.4g')} "
            f"{_fmt(tiv.get('sd'), '8.3g')} {_fmt(eeli.get('change_last_minus_first'), '8.3g')} "
            f"{_fmt(cov.get('x_right_to_left'), '5.3f')} "
            f"{_fmt(cov.get('y_ventral_to_dorsal'), '5.3f')} "
            f"{_fmt(cov.get('z_above_plane_mm', cov.get('z_base_to_apex')), '6.3g')} "
            f"{_fmt(s.get('gi'), '5.3f')} {_fmt(rvd.get('mean_pct'), '5.1f')} "
            f"{_fmt(rvd.get('rvdi_pct'), '5.1f')} {_fmt(ss.get('dependent_pct'), '5.1f')} "
            f"{_fmt(ss.get('non_dependent_pct'), '5.1f')} {_fmt(vs.get('right_lung'), '5.3f')} "
            f"{_fmt(vs.get('left_lung'), '5.3f')} "
            + " ".join(_fmt(vs.get(q), "5.3f") for q in
                       ("ventral_right", "ventral_left", "dorsal_right", "dorsal_left"))
        )  # fmt: skip
    return rows


HEADER = (
    f"{'recording':18s} {'scope':11s} {'br':>3s} {'TIV mean':>9s} {'TIV sd':>8s} {'dEELI':>8s} "
    f"{'CoVx':>5s} {'CoVy':>5s} {'CoVz':>6s} {'GI':>5s} {'RVD':>5s} {'RVDI':>5s} {'DSS%':>5s} "
    f"{'NSS%':>5s} {'R':>5s} {'L':>5s} {'VR':>5s} {'VL':>5s} {'DR':>5s} {'DL':>5s}"
)


def measured(models: Path, out: Path, skip: list[str]) -> dict:
    folder = models / "ring16"
    res: dict = {}
    lines: list[str] = []
    cases = []
    if "adult" not in skip:
        get = str(EIT / "adult_single_plane" / "vivo150905_t1_002.get")
        cases.append(("adult TLC-RC", get + ":auto-min", get,
                      DeviceOptions(frame_rate=13, electrode_order="sternum-right")))  # fmt: skip
    if "montreal" not in skip:
        mat = str(EIT / "montreal_data_1995.mat") + "#zc_resp"
        cases.append(("Montreal zc_resp", mat + ":auto-min", mat,
                      DeviceOptions(electrode_order="spine-left")))  # fmt: skip
    for name, ref, data, dev in cases:
        t0 = time.perf_counter()
        r = reconstruct_measured(folder, ref, data, device=dev, out=out / name.replace(" ", "_"),
                                 figures=False, overwrite=True)  # fmt: skip
        res[name] = r.summary["clinical"]
        lines += trend_row(name, r.summary["clinical"])
        undefined = {f"{sc}: {k}": why for sc, s in r.summary["clinical"]["scopes"].items()
                     for k, why in s["undefined"].items()}  # fmt: skip
        print(
            f"{name}: {r.images.shape[1]} frames, hp {r.hyperparameter:.3g}, "
            f"{time.perf_counter() - t0:.0f} s; undefined: {undefined or 'none'}"
        )
    if "pigs" not in skip:
        res["pigs"] = pigs(folder, lines)
    print("\n== TREND measures, one-ring LIDC model (GN, normalised, relative to background) ==")
    print("TIV, dEELI: image unit x mL; CoV x right->left, y ventral->dorsal (0..1), z mm above "
          "the plane (plane) / base->apex (whole lungs); RVD, RVDI % of the inflation time; "
          "DSS/NSS % of the lungs; R/L lung and quadrant shares of the ventilation")  # fmt: skip
    print(HEADER)
    print("\n".join(lines))
    return res


def pigs(folder: Path, lines: list[str]) -> dict:
    imdl = read_inverse_model(folder / "inv_model.mat")
    first = read_eit(EIT / "pig_lung_injury" / "1-control.RAW")
    pr = match_protocol(
        imdl.fwd_model, first, electrode_map(16, "spine-left", model=imdl.fwd_model)
    )
    m = match_inverse_model(imdl, pr)
    w = cell_weights(m.fwd_model, m.rec_model, m.fwd_model.coarse2fine)
    g = global_signal(first.selected)
    tr, _ = breath_extrema(g)
    v = first.selected
    hp = choose_hyperparameter(m, v[:, tr].mean(axis=1), v, "lcurve", frame="farthest").value
    rm = reconstruction_matrix(m, hyperparameter=hp).astype(np.float32)
    res: dict = {"hyperparameter": hp}
    print(f"pigs: spine-left, reference auto-ee, hp {hp:.3g} (L-curve of pig 1 control)")
    for pig in range(1, 6):
        for cond in ("control", "injury"):
            rec = read_eit(EIT / "pig_lung_injury" / f"{pig}-{cond}.RAW")
            v = rec.selected
            g = global_signal(v)
            tr, pk = breath_extrema(g)
            x = rm.solve(difference_data(m, v[:, tr].mean(axis=1), v))
            t = np.arange(v.shape[1]) / rec.frame_rate if rec.frame_rate else None
            clin, _ = clinical_measures(x, m.rec_model, w, g, times=t, troughs=tr, peaks=pk)
            res[f"{pig}-{cond}"] = clin
            lines += trend_row(f"pig {pig} {cond}", clin)
    return res


def greit(models: Path, lines: list[str], skip: list[str]) -> dict:
    """The same recordings through GREIT (one plane, EIDORS defaults) on the one-ring model."""
    imdl = read_inverse_model(models / "ring16" / "inv_model.mat")
    fine = imdl.fwd_model
    get = EIT / "adult_single_plane" / "vivo150905_t1_002.get"
    mat = EIT / "montreal_data_1995.mat"
    cases = []
    if "adult" not in skip:
        cases.append(("adult TLC-RC", read_eit(get, frame_rate=13), "sternum-right", "auto-min"))
    if "montreal" not in skip:
        cases.append(("Montreal zc_resp", read_eit(mat, variable="zc_resp"), "spine-left",
                      "auto-min"))  # fmt: skip
    if "pigs" not in skip:
        cases += [
            (
                f"pig {p} {c}",
                read_eit(EIT / "pig_lung_injury" / f"{p}-{c}.RAW"),
                "spine-left",
                "auto-ee",
            )
            for p in range(1, 6)
            for c in ("control", "injury")
        ]
    res: dict = {}
    built: dict = {}
    for name, rec, order, ref in cases:
        key = (rec.format, rec.n_meas, order)
        if key not in built:
            t0 = time.perf_counter()
            pr = match_protocol(fine, rec, electrode_map(16, order, model=fine))
            gm = build_greit(match_inverse_model(imdl, pr).fwd_model, planes="mean")[0]
            built[key] = (gm, pixel_lung_fractions(fine, gm.grid.bounds, gm.grid.level))
            print(f"GREIT for {rec.format} ({order}): {gm.grid.n_pixels} pixels at z = "
                  f"{gm.grid.level * 1000:.0f} mm, NF {gm.noise_figure:.2f}, weight "
                  f"{gm.weight:.3g}, built in {time.perf_counter() - t0:.0f} s")  # fmt: skip
        gm, (lr, ll) = built[key]
        v = rec.selected
        gs = global_signal(v)
        vh = v[:, select_auto(gs, ref)].mean(axis=1)
        x = gm.solve(vh, v)
        t = np.arange(v.shape[1]) / rec.frame_rate if rec.frame_rate else None
        clin, _ = pixel_measures(x, gm.grid.centres, gm.grid.areas, gs, lung_right=lr,
                                 lung_left=ll, name="GREIT plane", times=t)  # fmt: skip
        res[name] = clin
        lines += trend_row(name, clin)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="/tmp/thoraxmesh_bench_clinical")
    ap.add_argument("--skip", nargs="*", default=[], help="sections to skip")
    args = ap.parse_args()
    models = Path(args.models)
    models.mkdir(parents=True, exist_ok=True)
    print("== models ==")
    for belt, opts in BELTS.items():
        build(models / belt, opts)
    report: dict = {}
    if "consistency" not in args.skip:
        report["consistency"] = consistency(models)
    report["measured"] = measured(models, models / "runs", args.skip)
    if "greit" not in args.skip:
        lines: list[str] = []
        report["greit"] = greit(models, lines, args.skip)
        print("\n== TREND measures, GREIT (pixel images of the ring plane, areas as weights; "
              "TIV in image unit x cm^2; CoVz -) ==")  # fmt: skip
        print(HEADER)
        print("\n".join(lines))
    (models / "bench_clinical.json").write_text(json.dumps(report, indent=2, default=str))
    print(f"\nwrote {models / 'bench_clinical.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
