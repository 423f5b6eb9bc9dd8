"""CPU seconds of each figure of ``thoraxmesh build`` on the full LIDC CT.

Run ``python benchmarks/bench_figures.py [--ct PATH] [--repeat N]``. Builds the LIDC models
once (:func:`eidors_bridge.pipeline.build.build_models`, 2 x 16 electrodes at 0.40 / 0.60,
regions lungs, as ``bench_build_stages.py``), then:

1. the figures as the build renders them: the figure server of
   :mod:`eidors_bridge.figures.background` (warm-up, the segmentation job, then the model
   job with its fields), its CPU seconds (all its threads: software OpenGL runs several),
   build.json's "figures CPU", and what sending the jobs cost this process;
2. each figure alone in this process, by CPU seconds (best of ``--repeat``), inside one
   :func:`~eidors_bridge.figures._scene.plotter_session` after a first picture has paid
   for the OpenGL context, and the PNG's pixel size and bytes.

Prints the load average beside the timings: on a shared machine compare CPU seconds, and
runs made back to back.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _common import DATA_DIR, load, run_recorded
from PIL import Image

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.figures._scene import plotter_session, rendering_backend
from eidors_bridge.figures.background import start_figure_server
from eidors_bridge.figures.build import MODEL_FIGURES, build_figures, figure_fields, figure_inputs
from eidors_bridge.pipeline.build import build_models, mesh_quality

CT = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"


def as_built(b, out: Path) -> float:
    """Render the figures in the figure server as the build does; prints its CPU, returns it."""
    c0, t0 = time.process_time(), time.perf_counter()
    server = start_figure_server(out)
    if server is None:
        print("  no fork here: the build renders in-process")
        return float("nan")
    time.sleep(4.0)  # the build reads and segments meanwhile: the server warms up
    c1 = time.process_time()
    server.segmentation(b.source.ct, b.source.labels)
    c2 = time.process_time()
    fields = figure_fields(b)  # in the parent, as the build does
    c3 = time.process_time()
    server.models(replace(figure_inputs(b, segmentation=False), ct=None), fields)
    c4 = time.process_time()
    rows = server.result()
    wall = time.perf_counter() - t0
    print(
        f"  figure server: {server.cpu_seconds:6.2f} s CPU, {server.seconds:6.1f} s wall working "
        f"({server.backend}), {len(rows)} figure(s), done {wall:.1f} s after its start"
    )
    print(f"  parent: start {c1 - c0:.3f} s, segmentation job {c2 - c1:.3f} s, fields "
          f"{c3 - c2:.3f} s, model job {c4 - c3:.3f} s CPU")  # fmt: skip
    print("  server CPU by part: " + ", ".join(f"{k} {v:.2f} s" for k, v in server.job_cpu.items()))
    return server.cpu_seconds


def one_by_one(b, out: Path, fields, repeat: int) -> None:
    """Each figure alone in this process, CPU seconds (best of ``repeat``) and its PNG."""
    names = ["segmentation", *MODEL_FIGURES]
    print(f"  {'figure':<14} {'CPU':>8}  {'PNG':>11}  {'bytes':>9}")
    total = 0.0
    with plotter_session():
        # the first picture pays for the OpenGL context, as it does once per child
        build_figures(b, out, segmentation=False, fields=fields, only=("forward_mesh",))
        for name in names:
            kw = ({"segmentation": True, "models": False} if name == "segmentation" else
                  {"segmentation": False, "fields": fields, "only": (name,)})  # fmt: skip
            best = np.inf
            for _ in range(repeat):
                c0 = time.process_time()
                figs = build_figures(b, out, **kw)
                best = min(best, time.process_time() - c0)
            if not figs:
                print(f"  {name:<14} FAILED")
                continue
            png = out / figs[0][1]
            w, h = Image.open(png).size
            total += best
            print(f"  {name:<14} {best:6.2f} s  {w:>5}x{h:<5}  {png.stat().st_size:>9,}")
    print(f"  {'sum':<14} {total:6.2f} s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=CT)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    if not args.ct.exists():
        print(f"no CT at {args.ct}")
        return 1
    cli = ["build", str(args.ct), "--ring-z", "0.40", "0.60", "--regions", "lungs"]
    options = options_from_args(build_parser().parse_args([*cli, "--out", "unused"]))
    print(f"input {args.ct.name}, 2 rings of 16 at 0.40/0.60, regions lungs; {load()}")
    b = build_models(args.ct, options)
    b = replace(b, quality=mesh_quality(b.meshed))
    print(f"forward mesh {b.meshed.meshes.forward.elems.shape[0]:,} tets; "
          f"3D renderer {rendering_backend('auto')}")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="bench-figures-") as tmp:
        print(f"as the build renders them (figure server): start, {load()}")
        (Path(tmp) / "children").mkdir()
        as_built(b, Path(tmp) / "children")
        c0 = time.process_time()
        fields = figure_fields(b)
        print(f"  (fields solved in this process: {time.process_time() - c0:.2f} s CPU)")
        print(f"one by one, in-process, best of {args.repeat}: start, {load()}")
        (Path(tmp) / "one").mkdir()
        one_by_one(b, Path(tmp) / "one", fields, args.repeat)
    print(f"end, {load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_recorded(__file__, main))
