"""Tetrahedral mesh quality with exactly TetGen's ``-V`` definitions and histogram bins.

Definitions (read from TetGen 1.6's ``qualitystatistics``):

* **aspect ratio** of a tet: its longest edge divided by its smallest height;
  histogram bins ``<= 1.5, (1.5, 2], (2, 2.5], (2.5, 3], (3, 4], (4, 6], (6, 10], (10, 15],
  (15, 25], (25, 50], (50, 100], > 100``;
* **dihedral angles**: 6 per tet, bins ``[0, 5), [5, 10), [10, 20) ... [70, 80), [80, 110),
  [110, 120) ... [160, 170), [170, 175), [175, 180]``;
* **face angles**: 3 per *mesh face*, every interior and boundary triangle counted once,
  bins of 10 degrees.

Besides the histograms the report gives the share of dihedral angles in
``[10.7, 164.8]`` degrees (the bounds the paper uses) and the number of tets with aspect
ratio above 10.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from meshgen.io.atomic import atomic_write_text
from meshgen.types import TetMesh
from solver.assembly import elem_volumes
from solver.sorting import run_starts, sorted_with_order
from solver.topology import TET_EDGES, TET_FACES, face_keys

__all__ = [
    "ASPECT_EDGES",
    "DIHEDRAL_BAND",
    "QualityReport",
    "dihedral_angles",
    "face_angles",
    "parse_tetgen_report",
    "quality_report",
    "quality_table",
    "tet_aspect_ratios",
    "write_quality_json",
]

#: Upper bin edges of TetGen's aspect-ratio histogram (the last bin is open).
ASPECT_EDGES = (1.5, 2.0, 2.5, 3.0, 4.0, 6.0, 10.0, 15.0, 25.0, 50.0, 100.0)
ASPECT_LABELS = (
    "< 1.5", "1.5 - 2", "2 - 2.5", "2.5 - 3", "3 - 4", "4 - 6",
    "6 - 10", "10 - 15", "15 - 25", "25 - 50", "50 - 100", "100 -",
)  # fmt: skip
DIHEDRAL_LABELS = (
    "0 - 5", "5 - 10", "10 - 20", "20 - 30", "30 - 40", "40 - 50", "50 - 60", "60 - 70",
    "70 - 80", "80 - 110", "110 - 120", "120 - 130", "130 - 140", "140 - 150", "150 - 160",
    "160 - 170", "170 - 175", "175 - 180",
)  # fmt: skip
FACE_LABELS = tuple(f"{10 * i} - {10 * i + 10}" for i in range(18))
#: Dihedral angles (degrees) of a "well-sized" tet mesh, as used in the paper.
DIHEDRAL_BAND = (10.7, 164.8)

# For each of the six edges of a tet (TET_EDGES), the two faces (opposite vertices) that
# meet there: faces opposite vertices k and l meet on the edge joining the other two.
_FACE_PAIRS = np.array([[2, 3], [1, 3], [1, 2], [0, 3], [0, 2], [0, 1]])


@dataclass(frozen=True, eq=False)
class _Measures:
    """What the quality measures of a tet mesh are computed from, made once for a report.

    ``p`` corners (m, 4, 3); ``vol`` signed volumes; ``vol6`` six times them; ``area_vec``
    area vectors of the faces opposite each vertex (outward for positive tets), (m, 4, 3);
    ``area`` their lengths (m, 4); ``edges`` edge lengths in :data:`TET_EDGES` order (m, 6).
    """

    p: np.ndarray
    vol: np.ndarray
    vol6: np.ndarray
    area_vec: np.ndarray
    area: np.ndarray
    edges: np.ndarray


def _measures(nodes: np.ndarray, elems: np.ndarray) -> _Measures:
    p = nodes[elems]  # (m, 4, 3)
    vol = elem_volumes(nodes, elems, signed=True)
    f = p[:, TET_FACES]  # (m, 4, 3, 3)
    area_vec = 0.5 * np.cross(f[:, :, 1] - f[:, :, 0], f[:, :, 2] - f[:, :, 0])
    return _Measures(
        p=p,
        vol=vol,
        vol6=6.0 * vol,
        area_vec=area_vec,
        area=np.linalg.norm(area_vec, axis=2),
        edges=np.linalg.norm(p[:, TET_EDGES[:, 0]] - p[:, TET_EDGES[:, 1]], axis=2),
    )


def _dihedral_angles(m: _Measures) -> np.ndarray:
    n = m.area_vec / m.area[:, :, None]
    n = n * np.sign(m.vol6)[:, None, None]  # outward normals whatever the orientation
    cos = -np.einsum("mij,mij->mi", n[:, _FACE_PAIRS[:, 0]], n[:, _FACE_PAIRS[:, 1]])
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _aspect_ratios(m: _Measures) -> np.ndarray:
    # Height onto face i is 3 V / A_i = |vol6| / (2 A_i).
    with np.errstate(divide="ignore"):
        return m.edges.max(axis=1) * 2.0 * m.area.max(axis=1) / np.abs(m.vol6)


def _radius_edge_ratios(m: _Measures) -> np.ndarray:
    d = m.p[:, 1:] - m.p[:, :1]
    rhs = 0.5 * np.einsum("mij,mij->mi", d, d)
    centre = np.linalg.solve(d, rhs[..., None])[..., 0]
    return np.linalg.norm(centre, axis=1) / m.edges.min(axis=1)


def dihedral_angles(nodes: np.ndarray, elems: np.ndarray) -> np.ndarray:
    """The 6 dihedral angles (degrees) of every tet, shape ``(n_elems, 6)``.

    Examples
    --------
    >>> nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> np.round(dihedral_angles(nodes, np.array([[0, 1, 2, 3]])), 2).tolist()
    [[90.0, 90.0, 90.0, 54.74, 54.74, 54.74]]
    """
    return _dihedral_angles(_measures(nodes, elems))


def tet_aspect_ratios(nodes: np.ndarray, elems: np.ndarray) -> np.ndarray:
    """Longest edge over smallest height of every tet (TetGen's aspect ratio), ``(n_elems,)``."""
    return _aspect_ratios(_measures(nodes, elems))


def radius_edge_ratios(nodes: np.ndarray, elems: np.ndarray) -> np.ndarray:
    """Circumradius over shortest edge of every tet, ``(n_elems,)``."""
    return _radius_edge_ratios(_measures(nodes, elems))


def mesh_faces(elems: np.ndarray) -> np.ndarray:
    """Every triangle of the tet mesh once (interior and boundary), shape ``(n_faces, 3)``."""
    tri = elems[:, TET_FACES].reshape(-1, 3)
    n = int(elems.max()) + 1 if elems.size else 1
    # Keys sort like the sorted rows, so the first row of each key in key order equals
    # np.unique(np.sort(tri, axis=1), axis=0) (a slow row sort); only those rows are sorted.
    keys = face_keys(tri, n)
    if keys.dtype == np.int64:
        sk, order = sorted_with_order(keys, n**3)
        first = order[run_starts(sk)]
    else:  # byte-string keys (meshes of millions of nodes)
        _, first = np.unique(keys, return_index=True)
    return np.sort(tri[first], axis=1)


def face_angles(nodes: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """The 3 interior angles (degrees) of every triangle, shape ``(n_tris, 3)``.

    As in TetGen the third angle is 180 minus the other two.
    """
    p = nodes[tris]

    def angle(o, a, b):
        u = p[:, a] - p[:, o]
        v = p[:, b] - p[:, o]
        c = np.einsum("ij,ij->i", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        return np.arccos(np.clip(c, -1.0, 1.0))

    a0 = angle(0, 1, 2)
    a1 = angle(1, 2, 0)
    return np.degrees(np.stack([a0, a1, np.pi - (a0 + a1)], axis=1))


def _dihedral_bins(angles: np.ndarray) -> np.ndarray:
    a = np.asarray(angles).ravel()
    ten = np.floor(a / 10.0).astype(np.int64)
    idx = np.where(a < 80.0, ten + 1, ten - 1)
    idx = np.where(a < 5.0, 0, idx)
    idx = np.where((a >= 5.0) & (a < 10.0), 1, idx)
    idx = np.where((a >= 80.0) & (a < 110.0), 9, idx)
    idx = np.where((a >= 170.0) & (a < 175.0), 16, idx)
    idx = np.where(a >= 175.0, 17, idx)
    return np.bincount(idx, minlength=18)[:18]


@dataclass(frozen=True)
class QualityReport:
    """Counts, extremes and TetGen-style histograms of one tet mesh.

    Lengths in metres, volumes in m^3, angles in degrees. ``*_hist`` are lists of counts
    in the bin order of :data:`ASPECT_LABELS`, :data:`FACE_LABELS`, :data:`DIHEDRAL_LABELS`.
    """

    n_tets: int
    n_nodes: int
    n_boundary_faces: int
    volume: tuple[float, float]
    edge: tuple[float, float]
    aspect_ratio: tuple[float, float]
    face_angle: tuple[float, float]
    dihedral: tuple[float, float]
    aspect_hist: list[int]
    face_angle_hist: list[int]
    dihedral_hist: list[int]
    dihedral_in_band: float
    n_aspect_gt10: int
    radius_edge_max: float
    total_volume: float
    region_volumes: dict[int, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["region_volumes"] = {str(k): v for k, v in self.region_volumes.items()}
        d["aspect_bins"] = list(ASPECT_LABELS)
        d["face_angle_bins"] = list(FACE_LABELS)
        d["dihedral_bins"] = list(DIHEDRAL_LABELS)
        d["dihedral_band_deg"] = list(DIHEDRAL_BAND)
        return d


def quality_report(mesh: TetMesh) -> QualityReport:
    """Quality of ``mesh`` with TetGen's definitions.

    Examples
    --------
    >>> nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> m = TetMesh(nodes, [[0, 1, 2, 3]], [1], [[0, 2, 1]], [0])
    >>> r = quality_report(m)
    >>> r.n_tets, r.dihedral_hist[9], round(r.aspect_ratio[0], 3)
    (1, 3, 2.449)
    """
    nodes, elems = mesh.nodes, mesh.elems
    # corners, volumes, face areas and edges once for every measure below
    m = _measures(nodes, elems)
    vol = np.abs(m.vol)
    edges = m.edges
    aspect = _aspect_ratios(m)
    dihed = _dihedral_angles(m)
    fang = face_angles(nodes, mesh_faces(elems))
    aspect_idx = np.searchsorted(np.asarray(ASPECT_EDGES), aspect, side="left")
    face_idx = np.minimum(np.floor(fang / 10.0).astype(np.int64), 17).ravel()
    lo, hi = DIHEDRAL_BAND
    in_band = float(np.mean((dihed >= lo) & (dihed <= hi))) if dihed.size else 0.0
    regions = {
        int(r): float(vol[mesh.elem_regions == r].sum()) for r in np.unique(mesh.elem_regions)
    }
    return QualityReport(
        n_tets=int(elems.shape[0]),
        n_nodes=int(nodes.shape[0]),
        n_boundary_faces=int(mesh.boundary.shape[0]),
        volume=(float(vol.min()), float(vol.max())),
        edge=(float(edges.min()), float(edges.max())),
        aspect_ratio=(float(aspect.min()), float(aspect.max())),
        face_angle=(float(fang.min()), float(fang.max())),
        dihedral=(float(dihed.min()), float(dihed.max())),
        aspect_hist=np.bincount(aspect_idx, minlength=12)[:12].tolist(),
        face_angle_hist=np.bincount(face_idx, minlength=18).tolist(),
        dihedral_hist=_dihedral_bins(dihed).tolist(),
        dihedral_in_band=in_band,
        n_aspect_gt10=int((aspect > 10.0).sum()),
        radius_edge_max=float(_radius_edge_ratios(m).max()),
        total_volume=float(vol.sum()),
        region_volumes=regions,
    )


_INT = re.compile(r":\s+(\d+)")


def parse_tetgen_report(text: str) -> dict[str, Any]:
    """Histograms and extremes from TetGen's ``-V`` output (its "Mesh quality statistics").

    Returns a dict with ``aspect_hist`` (12), ``face_angle_hist`` (18), ``dihedral_hist``
    (18) in this module's bin order, and ``volume``, ``edge``, ``aspect_ratio``,
    ``face_angle``, ``dihedral`` as (smallest, largest).

    Raises
    ------
    ValueError
        When the text holds no quality block (TetGen was run without ``V``).
    """
    start = text.find("Mesh quality statistics:")
    if start < 0:
        raise ValueError("no 'Mesh quality statistics' block; run TetGen with the V switch")
    block = text[start:]
    lines = block.splitlines()

    def rows_after(header: str, n: int) -> list[list[int]]:
        i = next(k for k, line in enumerate(lines) if line.strip().startswith(header))
        return [[int(x) for x in _INT.findall(line)] for line in lines[i + 1 : i + 1 + n]]

    a = rows_after("Aspect ratio histogram", 6)
    aspect = [r[0] for r in a] + [r[1] for r in a]
    f = rows_after("Face angle histogram", 9)
    face = [r[0] for r in f] + [r[1] for r in f]
    d = rows_after("Dihedral angle histogram", 9)
    left = [r[0] for r in d]
    right = [r[1] for r in d]
    # Rows: (0-5 | 80-110), (5-10 | 110-120), (10-20 | 120-130) ... (60-70 | 170-175),
    # (70-80 | 175-180): the right column runs 9..17 in bin order.
    dihedral = left + right

    def pair(label: str) -> tuple[float, float]:
        m = re.search(label + r":\s*([-+0-9.eE]+)\s*\|\s*\w+ [\w.]+:\s*([-+0-9.eE]+)", block)
        if not m:
            raise ValueError(f"no '{label}' line in the TetGen report")
        return float(m.group(1)), float(m.group(2))

    return {
        "aspect_hist": aspect,
        "face_angle_hist": face,
        "dihedral_hist": dihedral,
        "volume": pair("Smallest volume"),
        "edge": pair("Shortest edge"),
        "aspect_ratio": pair("Smallest asp.ratio"),
        "face_angle": pair("Smallest facangle"),
        "dihedral": pair("Smallest dihedral"),
    }


def quality_table(reports: dict[str, QualityReport]) -> str:
    """A console table of one or more reports side by side (columns = mesh names)."""
    names = list(reports)
    rows: list[tuple[str, list[str]]] = []

    def add(label: str, values: list[str]) -> None:
        rows.append((label, values))

    rs = [reports[n] for n in names]
    add("tets", [f"{r.n_tets}" for r in rs])
    add("nodes", [f"{r.n_nodes}" for r in rs])
    add("boundary faces", [f"{r.n_boundary_faces}" for r in rs])
    add("volume [mL]", [f"{r.total_volume * 1e6:.1f}" for r in rs])
    add("min/max tet vol [mL]", [f"{r.volume[0] * 1e6:.3g}/{r.volume[1] * 1e6:.3g}" for r in rs])
    add("min/max edge [mm]", [f"{r.edge[0] * 1e3:.2f}/{r.edge[1] * 1e3:.2f}" for r in rs])
    add("min/max aspect", [f"{r.aspect_ratio[0]:.3g}/{r.aspect_ratio[1]:.3g}" for r in rs])
    add("min/max face angle", [f"{r.face_angle[0]:.2f}/{r.face_angle[1]:.2f}" for r in rs])
    add("min/max dihedral", [f"{r.dihedral[0]:.2f}/{r.dihedral[1]:.2f}" for r in rs])
    lo, hi = DIHEDRAL_BAND
    add(f"dihedral in [{lo}, {hi}]", [f"{100 * r.dihedral_in_band:.3f} %" for r in rs])
    add("tets aspect > 10", [f"{r.n_aspect_gt10}" for r in rs])
    for i, lab in enumerate(ASPECT_LABELS):
        add(f"aspect {lab}", [f"{r.aspect_hist[i]}" for r in rs])
    for i, lab in enumerate(FACE_LABELS):
        add(f"face angle {lab}", [f"{r.face_angle_hist[i]}" for r in rs])
    for i, lab in enumerate(DIHEDRAL_LABELS):
        add(f"dihedral {lab}", [f"{r.dihedral_hist[i]}" for r in rs])
    w0 = max(len(label) for label, _ in rows)
    widths = [max(len(n), *(len(v[i]) for _, v in rows)) for i, n in enumerate(names)]
    head = " " * w0 + "  " + "  ".join(n.rjust(w) for n, w in zip(names, widths, strict=True))
    body = [
        label.ljust(w0) + "  " + "  ".join(v.rjust(w) for v, w in zip(vals, widths, strict=True))
        for label, vals in rows
    ]
    return "\n".join([head, *body])


def write_quality_json(path: str | Path, reports: dict[str, QualityReport], **extra: Any) -> None:
    """Write ``{name: report}`` (plus ``extra`` keys) as JSON, atomically."""

    payload = {name: r.to_dict() for name, r in reports.items()}
    payload.update(extra)
    atomic_write_text(path, json.dumps(payload, indent=2, allow_nan=False) + "\n")
