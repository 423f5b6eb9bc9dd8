"""The "meshes and electrodes" stage of ``thoraxmesh build``, with and without forked children.

Run ``python benchmarks/bench_mesh_stage.py [--ct PATH]``. Reads and segments the full
LIDC CT once (as ``thoraxmesh build CT --ring-z 0.40 0.60`` does), then runs
:func:`meshgen.thorax.mesh_thorax` twice in this process: as the build does (the thorax
mask smoothed beside the organ masks, the forward and inverse skins remeshed, the inverse
skin's electrodes imprinted and the inverse mesh made in forked children,
:class:`meshgen.childproc.ForkedCall`) and with every step in the process itself. Prints
wall and CPU seconds (this process and its children) per run with its sub-steps and the
load average, and checks that both runs made the same forward and inverse meshes (hash of
nodes and elements; the lungs-only LIDC forward mesh is d30376df5cd9f6d4).

``--surfaces-only`` runs just :func:`meshgen.surface.extract.extract_surfaces` (on the labels
as the mesh stage cleans them), both ways, with its three logged steps (masks smoothed,
surfaces remeshed, surfaces checked) and a hash of each surface's points and faces.

``--serial-parts [--repeat N]`` times, one after the other in this process (wall and CPU
with forked children, the smallest CPU of ``N`` runs), the parts of the stage that ran with
the other core idle: the region check and the label counts (against one ``np.bincount`` of
the whole volume, what each of the three counts of the labels cost before), the check of
the extracted surfaces (with its intersection test forked, as the build, and in one
process), the forward and inverse mesh improvement on TetGen's meshes (hashes of the
improved meshes: d30376df5cd9f6d4 / 4118d7ce78597dbd) and both meshes' quality reports.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np
from _common import DATA_DIR, load, mesh_hash, run_recorded

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import mesh_and_electrodes, read_and_segment
from eidors_bridge.pipeline.progress import cpu_seconds
from meshgen import childproc
from meshgen.electrodes import imprint_thorax_surfaces
from meshgen.improve.pipeline import improve_mesh
from meshgen.quality import quality_report
from meshgen.regions import check_regions_present, label_counts
from meshgen.sizes import get_sizes
from meshgen.surface.extract import check_surfaces, extract_surfaces
from meshgen.tetra.mesh import (
    build_forward_mesh,
    build_inverse_mesh,
    clear_crop_ends,
    drop_small_pieces,
)

CT = DATA_DIR / "ct" / "lidc_chest_ct.nii.gz"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ct", type=Path, default=CT)
    ap.add_argument("--surfaces-only", action="store_true", help="time extract_surfaces only")
    ap.add_argument(
        "--serial-parts", action="store_true", help="time the parts that ran on one core"
    )
    ap.add_argument("--repeat", type=int, default=3, help="runs per part (--serial-parts)")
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
    if args.surfaces_only:
        return surfaces_only(source, options)
    if args.serial_parts:
        return serial_parts(source, options, args.repeat)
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


class _Steps(logging.Handler):
    """Keeps extract_surfaces' "... in N s" step messages."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.steps: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if msg.startswith(("masks smoothed", "surfaces remeshed", "surfaces checked")):
            self.steps.append(msg.split(":")[0].split(";")[0])


def _surface_hash(s) -> str:
    h = hashlib.sha256(s.points.tobytes())
    h.update(s.faces.tobytes())
    return h.hexdigest()[:16]


def surfaces_only(source, options) -> int:
    """extract_surfaces with forked children (as the build) and in this process."""
    sizes = get_sizes(options.sizes)
    organs = tuple(int(o) for o in options.organs)
    labels, _ = clear_crop_ends(source.labels, organs, sizes.thorax_edge)
    labels, _ = drop_small_pieces(labels, organs, sizes.min_piece_ml)
    log = logging.getLogger("meshgen.surface.extract")
    steps = _Steps()
    log.addHandler(steps)
    log.setLevel(logging.INFO)
    hashes = {}
    for name, forks in [("forked children (as the build)", True), ("in-process", False)]:
        if not forks:
            childproc.can_fork = lambda: False
        steps.steps.clear()
        print(f"extract_surfaces, {name}: start, {load()}")
        c0, t0 = cpu_seconds(), time.perf_counter()
        s = extract_surfaces(labels, sizes, organs=organs)
        wall, used = time.perf_counter() - t0, cpu_seconds() - c0
        print(f"  wall {wall:.2f} s, CPU {used:.2f} s (with children); {', '.join(steps.steps)}")
        print(f"  end, {load()}")
        surfs = [s.thorax, *s.organs, s.inverse_thorax]
        hashes[name] = tuple(_surface_hash(x) for x in surfs)
        print("  " + ", ".join(f"{x.name} {x.faces.shape[0]} faces {h}" for x, h in zip(
            surfs, hashes[name], strict=True)))  # fmt: skip
    same = len(set(hashes.values())) == 1
    print(f"same surfaces: {'yes' if same else 'NO'}")
    return 0 if same else 1


def serial_parts(source, options, repeat: int) -> int:
    """The parts of the stage that ran with the other core idle, timed one by one."""
    sizes = get_sizes(options.sizes)
    organs = tuple(int(o) for o in options.organs)
    labels, _ = clear_crop_ends(source.labels, organs, sizes.thorax_edge)
    labels, _ = drop_small_pieces(labels, organs, sizes.min_piece_ml)
    data = np.asarray(labels.data)
    print(f"start, {load()}")

    def part(name: str, fn):
        best, wall, out = float("inf"), 0.0, None
        for _ in range(repeat):
            c0, t0 = cpu_seconds(), time.perf_counter()
            out = fn()
            used, w = cpu_seconds() - c0, time.perf_counter() - t0
            if used < best:
                best, wall = used, w
        print(f"  {name:58s} wall {wall:6.3f} s  CPU {best:6.3f} s")
        return out

    part("check_regions_present", lambda: check_regions_present(labels, organs))
    part(
        "label counts of extract_surfaces",
        lambda: (label_counts(data, organs), np.count_nonzero(data)),
    )
    part("(before: one np.bincount of the whole volume)", lambda: np.bincount(data.ravel()))
    surfaces = extract_surfaces(labels, sizes, organs=organs)
    c = sizes.clearance
    for fork in (True, False):
        part(
            f"check of the extracted surfaces ({'forked' if fork else 'one process'})",
            lambda fork=fork: check_surfaces(
                surfaces.thorax, surfaces.organs, clearance=c, fork=fork
            ),
        )
    layout = options.resolved_layout()
    prepared, _, _ = imprint_thorax_surfaces(
        surfaces, layout, landmarks=source.info["landmarks_mm"]
    )
    raw_fwd = build_forward_mesh(
        prepared.thorax, prepared.organs, prepared.organ_regions, sizes=sizes, improve=False
    )
    raw_inv = build_inverse_mesh(prepared.inverse_thorax, sizes=sizes, improve=False)
    fwd, _ = part("improve_mesh, forward mesh", lambda: improve_mesh(raw_fwd))
    inv, _ = part("improve_mesh, inverse mesh", lambda: improve_mesh(raw_inv))
    part("mesh_quality (both quality reports)", lambda: (quality_report(fwd), quality_report(inv)))
    print(f"  improved meshes: forward {mesh_hash(fwd)}, inverse {mesh_hash(inv)}")
    print(f"end, {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(run_recorded(__file__, main))
