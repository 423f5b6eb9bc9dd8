"""Benchmark: chest CT to forward and inverse meshes, time of every stage, quality vs Table 2.

Runs on the full-resolution LIDC CT (``../shared/data/ct/lidc_chest_ct.nii.gz``) by
default::

    python benchmarks/bench_mesh.py [--ct PATH] [--preset default|ultra-fine|coarse]
    python benchmarks/bench_mesh.py --table [--presets coarse,default,ultra-fine]

Prints the seconds of each stage (read, segment, surfaces, TetGen and improvement of each
mesh), the mesh sizes, the quality of TetGen's output alone and after the improvement
side by side with the paper's Table 2, the volumes against the segmentation, and the peak
memory.

``--regions-table`` meshes the LIDC CT with ``--regions lungs``, ``lungs,heart`` and
``lungs,heart,bone`` (heart from the CT's segmenter, or TotalSegmentator's label 51 on the
same grid) with the default 2 x 16 electrodes: tets per region, quality, each region's
volume against its labels (and bone against its mask after the gaps), electrode centres
against the lungs-only mesh, times.

``--table`` runs the whole meshgen pipeline (:func:`meshgen.thorax.mesh_thorax`) for every
preset on the full LIDC CT and on the built-in phantom, without and with the default
2 x 16 electrodes, and prints one row each: forward / inverse tets, quality, electrode
area error and spread, outline deviation, volumes and times.
"""

from __future__ import annotations

import argparse
import logging
import resource
import sys
import time
from pathlib import Path

import numpy as np
from _common import DATA_DIR, run_recorded
from bench_regions import DEFAULT_TS, MODELS, RINGS, labels_with_heart

from meshgen import labels as L
from meshgen.electrodes import default_layout
from meshgen.improve.pipeline import improve_mesh
from meshgen.io import read_ct
from meshgen.quality import quality_report
from meshgen.regions import parse_regions
from meshgen.segment.pipeline import segment_ct
from meshgen.sizes import get_sizes
from meshgen.surface.extract import extract_surfaces
from meshgen.tetra.mesh import ThoraxMeshes, tetrahedralize, volume_comparison
from meshgen.thorax import mesh_thorax
from meshgen.types import ML

DEFAULT_CT = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"

#: Ring heights (fractions of the thorax length) where the default 0.45 / 0.70 does not fit:
#: above ~0.65 the LIDC scan's field of view cuts through the body on the patient's left,
#: and electrodes there would sit on the flat crop face (refused by mesh_thorax).
RING_FRACTIONS = {"LIDC CT": (0.40, 0.60)}

#: The paper's Table 2 (forward / inverse mesh) and the text around it.
PAPER = {
    "forward": {"tets": 46219, "nodes": 9139, "in_band": 0.899, "aspect_gt10": 300},
    "inverse": {"tets": 6972, "nodes": 1432, "in_band": 0.9989, "aspect_gt10": 5},
}


def table(ct_path: str, presets: list[str]) -> None:
    """Preset x input x electrodes: sizes, quality, electrode figures, volumes, times."""
    from meshgen.electrodes import default_layout
    from meshgen.phantom import make_phantom
    from meshgen.thorax import mesh_thorax

    inputs = {}
    t = time.perf_counter()
    inputs["LIDC CT"] = (segment_ct(read_ct(ct_path)).labels, time.perf_counter() - t)
    t = time.perf_counter()
    inputs["phantom"] = (segment_ct(make_phantom().ct).labels, time.perf_counter() - t)
    head = (
        f"{'input':8} {'preset':10} {'elec':5} {'fwd tets':>8} {'inv tets':>8} "
        f"{'fwd band %':>10} {'fwd asp>10':>10} {'inv band %':>10} {'inv asp>10':>10} "
        f"{'area err %':>10} {'area CV %':>9} {'outline mm':>10} {'fwd/inv faces':>13} "
        f"{'thorax %':>8} {'lungs %':>7} {'seg s':>6} {'mesh s':>6}"
    )
    print(head)
    for name, (labels, seg_s) in inputs.items():
        for preset in presets:
            for with_el in (False, True):
                t = time.perf_counter()
                layout = default_layout(2, 16, RING_FRACTIONS.get(name)) if with_el else None
                m = mesh_thorax(labels, preset, layout=layout)
                mesh_s = time.perf_counter() - t
                qf, qi = quality_report(m.meshes.forward), quality_report(m.meshes.inverse)
                vc = volume_comparison(m.meshes)
                lung = max(abs(v["relative"]) for k, v in vc.items() if "lung" in k)
                el = "-      -         -          -"
                if with_el:
                    infos = m.fwd_electrodes + m.inv_electrodes
                    err = max(abs(i.area / i.requested_area - 1) for i in infos)
                    cv = max(
                        float(np.std(a) / np.mean(a))
                        for a in ([i.area for i in m.fwd_electrodes],
                                  [i.area for i in m.inv_electrodes])
                    )  # fmt: skip
                    oe = [max(i.outline_error for i in e) * 1e3
                          for e in (m.fwd_electrodes, m.inv_electrodes)]  # fmt: skip
                    nf = f"{m.fwd_electrodes[0].n_faces}/{m.inv_electrodes[0].n_faces}"
                    el = f"{100 * err:10.4f} {100 * cv:9.4f} {oe[0]:4.2f}/{oe[1]:4.2f} {nf:>13}"
                print(
                    f"{name:8} {preset:10} {'2x16' if with_el else 'none':5} {qf.n_tets:8d} "
                    f"{qi.n_tets:8d} {100 * qf.dihedral_in_band:10.3f} {qf.n_aspect_gt10:10d} "
                    f"{100 * qi.dihedral_in_band:10.3f} {qi.n_aspect_gt10:10d} {el} "
                    f"{100 * vc['thorax']['relative']:8.3f} {100 * lung:7.3f} {seg_s:6.1f} "
                    f"{mesh_s:6.1f}",
                    flush=True,
                )


def regions_table(ct_path: str, ts_path: str, preset: str) -> None:
    """Lungs only, with the heart, with heart and bone: sizes, quality, volumes, times."""
    labels, heart_from = labels_with_heart(ct_path, ts_path)
    print(
        f"input {Path(ct_path).name}, preset {preset}, heart from {heart_from}, 2 x 16 electrodes"
    )
    print(
        f"{'regions':18} {'fwd tets':>8} {'band %':>8} {'asp>10':>6} {'asp>10 %':>8} "
        f"{'elec mm':>7} {'mesh s':>6}  tets per region; volume vs labels (vs cleared mask)"
    )
    centres = None
    for regions in MODELS:
        t = time.perf_counter()
        m = mesh_thorax(
            labels, preset, layout=default_layout(2, 16, RINGS), organs=parse_regions(regions)
        )
        secs = time.perf_counter() - t
        q = quality_report(m.meshes.forward)
        c = np.array([e.centre for e in m.fwd_electrodes])
        moved = 0.0 if centres is None else float(np.linalg.norm(c - centres, axis=1).max())
        centres = c if centres is None else centres
        counts = np.bincount(m.meshes.forward.elem_regions)
        per = ", ".join(f"{L.NAMES[r]} {counts[r]}" for r in np.flatnonzero(counts))
        vols = ", ".join(
            f"{k} {100 * v['relative']:+.2f} %"
            + (f" ({100 * v['relative_cleared']:+.2f} %)" if "relative_cleared" in v else "")
            for k, v in volume_comparison(m.meshes).items()
        )
        print(
            f"{regions:18} {q.n_tets:8d} {100 * q.dihedral_in_band:8.3f} {q.n_aspect_gt10:6d} "
            f"{100 * q.n_aspect_gt10 / q.n_tets:8.4f} {1e3 * moved:7.3f} {secs:6.0f}  "
            f"{per}; {vols}",
            flush=True,
        )
        for name, v in m.meshes.organ_volumes.items():
            print(
                f"{'':18} {name}: labels {v['labels_ml']:.1f} mL, crop ends "
                f"{v['crop_ends_ml']:.1f}, small pieces {v['dropped_ml']:.1f}, smoothed "
                f"{v['smoothed_ml']:.1f}, after the gaps {v['cleared_ml']:.1f} mL "
                f"({100 * (v['cleared_ml'] / v['labels_ml'] - 1):+.1f} % of the labels)"
            )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", default=str(DEFAULT_CT))
    ap.add_argument("--preset", default="default")
    ap.add_argument("--table", action="store_true", help="preset x input x electrodes table")
    ap.add_argument("--presets", default="coarse,default,ultra-fine")
    ap.add_argument("--regions-table", action="store_true", help="lungs / +heart / +bone table")
    ap.add_argument("--ts-labels", default=str(DEFAULT_TS), help="TotalSegmentator labels")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.regions_table:
        regions_table(args.ct, args.ts_labels, args.preset)
        return 0
    if args.table:
        table(args.ct, args.presets.split(","))
        return 0
    sizes = get_sizes(args.preset)
    times: dict[str, float] = {}

    def lap(name: str, t0: float) -> float:
        now = time.perf_counter()
        times[name] = now - t0
        return now

    t = time.perf_counter()
    ct = read_ct(args.ct)
    t = lap("read CT", t)
    seg = segment_ct(ct)
    t = lap("segment", t)
    surfaces = extract_surfaces(seg.labels, sizes)
    t = lap("surfaces", t)
    raw = {}
    out = {}
    for name, thorax, organs, vols in (
        ("forward", surfaces.thorax, surfaces.organs,
         {1: sizes.tissue_volume * ML, 2: sizes.lung_volume * ML, 3: sizes.lung_volume * ML}),
        ("inverse", surfaces.inverse_thorax, (), {1: sizes.inverse_volume * ML}),
    ):  # fmt: skip
        mesh, _ = tetrahedralize(thorax, organs, surfaces.organ_regions if organs else [],
                                 max_volume=vols, radius_edge=sizes.radius_edge,
                                 min_dihedral=sizes.min_dihedral)  # fmt: skip
        t = lap(f"TetGen {name}", t)
        raw[name] = mesh
        out[name], _ = improve_mesh(mesh)
        t = lap(f"improve {name}", t)
    total = sum(times.values())
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    print(
        f"CT {Path(args.ct).name}: {'x'.join(map(str, ct.shape))} voxels, "
        f"{'x'.join(f'{s:.3g}' for s in ct.spacing)} mm; preset {args.preset}"
    )
    print("\nstage                 seconds")
    for k, v in times.items():
        print(f"  {k:<20}{v:8.2f}")
    print(f"  {'CT to both meshes':<20}{total:8.2f}   (target <= 60 s)")
    print(f"  peak memory (RSS)   {peak_mb:8.0f} MB")

    print(
        "\nquality                      paper FWD  TetGen FWD  ours FWD |  paper INV  "
        "TetGen INV  ours INV"
    )
    rows = []
    reps = {k: (quality_report(raw[k]), quality_report(out[k])) for k in ("forward", "inverse")}
    rows.append(("tets", "tets", lambda r: f"{r.n_tets}"))
    rows.append(("nodes", "nodes", lambda r: f"{r.n_nodes}"))
    rows.append(
        ("dihedral in [10.7, 164.8]", "in_band", lambda r: f"{100 * r.dihedral_in_band:.3f} %")
    )
    rows.append(("tets aspect > 10", "aspect_gt10", lambda r: f"{r.n_aspect_gt10}"))
    rows.append(("share aspect > 10", None, lambda r: f"{100 * r.n_aspect_gt10 / r.n_tets:.4f} %"))
    rows.append(("min / max dihedral", None,
                 lambda r: f"{r.dihedral[0]:.1f}/{r.dihedral[1]:.1f}"))  # fmt: skip
    rows.append(("max aspect ratio", None, lambda r: f"{r.aspect_ratio[1]:.2f}"))
    for label, key, fmt in rows:
        cells = []
        for k in ("forward", "inverse"):
            p = PAPER[k].get(key) if key else None
            if key == "in_band" and p is not None:
                ptxt = f"{100 * p:.2f} %"
            elif key == "aspect_gt10" and p is not None:
                ptxt = f"{p} ({100 * p / PAPER[k]['tets']:.2f} %)"
            else:
                ptxt = "" if p is None else str(p)
            cells.append(f"{ptxt:>10} {fmt(reps[k][0]):>11} {fmt(reps[k][1]):>9}")
        print(f"  {label:<26} " + " | ".join(cells))

    meshes = ThoraxMeshes(surfaces=surfaces, forward=out["forward"], inverse=out["inverse"])
    print("\nvolumes (mesh vs segmentation)")
    for name, v in volume_comparison(meshes).items():
        print(
            f"  {name:<16} {v['mesh_ml']:9.1f} mL vs {v['segmented_ml']:9.1f} mL "
            f"({100 * v['relative']:+.2f} %)"
        )
    fwd_r = reps["forward"][1]
    ok = (fwd_r.dihedral_in_band >= 0.999 and fwd_r.n_aspect_gt10 <= 0.001 * fwd_r.n_tets
          and reps["inverse"][1].dihedral_in_band >= 0.999
          and reps["inverse"][1].n_aspect_gt10 == 0)  # fmt: skip
    print(
        f"\nquality targets met: {ok}; regions: "
        f"{np.bincount(out['forward'].elem_regions).tolist()[1:]} tets in regions 1, 2, 3"
    )
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
