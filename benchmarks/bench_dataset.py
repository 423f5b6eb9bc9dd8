"""``thoraxmesh dataset`` on the LIDC model: samples/s per core, 1 vs 2 workers, an external
Dask scheduler, and a killed-then-resumed run against an uninterrupted one.

Run ``python benchmarks/bench_dataset.py`` (``--model DIR`` reuses a built model folder,
default ``/tmp/thoraxmesh_bench_dataset/lidc_model``, built from the LIDC CT at rings
0.40 / 0.60 if missing; ``--samples N`` per run, default 96; ``--out DIR`` for the stores).

Sections:

1. *model*: tets, nodes, electrodes, measurements.
2. *one sample, in process* (one BLAS thread; ``--sample-only`` stops after it): CPU ms
   of the system matrix, then per path (MKL PARDISO with its Schur complement when the
   ``pardiso`` extra is installed; CHOLMOD with the Schur block from half a solve; CHOLMOD
   with 32 full solves, as before the Schur path) the analysis, the numeric factorisation,
   the solve part and a whole sample, and the samples per CPU-second that follow;
   ``solver.forward`` for comparison; then the sample as the data set computes it
   (``ModelRunner.measure``, the backend it picked).
3. *LocalCluster, 1 and 2 workers*: wall samples/s, samples per worker CPU-second, the
   scaling 1 -> 2, and the two stores compared sample for sample.
4. *external cluster*: ``dask scheduler`` + ``dask worker`` processes started here (the
   workers with :func:`eidors_bridge.dataset.run.worker_environment`, the settings the
   LocalCluster's workers get), ``--scheduler ADDRESS``; the store compared with the
   LocalCluster one.
5. *resume*: ``thoraxmesh dataset`` killed (SIGKILL, its process group) once the manifest
   lists a chunk, then ``--resume``; compared sample for sample with the uninterrupted run.
6. *voxel grid* (``--grid``; ``--grid-only`` runs just the model and this section): CPU of
   the element-of-voxel table (once per model) and of sampling 8 samples onto it, and the
   compressed Zarr bytes per sample of ``sigma_grid`` next to ``sigma_fine``, for 32 and
   64 voxels per axis and 5 mm voxels.

The machine is shared: wall rates depend on the load (printed); the CPU-second rates
do much less.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import scipy.sparse as sp
import zarr
from _common import DATA_DIR, REPO, run_recorded
from distributed import Client

from eidors_bridge.dataset import DatasetOptions, make_dataset
from eidors_bridge.dataset.grid import parse_grid, voxel_grid
from eidors_bridge.dataset.run import worker_environment
from eidors_bridge.dataset.scenarios import choose_scenario, draw, sample_rng
from eidors_bridge.dataset.simulate import ModelRunner
from eidors_bridge.dataset.store import DatasetStoreError, open_store, read_manifest
from solver import pardiso
from solver.forward import cem_system, forward
from solver.linsolve import HAVE_CHOLMOD, analyze
from solver.measure import MeasurementSolver

_ARRAYS = ("sample", "vh", "vi", "vh_noisy", "vi_noisy", "sigma_fine", "sigma_coarse",
           "z_contact", "scenario", "params")  # fmt: skip


def _load() -> str:
    return os.getloadavg()[0].__format__(".1f")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _same(a: Path, b: Path) -> str:
    """'identical' or the first difference of two stores."""
    ra, rb = zarr.open_group(str(a), mode="r"), zarr.open_group(str(b), mode="r")
    for g in ra.group_keys():
        for k in _ARRAYS:
            if k not in ra[g]:
                continue
            x, y = ra[g][k][:], rb[g][k][:]
            if x.shape != y.shape or not np.array_equal(x, y):
                return f"DIFFERENT ({g}/{k})"
    return "identical"


def _model(path: Path) -> Path:
    if (path / "inv_model.mat").exists():
        return path
    ct = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"
    print(f"building {path} from {ct} ...", flush=True)
    cmd = [sys.executable, "-m", "eidors_bridge.cli", "-q", "build", str(ct), "--ring-z",
           "0.40", "0.60", "--no-figures", "--out", str(path)]  # fmt: skip
    subprocess.run(cmd, check=True, env=_env(), cwd=REPO)
    return path


def _cpu_ms(fn, items) -> float:
    """Mean CPU milliseconds of ``fn(item)`` over ``items``."""
    t = time.process_time()
    for x in items:
        fn(x)
    return 1e3 * (time.process_time() - t) / len(items)


def _per_sample(model: Path, n: int = 8) -> None:
    r = ModelRunner(model)
    fwd = r.fwd
    sys_ = cem_system(fwd)
    k = sys_.n_cem
    sigmas = [r.anatomy.reference * np.exp(0.1 * sample_rng(0, i).standard_normal(fwd.n_elems))
              for i in range(n)]  # fmt: skip
    t_mat = _cpu_ms(sys_.matrix, sigmas)
    mats = [sys_.matrix(s) for s in sigmas]
    print(f"system matrix {t_mat:.1f} ms CPU; dataset backend: {r.solver.backend}"
          + (f" ({pardiso.mkl_version()})" if r.solver.backend == "pardiso" else ""))  # fmt: skip
    print("\n| path | analysis s | factor(+Schur) ms | solve ms | whole sample ms | per CPU-s |")
    print("|---|---|---|---|---|---|")
    rows = []
    if pardiso.available():
        t = time.process_time()
        u0 = sp.triu(mats[0], format="csr")
        u0.sort_indices()
        ps = pardiso.PardisoSystem(u0.indptr, u0.indices, schur=k)
        t_an = time.process_time() - t
        data = []
        for a in mats:
            u = sp.triu(a, format="csr")
            u.sort_indices()
            data.append(u.data)
        schurs = [ps.factorize(d) for d in data[:1]]
        t_fac = _cpu_ms(ps.factorize, data)
        t_z = _cpu_ms(lambda s: np.linalg.inv(s), schurs * n)
        rows.append(("PARDISO, Schur complement (no solve)", t_an, t_fac, t_z, "pardiso"))
    if HAVE_CHOLMOD:
        t = time.process_time()
        sym = analyze(mats[0], ordering="metis")
        t_an = time.process_time() - t
        t_fac = _cpu_ms(sym.factorize, mats)
        chol = sym.factorize(mats[0]).cholesky
        e = np.zeros((mats[0].shape[0], k))
        e[-k + np.arange(k), np.arange(k)] = 1.0
        pe = np.asfortranarray(chol.apply_P(e))
        t_half = _cpu_ms(lambda _: chol.solve_L(pe, use_LDLt_decomposition=False), range(n))
        rows.append(("CHOLMOD, Schur as Y^T Y, Y = L^-1 P E", t_an, t_fac, t_half, "cholmod"))
        f = sym.factorize(mats[0])
        rhs = sys_.rhs(fwd.stim_matrix)
        t_sol = _cpu_ms(f.solve, [rhs] * n)
        rows.append((f"CHOLMOD, {rhs.shape[1]} full solves (no Schur)", t_an, t_fac, t_sol, None))
    for label, t_an, t_fac, t_sol, backend in rows:
        if backend is not None:
            ms = MeasurementSolver(fwd, backend=backend)
            w = _cpu_ms(ms.measure, sigmas)
            whole = f"{w:.1f} | {1e3 / w:.1f}"
        else:
            w = t_mat + t_fac + t_sol
            whole = f"({w:.1f}) | ({1e3 / w:.1f})"
        print(f"| {label} | {t_an:.2f} | {t_fac:.1f} | {t_sol:.1f} | {whole} |")
    forward(fwd, sigmas[0])  # forward's own cache: its analysis (PARDISO's with MKL)
    forward(fwd, sigmas[1])
    w = _cpu_ms(lambda s: forward(fwd, s).meas, sigmas)
    how = "its analysis kept" if pardiso.available() else "CHOLMOD"
    print(f"| solver.forward(...).meas ({how}) | | | | {w:.1f} | {1e3 / w:.1f} |")
    print("(in brackets: matrix + factor + solves, the sum of the columns)")
    w = time.perf_counter()
    c = time.process_time()
    for s in sigmas:
        r.measure(s)
    t_all = 1e3 * (time.process_time() - c) / n
    wall = 1e3 * (time.perf_counter() - w) / n
    print(f"\nwhole sample (ModelRunner.measure, {r.solver.backend}) {t_all:.1f} ms CPU, "
          f"{wall:.1f} ms wall (load {_load()})")  # fmt: skip
    print(f"=> {1e3 / t_all:.1f} samples per CPU-second (one core)")


def _cluster_run(model: Path, out: Path, opts: DatasetOptions, **kw) -> object:
    shutil.rmtree(out, ignore_errors=True)
    res = make_dataset([model], out, opts, stream=None, **kw)
    per_cpu = res.samples_written / res.cpu_seconds
    print(f"  {res.workers} workers: {res.samples_written} samples in {res.seconds:.1f} s = "
          f"{res.samples_per_second:.2f} samples/s wall, {per_cpu:.1f} samples per worker "
          f"CPU-second (load {_load()})")  # fmt: skip
    return res


def _external(model: Path, out: Path, opts: DatasetOptions, ref: Path) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench_dataset_sched_"))
    sched_file = tmp / "scheduler.json"
    env = _env()
    procs = []
    try:
        procs.append(subprocess.Popen(
            ["dask", "scheduler", "--scheduler-file", str(sched_file), "--port", "0",
             "--dashboard-address", ":0"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp,
        ))  # fmt: skip
        for _ in range(600):
            if sched_file.exists():
                break
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        # the workers get the settings the LocalCluster's have (quiet event loop)
        procs.append(subprocess.Popen(
            ["dask", "worker", "--scheduler-file", str(sched_file), "--nworkers", "2",
             "--nthreads", "1", "--no-dashboard"],
            env={**env, **worker_environment()}, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, cwd=tmp,
        ))  # fmt: skip
        with Client(address) as c:
            c.wait_for_workers(2, timeout=300)
        print(f"  scheduler {address} (dask scheduler + dask worker --nworkers 2)")
        _cluster_run(model, out, opts, scheduler=address)
        print(f"  store vs LocalCluster 1 worker: {_same(out, ref)}")
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        shutil.rmtree(tmp, ignore_errors=True)


def _resume(model: Path, out: Path, opts: DatasetOptions, ref: Path) -> None:
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "eidors_bridge.cli", "-q", "dataset", str(model),
           "--samples", str(opts.samples), "--seed", str(opts.seed), "--chunk", str(opts.chunk),
           "--snr", str(opts.snr_db), "--workers", "2", "--out", str(out)]  # fmt: skip
    p = subprocess.Popen(cmd, env=_env(), cwd=REPO, start_new_session=True)
    killed_at = None
    while p.poll() is None:
        try:
            done = read_manifest(out)["done"]
        except DatasetStoreError:  # not written yet
            done = {}
        n = sum(len(v) for v in done.values())
        if n >= 1:
            os.killpg(p.pid, signal.SIGKILL)  # the run and its worker processes
            killed_at = n
            break
        time.sleep(0.2)
    p.wait()
    if killed_at is None:
        print("  the run finished before it could be killed; use more --samples")
        return
    print(f"  killed (SIGKILL) with {killed_at} chunk(s) in the manifest")
    t = time.perf_counter()
    r = subprocess.run([*cmd, "--resume"], env=_env(), cwd=REPO, capture_output=True,
                       text=True, check=False)  # fmt: skip
    print(f"  --resume: exit {r.returncode} in {time.perf_counter() - t:.1f} s; {r.stdout.strip()}")
    m = read_manifest(out)
    print(f"  manifest complete: {m['complete']}, chunks {sum(len(v) for v in m['done'].values())}")
    print(f"  resumed store vs uninterrupted: {_same(out, ref)}")


def _zarr_bytes(folder: Path, name: str, data: np.ndarray, chunk: int) -> int:
    """Compressed bytes of ``data`` stored as the dataset stores it (chunks of samples)."""
    with open_store(folder, "zarr", create=True) as st:
        st.create("g", name, data, chunks=(chunk, *data.shape[1:]), dims=("sample",) * data.ndim)
    return sum(f.stat().st_size for f in (folder / "g" / name).iterdir() if f.name[0] != ".")


def _grid_section(r: ModelRunner, n: int = 8) -> None:
    """Cost of --grid on this model: the table, the sampling, the bytes."""
    names = tuple(sorted(s for s in ("breathing", "atelectasis", "pneumothorax", "random")))
    sigma = np.array([
        draw(choose_scenario(rng, names), r.anatomy, rng).sigma
        for rng in (sample_rng(1, i) for i in range(n))
    ])  # fmt: skip
    tmp = Path(tempfile.mkdtemp(prefix="bench_dataset_grid_"))
    try:
        fine = _zarr_bytes(tmp / "fine", "sigma_fine", sigma, n)
        print(f"  sigma_fine: {fine / n / 1e3:.1f} kB per sample compressed "
              f"({sigma.shape[1]:,} values)")  # fmt: skip
        for text in ("32", "64", "5mm"):
            t = time.process_time()
            grid = voxel_grid(r.fwd.nodes, r.fwd.elems, parse_grid(text))
            t_table = time.process_time() - t
            t = time.process_time()
            values = grid.sample(sigma)
            t_sample = 1e3 * (time.process_time() - t) / n
            size = _zarr_bytes(tmp / f"grid_{text}", "sigma_grid", values, n)
            nx, ny, nz = grid.shape
            print(f"  --grid {text:>4}: {nx} x {ny} x {nz} voxels, "
                  f"{100 * grid.inside.mean():.0f} % inside; table {t_table:.2f} s CPU once per "
                  f"model, {t_sample:.2f} ms CPU per sample; {size / n / 1e3:.1f} kB per sample "
                  f"compressed (load {_load()})")  # fmt: skip
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=Path("/tmp/thoraxmesh_bench_dataset/lidc_model"))
    ap.add_argument("--samples", type=int, default=96)
    ap.add_argument("--out", type=Path, default=Path("/tmp/thoraxmesh_bench_dataset"))
    ap.add_argument("--sample-only", action="store_true",
                    help="only the model and the in-process one-sample sections")  # fmt: skip
    ap.add_argument("--grid-only", action="store_true",
                    help="only the model and the voxel-grid section")  # fmt: skip
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    model = _model(args.model)
    r = ModelRunner(model)
    print("## model")
    print(f"{r.fwd.n_elems:,} tets, {r.fwd.n_nodes:,} nodes, {r.fwd.n_elec} electrodes, "
          f"{r.vh.size} measurements, coarse {r.n_coarse:,} tets")  # fmt: skip
    print(f"{os.cpu_count()} cores, load {_load()}")
    if args.grid_only:
        print("\n## voxel grid (--grid)")
        _grid_section(r)
        return 0
    print("\n## one sample, in process")
    _per_sample(model)
    if args.sample_only:
        return 0
    opts = DatasetOptions(samples=args.samples, seed=1, chunk=8, snr_db=50.0)
    print(f"\n## LocalCluster ({args.samples} samples, chunk 8, all scenarios, SNR 50 dB)")
    one = _cluster_run(model, args.out / "w1", opts, workers=1)
    two = _cluster_run(model, args.out / "w2", opts, workers=2)
    print(f"  scaling 1 -> 2 workers: {two.samples_per_second / one.samples_per_second:.2f}x "
          "wall")  # fmt: skip
    print(f"  2-worker store vs 1-worker store: {_same(args.out / 'w2', args.out / 'w1')}")
    print("\n## external cluster")
    _external(model, args.out / "ext", opts, args.out / "w1")
    print("\n## killed and resumed")
    _resume(model, args.out / "resumed", opts, args.out / "w1")
    print("\n## voxel grid (--grid)")
    _grid_section(r)
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
