"""Mesh-size and input options shared by ``thoraxmesh mesh``, ``build`` and ``demo``."""

from __future__ import annotations

import argparse
from dataclasses import fields

from eidors_bridge.commands._numbers import non_negative_float, positive_float
from meshgen.regions import REGION_GROUPS, RegionError, parse_regions
from meshgen.segment.plausibility import BODY_VOLUME_RANGE_L, SPACING_RANGE_MM
from meshgen.sizes import PRESETS, MeshSizes, get_sizes

__all__ = [
    "INVERSE_FIELDS",
    "SIZE_OPTIONS",
    "add_allow_implausible_argument",
    "add_input_arguments",
    "add_region_arguments",
    "add_size_arguments",
    "sizes_from_args",
]

SIZE_OPTIONS = {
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

#: The sizes that belong to the inverse (coarse) mesh; all others shape the forward mesh.
INVERSE_FIELDS = ("inverse_edge", "inverse_volume")


def add_input_arguments(
    parser: argparse.ArgumentParser, *, optional: bool = True, positional: bool = True
) -> None:
    """The CT / labels input and how to read it (``positional=False``: only the options)."""
    if positional:
        parser.add_argument(
            "input",
            nargs="?" if optional else None,
            default=None,
            help="chest CT or label volume (values 0-7): .nii/.nii.gz, .nrrd, .mha/.mhd, .npy "
            "(with --spacing), a DICOM folder, or TotalSegmentator output (its multi-label "
            "NIfTI or its folder of <structure>.nii.gz masks)"
            + ("; omitted: the built-in phantom" if optional else ""),
        )
    parser.add_argument(
        "--input-kind",
        choices=("auto", "ct", "labels", "totalseg"),
        default="auto",
        help="what the input is (auto: integer values within 0-7 are labels, TotalSegmentator "
        "v2 numbering with lung lobes or a folder of its masks is totalseg, else a CT)",
    )
    if positional:  # one CT belongs to one input (build-many has many)
        parser.add_argument(
            "--ct",
            default=None,
            metavar="CT",
            help="the CT alongside a label or TotalSegmentator input, on the same grid (for "
            "the figures and, with TotalSegmentator labels, the body outline; without it "
            "the body is the labels' hull widened by 25 mm, an approximation of the skin)",
        )
    parser.add_argument(
        "--spacing",
        type=positive_float,
        nargs=3,
        metavar=("SX", "SY", "SZ"),
        help="voxel size in mm, for .npy input",
    )
    add_allow_implausible_argument(parser)


def _regions(text: str) -> str:
    """``--regions`` value, checked at parse time (an unknown name fails before reading)."""
    try:
        parse_regions(text)
    except RegionError as exc:  # argparse then says "invalid value" with the message
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_region_arguments(parser: argparse.ArgumentParser) -> None:
    """``--regions lungs,heart,bone``: the organs of the forward mesh."""
    parser.add_argument(
        "--regions",
        type=_regions,
        default="lungs",
        metavar="LIST",
        help=f"organs of the forward mesh, comma-separated from {', '.join(REGION_GROUPS)} "
        "(default lungs, what the paper meshes; lungs always; heart and bone get their own "
        "edge length and a gap to skin and lungs; the inverse mesh never has organs)",
    )


def add_allow_implausible_argument(parser: argparse.ArgumentParser) -> None:
    """``--allow-implausible``: go on past the plausibility checks (warnings instead)."""
    lo, hi = BODY_VOLUME_RANGE_L
    s_lo, s_hi = SPACING_RANGE_MM
    parser.add_argument(
        "--allow-implausible",
        action="store_true",
        help=f"go on (with a warning) when the voxel size is outside {s_lo:g}-{s_hi:g} mm, "
        f"the body volume outside {lo:g}-{hi:g} L, or electrodes land on the flat faces "
        "where the image cuts through the body",
    )


def add_size_arguments(parser: argparse.ArgumentParser, *, fine_coarse: bool = False) -> None:
    """``--preset`` (and ``--fine`` / ``--coarse``) plus one override per size."""
    choices = sorted(PRESETS)
    parser.add_argument(
        "--preset",
        choices=choices,
        default="default",
        help="mesh sizes: default (paper scale, ~50k forward / ~7k inverse tets), "
        "ultra-fine (~250k forward tets), coarse (fast previews)",
    )
    if fine_coarse:
        parser.add_argument(
            "--fine", choices=choices, default=None, help="preset of the forward (fine) mesh only"
        )
        parser.add_argument(
            "--coarse",
            choices=choices,
            default=None,
            help="preset of the inverse (coarse) mesh only",
        )
    g = parser.add_argument_group("sizes (override the preset)")
    for name, text in SIZE_OPTIONS.items():
        # TetGen takes a minimum dihedral of 0 (no bound); every other size is > 0
        kind = non_negative_float if name == "min_dihedral" else positive_float
        g.add_argument(f"--{name.replace('_', '-')}", type=kind, default=None, help=text)
    parser.add_argument(
        "--no-improve",
        action="store_true",
        help="keep TetGen's meshes as they are (no improvement pass)",
    )


def sizes_from_args(args: argparse.Namespace) -> MeshSizes:
    """The :class:`MeshSizes` the options describe.

    ``--fine`` takes every forward-mesh size from its preset, ``--coarse`` the inverse
    sizes from its preset; single-size options override both.

    >>> ns = argparse.Namespace(preset="default", fine=None, coarse="coarse",
    ...                         **{k: None for k in SIZE_OPTIONS})
    >>> sizes_from_args(ns).inverse_edge == get_sizes("coarse").inverse_edge
    True
    """
    sizes = get_sizes(args.preset)
    fine = getattr(args, "fine", None)
    coarse = getattr(args, "coarse", None)
    if fine is not None:
        src = get_sizes(fine)
        sizes = sizes.with_(
            **{
                f.name: getattr(src, f.name)
                for f in fields(MeshSizes)
                if f.name not in INVERSE_FIELDS
            }
        )
    if coarse is not None:
        src = get_sizes(coarse)
        sizes = sizes.with_(**{k: getattr(src, k) for k in INVERSE_FIELDS})
    overrides = {k: getattr(args, k) for k in SIZE_OPTIONS if getattr(args, k, None) is not None}
    return sizes.with_(**overrides) if overrides else sizes
