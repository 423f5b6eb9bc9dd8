"""The build's read + segment + mask phase with and without the early thorax mask.

Run ``python benchmarks/bench_early_thorax.py [--ct PATH] [--repeat N]``. On the full LIDC CT
(``build``'s default sizes, rings at 0.40 / 0.60) it times, alternately ``N`` times each, the
build's first stage (:func:`eidors_bridge.pipeline.build.read_and_segment`: the thorax mask
forked as soon as the segmentation's body is final, at ``os.nice`` 10 as ``build`` does and at
the caller's priority) and the same stage without it (``early_niceness=None``), each followed
by the meshes stage up to the moment all its masks are smoothed (the first implicit
surface), where the build without the early mask smooths the thorax beside the organs.
Prints wall and CPU seconds (this process and its reaped children) of the stage and up to
that moment, the median of each, and the load average (compare the two in one run on a
busy machine).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

from _common import DATA_DIR, load, run_recorded

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import mesh_and_electrodes, read_and_segment
from eidors_bridge.pipeline.progress import cpu_seconds
from meshgen.surface import extract

CT = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"


class _MasksDone(Exception):
    """Raised where extract_surfaces makes its first implicit surface."""


def _stop(*args, **kwargs):
    raise _MasksDone


#: The variants timed: name and the early child's niceness (None: no early mask).
VARIANTS = (("without", None), ("early, nice 0", 0), ("early, nice 10", 10))


def _one(ct: Path, options, niceness: int | None) -> tuple[float, float, float, float]:
    t0, c0 = time.perf_counter(), cpu_seconds()
    source = read_and_segment(ct, options, early_niceness=niceness)
    t1, c1 = time.perf_counter(), cpu_seconds()
    try:
        mesh_and_electrodes(source, options)
    except _MasksDone:
        pass
    t2, c2 = time.perf_counter(), cpu_seconds()
    return t1 - t0, c1 - c0, t2 - t0, c2 - c0


def _row(r) -> str:
    return (
        f"read+segment {r[0]:5.2f} s wall {r[1]:5.2f} s CPU | "
        f"to masks smoothed {r[2]:5.2f} s wall {r[3]:5.2f} s CPU"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=CT)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    if not args.ct.exists():
        print(f"{args.ct} not found (set THORAXMESH_DATA)")
        return 1
    argv = ["build", str(args.ct), "--ring-z", "0.40", "0.60", "--out", os.devnull]
    options = options_from_args(build_parser().parse_args(argv))
    extract.ImplicitSurface = _stop  # this process only: the phase ends there
    print(f"{args.ct.name}: read + segment, then the meshes stage up to its masks smoothed")
    print(f"load before: {load()}")
    rows: dict[str, list[tuple[float, ...]]] = {name: [] for name, _ in VARIANTS}
    for _ in range(args.repeat):
        for name, niceness in VARIANTS:
            rows[name].append(r := _one(args.ct, options, niceness))
            print(f"  {name:15s}: {_row(r)}")
    print("median:")
    for name, _ in VARIANTS:
        medians = [statistics.median(c) for c in zip(*rows[name], strict=True)]
        print(f"  {name:15s}: {_row(medians)}")
    print(f"load after: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
