"""Build the forward and inverse tetrahedral meshes of a thorax from a CT or a label volume.

The input is a label volume (values 0..5 of :mod:`meshgen.labels`) or a chest CT, which is
segmented first. Writes to ``--out``:

* ``fwd_mesh.vtu`` / ``fwd_mesh.msh``: forward mesh, lungs as regions 2 (right) and 3
  (left), soft tissue 1; cell data ``region``; boundary triangles with ``marker``;
* ``inv_mesh.vtu`` / ``inv_mesh.msh``: the coarse inverse mesh (thorax only);
* ``quality.json``: TetGen-style quality of both meshes, volumes against the
  segmentation, sizes and timings; the same table is printed;
* ``thorax.stl``, ``right_lung.stl``, ``left_lung.stl``, ``inv_thorax.stl``: the surfaces;
* ``electrodes.vtu`` / ``electrodes.json`` and ``inv_electrodes.vtu`` / ``inv_electrodes.json``:
  the electrodes (default 2 rings x 16 circles, see the electrode options; boundary
  triangles with marker ``k`` form electrode ``k``), unless ``--no-electrodes``.

Coordinates are metres (patient RAS).
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from meshgen import electrodes as E
from meshgen import labels as L
from meshgen.errors import SegmentationError
from meshgen.export import write_msh, write_stl, write_vtu
from meshgen.quality import format_table, quality_report, write_quality_json
from meshgen.tetra import mesh_labels, volume_comparison
from meshgen.tetra_sizes import PRESETS, get_sizes
from meshgen.types import Volume

NAME = "mesh"
HELP = "forward and inverse TetGen meshes (VTU, Gmsh, STL, quality.json) from a CT or labels"

log = logging.getLogger(__name__)

_SIZE_OPTIONS = {
    "thorax_edge": "forward skin edge length, mm",
    "lung_edge": "lung surface edge length, mm",
    "inverse_edge": "inverse skin edge length, mm",
    "tissue_volume": "maximum forward tet volume in soft tissue, mL",
    "lung_volume": "maximum tet volume in the lungs, mL",
    "inverse_volume": "maximum inverse tet volume, mL",
    "clearance": "minimum gap lung-skin and lung-lung, mm",
    "radius_edge": "TetGen radius-edge bound",
    "min_dihedral": "TetGen minimum dihedral angle, degrees",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``thoraxmesh mesh``."""
    parser.add_argument(
        "input",
        nargs="?",
        help="label volume (values 0-5) or chest CT: .nii/.nii.gz, .nrrd, .mha/.mhd, .npy "
        "(with --spacing), or a DICOM folder; omitted: the built-in synthetic phantom's CT",
    )
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--input-kind",
        choices=("auto", "ct", "labels"),
        default="auto",
        help="what the input is (auto: integer values within 0-5 are labels, else a CT)",
    )
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="default",
        help="mesh sizes: default (paper scale, ~50k forward / ~7k inverse tets), "
        "ultra-fine (~250k forward tets), coarse (fast previews)",
    )
    g = parser.add_argument_group("sizes (override the preset)")
    for name, text in _SIZE_OPTIONS.items():
        g.add_argument(f"--{name.replace('_', '-')}", type=float, default=None, help=text)
    parser.add_argument(
        "--spacing", type=float, nargs=3, metavar=("SX", "SY", "SZ"), help="voxel size, .npy"
    )
    parser.add_argument(
        "--no-improve", action="store_true", help="keep TetGen's meshes as they are"
    )
    parser.add_argument(
        "--phantom-spacing",
        type=float,
        default=3.0,
        help="voxel size (mm) of the built-in phantom (default 3)",
    )
    E.add_electrode_arguments(parser)


def _read_input(
    path: str | None, kind: str, spacing, phantom_spacing: float = 3.0
) -> tuple[Volume, dict]:
    """The label volume for ``path`` (segmenting a CT), and what happened."""
    from meshgen.io import read_volume

    info: dict = {"input": str(path)}
    if path is None:
        from meshgen.phantom import make_phantom

        log.info("no input given: meshing the built-in synthetic thorax phantom")
        vol = make_phantom(spacing_mm=phantom_spacing).ct
        info["input"] = f"phantom (spacing {phantom_spacing:g} mm)"
        kind = "ct"
    else:
        vol = read_volume(path, spacing=spacing)
    data = np.asarray(vol.data)
    if kind in ("auto", "labels"):
        integer = np.issubdtype(data.dtype, np.integer) and data.size > 0
        lo = int(data.min()) if integer else -1
        hi = int(data.max()) if integer else -1
        is_labels = integer and lo >= 0 and hi <= max(L.NAMES)
        if kind == "auto" and integer and lo >= 0 and hi > max(L.NAMES) and hi < 1024:
            n_values = int(np.count_nonzero(np.bincount(data.ravel())))
            if n_values <= 256:
                raise SegmentationError(
                    f"{path} looks like a label volume in another numbering ({n_values} "
                    f"values up to {hi}, e.g. TotalSegmentator); convert it to thoraxmesh "
                    f"labels ({', '.join(f'{k} {v}' for k, v in L.NAMES.items())}) or pass "
                    "--input-kind ct if it really is a CT"
                )
        if kind == "labels" and not is_labels:
            raise SegmentationError(
                f"{path}: not a thoraxmesh label volume (integers 0..{max(L.NAMES)}: "
                f"{', '.join(f'{k} {v}' for k, v in L.NAMES.items())}); got {data.dtype} "
                f"values {data.min()}..{data.max()}"
            )
        if is_labels:
            info["kind"] = "labels"
            return vol.with_data(data.astype(np.uint8, copy=False)), info
    from meshgen.segment import segment_ct

    if not (np.issubdtype(data.dtype, np.integer) or np.issubdtype(data.dtype, np.floating)):
        raise SegmentationError(f"{path}: voxels of type {data.dtype} are not CT numbers")
    ct = vol.with_data(data.astype(np.float32, copy=False))
    t0 = time.perf_counter()
    res = segment_ct(ct)
    info.update(
        kind="ct",
        segmentation_s=round(time.perf_counter() - t0, 3),
        segmented_volumes_ml=res.volumes_ml,
    )
    return res.labels, info


def run(args: argparse.Namespace) -> int:
    """Read (and segment), mesh, write the files, print the quality table."""
    t_start = time.perf_counter()
    overrides = {k: getattr(args, k) for k in _SIZE_OPTIONS if getattr(args, k) is not None}
    sizes = get_sizes(args.preset).with_(**overrides)
    # Electrode options are checked before the slow steps.
    layout = None if args.no_electrodes else E.layout_from_args(args)
    e_size = (E.mesh_size_from_args(args), E.mesh_size_from_args(args, inverse=True))
    elec: dict = {}

    def imprint(surfaces):
        surfaces, elec["fwd"], elec["inv"] = E.imprint_thorax_surfaces(
            surfaces, layout, mesh_size=e_size[0], inverse_mesh_size=e_size[1]
        )
        return surfaces

    labels, info = _read_input(args.input, args.input_kind, args.spacing, args.phantom_spacing)
    t_read = time.perf_counter()
    meshes = mesh_labels(
        labels, sizes, improve=not args.no_improve, prepare_surfaces=imprint if layout else None
    )
    out = Path(args.out)
    t0 = time.perf_counter()
    if layout is not None:
        measured = {
            "forward": E.write_mesh_electrodes(out, meshes.forward, elec["fwd"])[2],
            "inverse": E.write_mesh_electrodes(out, meshes.inverse, elec["inv"], "inv_")[2],
        }
    write_vtu(out / "fwd_mesh.vtu", meshes.forward)
    write_vtu(out / "inv_mesh.vtu", meshes.inverse)
    write_msh(out / "fwd_mesh.msh", meshes.forward)
    write_msh(out / "inv_mesh.msh", meshes.inverse)
    s = meshes.surfaces
    write_stl(out / "thorax.stl", s.thorax)
    write_stl(out / "inv_thorax.stl", s.inverse_thorax)
    for organ in s.organs:
        write_stl(out / f"{organ.name}.stl", organ)
    reports = {"forward": quality_report(meshes.forward), "inverse": quality_report(meshes.inverse)}
    timings = {
        "read_and_segment": t_read - t_start,
        **meshes.timings,
        "write": time.perf_counter() - t0,
    }
    write_quality_json(
        out / "quality.json",
        reports,
        volumes=volume_comparison(meshes),
        sizes=asdict(sizes),
        preset=args.preset,
        timings_s={k: round(v, 3) for k, v in timings.items()},
        source=info,
    )
    print(format_table(reports))
    for name, v in volume_comparison(meshes).items():
        print(
            f"{name:>16}: mesh {v['mesh_ml']:9.1f} mL, segmented {v['segmented_ml']:9.1f} mL "
            f"({100 * v['relative']:+.2f} %)"
        )
    if layout is not None:
        for name, infos in measured.items():
            a = np.array([i.area for i in infos])
            print(
                f"{name} electrodes: {a.size}, area {a.mean() * 1e6:.1f} mm^2 (CV "
                f"{100 * a.std() / a.mean():.4f} %), {sum(i.n_faces for i in infos)} faces"
            )
    print(
        f"wrote {out}/fwd_mesh.vtu, inv_mesh.vtu, quality.json (+ .msh, .stl) in "
        f"{time.perf_counter() - t_start:.1f} s"
    )
    return 0
