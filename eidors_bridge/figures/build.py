"""The pictures of a build (the paper's Figs. 3, 6, 7, 8, 9c-d and Tables 1-2).

Each figure is optional in the sense that a failing renderer is reported in the log and
the caption, not fatal: the models are the product, the pictures explain them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from eidors_bridge import figures as F
from eidors_bridge.errors import BridgeError
from eidors_bridge.figures._scene import plotter_session
from meshgen import labels as L
from meshgen.quality import quality_report
from solver.forward import forward, sensitivity

if TYPE_CHECKING:
    from eidors_bridge.pipeline.models import BuiltModels

__all__ = [
    "FIGURE_TITLES",
    "MODEL_FIGURES",
    "FigureFields",
    "build_figures",
    "figure_fields",
    "paper_pairs",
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
    n_ring = layout.rings[0].n_elec if layout.rings else fwd.n_elec
    drive, pickup = paper_pairs(n_ring)
    sens = sensitivity(fwd, 1.0, drive, pickup, density=True)
    res = forward(fwd, lung_conductivity(fwd))
    stim0 = fwd.stimulation[0].stim_pattern
    return FigureFields(
        drive=drive,
        pickup=pickup,
        sensitivity=sens,
        current=res.current_density()[:, :, 0],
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
    wanted = set(MODEL_FIGURES if only is None else only)
    unknown = wanted - set(MODEL_FIGURES)
    if unknown:
        raise BridgeError(
            f"unknown build figure(s) {', '.join(sorted(unknown))}; choose from "
            + ", ".join(MODEL_FIGURES)
        )
    # the 3D figures share one OpenGL context
    with plotter_session():
        return _build_figures(b, work, segmentation, models, fields, wanted)


def _build_figures(
    b: BuiltModels,
    work: Path,
    segmentation: bool,
    models: bool,
    fields: FigureFields | None,
    wanted: Collection[str],
) -> list[tuple[str, str, str]]:
    figs: list[tuple[str, str, str]] = []
    ct = b.source.ct
    if segmentation and ct is not None:
        _attempt(
            figs,
            "Segmentation",
            "Labels over the CT: soft tissue, right lung (patient's "
            "right), left lung, bone, airways (paper Fig. 3).",
            lambda: F.plot_segmentation(ct, b.source.labels, work / "segmentation.png"),
        )
    if not models:
        return figs
    fm = b.meshed.meshes.forward
    fwd = b.fwd_model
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
        f = fields if fields is not None else figure_fields(b)
    if "sensitivity" in wanted:
        drive, pickup, sens = f.drive, f.pickup, f.sensitivity
        _attempt(
            figs,
            "Sensitivity",
            f"Drive ({drive[0] + 1}, {drive[1] + 1}), pick-up "
            f"({pickup[0] + 1}, {pickup[1] + 1}), homogeneous 1 S/m (paper Fig. 8).",
            lambda: F.plot_sensitivity(
                fwd, sens, work / "sensitivity.png", drive=drive, pickup=pickup,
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
                fwd, j, work / "current_density.png", source=src, sink=snk, ct=ct
            ),
        )
    if "quality" in wanted:
        # a build computes the reports before forking the figures: the child need not again
        quality = b.quality or {
            "forward": quality_report(fm),
            "inverse": quality_report(b.meshed.meshes.inverse),
        }
        _attempt(
            figs,
            "Mesh quality",
            "TetGen -V histograms of both meshes (paper Tables 1-2).",
            lambda: F.plot_quality_histograms(quality, work / "quality.png"),
        )
    return figs
