"""What a command-line user waits for and gets: demo, build, simulate, reconstruct.

Run ``python benchmarks/bench_cli.py [--ct PATH] [--skip-demo] [--work DIR]
[--startup-only]``. Runs the ``thoraxmesh`` commands exactly as README shows them, each in
its own process, on the built-in phantom (``demo``) and on the full LIDC chest CT
(``build`` with and without figures, 2 x 16 electrodes; ``simulate`` noise-free and at
60 dB; ``reconstruct`` one-step Gauss-Newton and 5 iterations of non-linear difference
Gauss-Newton). Prints wall-clock times, mesh sizes and quality from ``build.json`` /
``quality.json``, and the lung-volume recovery from ``recovery.json``; also the start-up
time (wall and CPU) of ``thoraxmesh --help`` and ``thoraxmesh build --help``
(``--startup-only``: those alone).
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import DATA_DIR, load, run_recorded

CT = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"
#: 2 x 16 electrodes at 0.40 / 0.60 of the thorax length: above ~0.65 the LIDC scan's field
#: of view cuts through the body, where build refuses electrodes (flat crop faces).
RING_Z = ("--ring-z", "0.40", "0.60")


def thoraxmesh(*args: str) -> float:
    """Run one command as a user would; return its wall-clock seconds (fail loudly)."""
    exe = shutil.which("thoraxmesh")
    cmd = [exe] if exe else [sys.executable, "-m", "eidors_bridge.cli"]
    t0 = time.perf_counter()
    proc = subprocess.run([*cmd, "-q", *args], capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"thoraxmesh {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr}")
    return seconds


def startup(*args: str) -> tuple[float, float]:
    """Best of 3 wall-clock and CPU seconds (user + system) of a ``--help``-like command."""
    runs = []
    for _ in range(3):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        wall = thoraxmesh(*args)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        runs.append((wall, cpu))
    return min(w for w, _ in runs), min(c for _, c in runs)


def recovery_rows(folder: Path) -> list[str]:
    """One line per threshold rule of a ``recovery.json``."""
    rec = json.loads((folder / "recovery.json").read_text())
    rows = [f"  {rec['solver']}, {rec['prior']} prior, hyperparameter {rec['hyperparameter']:.3g}"]
    for rule, r in rec["recovery"].items():
        rows.append(
            f"    {rule:>12}: {100 * r['recovered_share']:6.1f} % of the lung volume, "
            f"Dice {r['dice']:.3f}"
        )
    return rows


def build_rows(folder: Path, seconds: float) -> list[str]:
    """Sizes, quality and volumes of a build folder."""
    b = json.loads((folder / "build.json").read_text())
    q = json.loads((folder / "quality.json").read_text())
    s = b["sizes"]
    rows = [
        f"  {seconds:.1f} s; forward {s['fwd_tets']:,} tets / {s['fwd_nodes']:,} nodes, "
        f"inverse {s['inv_tets']:,} tets / {s['inv_nodes']:,} nodes, "
        f"{s['n_elec']} electrodes, {s['n_meas']} measurements",
    ]
    for name in ("forward", "inverse"):
        m = q[name]
        rows.append(
            f"  {name}: {100 * m['dihedral_in_band']:.3f} % dihedrals in [10.7, 164.8] deg, "
            f"{m['n_aspect_gt10']} tets with aspect > 10"
        )
    for name, v in q.get("volumes", {}).items():
        rows.append(f"  {name} volume {100 * v['relative']:+.2f} % vs segmentation")
    rows.append(f"  summary: {b['summary'].get('electrodes', '')}")
    stages = ", ".join(f"{k} {v:.1f}" for k, v in b["timings_s"].items())
    rows.append(f"  stages (s): {stages}")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=CT, help="chest CT for build (LIDC)")
    ap.add_argument("--skip-demo", action="store_true")
    ap.add_argument("--work", type=Path, default=None, help="keep the folders here")
    ap.add_argument("--startup-only", action="store_true", help="only the --help timings")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="thoraxmesh_bench_cli_"))
    work.mkdir(parents=True, exist_ok=True)

    for words in (("--help",), ("build", "--help")):
        wall, cpu = startup(*words)
        print(
            f"thoraxmesh {' '.join(words)}: {wall:.2f} s wall, {cpu:.2f} s CPU (best of 3; "
            f"Python start-up and imports; {load()})"
        )
    if args.startup_only:
        return 0
    if not args.skip_demo:
        t = thoraxmesh("demo", "--out", str(work / "demo"), "--overwrite")
        print(f"\nthoraxmesh demo (phantom, coarse preset): {t:.1f} s")
        print("\n".join(build_rows(work / "demo", t)[1:]))
        print("\n".join(recovery_rows(work / "demo" / "reconstruction")))
    if not args.ct.exists():
        print(f"\n{args.ct} not found: LIDC part skipped")
        return 0
    lidc = work / "lidc"
    t = thoraxmesh("build", str(args.ct), *RING_Z, "--out", str(work / "lidc_nofig"),
                   "--no-figures", "--overwrite")  # fmt: skip
    print(f"\nthoraxmesh build {args.ct.name} {' '.join(RING_Z)} --no-figures")
    print("\n".join(build_rows(work / "lidc_nofig", t)))
    t = thoraxmesh("build", str(args.ct), *RING_Z, "--out", str(lidc), "--overwrite")
    print(f"\nthoraxmesh build {args.ct.name} {' '.join(RING_Z)} (with figures and report.html)")
    print("\n".join(build_rows(lidc, t)))
    for noise in (None, 60.0):
        extra = [] if noise is None else ["--noise-db", f"{noise:g}"]
        label = "noise-free" if noise is None else f"{noise:g} dB"
        # the second simulate replaces the first one's files
        t = thoraxmesh("simulate", str(lidc), "--overwrite", *extra)
        print(f"\nthoraxmesh simulate ({label}, lungs 0.3 S/m in 1 S/m): {t:.1f} s")
        for iters in (0, 5):
            out = lidc / f"rec_{'clean' if noise is None else int(noise)}_{iters}"
            more = ["--iterations", str(iters)] if iters else []
            more.append("--overwrite")  # --work may hold an earlier run
            t = thoraxmesh("reconstruct", str(lidc), "--out", str(out), "--no-figures", *more)
            print(f"thoraxmesh reconstruct {' '.join(more[:-1]) or '(one step)'}: {t:.1f} s")
            print("\n".join(recovery_rows(out)))
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
