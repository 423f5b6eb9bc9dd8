"""Electrode layouts: shapes, rings, explicit positions, and their JSON file format.

Sizes and heights are given in millimetres here (what users type); everything the
geometry code returns is in metres.

Heights (``z``) are resolved against the surface by :func:`resolve_z`: either a fraction
of the thorax length (``z_fraction``, 0 = bottom of the surface, 1 = top), or millimetres
(``z_mm``) from a ``reference``: ``"absolute"`` (RAS z of the CT), ``"bottom"``, ``"top"``
or the name of a landmark whose RAS z the caller supplies (e.g. ``{"carina": -95.0}``).

Layout file (JSON, version 1)::

    {
      "version": 1,
      "shape": {"kind": "circle", "radius_mm": 10},
      "contact_impedance": 0.01,
      "rings": [
        {"n_electrodes": 16, "z_fraction": 0.5, "start_angle_deg": 0,
         "direction": "right", "z_offsets_mm": [-20, 20]}
      ],
      "electrodes": [
        {"angle_deg": 30, "z_mm": 120, "reference": "bottom"},
        {"xyz_mm": [10.0, 95.0, -160.0], "shape": {"kind": "rect", "width_mm": 20,
         "height_mm": 30}, "contact_impedance": 0.02}
      ]
    }

``z_offsets_mm`` repeats cyclically over a ring's electrodes: ``[-20, 20]`` gives a
two-plane zig-zag belt (odd electrodes 20 mm below, even ones 20 mm above the ring
height), still at equal arc-length fractions. Electrodes are numbered ring after ring,
then the explicit ``electrodes`` in file order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from meshgen.electrodes.json_values import (
    json_list,
    json_number,
    json_numbers,
    json_object,
    json_text,
)
from meshgen.errors import ElectrodeError
from solver.checks import check_number

__all__ = [
    "DEFAULT_CONTACT_IMPEDANCE",
    "DEFAULT_RADIUS_MM",
    "ElectrodeShape",
    "Layout",
    "PointSpec",
    "RingSpec",
    "default_layout",
    "default_ring_fractions",
    "layout_from_json",
    "layout_references",
    "layout_to_json",
    "resolve_z",
]

#: Contact impedance default, ohm m^2.
DEFAULT_CONTACT_IMPEDANCE = 0.01
#: Default circular electrode radius, mm.
DEFAULT_RADIUS_MM = 10.0


@dataclass(frozen=True)
class ElectrodeShape:
    """Electrode outline on the skin.

    Parameters
    ----------
    kind : {"circle", "rect"}
    radius : float
        Circle radius in metres (circle only).
    width, height : float
        Rectangle side along the ring tangent and along z, metres (rect only).

    Examples
    --------
    >>> s = ElectrodeShape.circle_mm(10)
    >>> round(s.area * 1e6, 2), round(s.extent_along_ring * 1000, 1)
    (314.16, 20.0)
    """

    kind: str
    radius: float = 0.0
    width: float = 0.0
    height: float = 0.0

    def __post_init__(self) -> None:
        if self.kind == "circle":
            if not (self.radius > 0 and math.isfinite(self.radius)):
                raise ElectrodeError(f"circle electrode radius must be > 0, got {self.radius}")
        elif self.kind == "rect":
            if not (self.width > 0 and self.height > 0):
                raise ElectrodeError(
                    f"rect electrode width and height must be > 0, got {self.width} x {self.height}"
                )
        else:
            raise ElectrodeError(f"electrode shape must be 'circle' or 'rect', got {self.kind!r}")

    @classmethod
    def circle_mm(cls, radius_mm: float) -> ElectrodeShape:
        """A circle of the given radius in mm."""
        return cls("circle", radius=float(radius_mm) / 1000.0)

    @classmethod
    def rect_mm(cls, width_mm: float, height_mm: float) -> ElectrodeShape:
        """A rectangle ``width_mm`` along the ring by ``height_mm`` along z."""
        return cls("rect", width=float(width_mm) / 1000.0, height=float(height_mm) / 1000.0)

    @property
    def area(self) -> float:
        """Requested area in m^2."""
        if self.kind == "circle":
            return math.pi * self.radius**2
        return self.width * self.height

    @property
    def circumradius(self) -> float:
        """Radius of the smallest circle about the centre holding the shape, metres."""
        if self.kind == "circle":
            return self.radius
        return 0.5 * math.hypot(self.width, self.height)

    @property
    def extent_along_ring(self) -> float:
        """Size along the ring tangent, metres."""
        return 2 * self.radius if self.kind == "circle" else self.width

    def to_json(self) -> dict[str, Any]:
        """The JSON form (millimetres)."""
        if self.kind == "circle":
            return {"kind": "circle", "radius_mm": self.radius * 1000}
        return {"kind": "rect", "width_mm": self.width * 1000, "height_mm": self.height * 1000}

    @classmethod
    def from_json(cls, d: Mapping[str, Any], what: str = "electrode shape") -> ElectrodeShape:
        """Parse ``{"kind": "circle", "radius_mm": r}`` or ``{"kind": "rect", ...}``.

        Raises
        ------
        ElectrodeError
            Not an object, a missing size, or a value of the wrong type (``what`` names
            the field in the message).
        """
        d = json_object(d, what)
        kind = json_text(d.get("kind", "circle"), f"{what} kind")
        try:
            if kind == "circle":
                return cls.circle_mm(json_number(d["radius_mm"], f"{what} radius_mm"))
            if kind == "rect":
                return cls.rect_mm(
                    json_number(d["width_mm"], f"{what} width_mm"),
                    json_number(d["height_mm"], f"{what} height_mm"),
                )
        except KeyError as exc:
            raise ElectrodeError(f"{what} {dict(d)} lacks {exc.args[0]!r}") from None
        raise ElectrodeError(f"{what} kind must be 'circle' or 'rect', got {kind!r}")


@dataclass(frozen=True)
class RingSpec:
    """A ring of electrodes at equal arc-length spacing.

    Parameters
    ----------
    n_elec : int
        Electrodes in the ring.
    z_fraction : float, optional
        Ring height as a fraction of the surface's z extent (0 bottom, 1 top).
    z_mm : float, optional
        Ring height in mm from ``reference`` (used when ``z_fraction`` is None).
    reference : str
        ``"absolute"``, ``"bottom"``, ``"top"`` or a landmark name.
    start_angle_deg : float
        Clinical angle of the first electrode: 0 anterior midline, 90 patient's right.
    direction : {"right", "left"}
        Numbering direction from the anterior midline.
    z_offsets_mm : tuple of float
        Per-electrode height offsets, repeated cyclically (zig-zag belts).
    shape : ElectrodeShape, optional
        Overrides the layout's shape for this ring.
    z_contact : float, optional
        Contact impedance for this ring's electrodes, ohm m^2.
    """

    n_elec: int
    z_fraction: float | None = None
    z_mm: float | None = None
    reference: str = "absolute"
    start_angle_deg: float = 0.0
    direction: str = "right"
    z_offsets_mm: tuple[float, ...] = (0.0,)
    shape: ElectrodeShape | None = None
    z_contact: float | None = None

    def __post_init__(self) -> None:
        if int(self.n_elec) != self.n_elec or self.n_elec < 1:
            raise ElectrodeError(
                f"a ring needs a positive whole number of electrodes, got {self.n_elec}"
            )
        if (self.z_fraction is None) == (self.z_mm is None):
            raise ElectrodeError("give a ring exactly one of z_fraction or z_mm")
        if self.direction not in ("right", "left"):
            raise ElectrodeError(f"direction must be 'right' or 'left', got {self.direction!r}")
        if not self.z_offsets_mm:
            object.__setattr__(self, "z_offsets_mm", (0.0,))
        object.__setattr__(self, "z_offsets_mm", tuple(float(v) for v in self.z_offsets_mm))


@dataclass(frozen=True)
class PointSpec:
    """One explicitly placed electrode.

    Either ``xyz_mm`` (RAS millimetres, projected onto the surface) or a clinical
    ``angle_deg`` plus a height (``z_fraction`` or ``z_mm`` from ``reference``), which is
    resolved by casting a ray from the centroid of the cut at that height.
    """

    xyz_mm: tuple[float, float, float] | None = None
    angle_deg: float | None = None
    z_fraction: float | None = None
    z_mm: float | None = None
    reference: str = "absolute"
    shape: ElectrodeShape | None = None
    z_contact: float | None = None

    def __post_init__(self) -> None:
        if self.xyz_mm is not None:
            if len(self.xyz_mm) != 3:
                raise ElectrodeError(f"xyz_mm needs 3 numbers, got {self.xyz_mm}")
            object.__setattr__(self, "xyz_mm", tuple(float(v) for v in self.xyz_mm))
        elif self.angle_deg is None or (self.z_fraction is None) == (self.z_mm is None):
            raise ElectrodeError(
                "an explicit electrode needs xyz_mm, or angle_deg with exactly one of "
                "z_fraction / z_mm"
            )


@dataclass(frozen=True)
class Layout:
    """Every electrode to place, in device order (rings first, then explicit points)."""

    rings: tuple[RingSpec, ...] = ()
    points: tuple[PointSpec, ...] = ()
    shape: ElectrodeShape = field(default_factory=lambda: ElectrodeShape.circle_mm(10.0))
    z_contact: float = DEFAULT_CONTACT_IMPEDANCE
    z_contacts: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "rings", tuple(self.rings))
        object.__setattr__(self, "points", tuple(self.points))
        if self.n_elec == 0:
            raise ElectrodeError("the electrode layout is empty: give at least one ring or point")
        # a zero or negative contact impedance makes the CEM system indefinite: refuse it
        # here, before any meshing, not when the solver fails
        given = [("contact impedance", self.z_contact)]
        for kind, specs in (("ring", self.rings), ("point", self.points)):
            name = f"{kind} {{}} contact impedance"
            given += [(name.format(i + 1), q.z_contact) for i, q in enumerate(specs)]
        zcs = self.z_contacts or ()
        given += [(f"contact impedance of electrode {i + 1}", z) for i, z in enumerate(zcs)]
        for what, z in given:
            if z is not None:
                check_number(z, what, gt=0.0, unit="ohm m^2", error=ElectrodeError)
        if self.z_contacts is not None:
            zc = tuple(float(v) for v in self.z_contacts)
            if len(zc) != self.n_elec:
                raise ElectrodeError(
                    f"{len(zc)} contact impedances for {self.n_elec} electrodes; give one "
                    "value for all or one per electrode"
                )
            object.__setattr__(self, "z_contacts", zc)

    @property
    def n_elec(self) -> int:
        """Total number of electrodes."""
        return sum(r.n_elec for r in self.rings) + len(self.points)

    def to_json(self) -> dict[str, Any]:
        """The JSON form (see the module docstring)."""
        return layout_to_json(self)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Layout:
        """Parse the JSON form; unknown keys are an error (they are usually typos)."""
        return layout_from_json(d)


def default_ring_fractions(n_rings: int) -> tuple[float, ...]:
    """Default ring heights as fractions of the thorax length.

    One ring sits at 0.45 (mid-thorax, about the 5th-6th intercostal space on a scan from
    the lung apices to the liver dome); two rings at 0.45 and 0.70 (the paper's two-plane
    set-up, about 8 cm apart on an adult scan); more rings spread evenly from 0.3 to 0.8.

    Examples
    --------
    >>> default_ring_fractions(2)
    (0.45, 0.7)
    """
    if n_rings < 1:
        raise ElectrodeError(f"need at least one ring, got {n_rings}")
    if n_rings == 1:
        return (0.45,)
    if n_rings == 2:
        return (0.45, 0.70)
    step = 0.5 / (n_rings - 1)
    return tuple(round(0.3 + i * step, 6) for i in range(n_rings))


def default_layout(
    n_rings: int = 2,
    n_per_ring: int = 16,
    z_fractions: Sequence[float] | None = None,
    shape: ElectrodeShape | None = None,
    z_contact: float = DEFAULT_CONTACT_IMPEDANCE,
) -> Layout:
    """``n_rings`` rings of ``n_per_ring`` circular electrodes (default 2 x 16, r = 10 mm)."""
    fr = tuple(z_fractions) if z_fractions is not None else default_ring_fractions(n_rings)
    if len(fr) != n_rings:
        raise ElectrodeError(f"{len(fr)} ring heights for {n_rings} rings")
    rings = tuple(RingSpec(n_elec=n_per_ring, z_fraction=f) for f in fr)
    return Layout(
        rings=rings, shape=shape or ElectrodeShape.circle_mm(DEFAULT_RADIUS_MM), z_contact=z_contact
    )


def resolve_z(
    z_fraction: float | None,
    z_mm: float | None,
    reference: str,
    z_range: tuple[float, float],
    landmarks: Mapping[str, float] | None = None,
) -> float:
    """A height in metres from a fraction of the thorax length or mm from a reference.

    Parameters
    ----------
    z_fraction, z_mm : float or None
        Exactly one is given.
    reference : str
        For ``z_mm``: ``"absolute"``, ``"bottom"``, ``"top"`` or a landmark name.
    z_range : (float, float)
        Bottom and top of the surface, metres.
    landmarks : mapping of str to float, optional
        Landmark heights in RAS mm.

    Examples
    --------
    >>> resolve_z(0.5, None, "absolute", (-0.3, -0.1))
    -0.2
    >>> round(resolve_z(None, 50.0, "bottom", (-0.3, -0.1)), 6)
    -0.25
    """
    lo, hi = z_range
    if z_fraction is not None:
        if not 0.0 <= z_fraction <= 1.0:
            raise ElectrodeError(f"z_fraction must be in [0, 1], got {z_fraction}")
        return lo + float(z_fraction) * (hi - lo)
    if z_mm is None:
        raise ElectrodeError("a height needs z_fraction or z_mm")
    base = {"absolute": 0.0, "bottom": lo * 1000, "top": hi * 1000}
    if reference in base:
        return (base[reference] + float(z_mm)) / 1000.0
    # look the one reference up: a lazy landmark mapping computes only what is asked for
    if landmarks is None or reference not in landmarks:
        known = sorted([*base, *(landmarks or {})])
        raise ElectrodeError(f"unknown height reference {reference!r}; use one of {known}")
    return (float(landmarks[reference]) + float(z_mm)) / 1000.0


def layout_references(layout: Layout) -> set[str]:
    """Landmark names the layout's heights refer to (not ``absolute``, ``bottom``, ``top``).

    Examples
    --------
    >>> layout_references(Layout(rings=(RingSpec(16, z_mm=10.0, reference="rib5"),)))
    {'rib5'}
    """
    refs = {s.reference for s in (*layout.rings, *layout.points) if s.z_mm is not None}
    return refs - {"absolute", "bottom", "top"}


def layout_to_json(layout: Layout) -> dict[str, Any]:
    """The JSON form of a layout (see :mod:`meshgen.electrodes.layout`)."""
    rings = []
    for r in layout.rings:
        d: dict[str, Any] = {"n_electrodes": r.n_elec}
        if r.z_fraction is not None:
            d["z_fraction"] = r.z_fraction
        else:
            d["z_mm"], d["reference"] = r.z_mm, r.reference
        d.update(
            start_angle_deg=r.start_angle_deg,
            direction=r.direction,
            z_offsets_mm=list(r.z_offsets_mm),
        )
        if r.shape is not None:
            d["shape"] = r.shape.to_json()
        if r.z_contact is not None:
            d["contact_impedance"] = r.z_contact
        rings.append(d)
    pts = []
    for p in layout.points:
        d = {}
        if p.xyz_mm is not None:
            d["xyz_mm"] = list(p.xyz_mm)
        else:
            d["angle_deg"] = p.angle_deg
            if p.z_fraction is not None:
                d["z_fraction"] = p.z_fraction
            else:
                d["z_mm"], d["reference"] = p.z_mm, p.reference
        if p.shape is not None:
            d["shape"] = p.shape.to_json()
        if p.z_contact is not None:
            d["contact_impedance"] = p.z_contact
        pts.append(d)
    out: dict[str, Any] = {
        "version": 1,
        "shape": layout.shape.to_json(),
        "contact_impedance": layout.z_contact,
        "rings": rings,
        "electrodes": pts,
    }
    if layout.z_contacts is not None:
        out["contact_impedances"] = list(layout.z_contacts)
    return out


def _opt_number(d: Mapping[str, Any], key: str, what: str) -> float | None:
    """``d[key]`` as a float, ``None`` when absent or JSON ``null``."""
    value = d.get(key)
    return None if value is None else float(json_number(value, f"{what} {key}"))


def layout_from_json(d: Mapping[str, Any]) -> Layout:
    """Parse the JSON form; unknown keys are an error (they are usually typos).

    Every value is type-checked (a string or ``true`` where a number belongs, or 16.7
    electrodes, is an error naming the field; nothing is coerced).

    Raises
    ------
    ElectrodeError
        Unknown keys, wrong types, or values a layout cannot have; the field is named.
    """
    d = json_object(d, "layout")
    _check_keys(
        d,
        {"version", "shape", "contact_impedance", "contact_impedances", "rings", "electrodes"},
        "layout",
    )
    if json_number(d.get("version", 1), "layout version", integer=True) != 1:
        raise ElectrodeError(f"layout version {d.get('version')} is not supported (use 1)")
    shape = (
        ElectrodeShape.from_json(d["shape"], "layout shape")
        if "shape" in d
        else ElectrodeShape.circle_mm(DEFAULT_RADIUS_MM)
    )
    rings = []
    for i, r in enumerate(json_list(d.get("rings", []), "layout rings")):
        _check_keys(
            r,
            {
                "n_electrodes",
                "z_fraction",
                "z_mm",
                "reference",
                "start_angle_deg",
                "direction",
                "z_offsets_mm",
                "shape",
                "contact_impedance",
            },
            f"ring {i + 1}",
        )
        if "n_electrodes" not in r:
            raise ElectrodeError(f"ring {i + 1} of the layout lacks 'n_electrodes'")
        what = f"ring {i + 1}"
        rings.append(
            RingSpec(
                n_elec=json_number(r["n_electrodes"], f"{what} n_electrodes", integer=True),
                z_fraction=_opt_number(r, "z_fraction", what),
                z_mm=_opt_number(r, "z_mm", what),
                reference=json_text(r.get("reference", "absolute"), f"{what} reference"),
                start_angle_deg=json_number(
                    r.get("start_angle_deg", 0.0), f"{what} start_angle_deg"
                ),
                direction=json_text(r.get("direction", "right"), f"{what} direction"),
                z_offsets_mm=json_numbers(r.get("z_offsets_mm", [0.0]), f"{what} z_offsets_mm"),
                shape=ElectrodeShape.from_json(r["shape"], f"{what} shape")
                if "shape" in r
                else None,
                z_contact=_opt_number(r, "contact_impedance", what),
            )
        )
    pts = []
    for i, p in enumerate(json_list(d.get("electrodes", []), "layout electrodes")):
        _check_keys(
            p,
            {
                "xyz_mm",
                "angle_deg",
                "z_fraction",
                "z_mm",
                "reference",
                "shape",
                "contact_impedance",
            },
            f"explicit electrode {i + 1}",
        )
        what = f"explicit electrode {i + 1}"
        pts.append(
            PointSpec(
                xyz_mm=json_numbers(p["xyz_mm"], f"{what} xyz_mm", length=3)
                if "xyz_mm" in p
                else None,
                angle_deg=_opt_number(p, "angle_deg", what),
                z_fraction=_opt_number(p, "z_fraction", what),
                z_mm=_opt_number(p, "z_mm", what),
                reference=json_text(p.get("reference", "absolute"), f"{what} reference"),
                shape=ElectrodeShape.from_json(p["shape"], f"{what} shape")
                if "shape" in p
                else None,
                z_contact=_opt_number(p, "contact_impedance", what),
            )
        )
    zcs = d.get("contact_impedances")
    return Layout(
        rings=tuple(rings),
        points=tuple(pts),
        shape=shape,
        z_contact=json_number(
            d.get("contact_impedance", DEFAULT_CONTACT_IMPEDANCE), "layout contact_impedance"
        ),
        z_contacts=json_numbers(zcs, "layout contact_impedances") if zcs is not None else None,
    )


def _check_keys(d: Mapping[str, Any], allowed: set[str], what: str) -> None:
    if not isinstance(d, Mapping):
        raise ElectrodeError(f"{what} must be a JSON object, got {type(d).__name__}")
    extra = sorted(set(d) - allowed)
    if extra:
        raise ElectrodeError(f"{what}: unknown key(s) {extra}; allowed: {sorted(allowed)}")
