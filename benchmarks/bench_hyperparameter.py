"""The build's eager L-curve (``_typical_hyperparameter``, issue 15): this tree against an
older revision, on the same model, in one run.

Run ``python benchmarks/bench_hyperparameter.py [--ct PATH] [--preset P] [--rev REV]``.
Builds the models once (the built-in phantom unless ``--ct``; ``--preset``, default
``coarse``), pickles the inverse model, then times the hyperparameter choice in a fresh
child process per tree: this working tree and ``git archive REV`` (default: the commit
before the issue-15 change). Each child reports the stages (simulated lungs, linearise =
Jacobian, measurement-space system, the scan with its eigendecomposition) and the chosen
value; the two values must agree to 1e-10 relative. The load average is printed with each
timing (the machine is shared: compare the ratio, measured in the same run).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from _common import load, run_recorded

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import build_models

ROOT = Path(__file__).resolve().parents[1]
#: The commit before MeasurementSpace.lcurve_terms and the single-threaded eigh.
BEFORE = "e22b183"

# Runs in the child with the tree under test first on sys.path; only names both trees have.
CHILD = r"""
import json, pickle, sys, time
from eidors_bridge.pipeline.build import simulate_lungs
from solver.hyperparameter import select_hyperparameter
from solver.linearise import linearise
inv = pickle.load(open(sys.argv[1], "rb"))
t = [time.perf_counter()]
sim = simulate_lungs(inv.fwd_model.with_(coarse2fine=None)); t.append(time.perf_counter())
lin = linearise(inv); t.append(time.perf_counter())
lin.system("measurement"); t.append(time.perf_counter())
hp = select_hyperparameter(inv, sim.vh, sim.vi, method=sys.argv[2]).hp
t.append(time.perf_counter())
names = ["simulate lungs", "linearise (Jacobian)", "measurement-space system", "scan"]
print(json.dumps({"hp": hp, "stages": dict(zip(names, [b - a for a, b in zip(t, t[1:])])),
                  "solver": __import__("solver").__file__}))
"""


def child(pythonpath: str | None, model: Path, method: str) -> dict:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(model), method],
        capture_output=True, text=True, env=env, check=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=None, help="CT input (default: the phantom)")
    ap.add_argument("--preset", default="coarse")
    ap.add_argument("--rev", default=BEFORE, help="older revision to compare with")
    ap.add_argument("--method", default="lcurve", choices=("lcurve", "gcv"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        argv = ["build", str(args.ct) if args.ct else "--phantom", "--out", str(tmp / "b"),
                "--preset", args.preset, "--hyperparameter", "0.03"]  # fmt: skip
        t0 = time.perf_counter()
        inv = build_models(args.ct, options_from_args(build_parser().parse_args(argv))).inv_model
        name = "phantom" if args.ct is None else args.ct.name
        print(f"models ({name}, {args.preset}) in {time.perf_counter() - t0:.1f} s: "
              f"{inv.fwd_model.n_elems:,} forward tets, {inv.rec_model.n_elems:,} inverse "
              f"tets, {inv.fwd_model.n_meas} measurements")  # fmt: skip
        model = tmp / "inv.pkl"
        model.write_bytes(pickle.dumps(inv))
        old_tree = tmp / "old"
        old_tree.mkdir()
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", args.rev, "solver", "meshgen", "eidors_bridge"],
            capture_output=True, check=True,
        ).stdout  # fmt: skip
        (tmp / "old.tar").write_bytes(archive)
        with tarfile.open(tmp / "old.tar") as tar:
            tar.extractall(old_tree, filter="data")
        runs = {}
        for label, path in ((f"before ({args.rev})", str(old_tree)), ("this tree", None)):
            before = load()
            runs[label] = child(path, model, args.method)
            total = sum(runs[label]["stages"].values())
            print(f"{label}: {args.method} hp {runs[label]['hp']!r} in {total:.2f} s "
                  f"({before} -> {load()})")  # fmt: skip
            for name, sec in runs[label]["stages"].items():
                print(f"  {name:<26} {sec:7.2f} s  {100 * sec / total:5.1f} %")
    (old, new) = runs.values()
    rel = abs(new["hp"] - old["hp"]) / abs(old["hp"])
    t_old, t_new = sum(old["stages"].values()), sum(new["stages"].values())
    print(f"speed-up {t_old / t_new:.2f}x; hp relative difference {rel:.1e}")
    return 0 if rel <= 1e-10 else 1


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
