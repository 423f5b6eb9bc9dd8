"""``thoraxmesh build-many`` on several CTs: 1 against 2 Dask workers, and a resumed run.

Run ``python benchmarks/bench_build_many.py [--workers 1 2] [--figures] [--work DIR]``.
Builds the full LIDC chest CT, its 3 mm version and the built-in phantom (2 x 16
electrodes at 0.40 / 0.60 of the thorax length; without figures unless ``--figures``) with
``thoraxmesh build-many`` as a user runs it (its own process, a LocalCluster of K worker
processes), once per worker count; prints the summary table (``summary.csv``: tets, quality,
electrodes, time, status), the wall time and the speed-up, then runs the last folder again
with ``--resume`` (every input finished: all skipped). The load average before and after
each run says how busy the shared machine was.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import DATA_DIR, REPO, load, run_recorded

CTS = (DATA_DIR / "ct" / "lidc_chest_ct.nii.gz", DATA_DIR / "ct" / "lidc_chest_ct_3mm.nii.gz")
OPTIONS = ("--phantom", "--ring-z", "0.40", "0.60")


def build_many(out: Path, *args: str) -> tuple[float, int, str]:
    """Run ``thoraxmesh build-many``; wall seconds, exit code and standard error."""
    # the module from the repository (the same code as the installed command)
    cmd = [sys.executable, "-m", "eidors_bridge.cli"]
    t0 = time.perf_counter()
    proc = subprocess.run(
        [*cmd, "-q", "build-many", *map(str, CTS), *OPTIONS, "--out", str(out), *args],
        capture_output=True,
        text=True,
        check=False,
        cwd=REPO,
    )
    return time.perf_counter() - t0, proc.returncode, proc.stderr


def summary_rows(out: Path) -> list[str]:
    rows = []
    for r in csv.DictReader((out / "summary.csv").open()):
        if r["status"] == "failed":
            rows.append(f"  {r['name']:<22} failed   {r['error'][:120]}")
            continue
        rows.append(
            f"  {r['name']:<22} {r['status']:<8} {int(r['fwd_tets']):>7,} / "
            f"{int(r['inv_tets']):>6,} tets, dihedrals in band {r['fwd_dihedral_in_band_pct']}"
            f" / {r['inv_dihedral_in_band_pct']} %, aspect>10 {r['fwd_aspect_gt10']} / "
            f"{r['inv_aspect_gt10']}, {r['n_elec']} electrodes, {float(r['time_s']):6.1f} s"
        )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--figures", action="store_true", help="with figures (default without)")
    ap.add_argument("--work", type=Path, default=None, help="keep the runs here")
    args = ap.parse_args()
    missing = [str(p) for p in CTS if not p.exists()]
    if missing:
        print(f"missing data: {', '.join(missing)}")
        return 1
    extra = () if args.figures else ("--no-figures",)
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-build-many-"))
    print(
        f"inputs: {', '.join(p.name for p in CTS)}, phantom; 2 rings of 16 at 0.40/0.60; "
        f"figures {'on' if args.figures else 'off'}; cores {os.cpu_count()}"
    )
    walls = {}
    out = None
    for k in args.workers:
        out = work / f"workers{k}"
        shutil.rmtree(out, ignore_errors=True)
        print(f"\n{k} worker(s): start, {load()}")
        wall, rc, err = build_many(out, "--workers", str(k), *extra)
        walls[k] = wall
        print(f"  wall {wall:.1f} s (exit {rc}), end, {load()}")
        print("\n".join(summary_rows(out)))
        if rc:
            print("  " + err.strip().splitlines()[-1])
    if len(walls) > 1:
        k0, k1 = min(walls), max(walls)
        print(f"\nspeed-up {k0} -> {k1} workers: {walls[k0] / walls[k1]:.2f}x")
    if out is not None:
        wall, rc, _ = build_many(out, "--workers", str(max(walls)), "--resume", *extra)
        statuses = sorted({r["status"] for r in csv.DictReader((out / "summary.csv").open())})
        print(f"resume of the finished run: {wall:.1f} s (exit {rc}), statuses {statuses}")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
