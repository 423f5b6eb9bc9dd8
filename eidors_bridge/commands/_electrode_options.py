"""Command-line options for electrodes, for ``thoraxmesh mesh`` (or any command).

``add_electrode_arguments(parser)`` adds the options; ``layout_from_args(args)`` turns
them into a :class:`~meshgen.electrodes.layout.Layout`; ``mesh_size_from_args(args)``
gives the electrode triangle size (metres) or None.

Ring heights (``--ring-z``, one per ring) read ``0.45`` as a fraction of the thorax
length (0 bottom, 1 top of the surface), ``-150mm`` as RAS z in mm, and ``bottom+120mm``,
``top-80mm`` or ``<landmark>+30mm`` as mm from a reference, and a bare landmark name
(``ics56``, ``carina``, ``rib5``, ``ics4``, ``xiphoid``, ``sternal-angle``) as that height
(:mod:`meshgen.segment.landmarks`).
"""

from __future__ import annotations

import argparse
import re
from dataclasses import replace
from typing import Any

from eidors_bridge.commands._numbers import finite_float, positive_float, positive_int
from meshgen.electrodes.layout import (
    DEFAULT_CONTACT_IMPEDANCE,
    DEFAULT_RADIUS_MM,
    ElectrodeShape,
    Layout,
    RingSpec,
    default_ring_fractions,
)
from meshgen.electrodes.layout_file import read_layout
from meshgen.errors import ElectrodeError
from meshgen.segment.landmarks import LANDMARK_NAMES, is_anatomy_name

__all__ = ["add_electrode_arguments", "layout_from_args", "mesh_size_from_args", "parse_height"]

#: Default rectangle, mm (width along the ring x height along z).
DEFAULT_RECT_MM = (20.0, 30.0)

_HEIGHT = re.compile(
    r"^\s*(?:(?P<ref>[A-Za-z_][\w-]*)\s*(?P<sign>[+-]))?\s*"
    r"(?P<num>[+-]?\d+(?:\.\d*)?|[+-]?\.\d+)\s*(?P<unit>mm)?\s*$"
)

#: Tokens that are values, not options: negative numbers, also with a unit (``-150mm``).
_NEGATIVE_VALUE = re.compile(r"^-(?:\d+(?:\.\d*)?|\.\d+)(?:mm)?$")


def parse_height(text: str) -> dict[str, Any]:
    """Parse a ring height.

    Returns
    -------
    dict
        ``{"z_fraction": f}`` or ``{"z_mm": v, "reference": ref}``.

    Examples
    --------
    >>> parse_height("0.45")
    {'z_fraction': 0.45}
    >>> parse_height("-150mm")
    {'z_mm': -150.0, 'reference': 'absolute'}
    >>> parse_height("bottom+120mm")
    {'z_mm': 120.0, 'reference': 'bottom'}
    >>> parse_height("sternal-angle")
    {'z_mm': 0.0, 'reference': 'sternal-angle'}
    >>> parse_height("rib5+10mm")
    {'z_mm': 10.0, 'reference': 'rib5'}
    """
    bare = text.strip()
    if bare in LANDMARK_NAMES or is_anatomy_name(bare):
        return {"z_mm": 0.0, "reference": bare}
    m = _HEIGHT.match(text)
    if not m:
        raise ElectrodeError(
            f"ring height {text!r} not understood; use a fraction like 0.45, RAS mm like "
            "-150mm, a reference like bottom+120mm / top-80mm / carina-30mm, or named "
            "anatomy like rib5, rib5+10mm, ics4, xiphoid, sternal-angle"
        )
    num = float(m["num"])
    if m["ref"]:
        if not m["unit"]:
            raise ElectrodeError(
                f"ring height {text!r}: give the offset in mm, e.g. "
                f"{m['ref']}{m['sign']}{m['num']}mm"
            )
        return {"z_mm": num if m["sign"] == "+" else -num, "reference": m["ref"]}
    if m["unit"]:
        return {"z_mm": num, "reference": "absolute"}
    if not 0.0 <= num <= 1.0:
        raise ElectrodeError(
            f"ring height {text!r}: a plain number is a fraction of the "
            "thorax length in [0, 1]; add 'mm' for millimetres"
        )
    return {"z_fraction": num}


def add_electrode_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the electrode options (in their own argument group).

    ``--ring-z -150mm 50mm`` works as documented: argparse takes only plain negative
    numbers (``-150``) for values, so the parser is told that ``-150mm`` is one too.
    """
    # argparse has no public hook for this; its matcher decides "option or value" for
    # every token starting with '-' (no option of ours looks like a number, so nothing
    # else changes).
    parser._negative_number_matcher = _NEGATIVE_VALUE
    g = parser.add_argument_group("electrodes")
    g.add_argument(
        "--rings",
        type=positive_int,
        default=None,
        metavar="N",
        help="number of electrode rings (default 2)",
    )
    g.add_argument(
        "--electrodes-per-ring",
        type=positive_int,
        default=None,
        metavar="N",
        help="electrodes in each ring (default 16)",
    )
    g.add_argument(
        "--ring-z",
        nargs="+",
        default=None,
        metavar="Z",
        help="ring heights, one per ring: fraction of the thorax length (0.45), "
        "RAS mm (-150mm), mm from a reference (bottom+120mm, top-80mm, carina-70mm) "
        "or named anatomy at the anterior midclavicular line (rib5, rib5+10mm, ics4 = "
        "between ribs 4 and 5, xiphoid, sternal-angle; ribs counted from the top); "
        "default 0.45 for one ring, 0.45 0.70 for two",
    )
    g.add_argument(
        "--ring-z-offsets",
        nargs="+",
        type=finite_float,
        default=None,
        metavar="MM",
        help="per-electrode height offsets in mm, repeated around each ring "
        "(e.g. -20 20 for a zig-zag belt)",
    )
    g.add_argument(
        "--start-angle",
        type=finite_float,
        default=None,
        metavar="DEG",
        help="angle of electrode 1 from the anterior midline towards the "
        "patient's right (default 0)",
    )
    g.add_argument(
        "--numbering",
        choices=("right", "left"),
        default=None,
        help="numbering direction from electrode 1 (default: towards the patient's right)",
    )
    g.add_argument(
        "--electrode-shape",
        choices=("circle", "rect"),
        default=None,
        help="electrode shape (default circle)",
    )
    g.add_argument(
        "--electrode-size",
        nargs="+",
        type=positive_float,
        default=None,
        metavar="MM",
        help=f"circle: radius in mm (default {DEFAULT_RADIUS_MM:g}); rect: width "
        "(along the ring) and height in mm (default "
        f"{DEFAULT_RECT_MM[0]:g} {DEFAULT_RECT_MM[1]:g})",
    )
    g.add_argument(
        "--layout",
        default=None,
        metavar="FILE",
        help="electrode layout JSON (rings and/or explicit positions); replaces the ring options",
    )
    g.add_argument(
        "--contact-impedance",
        nargs="+",
        type=positive_float,
        default=None,
        metavar="OHM_M2",
        help="contact impedance in ohm m^2, one for all or one "
        f"per electrode (default {DEFAULT_CONTACT_IMPEDANCE:g})",
    )
    g.add_argument(
        "--electrode-mesh-size",
        type=positive_float,
        default=None,
        metavar="MM",
        help="edge length of the electrode triangles on the forward mesh in mm "
        "(default: the preset's electrode_ratio times the electrode radius: half "
        "the radius, a 13-gon outline; a third on ultra-fine; at most the local "
        "surface edge length)",
    )
    g.add_argument(
        "--inverse-electrode-mesh-size",
        type=positive_float,
        default=None,
        metavar="MM",
        help="the same on the inverse mesh (default: 1.5 electrode radii, a hexagon)",
    )
    g.add_argument("--no-electrodes", action="store_true", help="mesh without electrodes")


def _shape(args: argparse.Namespace) -> ElectrodeShape | None:
    kind = args.electrode_shape
    size = args.electrode_size
    if kind is None and size is None:
        return None
    kind = kind or "circle"
    if kind == "circle":
        if size is not None and len(size) != 1:
            raise ElectrodeError(f"--electrode-size for a circle is one radius in mm, got {size}")
        return ElectrodeShape.circle_mm(size[0] if size else DEFAULT_RADIUS_MM)
    if size is not None and len(size) != 2:
        raise ElectrodeError(f"--electrode-size for a rect is width and height in mm, got {size}")
    w, h = size if size else DEFAULT_RECT_MM
    return ElectrodeShape.rect_mm(w, h)


def layout_from_args(args: argparse.Namespace) -> Layout:
    """The electrode layout the options describe.

    Raises
    ------
    ElectrodeError
        Inconsistent options (e.g. ``--layout`` together with ring options, or a number
        of ``--ring-z`` values that differs from ``--rings``).
    """
    shape = _shape(args)
    zc = args.contact_impedance
    if args.layout:
        ring_opts = (
            "rings",
            "electrodes_per_ring",
            "ring_z",
            "ring_z_offsets",
            "start_angle",
            "numbering",
        )
        used = [o for o in ring_opts if getattr(args, o) is not None]
        if used:
            flags = ", ".join("--" + o.replace("_", "-") for o in used)
            raise ElectrodeError(f"--layout replaces the ring options; drop {flags}")
        lay = read_layout(args.layout)
        changes: dict[str, Any] = {}
        if shape is not None:
            changes["shape"] = shape
    else:
        n_rings = 2 if args.rings is None else args.rings
        n_per = 16 if args.electrodes_per_ring is None else args.electrodes_per_ring
        if n_rings < 1 or n_per < 1:
            raise ElectrodeError("--rings and --electrodes-per-ring must be at least 1")
        heights = (
            [parse_height(t) for t in args.ring_z]
            if args.ring_z
            else [{"z_fraction": f} for f in default_ring_fractions(n_rings)]
        )
        if len(heights) != n_rings:
            raise ElectrodeError(f"--ring-z gives {len(heights)} heights for {n_rings} rings")
        rings = tuple(
            RingSpec(
                n_elec=n_per,
                start_angle_deg=args.start_angle or 0.0,
                direction=args.numbering or "right",
                z_offsets_mm=tuple(args.ring_z_offsets or (0.0,)),
                **h,
            )
            for h in heights
        )
        lay = Layout(rings=rings, shape=shape or ElectrodeShape.circle_mm(DEFAULT_RADIUS_MM))
        changes = {}
    if zc is not None:
        # One value overrides every electrode (also per-ring values in a layout file).
        changes["z_contacts"] = tuple(zc) * lay.n_elec if len(zc) == 1 else tuple(zc)
    return replace(lay, **changes) if changes else lay


def mesh_size_from_args(args: argparse.Namespace, inverse: bool = False) -> float | None:
    """``--electrode-mesh-size`` (or ``--inverse-electrode-mesh-size``) in metres, or None."""
    name = "inverse_electrode_mesh_size" if inverse else "electrode_mesh_size"
    v = getattr(args, name, None)
    if v is None:
        return None
    if v <= 0:
        flag = "--" + name.replace("_", "-")
        raise ElectrodeError(f"{flag} must be > 0 mm, got {v}")
    return float(v) / 1000.0
