"""Where ``thoraxmesh build`` spends its time, per stage, with the figures in parallel or not.

Run ``python benchmarks/bench_build_stages.py [--ct PATH] [--profile N] [--regions LIST]
[--parallel-only] [--repeat N]``. Builds the full
LIDC CT (2 x 16 electrodes at 0.40 / 0.60, with figures) twice in this process: as
``thoraxmesh build`` does (the figures render in child processes while the meshes and the
inverse model are made, :mod:`eidors_bridge.figures.background`) and with the figures drawn
afterwards in the process itself (:func:`eidors_bridge.pipeline.build.write_build`, how
the build ran before). Prints each stage's seconds and share, the CPU seconds it cost
(this process and the children it reaped in the stage), the load average before and after
(the machine is shared: compare shares and CPU seconds, not wall seconds, between runs on a
busy machine), and checks that both runs made the same forward mesh (node and tet counts and a
hash of nodes and elements). ``--profile N`` adds the N functions with the most own time
of the parallel run (cProfile; the figure children are not in it). ``--regions`` is
``build``'s option (default ``lungs``); ``--parallel-only`` makes only the first build, as
``thoraxmesh build`` runs, and prints its forward mesh's regions and quality; ``--repeat N``
makes that build N times in a row and prints each run's table, the median wall and CPU
seconds and each build's forward mesh hash (one build's wall time varies by a few seconds
between runs on the same machine).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

from _common import DATA_DIR, load, mesh_hash, run_recorded

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import STAGES, build, build_models, write_build
from eidors_bridge.pipeline.outdir import atomic_directory
from eidors_bridge.pipeline.progress import Stages

CT = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"


def table(title: str, timings: dict[str, float], total: float, cpu: dict[str, float]) -> list[str]:
    """Wall seconds and share per stage, and the CPU seconds the stage cost (this process
    and the children it reaped in it: the figure children count in "figures and report")."""
    rows = [f"{title}: {total:.1f} s wall, {sum(cpu.values()):.1f} s CPU"]
    rows.append(f"  {'stage':<24} {'wall':>9}  {'share':>7}  {'CPU':>7}")
    for name, t in timings.items():
        child = "parallel" in name or "CPU" in name
        share = "  (child)" if child else f"{100 * t / total:5.1f} %"
        c = f"{cpu[name]:6.1f} s" if name in cpu else ""
        rows.append(f"  {name:<24} {t:7.1f} s  {share}  {c}")
    return rows


def print_regions(quality: dict) -> None:
    """The forward mesh's dihedral band and aspect, and each volume against its labels."""
    fwd = quality["forward"]
    print(
        f"  forward mesh: {fwd['n_tets']:,} tets, {100 * fwd['dihedral_in_band']:.3f} % of "
        f"dihedrals in band, {fwd['n_aspect_gt10']} with aspect > 10"
    )
    for name, v in quality["volumes"].items():
        print(
            f"  {name:<16} mesh {v['mesh_ml']:9.1f} mL, labels {v['segmented_ml']:9.1f} mL, "
            f"{100 * v['relative']:+.2f} %"
        )


def print_profile(prof: cProfile.Profile | None, n: int) -> None:
    """The ``n`` functions with the most own time of the parallel run, if it was profiled."""
    if prof is None:
        return
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(n)
    print(f"cProfile, parallel run, top {n} by own time:")
    print("\n".join(line for line in buf.getvalue().splitlines() if line.strip())[:6000])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=CT)
    ap.add_argument("--profile", type=int, default=0, metavar="N")
    ap.add_argument("--regions", default="lungs")
    ap.add_argument("--parallel-only", action="store_true")
    ap.add_argument("--repeat", type=int, default=1, metavar="N")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    if not args.ct.exists():
        print(f"no CT at {args.ct}")
        return 1
    # the options exactly as the command line makes them
    cli = ["build", str(args.ct), "--ring-z", "0.40", "0.60", "--regions", args.regions]
    options = options_from_args(build_parser().parse_args([*cli, "--out", "unused"]))
    print(
        f"input {args.ct.name}, 2 rings of 16 at 0.40/0.60, regions {args.regions}, figures on; "
        f"cores {os.cpu_count()}"
    )
    hashes = {}
    with tempfile.TemporaryDirectory(prefix="bench-build-stages-") as tmp:
        walls, cpus, run_hashes = [], [], []
        prof = cProfile.Profile() if args.profile else None
        for run in range(args.repeat):
            print(f"parallel figures (thoraxmesh build): start, {load()}")
            on = prof if run == 0 else None  # the first run is profiled
            out = Path(tmp) / f"parallel-{run}"
            t0 = time.perf_counter()
            if on:
                on.enable()
            b = build(args.ct, out, options, progress=False)
            if on:
                on.disable()
            wall = time.perf_counter() - t0
            cpu = json.loads((out / "build.json").read_text())["cpu_s"]
            walls.append(wall)
            cpus.append(sum(cpu.values()))
            run_hashes.append(mesh_hash(b.meshed.meshes.forward))
            print("\n".join(table("parallel figures", b.timings, wall, cpu)))
            print(f"  end, {load()}")
        if args.repeat > 1:
            runs = ", ".join(f"{w:.1f}" for w in walls)
            print(
                f"{args.repeat} builds: wall {runs} s; median {statistics.median(walls):.1f} s "
                f"wall, {statistics.median(cpus):.1f} s CPU"
            )
            print(f"  forward mesh hash of each build: {', '.join(run_hashes)}")
        hashes["parallel"] = (b.meshed.meshes.forward, mesh_hash(b.meshed.meshes.forward))
        if args.parallel_only:
            quality = json.loads((out / "quality.json").read_text())
            print_regions(quality)
            m, h = hashes["parallel"]
            print(f"forward mesh: {m.nodes.shape[0]:,} nodes, {m.elems.shape[0]:,} tets, hash {h}")
            print_profile(prof, args.profile)
            return 0

        print(f"figures afterwards, in-process (as before): start, {load()}")
        stages = Stages(STAGES, stream=None)
        t0 = time.perf_counter()
        with atomic_directory(Path(tmp) / "sequential", command="build") as work:
            b2 = build_models(args.ct, options, stages=stages)
            write_build(b2, work, stages)
        wall2 = time.perf_counter() - t0
        print("\n".join(table("figures afterwards", stages.timings, wall2, stages.cpu)))
        print(f"  end, {load()}")
        hashes["sequential"] = (b2.meshed.meshes.forward, mesh_hash(b2.meshed.meshes.forward))
    for name, (m, h) in hashes.items():
        n, e = m.nodes.shape[0], m.elems.shape[0]
        print(f"forward mesh ({name}): {n:,} nodes, {e:,} tets, hash {h}")
    same = len({h for _, h in hashes.values()}) == 1
    print(f"same forward mesh: {'yes' if same else 'NO'}")
    print(f"wall time, parallel / afterwards: {wall:.1f} s / {wall2:.1f} s = {wall / wall2:.2f}")
    print_profile(prof, args.profile)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
