"""The build's models stage (issue 15): the eager L-curve (``_typical_hyperparameter``) and
the exact coarse2fine map, this tree against an older revision, on the same model, in one
run.

Run ``python benchmarks/bench_hyperparameter.py [--ct PATH] [--preset P] [--rev REV]``.
Builds the models once (the built-in phantom, coarse, unless ``--ct``: then as
``bench_build_stages.py`` builds it, rings at 0.40 / 0.60; ``--preset`` P), pickles the
inverse model, then times, in a fresh child process per tree (this working tree and
``git archive REV``, default the commit before session 8's changes): the coarse2fine map
of the two meshes (``solver.c2f.tet_intersection_fractions``), the simulated lungs, the
work a build does before the map is ready (``prepare_linearisation``, where the tree has
it) and the hyperparameter step after it
(linearise = Jacobian, measurement-space system, the scan). Wall and CPU seconds per stage;
the chosen values must agree to 1e-10 relative and the two maps entry by entry to 1e-12
relative. The load average is printed with each timing (the machine is shared: compare the
ratios, measured in the same run).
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

import numpy as np
import scipy.sparse as sp
from _common import load, run_recorded

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import build_models

ROOT = Path(__file__).resolve().parents[1]
#: The commit this session's changes (plane-major clipping, ahead-of-time linearisation
#: pieces, blocked prior solves) started from.
BEFORE = "98ee3fd"

# Runs in the child with the tree under test first on sys.path; only names both trees have
# (prepare_linearisation where present).
CHILD = r"""
import json, pickle, sys, time
import numpy as np, scipy.sparse as sp
from threadpoolctl import threadpool_limits
threadpool_limits(limits=1)  # as in a build once the figures run beside it
from eidors_bridge.pipeline.simulate import simulate_lungs
from solver.c2f import tet_intersection_fractions
from solver.hyperparameter import select_hyperparameter
import solver.linearise as L
inv = pickle.load(open(sys.argv[1], "rb"))
fm, rec = inv.fwd_model, inv.rec_model
# as in a build: the dual model derived from the forward model, sharing its CEM system
base = fm.with_(coarse2fine=None)
inv = inv.with_(fwd_model=base.with_(coarse2fine=fm.coarse2fine))
clock = [(time.perf_counter(), time.process_time())]
def tick():
    clock.append((time.perf_counter(), time.process_time()))
c2f = tet_intersection_fractions(fm.nodes, fm.elems, rec.nodes, rec.elems); tick()
sp.save_npz(sys.argv[3], sp.csr_matrix(c2f))
sim = simulate_lungs(base); tick()
if hasattr(L, "prepare_linearisation"):
    L.prepare_linearisation(base, inv.jacobian_bkgnd)
tick()
lin = L.linearise(inv); tick()
lin.system("measurement"); tick()
hp = select_hyperparameter(inv, sim.vh, sim.vi, method=sys.argv[2]).hp; tick()
names = ["coarse2fine", "simulate lungs", "prepare (before c2f)", "linearise (Jacobian)",
         "measurement-space system", "scan"]
wall = [b[0] - a[0] for a, b in zip(clock, clock[1:])]
cpu = [b[1] - a[1] for a, b in zip(clock, clock[1:])]
print(json.dumps({"hp": hp, "wall": dict(zip(names, wall)), "cpu": dict(zip(names, cpu)),
                  "solver": __import__("solver").__file__}))
"""

#: The stages after the map is ready: the hyperparameter step of the build.
HP_STEP = ("linearise (Jacobian)", "measurement-space system", "scan")


def child(pythonpath: str | None, model: Path, method: str, c2f_out: Path) -> dict:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(model), method, str(c2f_out)],
        capture_output=True, text=True, env=env, check=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _max_relative(a: sp.csr_matrix, b: sp.csr_matrix) -> float:
    """Largest entry-wise ``|a - b| / |a|`` (inf where only one of them has an entry)."""
    a, b = sp.csr_matrix(a), sp.csr_matrix(b)
    a.sort_indices()
    b.sort_indices()
    if a.nnz != b.nnz or not (np.array_equal(a.indices, b.indices)
                              and np.array_equal(a.indptr, b.indptr)):  # fmt: skip
        return float("inf")
    return float(np.max(np.abs(a.data - b.data) / np.abs(a.data))) if a.nnz else 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=None, help="CT input (default: the phantom)")
    ap.add_argument("--preset", default=None, help="default: coarse for the phantom")
    ap.add_argument("--rev", default=BEFORE, help="older revision to compare with")
    ap.add_argument("--method", default="lcurve", choices=("lcurve", "gcv"))
    ap.add_argument("--model", type=Path, default=None, help="a pickled InverseModel to use")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        argv = ["build", str(args.ct) if args.ct else "--phantom", "--out", str(tmp / "b"),
                "--hyperparameter", "0.03"]  # fmt: skip
        # the phantom coarse unless told; a CT as bench_build_stages builds it
        argv += ["--preset", args.preset or "coarse"] if args.ct is None or args.preset else []
        argv += ["--ring-z", "0.40", "0.60"] if args.ct is not None else []
        t0 = time.perf_counter()
        if args.model is not None:  # an inverse model pickled before (no build)
            inv = pickle.loads(args.model.read_bytes())
        else:
            opts = options_from_args(build_parser().parse_args(argv))
            inv = build_models(args.ct, opts).inv_model
        name = "phantom" if args.ct is None else args.ct.name
        print(f"models ({name}, {args.preset or 'default'}) in {time.perf_counter() - t0:.1f} s: "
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
        runs, maps = {}, {}
        for label, path in ((f"before ({args.rev})", str(old_tree)), ("this tree", None)):
            before = load()
            maps[label] = tmp / f"c2f{len(maps)}.npz"
            runs[label] = child(path, model, args.method, maps[label])
            r = runs[label]
            print(f"{label}: {args.method} hp {r['hp']!r} ({before} -> {load()})")
            for name in r["wall"]:
                print(f"  {name:<26} {r['wall'][name]:7.2f} s wall {r['cpu'][name]:7.2f} s CPU")
            print(f"  {'hyperparameter step':<26} "
                  f"{sum(r['wall'][k] for k in HP_STEP):7.2f} s wall "
                  f"{sum(r['cpu'][k] for k in HP_STEP):7.2f} s CPU")  # fmt: skip
        worst = _max_relative(*(sp.load_npz(m) for m in maps.values()))
    (old, new) = runs.values()
    rel = abs(new["hp"] - old["hp"]) / abs(old["hp"])
    for what, keys in (("coarse2fine", ("coarse2fine",)), ("hyperparameter step", HP_STEP)):
        c_old, c_new = (sum(r["cpu"][k] for k in keys) for r in (old, new))
        print(f"{what}: CPU {c_old:.2f} -> {c_new:.2f} s ({c_new / c_old:.2f}x)")
    print(f"hp relative difference {rel:.1e}; coarse2fine max relative difference {worst:.1e}")
    return 0 if rel <= 1e-10 and worst <= 1e-12 else 1


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
