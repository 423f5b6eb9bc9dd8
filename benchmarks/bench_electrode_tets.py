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
the inverse mesh in another beside the forward one): wall and CPU, and on its meshes the
evidence a changed mesh needs (dihedrals in band, aspect > 10, volumes against the labels,
electrode area CV, lung genus). Each is run ``--repeat``
times (the smallest CPU is printed) and every repeat must give the same skins and meshes
(hashes; the LIDC forward / inverse meshes are d30376df5cd9f6d4 / 4118d7ce78597dbd on any
BLAS kernels since the point maps are BLAS-free; b5d66dd66b950182 / 37e606975d56feb1 with an
Intel Xeon's kernels before that, cc4b57de05ca0d13 / f8c692c787f4ca85 before the coarsening
lost its valence flips).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np
from _common import DATA_DIR, load, mesh_hash, run_recorded

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import read_and_segment
from eidors_bridge.pipeline.progress import cpu_seconds
from meshgen.childproc import ForkedCall
from meshgen.electrodes import add_electrodes, imprint_thorax_surfaces
from meshgen.electrodes.model import mesh_electrode_infos
from meshgen.electrodes.placement import place_electrodes
from meshgen.quality import quality_report
from meshgen.surface.topology import face_components
from meshgen.tetra.mesh import (
    ThoraxMeshes,
    build_forward_mesh,
    build_inverse_mesh,
    mesh_labels,
    volume_comparison,
)
from solver.topology import face_adjacency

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


def region_genus(mesh, region: int) -> tuple[int, int]:
    """(pieces, total genus) of the boundary of one region's tets (Euler characteristic)."""
    tets = mesh.elems[mesh.elem_regions == region]
    faces = face_adjacency(tets).boundary()[0]
    used = np.unique(faces)
    edges = np.unique(np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    pieces = int(face_components(faces).max()) + 1
    chi = used.size - edges.shape[0] + faces.shape[0]
    return pieces, (2 * pieces - chi) // 2


def evidence(meshes, fwd_e, inv_e) -> None:
    """What a changed mesh must show (common.md): quality, volumes, electrodes, lungs."""
    print("\nevidence on the span's meshes:")
    for name, m in (("forward", meshes.forward), ("inverse", meshes.inverse)):
        q = quality_report(m)
        print(
            f"  {name}: {q.n_tets:,} tets, {q.n_nodes:,} nodes; dihedrals in band "
            f"{q.dihedral_in_band * 100:.3f} %, tets with aspect > 10: {q.n_aspect_gt10}, "
            f"dihedral {q.dihedral[0]:.2f} .. {q.dihedral[1]:.2f} deg"
        )
    for name, v in volume_comparison(meshes).items():
        print(f"  volume {name}: {v['mesh_ml']:.1f} mL vs {v['segmented_ml']:.1f} mL "
              f"({v['relative'] * 100:+.3f} %)")  # fmt: skip
    for name, m, infos in (("forward", meshes.forward, fwd_e), ("inverse", meshes.inverse, inv_e)):
        areas = np.array([i.area for i in mesh_electrode_infos(m, infos)])
        print(
            f"  {name} electrodes: {areas.size}, area CV {areas.std() / areas.mean():.2e}, "
            f"mean {areas.mean() * 1e6:.3f} mm^2"
        )
    for r in (2, 3):
        pieces, genus = region_genus(meshes.forward, r)
        print(f"  region {r} (lung) boundary: {pieces} piece(s), genus {genus}")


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
        prepared, fwd_e, inv_e = imprint_thorax_surfaces(surfaces, layout, landmarks=landmarks)
        with ForkedCall(
            build_inverse_mesh, prepared.inverse_thorax, sizes=sizes, check=True
        ) as job:
            fwd = build_forward_mesh(
                prepared.thorax, prepared.organs, prepared.organ_regions, sizes=sizes
            )
            inv = job.result()
        meshes = ThoraxMeshes(surfaces=prepared, forward=fwd, inverse=inv)
        return (meshes, fwd_e, inv_e), f"{mesh_hash(fwd)} / {mesh_hash(inv)}"

    meshes, fwd_e, inv_e = part("span as the build runs it (forked children)", span)
    print(f"\n{'part':48s} {'CPU s':>7s} {'wall s':>7s}  result hash")
    for name, cpu, wall, marks, same in rows:
        print(f"{name:48s} {cpu:7.2f} {wall:7.2f}  {marks}{'' if same else '  DIFFERS'}")
    coarsen = rows[1][1] - rows[0][1]
    print(f"(forward coarsening: {coarsen:.2f} s CPU, the difference of the first two rows)")
    print(f"end {load()}; same results in every repeat: {'yes' if ok else 'NO'}")
    evidence(meshes, fwd_e, inv_e)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
