"""``thoraxmesh reconstruct --method greit``: GREIT images of a build folder or model file.

One GREIT matrix per belt plane (:func:`solver.greit.belt_planes`; or one plane at the mean
electrode height), trained on the folder's forward model (:func:`solver.greit.greit_model`),
applied to the reference and data frames.  The output folder holds, per plane ``k``:

* ``greit_model_k.mat`` - the EIDORS ``inv_model`` (``solve_use_matrix``) that EIDORS's
  ``inv_solve`` runs;
* ``greit_image_k.mat`` - ``img`` (EIDORS image on the pixel ``rec_model``, one column per
  frame) and ``slices`` (the images in ``calc_slices`` layout, NaN outside);

and ``greit.json`` (weight, noise figure, pixels, targets, build time, frames per second
of the real-time step, figures of merit), ``greit_images.png`` and
``greit_figures_of_merit.png``.  On device recordings (``measured``) also
``measured.json``, ``global_signal.png`` and ``clinical.png``: the recording and the
TREND measures per plane (:mod:`eidors_bridge.measured.greit`), as a GN run writes them.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eidors_bridge.errors import FormatError
from eidors_bridge.figures._output import FigureError
from eidors_bridge.figures.greit import plot_greit_figures_of_merit, plot_greit_images
from eidors_bridge.mat.greit_struct import greit_inv_model_to_struct, grid_to_struct
from eidors_bridge.mat.matfile import write_mat
from eidors_bridge.measured.greit import write_greit_measured
from eidors_bridge.measured.reconstruct import PreparedData
from eidors_bridge.pipeline.outdir import atomic_directory, preflight_directory
from eidors_bridge.pipeline.reconstruct import read_study
from meshgen.io.atomic import atomic_write_text
from solver.greit import (
    GreitModel,
    GreitOptions,
    VoxelGrid,
    belt_planes,
    belt_z_edges,
    electrode_plane,
    greit_model,
)
from solver.greit_merit import FigureOfMerit, greit_figures_of_merit
from solver.model import ForwardModel, InverseModel

__all__ = ["GreitStudy", "build_greit", "frames_per_second", "greit_image_struct", "greit_study"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class GreitStudy:
    """What :func:`greit_study` produced.

    Attributes
    ----------
    models : list of GreitModel
        One per plane.
    images : list of ndarray
        Pixel values per plane, shape (n_pixels, n_frames).
    merit : list of FigureOfMerit
    record : dict
        The content of ``greit.json``.
    files : list of str
    out : Path
    measured : dict
        The content of ``measured.json`` (device recordings only, else empty).
    """

    models: list[GreitModel]
    images: list[np.ndarray]
    merit: list[FigureOfMerit]
    record: dict[str, Any] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    out: Path | None = None
    measured: dict[str, Any] = field(default_factory=dict)


def build_greit(
    model: ForwardModel,
    options: GreitOptions | None = None,
    planes: str = "belts",
    voxel_layers: int = 0,
) -> list[GreitModel]:
    """GREIT models of ``model``: one per belt plane, one at the mean electrode height, or
    one 3D voxel model over the belts.

    Parameters
    ----------
    model : ForwardModel
    options : GreitOptions, optional
        ``target_plane`` (and ``z_edges``) are set here.
    planes : {"belts", "mean"}
    voxel_layers : int
        > 0: a single GREIT3D model of that many voxel layers spanning the belts
        (:func:`solver.greit.belt_z_edges`) instead of pixel planes.

    Returns
    -------
    list of GreitModel
    """
    opt = options or GreitOptions()
    if planes not in ("belts", "mean"):
        raise ValueError(f"planes must be 'belts' or 'mean', got {planes!r}")
    if voxel_layers > 0:
        z_edges = belt_z_edges(model, voxel_layers)
        return [greit_model(model, _with(opt, target_plane=None, z_edges=z_edges))]
    levels = belt_planes(model) if planes == "belts" else [None]
    return [greit_model(model, _with(opt, target_plane=z, z_edges=None)) for z in levels]


def _with(opt: GreitOptions, **changes: Any) -> GreitOptions:
    fields = {k: getattr(opt, k) for k in opt.__dataclass_fields__}
    fields.update(changes)
    return GreitOptions(**fields)


def frames_per_second(greit: GreitModel, dv_frames: int = 2000, repeat: int = 3) -> float:
    """Real-time rate of ``greit``: difference frames imaged per second (best of ``repeat``)."""
    rng = np.random.default_rng(0)
    vh = greit.vh
    vi = vh[:, None] * (1 + 1e-3 * rng.standard_normal((vh.size, dv_frames)))
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        greit.solve(vh, vi)
        best = min(best, time.perf_counter() - t0)
    return float(dv_frames / best)


def greit_image_struct(greit: GreitModel, x: np.ndarray, name: str) -> dict[str, Any]:
    """An EIDORS ``image`` struct of pixel values ``x`` on ``greit``'s pixel grid."""
    return {
        "type": "image",
        "name": name,
        "elem_data": np.asarray(x),
        "fwd_model": grid_to_struct(greit.grid),
    }


def greit_study(
    folder: str | Path,
    *,
    ref: str | Path | np.ndarray | None = None,
    data: str | Path | np.ndarray | None = None,
    out: str | Path | None = None,
    options: GreitOptions | None = None,
    planes: str = "belts",
    voxel_layers: int = 0,
    figures: bool = True,
    overwrite: bool = False,
    inverse_model: InverseModel | None = None,
    measured: PreparedData | None = None,
) -> GreitStudy:
    """GREIT on a ``thoraxmesh build`` folder; writes the files listed in the module doc.

    Parameters
    ----------
    folder : path
        Build folder (``inv_model.mat``; its ``fwd_model`` is trained on).
    ref, data : path or ndarray, optional
        Default: the folder's ``thoraxmesh simulate`` files.
    out : path, optional
        Output folder, default ``folder/greit`` (all or nothing; see
        :func:`eidors_bridge.pipeline.reconstruct.reconstruct_study` for the rules).
    options : GreitOptions, optional
    planes : {"belts", "mean"}
    voxel_layers : int
        > 0: one GREIT3D voxel model instead (see :func:`build_greit`).
    figures : bool
    overwrite : bool
    inverse_model : InverseModel, optional
        Train on this model's ``fwd_model`` instead of the folder's (e.g. matched to a
        device protocol by :func:`eidors_bridge.measured.reconstruct.prepare_measured`);
        ``ref`` and ``data`` are then arrays in its measurement order.
    measured : PreparedData, optional
        Device recordings prepared for the folder's model: trains on ``measured.imdl``,
        images ``measured.vh`` / ``measured.vi`` and writes ``measured.json`` with the
        TREND measures per plane (``ref``, ``data`` and ``inverse_model`` are then unused).

    Returns
    -------
    GreitStudy
    """
    folder = Path(folder)
    out = Path(out) if out is not None else folder / "greit"
    protect = [folder, *(p for p in (ref, data) if isinstance(p, (str, Path)))]
    preflight_directory(out, command="reconstruct", overwrite=overwrite, protect=protect)
    if measured is not None:
        inverse_model, ref, data = measured.imdl, measured.vh, measured.vi
    if inverse_model is None:
        imdl, vh, vi = read_study(folder, ref, data, None)
    else:
        if not (isinstance(ref, np.ndarray) and isinstance(data, np.ndarray)):
            raise FormatError("with inverse_model, give ref and data as arrays")
        imdl, vh, vi = inverse_model, ref, data
        bk = np.asarray(imdl.jacobian_bkgnd, dtype=float)
        if bk.size == 1:
            options = _with(options or GreitOptions(), background=float(bk))
    t0 = time.perf_counter()
    models = build_greit(imdl.fwd_model, options, planes, voxel_layers)
    t_build = time.perf_counter() - t0
    images = [g.solve(vh, vi) for g in models]
    merit = [greit_figures_of_merit(g) for g in models]
    record: dict[str, Any] = {"build_s": round(t_build, 3), "planes": []}
    for g, fom in zip(models, merit, strict=True):
        record["planes"].append(
            {
                "z": g.grid.level,
                "imgsz": list(g.grid.shape),
                "z_edges": None if g.options.z_edges is None else g.options.z_edges.tolist(),
                "n_pixels": g.grid.n_pixels,
                "n_targets": int(g.targets.shape[1]),
                "weight": g.weight,
                "noise_figure": g.noise_figure,
                "radius": g.options.radius,
                "build_s": round(g.seconds, 3),
                "frames_per_second": round(frames_per_second(g), 1),
                "figures_of_merit": fom.summary(),
            }
        )
    files: list[str] = []
    summary: dict[str, Any] = {}
    with atomic_directory(out, command="reconstruct", overwrite=overwrite, protect=protect) as work:
        if measured is not None:
            fps = min(p["frames_per_second"] for p in record["planes"])
            summary, written = write_greit_measured(
                work, models, images, measured, figures=figures, frames_per_second=fps
            )
            files += written
        for k, (g, x) in enumerate(zip(models, images, strict=True), start=1):
            write_mat(work / f"greit_model_{k}.mat", inv_model=greit_inv_model_to_struct(g))
            img = greit_image_struct(g, x, f"thoraxmesh GREIT, z = {g.grid.level:g}")
            write_mat(work / f"greit_image_{k}.mat", img=img, slices=g.grid.image(x))
            files += [f"greit_model_{k}.mat", f"greit_image_{k}.mat"]
        if figures:
            files += _figures(work, models, images, merit)
        text = json.dumps(record, indent=2, allow_nan=False)
        atomic_write_text(work / "greit.json", text)
        files.append("greit.json")
    return GreitStudy(models, images, merit, record, files, out, summary)


def _plane_image(g: GreitModel, x: np.ndarray) -> np.ndarray:
    """The image of ``x`` at the model's plane (a voxel model's layer at the electrodes)."""
    img = g.grid.image(x)
    if isinstance(g.grid, VoxelGrid):
        img = img[:, :, g.grid.layer_of(electrode_plane(g.model))]
    return img


def _figures(
    work: Path, models: list[GreitModel], images: list[np.ndarray], merit: list[FigureOfMerit]
) -> list[str]:
    """The images (first frame per plane) and the figures of merit; failures are logged."""
    names = [f"z = {1000 * g.grid.level:.0f} mm" for g in models]
    done = []
    try:
        panels = {
            n: _plane_image(g, x[:, 0]) for n, g, x in zip(names, models, images, strict=True)
        }
        plot_greit_images(panels, work / "greit_images.png")
        done.append("greit_images.png")
        plot_greit_figures_of_merit(
            dict(zip(names, merit, strict=True)), work / "greit_figures_of_merit.png"
        )
        done.append("greit_figures_of_merit.png")
    except FigureError as exc:
        log.warning("GREIT figure skipped: %s", exc)
    return done
