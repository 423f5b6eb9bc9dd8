"""Solver benchmarks on the EIDORS extruded thorax model, side by side with EIDORS.

Run ``python benchmarks/bench_solver.py`` (add ``--no-eidors`` to skip Octave, ``--big``
for the 1 M-tetrahedron forward solve and Jacobian, ``--big-only`` for just that,
``--model DIR`` [``--model-only``] for cold/warm forward on a ``thoraxmesh build`` folder
such as the LIDC model, ``--forward-only`` for just the thorax's cold/warm forward, its
stages and EIDORS's ``fwd_solve`` in the same run, ~1 minute; ``--orderings`` for the
fill-reducing orderings alone: time, factor entries and flops, factorisation time).

Reported: sizes, the best of ``--repeat`` wall-clock times for warm calls (the model's
conductivity-independent structure and symbolic factorisation already built) and for the
first, cold call on a fresh model object (best over ``--repeat`` fresh objects); EIDORS
times are measured in the same run with ``eidors_cache('off')``, so every EIDORS call
pays its full set-up.  The forward solve is also compared with CHOLMOD alone on the same
system matrix (numeric factorisation + 32 solves with the analysis reused, and AMD
analysis + factorisation + solves), the floor for warm and cold calls.
BLAS runs single-threaded on both sides unless ``--threads N`` (the machine is shared).
The 1 M-tetrahedron case meshes a cylinder with TetGen (cached in the temp folder) and
reports time, the numpy peak (tracemalloc) and the process's maximum RSS per stage.
EIDORS's ``mk_approx_c2f`` is not rerun: it took 663 s on this machine and the exact
mapping crashes under Octave.
"""

from __future__ import annotations

import argparse
import copy
import itertools
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

# Single-threaded BLAS unless asked otherwise (--threads): other jobs share this machine,
# and OpenBLAS threads competing for busy cores slow small and medium products down 2-3x.
# Must be set before numpy is imported; the Octave run inherits it.
_n = sys.argv[sys.argv.index("--threads") + 1] if "--threads" in sys.argv else "1"
os.environ.setdefault("OPENBLAS_NUM_THREADS", _n)
os.environ.setdefault("OMP_NUM_THREADS", _n)

import numpy as np  # noqa: E402
import scipy.io as sio  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from _common import DATA_DIR as DATA  # noqa: E402
from _common import run_recorded  # noqa: E402

from eidors_bridge.mat.matfile import read_inverse_model, read_mat  # noqa: E402
from solver import (  # noqa: E402
    Electrode,
    ForwardModel,
    InverseModel,
    coarse2fine,
    forward,
    jacobian,
    mk_stim_patterns,
    pardiso,
    reconstruct,
    reconstruction_matrix,
)
from solver.assembly import StiffnessPattern, elem_volumes  # noqa: E402
from solver.cem import CemSystem  # noqa: E402
from solver.forward import (  # noqa: E402
    FILL_ORDER_KEY,
    cem_system,
    cem_transfer_impedance,
    stored_ordering,
    with_fill_order,
)
from solver.linsolve import HAVE_CHOLMOD, analyze, fill_ordering  # noqa: E402
from solver.ordering import geometric_nested_dissection, pattern_edges  # noqa: E402

THORAX = DATA / "eidors" / "eidors_extruded_thorax_reference.mat"
EIDORS_C2F_SECONDS = 663.0  # mk_approx_c2f, 58,474 x 8,196, measured once on this machine


def best(fn, repeat):
    """(best wall time, last result) over ``repeat`` calls."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def best_cpu(fn, repeat):
    """Best process CPU time over ``repeat`` calls: what a busy shared machine inflates
    least (every timed step here runs on one thread)."""
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return min(times)


def load_thorax():
    v = read_mat(THORAX)
    fwd, coarse = v["fwd_model"], v["coarse_model"]
    regions = list(fwd.regions.values())
    lungs = np.concatenate(regions[1:3])
    return fwd, coarse, lungs, sp.csr_matrix(v["c2f_approx"]), v["ref"]


def fresh(model: ForwardModel, **changes) -> ForwardModel:
    """A new model object that shares nothing cached with ``model``.

    ``solver.forward`` shares one CEM system (and its kept factorisations) between models
    derived by ``with_`` with the same electrode objects, so a fresh model gets copies of
    its electrodes: a cold solve then pays for the whole set-up, as EIDORS with its cache
    off does.
    """
    electrodes = tuple(copy.copy(e) for e in model.electrodes)
    return model.with_(electrodes=electrodes, **changes)


def foreign(model: ForwardModel) -> ForwardModel:
    """``model`` without a stored fill-reducing ordering (as a mesh from elsewhere)."""
    return fresh(model, extra={k: v for k, v in model.extra.items() if k != FILL_ORDER_KEY})


def varied(value, step: float = 1e-9):
    """``value`` times 1, 1 + step, 1 + 2 step, ... on each call: a repeated "warm" solve
    then factorises a new matrix each time instead of reusing the factorisation that
    ``solver.forward`` keeps for a conductivity it has seen (EIDORS's cache is off)."""
    counter = itertools.count()
    return lambda: value * (1.0 + step * next(counter))


# --- EIDORS ---------------------------------------------------------------------------

_EIDORS = r"""
run('{startup}'); eidors_cache('off');
load('{src}');
fmdl = fwd_model;
img = mk_image(fmdl, 1);
img.elem_data([fmdl.mat_idx{{2}}; fmdl.mat_idx{{3}}]) = 0.3;
vh = fwd_solve(mk_image(fmdl, 1));
t = zeros(1, {rep});
tc = zeros(1, {rep});
for k = 1:{rep}; c0 = cputime; tic; vi = fwd_solve(img); t(k) = toc; tc(k) = cputime - c0; end;
t_fwd = min(t); t_fwd_cpu = min(tc);
dual = fmdl; dual.coarse2fine = c2f_approx;
imgd = mk_image(dual, ones(size(c2f_approx, 2), 1));
for k = 1:{rep}; tic; J = calc_jacobian(imgd); t(k) = toc; end; t_jac = min(t);
imdl = eidors_obj('inv_model', 'bench');
imdl.fwd_model = dual; imdl.solve = 'inv_solve_diff_GN_one_step';
imdl.reconst_type = 'difference'; imdl.hyperparameter.value = 0.03;
imdl.RtR_prior = 'prior_noser'; imdl.jacobian_bkgnd.value = 1;
for k = 1:{rep}; tic; rec = inv_solve(imdl, vh, vi); t(k) = toc; end; t_gn = min(t);
rec = rec.elem_data; vi = vi.meas; vh = vh.meas;
save('-v7', '{out}', 't_fwd', 't_fwd_cpu', 't_jac', 't_gn', 'J', 'rec', 'vi', 'vh');
"""


# the same forward solves alone (--forward-only)
_EIDORS_FWD = _EIDORS.split("dual = fmdl;")[0] + "save('-v7', '{out}', 't_fwd', 't_fwd_cpu');\n"


def eidors_dir() -> Path | None:
    for d in (os.environ.get("EIDORS_DIR"), "~/eidors/eidors", "/opt/eidors/eidors"):
        if d and (Path(d).expanduser() / "startup.m").exists():
            return Path(d).expanduser()
    return None


def run_eidors(repeat: int, forward_only: bool = False) -> dict | None:
    edir = eidors_dir()
    exe = os.environ.get("OCTAVE_EXECUTABLE") or shutil.which("octave-cli")
    if edir is None or exe is None:
        print("EIDORS or octave-cli not found: EIDORS column skipped")
        return None
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "eidors_times.mat"
        script = Path(tmp) / "bench.m"
        template = _EIDORS_FWD if forward_only else _EIDORS
        script.write_text(
            template.format(startup=edir / "startup.m", src=THORAX, out=out, rep=repeat)
        )
        t0 = time.perf_counter()
        subprocess.run([exe, "--no-gui", "--quiet", str(script)], capture_output=True, timeout=3600)
        print(f"(EIDORS run took {time.perf_counter() - t0:.0f} s)")
        if not out.exists():
            print("EIDORS run failed: EIDORS column skipped")
            return None
        r = sio.loadmat(out)
    return {k: (float(r[k].ravel()[0]) if k.startswith("t_") else r[k]) for k in r if k[0] != "_"}


# --- thorax benchmarks ----------------------------------------------------------------


def cholmod_reference(fwd: ForwardModel, sig: np.ndarray, repeat: int) -> dict | None:
    """CHOLMOD's own time on the forward's system matrix: what the solver cannot beat."""
    if not HAVE_CHOLMOD:
        print("scikit-sparse missing: no CHOLMOD reference")
        return None
    sys_ = cem_system(fwd)
    a = sys_.matrix(sig)
    b = sys_.rhs(fwd.stim_matrix)
    sym = analyze(a, ordering="metis")
    t_fs, _ = best(lambda: sym.factorize(a).solve(b), repeat)
    t_cold, _ = best(lambda: analyze(a, ordering="amd").factorize(a).solve(b), repeat)
    return {"n": a.shape[0], "fs": t_fs, "cold": t_cold}


def cold_breakdown(fwd: ForwardModel, sig: np.ndarray, repeat: int) -> None:
    """Where a cold forward's time goes, stage by stage (best of ``repeat`` each)."""
    t_model, m = best(lambda: fresh(fwd), repeat)
    t_grad, _ = best(lambda: StiffnessPattern.build(fwd.nodes, fwd.elems, csr=False), repeat)
    t_sys, sys_ = best(lambda: CemSystem.build(m), repeat)
    t_mat, a = best(lambda: sys_.matrix(sig), repeat)
    b = sys_.rhs(m.stim_matrix)
    t_amd, sym = best(lambda: analyze(a, ordering="amd"), repeat)
    t_num, f = best(lambda: sym.factorize(a), repeat)
    k = sys_.n_cem
    t_el, v_el = best(lambda: cem_transfer_impedance(f, k) @ m.stim_matrix, repeat)
    t_meas, _ = best(lambda: sys_.v2meas @ v_el.reshape(-1, order="F"), repeat)
    t_sol, _ = best(lambda: sys_.expand(f.solve(b)), repeat)
    stages = (
        ("model copy + checks", t_model),
        (f"CEM system (of which gradients + local matrices {t_grad:.4f})", t_sys),
        ("matrix", t_mat),
        ("CHOLMOD AMD analysis", t_amd),
        ("numeric factor", t_num),
        (f"electrode voltages ((A^-1)_EE, {k} half solves)", t_el),
        ("measurements", t_meas),
    )
    print(
        "cold forward by stage without MKL (CHOLMOD) (s): "
        + ", ".join(f"{name} {t:.4f}" for name, t in stages)
        + f"; sum {sum(t for _, t in stages):.4f}"
    )
    print(
        f"  not in forward(...).meas: node voltages ({b.shape[1]} full solves, made when "
        f"ForwardResult.node_voltages is first read) {t_sol:.4f}"
    )
    if pardiso.available():
        pardiso_stages(fwd, sig, repeat, sys_)


def pardiso_stages(fwd: ForwardModel, sig: np.ndarray, repeat: int, sys_: CemSystem) -> None:
    """The first forward's stages with MKL PARDISO, on a foreign mesh and a built model.

    The analysis runs in a thread from the moment the pattern is known, beside the rest of
    the set-up (whose element matrices a helper thread computes from the start, as
    ``forward`` does), so the critical path is pattern + max(analysis, rest) + factor
    (+ block).
    """
    wall_p, wall_r, mark = [], [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        CemSystem.build(
            fresh(fwd), on_pattern=lambda *_a: mark.append(time.perf_counter()), background=True
        )
        t1 = time.perf_counter()
        wall_p.append(mark[-1] - t0)
        wall_r.append(t1 - mark[-1])
    t_val, upper = best(lambda: sys_.upper_data(sig), repeat)
    t_pat, t_rest = min(wall_p), min(wall_r) + t_val
    ia, ja, k = sys_.upper_indptr, sys_.upper_indices, sys_.n_cem
    t_pa, ps = best(lambda: pardiso.PardisoSystem(ia, ja, schur=k), repeat)
    t_pf, _ = best(lambda: ps.factorize(upper), repeat)
    mo = fwd if FILL_ORDER_KEY in fwd.extra else with_fill_order(fwd)
    perm = stored_ordering(mo)
    n = sys_.n_reduced
    e = np.zeros((n, k), order="F")
    e[n - k + np.arange(k), np.arange(k)] = 1.0
    t_oa, po = best(lambda: pardiso.PardisoSystem(ia, ja, perm=perm), repeat)
    t_of, _ = best(lambda: po.factorize(upper), repeat)
    t_ol, _ = best(lambda: po.solve_lower(e), repeat)
    crit = t_pat + max(t_pa, t_rest) + t_pf
    crit_o = t_pat + max(t_oa, t_rest) + t_of + t_ol
    print("  first forward with MKL PARDISO, stages (s, best of each):")
    print("  | stage | foreign mesh | built model (stored ordering) |")
    print("  |---|---|---|")
    for name, x, y in (
        ("CEM pattern (before the analysis can start)", t_pat, t_pat),
        ("rest of the set-up + matrix values (element matrices in a helper thread)", t_rest,
         t_rest),
        ("PARDISO analysis (in a thread)", t_pa, t_oa),
        (f"factorisation (foreign: with the {k} x {k} Schur complement)", t_pf, t_of),
        (f"electrode block ({k} forward half solves)", None, t_ol),
        ("critical path: pattern + max(analysis, rest) + factor + block", crit, crit_o),
        ("all stages one after the other", t_pat + t_rest + t_pa + t_pf,
         t_pat + t_rest + t_oa + t_of + t_ol),
    ):  # fmt: skip
        print(f"  | {name} | {'-' if x is None else f'{x:.4f}'} | {y:.4f} |")
    print(f"  factor entries: {ps.factor_nnz:,} (PARDISO's METIS), {po.factor_nnz:,} (stored)")


def bench_thorax(repeat: int, with_eidors: bool, forward_only: bool = False) -> None:
    fwd, coarse, lungs, c2f_approx, ref = load_thorax()
    sig = np.ones(fwd.n_elems)
    sig[lungs] = 0.3
    print(f"BLAS threads: {os.environ.get('OPENBLAS_NUM_THREADS')}")
    print("load average at start (1, 5, 15 min): {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()))
    print(
        f"extruded thorax: {fwd.n_nodes} nodes, {fwd.n_elems} tets, {fwd.n_elec} electrodes, "
        f"{len(fwd.stimulation)} patterns, {fwd.n_meas} measurements; coarse "
        f"{coarse.n_nodes} nodes, {coarse.n_elems} tets"
    )
    rows = []

    # forward: cold = the first call on a fresh model object (best of `repeat` objects),
    # warm = later calls on one object
    cold, _ = best(lambda: forward(fresh(fwd), sig), repeat)
    cold_nodes, _ = best(lambda: forward(fresh(fwd), sig, node_voltages=True), repeat)
    t_order, fwd_o = best(lambda: with_fill_order(fwd), 1)
    cold_o, r_o = best(lambda: forward(fresh(fwd_o), sig), repeat)
    r = forward(fresh(fwd), sig)
    next_sig = varied(sig)
    forward(fwd, next_sig())
    warm, _ = best(lambda: forward(fwd, next_sig()), repeat)
    err = np.max(np.abs(r.meas - ref["vi"].ravel())) / np.max(np.abs(ref["vi"]))
    err_o = np.max(np.abs(r_o.meas - ref["vi"].ravel())) / np.max(np.abs(ref["vi"]))
    print(
        f"cold forward {cold:.3f} s (measurements; node voltages solved when read), "
        f"{cold_nodes:.3f} s with them (node_voltages=True); with a stored fill-reducing "
        f"ordering (as a built model carries; computing it took {t_order:.3f} s) {cold_o:.3f} s"
    )
    cpu_cold = best_cpu(lambda: forward(fresh(fwd), sig), repeat)
    cpu_cold_o = best_cpu(lambda: forward(fresh(fwd_o), sig), repeat)
    print(
        f"cold forward CPU time (s): {cpu_cold:.3f} without, {cpu_cold_o:.3f} with the stored "
        "ordering"
    )
    rows.append(("forward, 32 patterns", warm, cold, "t_fwd", f"vi rel err {err:.1e}"))
    rows.append(
        ("forward, stored ordering (built model)", warm, cold_o, "t_fwd", f"vi rel err {err_o:.1e}")
    )
    chol = cholmod_reference(fwd, sig, repeat)
    cold_breakdown(fwd, sig, repeat)
    if forward_only:
        eid = run_eidors(max(1, min(repeat, 2)), forward_only=True) if with_eidors else None
        forward_summary(warm, cold, cold_nodes, err, chol, eid, cold_o)
        if eid is not None and "t_fwd_cpu" in eid:
            e = eid["t_fwd_cpu"]
            print(
                f"by CPU time (load-robust): EIDORS fwd_solve {e:.3f} s, cold {e / cpu_cold:.1f}x,"
                f" with the stored ordering {e / cpu_cold_o:.1f}x"
            )
        return

    # coarse2fine
    t_c2f, c2f = best(lambda: coarse2fine(fwd, coarse), repeat)
    vf, vc = elem_volumes(fwd.nodes, fwd.elems), elem_volumes(coarse.nodes, coarse.elems)
    col = np.max(np.abs(c2f.T @ vf - vc) / vc)
    rows.append(("coarse2fine 58k -> 8k (exact)", t_c2f, t_c2f, None, f"col-sum rel err {col:.1e}"))

    # Jacobian on the dual model
    dual = fwd.with_(coarse2fine=c2f)
    t0 = time.perf_counter()
    jacobian(fresh(fwd, coarse2fine=c2f), 1.0)
    cold = time.perf_counter() - t0
    next_bkgnd = varied(1.0)
    warm, jd = best(lambda: jacobian(dual, next_bkgnd()), repeat)
    rows.append((f"Jacobian {jd.shape[0]} x {jd.shape[1]} (dual)", warm, cold, "t_jac", ""))

    # one-step GN including the Jacobian (NOSER, hp 0.03)
    vh = forward(fwd, 1.0).meas
    vi = r.meas

    def gn(model, bkgnd=1.0):
        imdl = InverseModel(model, hyperparameter=0.03, prior="noser", jacobian_bkgnd=bkgnd)
        return reconstruct(imdl, vh, vi)

    t0 = time.perf_counter()
    gn(fresh(fwd, coarse2fine=c2f))
    cold = time.perf_counter() - t0
    warm, _x = best(lambda: gn(dual, next_bkgnd()), repeat)
    rows.append(
        ("one-step GN incl. Jacobian (NOSER)", warm, cold, "t_gn", "measurement-space form")
    )

    # frames per second from the precomputed matrix
    imdl = InverseModel(dual, hyperparameter=0.03, prior="noser")
    t_rm, rm = best(lambda: reconstruction_matrix(imdl), repeat)
    rm32 = rm.astype(np.float32)
    rng = np.random.default_rng(0)
    frames = vh[:, None] + 1e-3 * rng.standard_normal((vh.size, 2000))
    dv = frames - vh[:, None]
    t_b64, x64 = best(lambda: rm.solve(dv), repeat)
    t_b32, x32 = best(lambda: rm32.solve(dv), repeat)
    err32 = np.max(np.abs(x32 - x64)) / np.max(np.abs(x64))
    t_one, _ = best(lambda: [rm.solve(dv[:, 0]) for _ in range(200)], repeat)
    t_one32, _ = best(lambda: [rm32.solve(dv[:, 0]) for _ in range(200)], repeat)

    eid = run_eidors(max(1, min(repeat, 2))) if with_eidors else None
    print()
    print(
        f"{'benchmark':40s} {'warm s':>9s} {'cold s':>9s} {'EIDORS s':>9s}"
        f" {'x warm':>8s} {'x cold':>8s}"
    )
    for name, w, c, key, note in rows:
        e = EIDORS_C2F_SECONDS if key is None and "coarse2fine" in name else None
        if eid is not None and key is not None:
            e = eid[key]
        es = f"{e:9.3f}" if e is not None else f"{'-':>9s}"
        xw = f"{e / w:8.1f}" if e is not None else f"{'-':>8s}"
        xc = f"{e / c:8.1f}" if e is not None else f"{'-':>8s}"
        print(f"{name:40s} {w:9.3f} {c:9.3f} {es} {xw} {xc}  {note}")
    print(
        f"reconstruction matrix (factored {rm.f1.shape} x {rm.f2.shape}) built in {t_rm:.3f} s "
        f"(after the Jacobian); frames/s in batches of 2000: {2000 / t_b64:,.0f} (float64), "
        f"{2000 / t_b32:,.0f} (float32, rel. diff {err32:.1e}); one frame at a time: "
        f"{200 / t_one:,.0f} (float64), {200 / t_one32:,.0f} (float32)"
    )
    if eid is not None:
        # the same mapping as EIDORS, to compare results rather than times
        dual_a = fwd.with_(coarse2fine=c2f_approx)
        ja = jacobian(dual_a, 1.0)
        rel_j = np.max(np.abs(ja - eid["J"])) / np.max(np.abs(eid["J"]))
        xa = reconstruct(
            InverseModel(dual_a, hyperparameter=0.03, prior="noser"),
            eid["vh"].ravel(),
            eid["vi"].ravel(),
        )
        rec = eid["rec"].ravel()
        rel_x = np.max(np.abs(xa - rec)) / np.max(np.abs(rec))
        print(
            f"agreement with EIDORS on its own c2f: Jacobian {rel_j:.1e}, "
            f"one-step GN image {rel_x:.1e}"
        )
    print(f"EIDORS mk_approx_c2f (not rerun): {EIDORS_C2F_SECONDS:.0f} s")
    print("load average at the end (1, 5, 15 min): {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()))
    fw, fc = rows[0][1], rows[0][2]
    fcn = cold_nodes
    if chol is not None:
        print(
            f"forward vs CHOLMOD alone on the same matrix ({chol['n']} unknowns, 32 RHS): "
            f"numeric factor + solve {chol['fs']:.3f} s (METIS analysis reused; warm forward "
            f"= {fw / chol['fs']:.2f}x that), AMD analysis + factor + solve "
            f"{chol['cold']:.3f} s (cold forward = {fc / chol['cold']:.2f}x that)"
        )
    if eid is not None:
        e = eid["t_fwd"]
        print(
            f"forward vs EIDORS fwd_solve ({e:.3f} s) in this run: cold {e / fc:.1f}x "
            f"(goal >= 10x; {e / fcn:.1f}x with node_voltages=True; {e / cold_o:.1f}x with the "
            f"stored ordering of a built model), warm "
            f"{e / fw:.1f}x (goal >= 20x or within 1.3x of CHOLMOD)"
        )
        if "t_fwd_cpu" in eid:
            e = eid["t_fwd_cpu"]
            print(
                f"by CPU time (load-robust): EIDORS fwd_solve {e:.3f} s, cold {e / cpu_cold:.1f}x,"
                f" with the stored ordering {e / cpu_cold_o:.1f}x"
            )


# --- fill-reducing orderings (--orderings) ---------------------------------------------


def _mflop(ps: pardiso.PardisoSystem) -> str:
    return f"{ps.factor_mflop:,}" if ps.factor_mflop >= 0 else "-"


def bench_orderings(name: str, fwd: ForwardModel, repeat: int) -> None:
    """Ordering time, fill and factorisation time per fill-reducing ordering of the node
    block (electrode unknowns last), each handed to MKL PARDISO as a user ordering; and
    PARDISO's own METIS analysis with the Schur complement (what a foreign mesh's first
    forward uses).  Best wall and CPU time of ``repeat`` calls each (single-threaded)."""
    if not pardiso.available():
        print("MKL PARDISO not installed: no ordering comparison")
        return
    sys_ = cem_system(fresh(fwd))
    ia, ja, k = sys_.upper_indptr, sys_.upper_indices, sys_.n_cem
    n_red = sys_.n_reduced
    n_free = n_red - k
    data = np.ascontiguousarray(sys_.upper_data(np.ones(fwd.n_elems)).real)
    lo, hi = pattern_edges(ia, ja, n_free)
    coords = fwd.nodes[sys_.keep[:n_free]]
    nodes = sp.csc_matrix(
        (np.ones(2 * lo.size), (np.concatenate([lo, hi]), np.concatenate([hi, lo]))),
        shape=(n_free, n_free),
    ) + sp.identity(n_free, format="csc")
    print(
        f"\nfill-reducing orderings on {name} ({n_free} free nodes, {k} electrode unknowns last):"
    )
    print(
        "| ordering | ordering s (wall / CPU) | PARDISO analysis s | factor entries | "
        "factor Mflop | factorisation s (wall / CPU) |"
    )
    print("|---|---|---|---|---|---|")
    t_a, ps = best(lambda: pardiso.PardisoSystem(ia, ja, schur=k), repeat)
    c_a = best_cpu(lambda: pardiso.PardisoSystem(ia, ja, schur=k), repeat)
    t_f, _ = best(lambda: ps.factorize(data), repeat)
    c_f = best_cpu(lambda: ps.factorize(data), repeat)
    print(
        f"| MKL's METIS inside the analysis (+ Schur complement) | - | {t_a:.4f} / {c_a:.4f} | "
        f"{ps.factor_nnz:,} | {_mflop(ps)} | {t_f:.4f} / {c_f:.4f} |"
    )
    methods = [("geometric nested dissection (solver.ordering)",
                lambda: geometric_nested_dissection(coords, lo, hi))]  # fmt: skip
    if HAVE_CHOLMOD:
        methods += [
            (f"CHOLMOD {o}", lambda o=o: fill_ordering(nodes, ordering=o))
            for o in ("amd", "metis", "nesdis")
        ]
        whole = sys_.matrix(np.ones(fwd.n_elems))

        def from_whole_system() -> np.ndarray:
            p = analyze(whole, ordering="metis").permutation
            return p[p < n_free]

        # what fill_order stores: the analysis is the one the first factorisation reuses
        methods.append(
            ("CHOLMOD METIS analysis of the whole system (fill_order)", from_whole_system)
        )
    for label, order_fn in methods:
        t_o, order = best(order_fn, repeat)
        c_o = best_cpu(order_fn, repeat)
        perm = np.concatenate([np.asarray(order, dtype=np.int64), np.arange(n_free, n_red)])
        t_a, po = best(lambda perm=perm: pardiso.PardisoSystem(ia, ja, perm=perm), repeat)
        t_f, _ = best(lambda po=po: po.factorize(data), repeat)
        c_f = best_cpu(lambda po=po: po.factorize(data), repeat)
        print(
            f"| {label} | {t_o:.4f} / {c_o:.4f} | {t_a:.4f} | {po.factor_nnz:,} | "
            f"{_mflop(po)} | {t_f:.4f} / {c_f:.4f} |"
        )


# --- a built model folder (e.g. the LIDC CT) --------------------------------------------


def forward_summary(warm, cold, cold_nodes, err, chol, eid, cold_o) -> None:
    """The forward rows of :func:`bench_thorax` when only the forward solve is run."""
    print(
        f"forward, 32 patterns: warm {warm:.3f} s, cold {cold:.3f} s (stored ordering "
        f"{cold_o:.3f} s), vi rel err {err:.1e}"
    )
    print("load average at the end (1, 5, 15 min): {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()))
    if chol is not None:
        print(
            f"forward vs CHOLMOD alone on the same matrix ({chol['n']} unknowns, 32 RHS): "
            f"numeric factor + solve {chol['fs']:.3f} s (METIS analysis reused; warm forward "
            f"= {warm / chol['fs']:.2f}x that), AMD analysis + factor + solve "
            f"{chol['cold']:.3f} s (cold forward = {cold / chol['cold']:.2f}x that)"
        )
    if eid is not None:
        e = eid["t_fwd"]
        print(
            f"forward vs EIDORS fwd_solve ({e:.3f} s) in this run: cold {e / cold:.1f}x "
            f"(goal >= 10x; {e / cold_nodes:.1f}x with node_voltages=True; {e / cold_o:.1f}x "
            f"with the stored ordering of a built model), warm "
            f"{e / warm:.1f}x (goal >= 20x or within 1.3x of CHOLMOD)"
        )


def bench_model(folder: Path, repeat: int) -> None:
    """Cold and warm forward on a folder written by ``thoraxmesh build`` (no EIDORS run)."""
    fwd = read_inverse_model(folder / "inv_model.mat").fwd_model
    sig = np.ones(fwd.n_elems)
    print(
        f"\nbuilt model {folder}: {fwd.n_nodes} nodes, {fwd.n_elems} tets, {fwd.n_elec} "
        f"electrodes, {len(fwd.stimulation)} patterns"
    )
    stored = FILL_ORDER_KEY in fwd.extra
    if not stored:  # a folder built before the ordering was stored: add it as build does
        t_order, fwd = best(lambda: with_fill_order(fwd), 1)
        print(f"  (the folder stores no fill ordering: computed here in {t_order:.3f} s)")
    cold, _ = best(lambda: forward(foreign(fwd), sig), repeat)
    cold_o, _ = best(lambda: forward(fresh(fwd), sig), repeat)
    next_sig = varied(sig)
    forward(fwd, next_sig())
    warm, _ = best(lambda: forward(fwd, next_sig()), repeat)
    chol = cholmod_reference(fwd, sig, repeat)
    cpu = best_cpu(lambda: forward(foreign(fwd), sig), repeat)
    cpu_o = best_cpu(lambda: forward(fresh(fwd), sig), repeat)
    line = (
        f"  forward cold {cold:.3f} s without a stored ordering (a foreign mesh), "
        f"{cold_o:.3f} s with it (a built model) (CPU {cpu:.3f} / {cpu_o:.3f} s), "
        f"warm {warm:.3f} s"
    )
    if chol is not None:
        line += (
            f"; CHOLMOD alone: factor + solve {chol['fs']:.3f} s (warm = "
            f"{warm / chol['fs']:.2f}x), AMD analysis + factor + solve {chol['cold']:.3f} s "
            f"(cold = {cold / chol['cold']:.2f}x)"
        )
    print(line)
    cold_breakdown(fwd, sig, repeat)


# --- 1 M tetrahedra -------------------------------------------------------------------


def cylinder_mesh(max_volume: float, cache: Path | None = None):
    """TetGen mesh of a unit-radius, unit-height cylinder (cached as .npz)."""
    if cache is not None and cache.exists():
        d = np.load(cache)
        return d["nodes"], d["elems"]
    import warnings

    import pyvista as pv
    import tetgen

    warnings.filterwarnings("ignore")
    surf = (
        pv.Cylinder(
            center=(0, 0, 0.5),
            direction=(0, 0, 1),
            radius=1.0,
            height=1.0,
            resolution=64,
            capping=True,
        )
        .triangulate()
        .clean()
    )
    out = tetgen.TetGen(surf).tetrahedralize(switches=f"pq1.4a{max_volume:g}Q")
    nodes, elems = np.asarray(out[0], float), np.asarray(out[1], np.int64)
    if cache is not None:
        np.savez(cache, nodes=nodes, elems=elems)
    return nodes, elems


def cylinder_model(nodes, elems) -> ForwardModel:
    """Two rings of 16 square-ish CEM electrodes on the side wall."""
    from solver.model import boundary_faces

    bdy = boundary_faces(elems)
    c = nodes[bdy].mean(axis=1)
    r = np.hypot(c[:, 0], c[:, 1])
    side = r > 0.98
    ang = np.arctan2(c[:, 1], c[:, 0])
    electrodes = []
    for z in (0.35, 0.65):
        for k in range(16):
            a = 2 * np.pi * k / 16
            d = np.angle(np.exp(1j * (ang - a)))
            sel = side & (np.abs(d) < 0.07) & (np.abs(c[:, 2] - z) < 0.07)
            electrodes.append(Electrode([], bdy[sel], 0.01))
    stim, sel = mk_stim_patterns(16, 2, "{ad}", "{ad}", [], 1.0)
    gnd = int(np.argmin(np.linalg.norm(nodes - [0, 0, 0.5], axis=1)))
    return ForwardModel(
        nodes, elems, electrodes, stim, gnd_node=gnd, boundary=bdy, meas_select=sel, name="cylinder"
    )


def peak(stage: str, t: float, rss0: int):
    _cur, pk = tracemalloc.get_traced_memory()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"  {stage:38s} {t:8.2f} s   numpy peak {pk / 2**20:8.0f} MiB"
        f"   process max RSS {rss:8.0f} MiB"
    )
    tracemalloc.reset_peak()


def bench_big(max_volume: float, coarse_volume: float) -> None:
    cache = Path(tempfile.gettempdir())
    t0 = time.perf_counter()
    nodes, elems = cylinder_mesh(max_volume, cache / f"thoraxmesh_cyl_{max_volume:g}.npz")
    cn, ce = cylinder_mesh(coarse_volume, cache / f"thoraxmesh_cyl_{coarse_volume:g}.npz")
    t_mesh = time.perf_counter() - t0
    print(
        f"\ncylinder: {nodes.shape[0]} nodes, {elems.shape[0]} tets (coarse {ce.shape[0]} tets); "
        f"meshing/loading {t_mesh:.1f} s"
    )
    tracemalloc.start()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    model = cylinder_model(nodes, elems)
    peak("model + electrodes", time.perf_counter() - t0, rss0)
    t0 = time.perf_counter()
    r = forward(model, 1.0)
    peak(f"forward, {len(model.stimulation)} patterns (cold)", time.perf_counter() - t0, rss0)
    t0 = time.perf_counter()
    r = forward(model, 1.0)
    peak("forward (warm)", time.perf_counter() - t0, rss0)
    coarse = ForwardModel(cn, ce)
    t0 = time.perf_counter()
    c2f = coarse2fine(model, coarse)
    peak(f"coarse2fine {elems.shape[0]} -> {ce.shape[0]}", time.perf_counter() - t0, rss0)
    dual = model.with_(coarse2fine=c2f)
    t0 = time.perf_counter()
    jd = jacobian(dual, 1.0)
    peak(f"Jacobian {jd.shape[0]} x {jd.shape[1]} (cold)", time.perf_counter() - t0, rss0)
    t0 = time.perf_counter()
    jd = jacobian(dual, 1.0)
    peak("Jacobian (warm)", time.perf_counter() - t0, rss0)
    t0 = time.perf_counter()
    x = reconstruct(InverseModel(dual, hyperparameter=0.03, prior="noser"), r.meas, r.meas * 1.001)
    peak("one-step GN incl. Jacobian", time.perf_counter() - t0, rss0)
    tracemalloc.stop()
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(jd))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="BLAS threads (set before import)")
    ap.add_argument("--no-eidors", action="store_true")
    ap.add_argument("--big", action="store_true", help="also the 1 M-tet cylinder")
    ap.add_argument("--big-only", action="store_true")
    ap.add_argument("--big-volume", type=float, default=5.5e-6, help="TetGen max tet volume")
    ap.add_argument("--coarse-volume", type=float, default=3e-4)
    ap.add_argument(
        "--model", type=Path, help="also a build folder (inv_model.mat), e.g. the LIDC model"
    )
    ap.add_argument("--model-only", action="store_true", help="just the --model folder")
    ap.add_argument(
        "--forward-only",
        action="store_true",
        help="thorax: only the cold/warm forward solve and its stages (and EIDORS fwd_solve)",
    )
    ap.add_argument(
        "--orderings",
        action="store_true",
        help="only the fill-reducing orderings (time, fill, factorisation) on the thorax "
        "and the --model folder",
    )
    args = ap.parse_args(argv)
    print(f"load average (1, 5, 15 min): {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.orderings:
        if THORAX.exists():
            bench_orderings("the extruded thorax", load_thorax()[0], args.repeat)
        if args.model is not None and (args.model / "inv_model.mat").is_file():
            fwd_m = read_inverse_model(args.model / "inv_model.mat").fwd_model
            bench_orderings(str(args.model), fwd_m, args.repeat)
        print(f"load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        return 0
    if args.model is not None:
        if not (args.model / "inv_model.mat").is_file():
            print(f"{args.model} has no inv_model.mat (run thoraxmesh build --out DIR)")
            return 1
        if args.model_only:
            bench_model(args.model, args.repeat)
            return 0
    if not args.big_only:
        if not THORAX.exists():
            print(f"{THORAX} not found (set THORAXMESH_DATA)")
            return 1
        bench_thorax(args.repeat, not args.no_eidors, args.forward_only)
    if args.big or args.big_only:
        bench_big(args.big_volume, args.coarse_volume)
    if args.model is not None:
        bench_model(args.model, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
