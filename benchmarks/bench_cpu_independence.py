"""Whether a build's meshes depend on the CPU's floating-point kernels.

Run ``python benchmarks/bench_cpu_independence.py [--ct PATH] [--phantom]``. Makes the
lungs-only LIDC meshes (2 x 16 electrodes at 0.40 / 0.60; ``--phantom``: the phantom at
the coarse preset) in a fresh process per setting: this CPU's own OpenBLAS kernels, then
``OPENBLAS_CORETYPE`` = Nehalem and Sandybridge (no FMA: a BLAS product rounds otherwise),
then numpy's x86-64-v2 loops (``NPY_DISABLE_CPU_FEATURES=X86_V3``, as on a CPU without
AVX2). Prints the forward and inverse tet counts and hashes (nodes and elements, bit for
bit) per setting, and whether all agree. numpy's AVX-512 loops (x86-64-v4) cannot be
forced on a CPU without them: run this on such a CPU too and compare the hashes.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from _common import DATA_DIR, REPO, load, run_recorded

_BUILD = """
import sys
sys.path.insert(0, sys.argv[2])
from _common import mesh_hash
from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import build_models
ct = sys.argv[1] or None
cli = ["build", "--phantom", "--preset", "coarse"] if ct is None else [
    "build", ct, "--ring-z", "0.40", "0.60", "--regions", "lungs"]
args = build_parser().parse_args([*cli, "--out", "unused", "--hyperparameter", "0.03"])
meshes = build_models(ct, options_from_args(args)).meshed.meshes
m, mi = meshes.forward, meshes.inverse
print(m.elems.shape[0], mesh_hash(m), mi.elems.shape[0], mesh_hash(mi))
"""

SETTINGS = (
    ("this CPU's kernels", {}),
    ("OPENBLAS_CORETYPE=Nehalem", {"OPENBLAS_CORETYPE": "Nehalem"}),
    ("OPENBLAS_CORETYPE=Sandybridge", {"OPENBLAS_CORETYPE": "Sandybridge"}),
    ("NPY_DISABLE_CPU_FEATURES=X86_V3", {"NPY_DISABLE_CPU_FEATURES": "X86_V3"}),
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=DATA_DIR / "ct" / "lidc_chest_ct.nii.gz")
    ap.add_argument("--phantom", action="store_true", help="the phantom instead of a CT")
    args = ap.parse_args()
    ct = "" if args.phantom else str(args.ct)
    print(f"input {'phantom (coarse)' if args.phantom else args.ct.name}; {load()}")
    print("| setting | forward tets | forward hash | inverse tets | inverse hash | s |")
    print("|---|---|---|---|---|---|")
    seen = set()
    base = {k: v for k, v in os.environ.items()
            if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")}  # fmt: skip
    for name, extra in SETTINGS:
        t0 = time.perf_counter()
        run = subprocess.run(
            [sys.executable, "-c", _BUILD, ct, str(Path(__file__).parent)],
            env={**base, **extra}, cwd=REPO, capture_output=True, text=True, timeout=1800,
        )  # fmt: skip
        if run.returncode != 0:
            print(f"{name}: build failed:\n{run.stderr[-3000:]}")
            return 1
        ft, fh, it, ih = run.stdout.split()[-4:]
        seen.add((fh, ih))
        took = time.perf_counter() - t0
        print(f"| {name} | {int(ft):,} | {fh} | {int(it):,} | {ih} | {took:.0f} |")
    # a report either way (its record is kept): the tests decide pass or fail
    print(f"same meshes in every setting: {'yes' if len(seen) == 1 else 'NO'}; {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
