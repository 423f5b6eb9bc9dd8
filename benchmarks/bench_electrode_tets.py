"""CPU per part of the build's electrodes + tet-mesh span, and the span's wall time.

Run ``python benchmarks/bench_electrode_tets.py [--ct PATH] [--repeat N]``. Reads and
segments the full LIDC CT and extracts the surfaces as ``thoraxmesh build CT --ring-z 0.40
0.60`` does (not timed), then times, in this process, each part after the surfaces:

* forward skin: placing + imprinting the 32 electrodes, and that plus the coarsening
  around them (the difference is the coarsening);
* inverse skin: placing again, imprinting and coarsening;
* forward mesh (surface check, TetGen in its forked child, improvement) and inverse mesh;

CPU seconds include forked children (TetGen). Then the whole span as the build runs it
(:func:`meshgen.electrodes.imprint_thorax_surfaces` with the inverse skin in a forked child,
the inverse mesh in another beside the forward one): wall and CPU. Each is run ``--repeat``
times (the smallest CPU is printed) and every repeat must give the same skins and meshes
(hashes; the LIDC forward / inverse meshes are cc4b57de05ca0d13 / f8c692c787f4ca85).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

from _common import DATA_DIR, load, mesh_hash, run_recorded

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import read_and_segment
from eidors_bridge.pipeline.progress import cpu_seconds
from meshgen.childproc import ForkedCall
from meshgen.electrodes import add_electrodes, imprint_thorax_surfaces
from meshgen.electrodes.placement import place_electrodes
from meshgen.tetra.mesh import build_forward_mesh, build_inverse_mesh, mesh_labels

CT = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"


class _Captured(Exception):
    """Stops mesh_labels once it has made the surfaces."""


def skin_hash(s) -> str:
    h = hashlib.sha256(s.points.tobytes())
    h.update(s.faces.tobytes())
    h.update(s.markers.tobytes())
    return h.hexdigest()[:12]


def build_surfaces(ct: Path):
    cli = ["build", str(ct), "--ring-z", "0.40", "0.60", "--out", "unused"]
    options = options_from_args(build_parser().parse_args(cli))
    source = read_and_segment(ct, options)
    got = {}

    def capture(surfaces):
        got["surfaces"] = surfaces
        raise _Captured

    try:
        mesh_labels(source.labels, options.sizes, prepare_surfaces=capture, organs=options.organs)
    except _Captured:
        pass
    return got["surfaces"], options.resolved_layout(), source.info["landmarks_mm"]


def timed(fn, repeat: int):
    """(result of the last call, smallest CPU s, its wall s, the results' hashes)."""
    best, wall, out, marks = float("inf"), 0.0, None, set()
    for _ in range(repeat):
        c0, t0 = cpu_seconds(), time.perf_counter()
        out, mark = fn()
        used, w = cpu_seconds() - c0, time.perf_counter() - t0
        marks.add(mark)
        if used < best:
            best, wall = used, w
    return out, best, wall, marks


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=CT)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    if not args.ct.exists():
        print(f"no CT at {args.ct}")
        return 1
    surfaces, layout, landmarks = build_surfaces(args.ct)
    sizes = surfaces.sizes
    ratio = sizes.electrode_ratio
    print(f"surfaces of {args.ct.name} made; cores {os.cpu_count()}; start {load()}")
    rows, ok = [], True

    def part(name, fn):
        nonlocal ok
        out, cpu, wall, marks = timed(fn, args.repeat)
        same = len(marks) == 1
        ok &= same
        rows.append((name, cpu, wall, ", ".join(sorted(marks)), same))
        return out

    def fwd_imprint():
        s, _ = add_electrodes(
            surfaces.thorax, layout, landmarks=landmarks, mesh_ratio=ratio, grading=None
        )
        return s, skin_hash(s)

    def fwd_skin():
        s, _ = add_electrodes(surfaces.thorax, layout, landmarks=landmarks, mesh_ratio=ratio)
        return s, skin_hash(s)

    sites = place_electrodes(surfaces.thorax, layout, landmarks=landmarks)
    size = 1.5 * max((s.shape.area / 3.141592653589793) ** 0.5 for s in sites)

    def inv_skin():
        s, _ = add_electrodes(surfaces.inverse_thorax, sites, mesh_size=size)
        return s, skin_hash(s)

    part("forward skin: place + imprint", fwd_imprint)
    thorax = part("forward skin: place + imprint + coarsen", fwd_skin)
    inverse = part("inverse skin: place + imprint + coarsen", inv_skin)

    def fwd_mesh():
        m = build_forward_mesh(thorax, surfaces.organs, surfaces.organ_regions, sizes=sizes)
        return m, mesh_hash(m)

    def inv_mesh():
        m = build_inverse_mesh(inverse, sizes=sizes)
        return m, mesh_hash(m)

    part("forward mesh: check + TetGen + improve", fwd_mesh)
    part("inverse mesh: check + TetGen + improve", inv_mesh)

    def span():
        prepared, _, _ = imprint_thorax_surfaces(surfaces, layout, landmarks=landmarks)
        with ForkedCall(
            build_inverse_mesh, prepared.inverse_thorax, sizes=sizes, check=True
        ) as job:
            fwd = build_forward_mesh(
                prepared.thorax, prepared.organs, prepared.organ_regions, sizes=sizes
            )
            inv = job.result()
        return None, f"{mesh_hash(fwd)} / {mesh_hash(inv)}"

    part("span as the build runs it (forked children)", span)
    print(f"\n{'part':48s} {'CPU s':>7s} {'wall s':>7s}  result hash")
    for name, cpu, wall, marks, same in rows:
        print(f"{name:48s} {cpu:7.2f} {wall:7.2f}  {marks}{'' if same else '  DIFFERS'}")
    coarsen = rows[1][1] - rows[0][1]
    print(f"(forward coarsening: {coarsen:.2f} s CPU, the difference of the first two rows)")
    print(f"end {load()}; same results in every repeat: {'yes' if ok else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
