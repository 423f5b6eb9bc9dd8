"""Build the forward and inverse tetrahedral meshes of a thorax from a CT or a label volume.

The input is a label volume (values 0..5 of :mod:`meshgen.labels`) or a chest CT, which is
segmented first. Writes to ``--out``:

* ``fwd_mesh.vtu`` / ``fwd_mesh.msh``: forward mesh, lungs as regions 2 (right) and 3
  (left), soft tissue 1 (with ``--regions lungs,heart,bone,vessels`` also bone 4, heart 6,
  great vessels 7: :mod:`meshgen.regions`); cell data ``region``; boundary triangles with
  ``marker``;
* ``inv_mesh.vtu`` / ``inv_mesh.msh``: the coarse inverse mesh (thorax only);
* ``quality.json``: TetGen-style quality of both meshes, volumes against the
  segmentation, sizes and timings; ``quality.txt``: the same as a table (printed with
  ``-v``; otherwise one summary line per mesh);
* ``thorax.stl``, ``right_lung.stl``, ``left_lung.stl``, ``inv_thorax.stl``: the surfaces;
* ``electrodes.vtu`` / ``electrodes.json`` and ``inv_electrodes.vtu`` / ``inv_electrodes.json``:
  the electrodes (default 2 rings x 16 circles, see the electrode options; boundary
  triangles with marker ``k`` form electrode ``k``), unless ``--no-electrodes``.

Coordinates are metres (patient RAS). ``--phantom`` instead of an input meshes the
built-in synthetic phantom. The folder appears complete or not at all, with a marker
``.thoraxmesh-output.json``; an existing one is replaced only with ``--overwrite`` and
only if it is an earlier ``thoraxmesh mesh`` output.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from eidors_bridge.commands._console import detail, say
from eidors_bridge.commands._electrode_options import (
    add_electrode_arguments,
    layout_from_args,
    mesh_size_from_args,
)
from eidors_bridge.commands._mesh_options import (
    add_input_arguments,
    add_region_arguments,
    add_size_arguments,
    sizes_from_args,
)
from eidors_bridge.commands._numbers import positive_float
from eidors_bridge.commands._outputs import (
    add_overwrite_argument,
    add_phantom_argument,
    input_or_phantom,
)
from eidors_bridge.pipeline.outdir import atomic_directory, input_paths
from meshgen import electrodes as E
from meshgen.io.atomic import atomic_write_text
from meshgen.io.meshes import write_msh, write_stl, write_tetmesh_vtu
from meshgen.quality import quality_report, quality_table, write_quality_json
from meshgen.regions import parse_regions
from meshgen.surface.genus import topology_record
from meshgen.tetra.mesh import volume_comparison
from meshgen.thorax import load_labels, mesh_thorax

NAME = "mesh"
HELP = "forward and inverse TetGen meshes (VTU, Gmsh, STL, quality.json) from a CT or labels"

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``thoraxmesh mesh``."""
    add_input_arguments(parser)
    add_phantom_argument(parser)
    parser.add_argument("--out", required=True, help="output folder (all or nothing)")
    add_overwrite_argument(parser)
    add_size_arguments(parser)
    add_region_arguments(parser)
    parser.add_argument(
        "--phantom-spacing",
        type=positive_float,
        default=3.0,
        help="voxel size (mm) of the built-in phantom (default 3)",
    )
    add_electrode_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Read (and segment), mesh, write the files (all or nothing), print the quality table."""
    t_start = time.perf_counter()
    source = input_or_phantom(args.input, args.phantom)
    with atomic_directory(
        args.out, command=NAME, overwrite=args.overwrite, protect=input_paths(source)
    ) as work:
        _mesh(args, source, work, t_start)
    say(
        args,
        f"wrote {args.out}/fwd_mesh.vtu, inv_mesh.vtu, quality.json / .txt (+ .msh, .stl) in "
        f"{time.perf_counter() - t_start:.1f} s",
    )
    return 0


def _mesh(args: argparse.Namespace, source: str | None, out: Path, t_start: float) -> None:
    """:func:`run` writing into the work folder ``out``."""
    sizes = sizes_from_args(args)
    # Electrode options are checked before the slow steps.
    layout = None if args.no_electrodes else layout_from_args(args)
    src = load_labels(
        source,
        kind=args.input_kind,
        spacing=args.spacing,
        phantom_spacing=args.phantom_spacing,
        allow_implausible=args.allow_implausible,
        heart="heart" in args.regions,
        ct_path=args.ct,
    )
    info = src.info
    t_read = time.perf_counter()
    meshed = mesh_thorax(
        src.labels,
        sizes,
        layout=layout,
        improve=not args.no_improve,
        electrode_mesh_size=mesh_size_from_args(args),
        inverse_electrode_mesh_size=mesh_size_from_args(args, inverse=True),
        allow_implausible=args.allow_implausible,
        organs=parse_regions(args.regions),
    )
    meshes = meshed.meshes
    t0 = time.perf_counter()
    if layout is not None:
        measured = {
            "forward": E.write_mesh_electrodes(out, meshes.forward, meshed.fwd_electrodes)[2],
            "inverse": E.write_mesh_electrodes(out, meshes.inverse, meshed.inv_electrodes, "inv_")[
                2
            ],
        }
    write_tetmesh_vtu(out / "fwd_mesh.vtu", meshes.forward)
    write_tetmesh_vtu(out / "inv_mesh.vtu", meshes.inverse)
    write_msh(out / "fwd_mesh.msh", meshes.forward)
    write_msh(out / "inv_mesh.msh", meshes.inverse)
    s = meshes.surfaces
    write_stl(out / "thorax.stl", s.thorax)
    write_stl(out / "inv_thorax.stl", s.inverse_thorax)
    for organ in s.organs:
        write_stl(out / f"{organ.name}.stl", organ)
    reports = {"forward": quality_report(meshes.forward), "inverse": quality_report(meshes.inverse)}
    volumes = volume_comparison(meshes)
    timings = {
        "read_and_segment": t_read - t_start,
        **meshes.timings,
        "write": time.perf_counter() - t0,
    }
    write_quality_json(
        out / "quality.json",
        reports,
        volumes=volumes,
        sizes=asdict(sizes),
        preset=args.preset,
        timings_s={k: round(v, 3) for k, v in timings.items()},
        source=info,
        regions=args.regions,
        organ_volumes=meshes.organ_volumes,
        topology=topology_record(s, meshes.forward),
    )
    table = quality_table(reports)
    atomic_write_text(out / "quality.txt", table + "\n")
    detail(args, table)
    for name in ("forward", "inverse"):
        q = reports[name]
        say(
            args,
            f"{name} mesh: {q.n_tets:,} tets, {100 * q.dihedral_in_band:.3f} % dihedrals in "
            f"[10.7, 164.8] deg, {q.n_aspect_gt10} tets aspect > 10",
        )
    for name, v in volumes.items():
        say(
            args,
            f"{name:>16}: mesh {v['mesh_ml']:9.1f} mL, segmented {v['segmented_ml']:9.1f} mL "
            f"({100 * v['relative']:+.2f} %)",
        )
    if layout is not None:
        for name, infos in measured.items():
            a = np.array([i.area for i in infos])
            say(
                args,
                f"{name} electrodes: {a.size}, area {a.mean() * 1e6:.1f} mm^2 (CV "
                f"{100 * a.std() / a.mean():.4f} %), {sum(i.n_faces for i in infos)} faces",
            )
