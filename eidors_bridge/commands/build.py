"""Chest CT to EIDORS models in one go: segmentation, surfaces, electrodes, forward and
inverse tet meshes, the dual 3D-3D inverse model, files, figures and an HTML report.

Writes to ``--out`` (all or nothing): ``fwd_model.mat`` (variable ``fwd_model``),
``inv_model.mat`` (``inv_model``: dual model with ``coarse2fine`` and ``rec_model``),
``fwd_mesh.vtu``, ``inv_mesh.vtu``, ``electrodes.vtu/json``, ``inv_electrodes.vtu/json``,
``labels.nii.gz``, ``quality.json``, ``build.json`` (every option, versions, timings),
``report.html`` and its PNGs. In EIDORS::

    load fwd_model.mat; load inv_model.mat
    img = inv_solve(inv_model, vh, vi);   % vh, vi: 1 x n_meas data or vectors
    show_fem(img)

``--inverse 2d [--slab MM]`` makes the paper's 3D-2D (2½-D) dual model instead: the
reconstruction mesh is the triangulated thorax section at the belt plane (one ring: its
plane; several: their mean height) and the conductivity is constant in z through a slab
``MM`` thick (EIDORS ``rec_model.mk_coarse_fine_mapping.z_depth`` = ``MM / 2``);
``coarse2fine`` is the exact fraction of each fine tet inside each prism, zero outside the
slab (those elements keep the background).

Ring heights may name a landmark of the segmentation (:mod:`meshgen.segment.landmarks`):
``--ring-z ics56`` puts one ring at the 5th-6th intercostal level (carina-based rule),
``--ring-z carina-70mm``, ``lung_base+100mm``, ``ics56_lungs`` likewise.
"""

from __future__ import annotations

import argparse
import re

from eidors_bridge import pipeline
from eidors_bridge.commands._console import detail, progress_enabled, say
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
from eidors_bridge.pipeline.hyperparameter import parse_hyperparameter
from eidors_bridge.pipeline.models import BuildOptions
from meshgen.conductivity import read_conductivities
from meshgen.errors import ElectrodeError

NAME = "build"
HELP = "CT to fwd_model.mat / inv_model.mat (EIDORS), meshes, figures and report.html"


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    """Stimulation and inverse-model options (shared with ``demo``)."""
    g = parser.add_argument_group("stimulation and inverse model")
    g.add_argument(
        "--inj",
        default="{ad}",
        help="drive pattern, EIDORS syntax ({ad}, {op}, [0 k]) (default {ad})",
    )
    g.add_argument("--meas", default="{ad}", help="measurement pattern (default {ad})")
    g.add_argument(
        "--meas-current",
        action="store_true",
        help="keep measurements on driven electrodes (default: drop them)",
    )
    g.add_argument("--amplitude", type=positive_float, default=0.01, help="drive current, A (0.01)")
    g.add_argument(
        "--hyperparameter",
        type=parse_hyperparameter,
        default="lcurve",
        metavar="VALUE|lcurve|gcv",
        help="hyperparameter.value of inv_model (EIDORS squares it); lcurve/gcv: chosen on "
        "simulated lungs at 0.3 S/m in 1 S/m (default lcurve)",
    )
    g.add_argument(
        "--prior",
        choices=("laplace", "noser", "tikhonov"),
        default="laplace",
        help="RtR_prior of inv_model (laplace)",
    )
    g.add_argument(
        "--inverse",
        choices=("3d", "2d"),
        default="3d",
        help="reconstruction mesh of the dual model: 3d (coarse 3D thorax) or 2d (triangles "
        "of the section at the belt plane, conductivity constant in z through a slab; "
        "EIDORS 2D rec_model with z_depth) (default 3d)",
    )
    g.add_argument(
        "--slab",
        type=positive_float,
        default=None,
        metavar="MM",
        help="with --inverse 2d: full slab thickness in mm (EIDORS z_depth is half of it; "
        "default the inverse edge length plus the distance between the outer rings)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``thoraxmesh build``."""
    add_input_arguments(parser)
    add_phantom_argument(parser)
    parser.add_argument("--out", required=True, help="output folder (all or nothing)")
    add_overwrite_argument(parser)
    add_build_options(parser)


def add_build_options(parser: argparse.ArgumentParser) -> None:
    """The options of a build other than its input and output (shared with ``build-many``)."""
    parser.add_argument("--no-figures", action="store_true", help="skip PNGs and report.html")
    parser.add_argument(
        "--electrode-radius",
        type=positive_float,
        default=None,
        metavar="MM",
        help="circular electrode radius in mm (same as --electrode-size R)",
    )
    add_size_arguments(parser, fine_coarse=True)
    add_region_arguments(parser)
    parser.add_argument(
        "--conductivities",
        metavar="FILE.json",
        default=None,
        help="tissue conductivities (JSON object name -> S/m: soft_tissue, right_lung, "
        "left_lung, lung_inflated, heart, great_vessels, bone) over the Gabriel et al. "
        "1996 defaults; written to conductivities.json for thoraxmesh simulate",
    )
    add_electrode_arguments(parser)
    add_model_arguments(parser)


def options_from_args(args: argparse.Namespace) -> BuildOptions:
    """The :class:`BuildOptions` of a parsed command line."""
    if getattr(args, "electrode_radius", None) is not None:
        if args.electrode_size is not None:
            raise ElectrodeError("give --electrode-radius or --electrode-size, not both")
        args.electrode_size = [args.electrode_radius]
    if getattr(args, "no_electrodes", False):
        raise ElectrodeError("an EIDORS model needs electrodes; drop --no-electrodes")
    if getattr(args, "ring_z", None):
        # a bare landmark name (ics56, carina) means that height itself
        args.ring_z = [f"{t}+0mm" if re.fullmatch(r"[A-Za-z_]\w*", t) else t for t in args.ring_z]
    return BuildOptions(
        sizes=sizes_from_args(args),
        layout=layout_from_args(args),
        improve=not args.no_improve,
        electrode_mesh_size=mesh_size_from_args(args),
        inverse_electrode_mesh_size=mesh_size_from_args(args, inverse=True),
        inj=args.inj,
        meas=args.meas,
        meas_current=args.meas_current,
        amplitude=args.amplitude,
        hyperparameter=args.hyperparameter,
        prior=args.prior,
        input_kind=args.input_kind,
        ct_path=getattr(args, "ct", None),
        spacing=tuple(args.spacing) if args.spacing else None,
        figures=not getattr(args, "no_figures", False),
        allow_implausible=getattr(args, "allow_implausible", False),
        inverse=getattr(args, "inverse", "3d"),
        slab=getattr(args, "slab", None),
        regions=getattr(args, "regions", "lungs"),
        conductivities=(
            read_conductivities(args.conductivities)
            if getattr(args, "conductivities", None)
            else None
        ),
    )


def run(args: argparse.Namespace) -> int:
    """Build the models into ``--out`` and print the quality table and the summary."""
    source = input_or_phantom(args.input, args.phantom)
    options = options_from_args(args)
    # pipeline.build (the meshing, solver and figure stack) is imported here, at first use
    built = pipeline.build(
        source, args.out, options, overwrite=args.overwrite, progress=progress_enabled(args)
    )
    detail(args, pipeline.build_report(built, args.out, with_quality_table=True))
    if not getattr(args, "verbose", False):
        say(args, pipeline.build_report(built, args.out))
    say(args, next_steps(args.out, figures=options.figures))
    return 0


def next_steps(out: str, *, figures: bool) -> str:
    """Where the results are and what a user runs next (printed after the summary)."""
    lines = [f"\nquality histograms: {out}/quality.txt (or run with -v)"]
    if figures:
        lines.append(f"report: {out}/report.html (open it in a browser)")
    lines += [
        "next: thoraxmesh simulate " + out + "      # simulated lungs, then",
        "      thoraxmesh reconstruct " + out + "   # image, L-curve, lung recovery",
        "      thoraxmesh crosscheck " + out + "    # the same numbers in EIDORS (Octave)",
    ]
    return "\n".join(lines)
