"""Benchmark: chest CT to forward and inverse meshes, time of every stage, quality vs Table 2.

Runs on the full-resolution LIDC CT (``../shared/data/ct/lidc_chest_ct.nii.gz``) by
default::

    python benchmarks/bench_mesh.py [--ct PATH] [--preset default|ultra-fine|coarse]

Prints the seconds of each stage (read, segment, surfaces, TetGen and improvement of each
mesh), the mesh sizes, the quality of TetGen's output alone and after the improvement
side by side with the paper's Table 2, the volumes against the segmentation, and the peak
memory.
"""

from __future__ import annotations

import argparse
import logging
import resource
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from meshgen.improve import improve_mesh  # noqa: E402
from meshgen.io import read_ct  # noqa: E402
from meshgen.quality import quality_report  # noqa: E402
from meshgen.segment import segment_ct  # noqa: E402
from meshgen.surface import extract_surfaces  # noqa: E402
from meshgen.tetra import ML, ThoraxMeshes, tetrahedralize, volume_comparison  # noqa: E402
from meshgen.tetra_sizes import get_sizes  # noqa: E402

DEFAULT_CT = REPO.parent / "shared" / "data" / "ct" / "lidc_chest_ct.nii.gz"

#: The paper's Table 2 (forward / inverse mesh) and the text around it.
PAPER = {
    "forward": {"tets": 46219, "nodes": 9139, "in_band": 0.899, "aspect_gt10": 300},
    "inverse": {"tets": 6972, "nodes": 1432, "in_band": 0.9989, "aspect_gt10": 5},
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", default=str(DEFAULT_CT))
    ap.add_argument("--preset", default="default")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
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
    sys.exit(main())
