"""The "meshes and electrodes" stage of ``thoraxmesh build``, with and without forked children.

Run ``python benchmarks/bench_mesh_stage.py [--ct PATH]``. Reads and segments the full
LIDC CT once (as ``thoraxmesh build CT --ring-z 0.40 0.60`` does), then runs
:func:`meshgen.thorax.mesh_thorax` twice in this process: as the build does (the thorax
mask smoothed beside the organ masks, the forward and inverse skins remeshed, the inverse
skin's electrodes imprinted and the inverse mesh made in forked children,
:class:`meshgen.childproc.ForkedCall`) and with every step in the process itself. Prints
wall and CPU seconds (this process and its children) per run with its sub-steps and the
load average, and checks that both runs made the same forward and inverse meshes (hash of
nodes and elements; the lungs-only LIDC forward mesh is cc4b57de05ca0d13).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from _common import DATA_DIR, load, mesh_hash, run_recorded

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import mesh_and_electrodes, read_and_segment
from eidors_bridge.pipeline.progress import cpu_seconds
from meshgen import childproc

CT = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=CT)
    args = ap.parse_args()
    if not args.ct.exists():
        print(f"no CT at {args.ct}")
        return 1
    cli = ["build", str(args.ct), "--ring-z", "0.40", "0.60", "--out", "unused"]
    options = options_from_args(build_parser().parse_args(cli))
    t0 = time.perf_counter()
    source = read_and_segment(args.ct, options)
    print(f"input {args.ct.name}: read and segmented in {time.perf_counter() - t0:.1f} s")
    print(f"2 rings of 16 at 0.40/0.60, regions {list(options.organs)}; cores {os.cpu_count()}")
    hashes = {}
    for name, forks in [("forked children (as the build)", True), ("in-process", False)]:
        if not forks:
            childproc.can_fork = lambda: False  # what happens where fork is impossible
        print(f"{name}: start, {load()}")
        c0, t0 = cpu_seconds(), time.perf_counter()
        m = mesh_and_electrodes(source, options)
        wall, used = time.perf_counter() - t0, cpu_seconds() - c0
        steps = ", ".join(f"{k} {v:.1f} s" for k, v in m.meshes.timings.items())
        print(f"  wall {wall:.1f} s, CPU {used:.1f} s (with children); {steps}")
        print(f"  end, {load()}")
        fwd, inv = m.meshes.forward, m.meshes.inverse
        hashes[name] = (mesh_hash(fwd), mesh_hash(inv))
        print(
            f"  forward {fwd.nodes.shape[0]:,} nodes, {fwd.elems.shape[0]:,} tets, hash "
            f"{hashes[name][0]}; inverse {inv.nodes.shape[0]:,} nodes, "
            f"{inv.elems.shape[0]:,} tets, hash {hashes[name][1]}"
        )
    same = len(set(hashes.values())) == 1
    print(f"same meshes: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
