"""The pictures of a build (the paper's Figs. 3, 6, 7, 8, 9c-d and Tables 1-2).

Each figure is optional in the sense that a failing renderer is reported in the log and
the caption, not fatal: the models are the product, the pictures explain them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eidors_bridge import figures as F
from eidors_bridge.errors import BridgeError
from eidors_bridge.figures._scene import plotter_session
from meshgen import labels as L
from meshgen.quality import quality_report
from meshgen.types import TetMesh, Volume
from solver.forward import cem_system, element_conductivity, sensitivity, solve_fields
from solver.model import ForwardModel

if TYPE_CHECKING:
    from eidors_bridge.pipeline.models import BuiltModels

__all__ = [
    "FIGURE_TITLES",
    "MODEL_FIGURES",
    "FigureFields",
    "FigureInputs",
    "build_figures",
    "figure_fields",
    "figure_inputs",
    "model_fields",
    "paper_pairs",
    "render_figures",
]

log = logging.getLogger(__name__)

#: Lung conductivity (S/m, background 1) of the frame whose currents are drawn.
LUNG_SIGMA = 0.3


def paper_pairs(n_elec_ring: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """Drive and pick-up pairs of the paper's Fig. 8, 0-based: (6, 7) and (14, 15) of 16.

    Other ring sizes keep the same angular positions.

    >>> paper_pairs(16)
    ((5, 6), (13, 14))
    """
    a = round(5 * n_elec_ring / 16) % n_elec_ring
    b = round(13 * n_elec_ring / 16) % n_elec_ring
    return (a, (a + 1) % n_elec_ring), (b, (b + 1) % n_elec_ring)


def lung_conductivity(model, lungs: float = LUNG_SIGMA, background: float = 1.0) -> np.ndarray:
    """Per-element conductivity: ``lungs`` in the lung regions, ``background`` elsewhere."""
    sigma = np.full(model.n_elems, background)
    for name in ("right_lung", "left_lung"):
        if name in model.regions:
            sigma[model.regions[name]] = lungs
    return sigma


@dataclass(frozen=True, eq=False)
class FigureFields:
    """The solved fields the build figures draw (see :func:`figure_fields`).

    Attributes
    ----------
    drive, pickup : (int, int)
        Electrode pairs of the sensitivity figure, 0-based.
    sensitivity : ndarray
        Sensitivity density per element at 1 S/m.
    current : ndarray of shape (n_elems, 3)
        Current density of the first stimulation, lungs at :data:`LUNG_SIGMA`.
    source, sink : int
        Electrodes of that stimulation, 0-based.
    """

    drive: tuple[int, int]
    pickup: tuple[int, int]
    sensitivity: np.ndarray
    current: np.ndarray
    source: int
    sink: int


def figure_fields(b: BuiltModels) -> FigureFields:
    """Solve what the sensitivity and current figures draw, on ``b.fwd_model``.

    A build calls this in its own process before the figure child is forked: the sparse
    Cholesky factorisation (CHOLMOD, threaded BLAS) crashed in a forked child when the
    parent had BLAS or other threads running, while plotting alone is safe there.
    """
    fwd = b.fwd_model
    layout = b.options.resolved_layout()
    return model_fields(fwd, layout.rings[0].n_elec if layout.rings else fwd.n_elec)


def model_fields(fwd: ForwardModel, n_ring: int) -> FigureFields:
    """:func:`figure_fields` of a forward model whose first ring has ``n_ring`` electrodes.

    Only the drawn pattern (the first) is solved in the lungs frame: the current figure
    shows that one, and the other patterns' node voltages were most of the solve.
    """
    drive, pickup = paper_pairs(n_ring)
    sens = sensitivity(fwd, 1.0, drive, pickup, density=True)
    sigma = element_conductivity(fwd, lung_conductivity(fwd))
    stim0 = fwd.stimulation[0].stim_pattern
    v, _ = solve_fields(fwd, sigma, np.asarray(stim0, dtype=np.float64)[:, None])
    u = v[: fwd.n_nodes, 0][fwd.elems]  # (m, k)
    grads = cem_system(fwd).pattern.grads  # (m, k, dim)
    return FigureFields(
        drive=drive,
        pickup=pickup,
        sensitivity=sens,
        current=-sigma[:, None] * np.einsum("mkd,mk->md", grads, u),
        source=int(np.argmax(stim0)),
        sink=int(np.argmin(stim0)),
    )


def _attempt(figs: list, title: str, caption: str, make: Callable[[], Path]) -> None:
    try:
        path = make()
    except (BridgeError, RuntimeError, ValueError) as exc:
        log.warning("figure %r skipped: %s", title, exc)
        return
    figs.append((title, Path(path).name, caption))


#: The model figures of a build, in report order (``only=`` of :func:`build_figures`).
MODEL_FIGURES = ("forward_mesh", "electrodes", "sensitivity", "current", "quality")

#: Report order of the figure titles (children may return them in any order).
FIGURE_TITLES = (
    "Segmentation",
    "Forward mesh",
    "Electrodes",
    "Sensitivity",
    "Current density",
    "Mesh quality",
)


@dataclass(frozen=True, eq=False)
class FigureInputs:
    """What the build figures draw, without the rest of a build (a few MB: cheap to send
    to the process that renders them, :mod:`eidors_bridge.figures.background`).

    Attributes
    ----------
    ct : Volume or None
        The CT in HU (the segmentation figure, and the slice under the streamlines).
    labels : Volume or None
        The labels on the CT grid; the segmentation figure is drawn when both are given.
    forward_mesh : TetMesh or None
        The model figures are drawn when it and ``fwd_model`` are given.
    fwd_model : ForwardModel or None
    quality : mapping or None
        Quality reports of both meshes (computed from ``forward_mesh`` and
        ``inverse_mesh`` when missing).
    inverse_mesh : TetMesh or None
    n_ring : int
        Electrodes of the first ring (the pairs of :func:`paper_pairs`).
    """

    ct: Volume | None = None
    labels: Volume | None = None
    forward_mesh: TetMesh | None = None
    fwd_model: ForwardModel | None = None
    quality: Mapping | None = None
    inverse_mesh: TetMesh | None = None
    n_ring: int = 0


def figure_inputs(
    b: BuiltModels, *, segmentation: bool = True, models: bool = True
) -> FigureInputs:
    """The :class:`FigureInputs` of ``b`` for the parts asked for (see :func:`build_figures`)."""
    ct = b.source.ct
    seg = {"ct": ct, "labels": b.source.labels} if segmentation and ct is not None else {}
    if not models:
        return FigureInputs(**seg)
    layout = b.options.resolved_layout()
    fwd = b.fwd_model
    return FigureInputs(
        **{"ct": ct, **seg},
        forward_mesh=b.meshed.meshes.forward,
        fwd_model=fwd,
        quality=b.quality or None,
        inverse_mesh=None if b.quality else b.meshed.meshes.inverse,
        n_ring=layout.rings[0].n_elec if layout.rings else fwd.n_elec,
    )


def build_figures(
    b: BuiltModels,
    work: Path,
    *,
    segmentation: bool = True,
    models: bool = True,
    fields: FigureFields | None = None,
    only: Collection[str] | None = None,
) -> list[tuple[str, str, str]]:
    """Render the build's PNGs into ``work``; returns ``(title, file, caption)`` rows.

    Parameters
    ----------
    b : BuiltModels
        The segmentation figure needs only ``source``; the others ``meshed``,
        ``fwd_model`` and ``options``.
    work : Path
    segmentation, models : bool
        Draw the segmentation figure, and the figures of the meshes and the forward model
        (both by default; one part alone lets the segmentation figure render while the
        meshes are being made).
    fields : FigureFields, optional
        The solved fields of :func:`figure_fields`; solved here when not given (and the
        sensitivity or current figure is drawn).
    only : collection of str, optional
        The model figures to draw, names in :data:`MODEL_FIGURES` (default all), so that
        several processes can share them.

    Raises
    ------
    BridgeError
        An unknown name in ``only``.
    """
    _check_names(only)
    inputs = figure_inputs(b, segmentation=segmentation, models=models)
    return render_figures(inputs, work, fields=fields, only=only)


def _check_names(only: Collection[str] | None) -> set[str]:
    wanted = set(MODEL_FIGURES if only is None else only)
    unknown = wanted - set(MODEL_FIGURES)
    if unknown:
        raise BridgeError(
            f"unknown build figure(s) {', '.join(sorted(unknown))}; choose from "
            + ", ".join(MODEL_FIGURES)
        )
    return wanted


def render_figures(
    inputs: FigureInputs,
    work: Path,
    *,
    fields: FigureFields | None = None,
    only: Collection[str] | None = None,
) -> list[tuple[str, str, str]]:
    """:func:`build_figures` from :class:`FigureInputs`: the segmentation figure when
    ``inputs`` has labels, the model figures (``only``) when it has the forward model.

    Raises
    ------
    BridgeError
        An unknown name in ``only``.
    """
    wanted = _check_names(only)
    # the 3D figures share one OpenGL context
    with plotter_session():
        return _build_figures(inputs, work, fields, wanted)


def _build_figures(
    inputs: FigureInputs,
    work: Path,
    fields: FigureFields | None,
    wanted: Collection[str],
) -> list[tuple[str, str, str]]:
    figs: list[tuple[str, str, str]] = []
    ct = inputs.ct
    if ct is not None and inputs.labels is not None:
        _attempt(
            figs,
            "Segmentation",
            "Labels over the CT: soft tissue, right lung (patient's "
            "right), left lung, bone, airways (paper Fig. 3).",
            lambda: F.plot_segmentation(ct, inputs.labels, work / "segmentation.png"),
        )
    fm = inputs.forward_mesh
    fwd = inputs.fwd_model
    if fm is None or fwd is None:
        return figs
    # every 3D figure draws the forward mesh (the model is made from it: the same nodes,
    # tets, regions and electrode faces), so that they share one MeshData and what it
    # computes once (boundary owners, electrode frames)
    if "forward_mesh" in wanted:
        _attempt(
            figs,
            "Forward mesh",
            f"{fm.elems.shape[0]:,} tets; regions "
            + ", ".join(
                f"{L.NAMES.get(int(r), r).replace('_', ' ')} {int(r)}"
                for r in np.unique(fm.elem_regions)
            )
            + " (lungs as in paper Fig. 7).",
            lambda: F.plot_forward_mesh(fm, work / "forward_mesh.png"),
        )
    if "electrodes" in wanted:
        _attempt(
            figs,
            "Electrodes",
            f"{fwd.n_elec} electrodes on the skin; electrode 1 on the anterior midline "
            "(paper Fig. 6).",
            lambda: F.plot_electrodes(fm, work / "electrodes.png"),
        )
    if wanted & {"sensitivity", "current"}:
        f = fields if fields is not None else model_fields(fwd, inputs.n_ring)
    if "sensitivity" in wanted:
        drive, pickup, sens = f.drive, f.pickup, f.sensitivity
        _attempt(
            figs,
            "Sensitivity",
            f"Drive ({drive[0] + 1}, {drive[1] + 1}), pick-up "
            f"({pickup[0] + 1}, {pickup[1] + 1}), homogeneous 1 S/m (paper Fig. 8).",
            lambda: F.plot_sensitivity(
                fm, sens, work / "sensitivity.png", drive=drive, pickup=pickup,
                unit="V m^-3/(S/m)",
            ),
        )  # fmt: skip
    if "current" in wanted:
        j, src, snk = f.current, f.source, f.sink
        _attempt(
            figs,
            "Current density",
            f"Streamlines from electrode {src + 1} to {snk + 1}, "
            f"lungs at {LUNG_SIGMA} S/m in 1 S/m (paper Fig. 9c, d).",
            lambda: F.plot_current_streamlines(
                fm, j, work / "current_density.png", source=src, sink=snk, ct=ct
            ),
        )
    if "quality" in wanted:
        # a build computes the reports before forking the figures: the child need not again
        quality = inputs.quality or {
            "forward": quality_report(fm),
            "inverse": quality_report(inputs.inverse_mesh),
        }
        _attempt(
            figs,
            "Mesh quality",
            "TetGen -V histograms of both meshes (paper Tables 1-2).",
            lambda: F.plot_quality_histograms(quality, work / "quality.png"),
        )
    return figs
