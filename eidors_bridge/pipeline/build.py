"""``thoraxmesh build``: CT to ready-to-use EIDORS forward and inverse models.

Stages: read and segment → surfaces, electrodes and both tet meshes → solver models,
stimulation and the exact coarse-to-fine map → files (``fwd_model.mat``,
``inv_model.mat``, VTU, labels, quality, electrodes) → figures and ``report.html``.
Everything is written into a hidden sibling folder that is renamed to ``DIR`` only when
all stages succeeded (:func:`meshgen.io.atomic.atomic_directory`). Nothing is printed here:
the command line prints :func:`build_report`.

Where a child can be forked (:func:`meshgen.childproc.can_fork`), the models stage runs
beside three kinds of children: the exact coarse-to-fine map (from the moment both meshes
exist), the files that need no inverse model (from the moment the forward model exists)
and the figure server, forked at the very start (:mod:`eidors_bridge.figures.background`:
it warms up while the CT is read and segmented, draws the segmentation figure during the
meshing and the model figures from the forward model on); the parent meanwhile makes the
models, the figure fields, the simulated lungs and the hyperparameter, sharing one CEM
system and its factorisations between them (:func:`solver.forward.cem_system`).
"""

from __future__ import annotations

import contextlib
import importlib.metadata as md
import json
import logging
import platform
import sys
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from threadpoolctl import threadpool_limits

from eidors_bridge.figures.background import FigureServer, start_figure_server
from eidors_bridge.figures.build import (
    FIGURE_TITLES,
    FigureFields,
    build_figures,
    figure_fields,
    figure_inputs,
)
from eidors_bridge.mat.matfile import write_mat
from eidors_bridge.pipeline.inverse2d import slab_dual
from eidors_bridge.pipeline.models import BuildOptions, BuiltModels
from eidors_bridge.pipeline.outdir import atomic_directory
from eidors_bridge.pipeline.progress import Stages, format_table
from eidors_bridge.pipeline.simulate import CONDUCTIVITY_FILE, LungFrames, simulate_lungs
from eidors_bridge.report.folder import write_folder_report
from meshgen.childproc import ForkedCall
from meshgen.conductivity import SOURCE as CONDUCTIVITY_SOURCE
from meshgen.conductivity import conductivities as conductivity_table
from meshgen.electrodes import write_mesh_electrodes
from meshgen.electrodes.layout import layout_references
from meshgen.io import to_storage_grid, write_labels
from meshgen.io.atomic import atomic_write_text
from meshgen.io.meshes import write_stl, write_tetmesh_vtu
from meshgen.quality import QualityReport, quality_report, quality_table, write_quality_json
from meshgen.regions import DEFAULT_REGIONS
from meshgen.segment.landmarks import segmentation_landmarks
from meshgen.surface.extract import ThoraxMaskJob, start_thorax_mask
from meshgen.surface.genus import topology_record
from meshgen.tetra.mesh import volume_comparison
from meshgen.thorax import (
    LabelInput,
    MeshedThorax,
    forward_model,
    load_labels,
    mesh_thorax,
    ring_stimulation,
)
from meshgen.types import TetMesh, Volume
from solver.c2f import coarse2fine, parameter_map
from solver.forward import with_fill_order
from solver.hyperparameter import select_hyperparameter
from solver.linearise import prepare_linearisation
from solver.model import ForwardModel, InverseModel

__all__ = [
    "BuildOptions",
    "BuiltModels",
    "build",
    "build_models",
    "build_report",
    "mesh_and_electrodes",
    "read_and_segment",
    "write_build",
]

log = logging.getLogger(__name__)

#: The options of a plain ``thoraxmesh build`` (frozen, so one shared default is safe).
DEFAULT_OPTIONS = BuildOptions()

#: Commands whose folders are builds: ``--overwrite`` of one replaces the other's.
BUILD_COMMANDS = ("build", "demo")

STAGES = (
    "read and segment",
    "meshes and electrodes",
    "models and coarse2fine",
    "write files",
    "figures and report",
)


def read_and_segment(
    ct: str | Path | None, options: BuildOptions, *, early_niceness: int | None = 10
) -> LabelInput:
    """The build's first stage: the input read and segmented, with the landmark heights
    its ring specs may refer to in ``info["landmarks_mm"]``.

    Parameters
    ----------
    ct : str, Path or None
        As for :func:`build_models`.
    options : BuildOptions
    early_niceness : int or None
        ``os.nice`` increment of the child that smooths the thorax mask meanwhile
        (:func:`meshgen.surface.extract.start_thorax_mask`); ``None``: no early mask, the
        meshes stage smooths it beside the organs.

    Returns
    -------
    LabelInput
        With ``thorax_mask``: the meshes' thorax mask, started in a forked child as soon as
        the body was final (during the segmentation of a CT, else once the labels are read).
    """
    early: list[ThoraxMaskJob] = []

    def start_early(body) -> None:
        early.append(start_thorax_mask(body, options.sizes, niceness=early_niceness))

    source = load_labels(
        ct,
        kind=options.input_kind,
        spacing=options.spacing,
        phantom_spacing=options.phantom_spacing,
        allow_implausible=options.allow_implausible,
        heart="heart" in options.regions,
        ct_path=options.ct_path,
        # the body is final before the lungs and bone are found: the thorax mask of the
        # meshes stage is smoothed meanwhile on the other core
        on_body=None if early_niceness is None else start_early,
    )
    if early_niceness is not None and not early and np.asarray(source.labels.data).any():
        start_early(source.labels)  # labels read: final at once
    source = replace(source, thorax_mask=early[0] if early else None)
    # heights ring specs may refer to (--ring-z ics56, carina-70mm, rib5; build.json);
    # the rib-based ones are computed only when the layout names them
    layout = options.resolved_layout()
    landmarks = segmentation_landmarks(source.labels, layout_references(layout), ct=source.ct)
    source.info["landmarks_mm"] = landmarks
    return source


def mesh_and_electrodes(source: LabelInput, options: BuildOptions) -> MeshedThorax:
    """The build's second stage: forward and inverse meshes with the electrodes imprinted.

    Parameters
    ----------
    source : LabelInput
        From :func:`read_and_segment`.
    options : BuildOptions

    Returns
    -------
    MeshedThorax
    """
    return mesh_thorax(
        source.labels,
        options.sizes,
        layout=options.resolved_layout(),
        improve=options.improve,
        electrode_mesh_size=options.electrode_mesh_size,
        inverse_electrode_mesh_size=options.inverse_electrode_mesh_size,
        landmarks=source.info["landmarks_mm"],
        allow_implausible=options.allow_implausible,
        organs=options.organs,
        thorax_mask=source.thorax_mask,
    )


def build_models(
    ct: str | Path | None,
    options: BuildOptions = DEFAULT_OPTIONS,
    *,
    stages: Stages | None = None,
    on_labels: Callable[[BuiltModels], None] | None = None,
    on_forward: Callable[[BuiltModels], None] | None = None,
) -> BuiltModels:
    """CT (or labels, or ``None`` for the phantom) to forward, reconstruction and inverse models.

    Parameters
    ----------
    ct : str, Path or None
        Input file or folder; ``None`` uses the built-in synthetic phantom.
    options : BuildOptions
    stages : Stages, optional
        Progress reporter; a silent one is made when omitted.
    on_labels : callable, optional
        Called with a :class:`BuiltModels` holding only ``source`` and ``options`` (the
        rest ``None``) once the input is read and segmented.
    on_forward : callable, optional
        Called with a :class:`BuiltModels` whose ``rec_model`` and ``inv_model`` are still
        ``None`` as soon as the forward model exists (:func:`build` starts the figures
        then, in parallel with the coarse-to-fine map and the hyperparameter choice).

    Returns
    -------
    BuiltModels

    Raises
    ------
    MeshgenError, SolverError
        From the stage that failed, naming the input and the fix.
    """
    stages = stages or Stages(STAGES, stream=None)
    layout = options.resolved_layout()
    with stages.stage("read and segment"):
        source = read_and_segment(ct, options)
    if on_labels is not None:
        on_labels(BuiltModels(source, None, None, None, None, options, {}))
    with stages.stage("meshes and electrodes"):
        meshed = mesh_and_electrodes(source, options)
    with stages.stage("models and coarse2fine"), contextlib.ExitStack() as children:
        # the exact map needs the two meshes alone: a child computes it on the other core
        # while this process makes the models, the figure fields and the simulated frames
        dual = None
        if options.inverse == "3d":
            dual = children.enter_context(
                ForkedCall(_dual_map, meshed.meshes.forward, meshed.meshes.inverse)
            )
        n_elec = len(meshed.fwd_electrodes)
        stim, sel = ring_stimulation(
            layout,
            n_elec,
            inj=options.inj,
            meas=options.meas,
            meas_current=options.meas_current,
            amplitude=options.amplitude,
        )
        fwd = forward_model(
            meshed.meshes.forward,
            meshed.fwd_electrodes,
            stim,
            name="thoraxmesh forward model",
            meas_select=sel,
        )
        # stored in the model files: a first forward solve of the folder skips reordering
        fwd = with_fill_order(fwd)
        if on_forward is not None:
            on_forward(BuiltModels(source, meshed, fwd, None, None, options, {}))
        rec = forward_model(
            meshed.meshes.inverse,
            meshed.inv_electrodes,
            stim,
            name="thoraxmesh reconstruction model",
            meas_select=sel,
        )
        hp = options.hyperparameter
        # the typical lung frames need the forward model alone: solved while the child is
        # still clipping
        sim = simulate_lungs(fwd) if isinstance(hp, str) else None
        if isinstance(hp, str):
            # and the hyperparameter's Jacobian factorisation and pattern basis (cached)
            prepare_linearisation(fwd, InverseModel.jacobian_bkgnd)
        if options.inverse == "2d":
            # the belt-plane section and the exact slab map (no row normalisation: fine
            # elements outside the slab keep the background, as in EIDORS)
            rec, c2f, source.info["inverse_2d"] = slab_dual(fwd, options.sizes, options.slab)
        else:
            c2f = dual.result()
        inv = InverseModel(
            fwd_model=fwd.with_(coarse2fine=c2f),
            rec_model=rec,
            hyperparameter=0.03 if isinstance(hp, str) else hp,
            prior=options.prior,
            name=f"thoraxmesh dual 3D-{options.inverse.upper()} inverse model",
        )
        if isinstance(hp, str):
            inv = inv.with_(hyperparameter=_typical_hyperparameter(inv, hp, fwd, sim))
    return BuiltModels(source, meshed, fwd, rec, inv, options, dict(stages.timings))


def _dual_map(fine: TetMesh, coarse: TetMesh) -> sp.csr_matrix:
    """The dual model's ``coarse2fine``: exact fractions, then every fine element made to
    follow the coarse cells (the two skins differ slightly; see
    :func:`solver.c2f.parameter_map`)."""
    fine_model = ForwardModel(nodes=fine.nodes, elems=fine.elems)
    coarse_model = ForwardModel(nodes=coarse.nodes, elems=coarse.elems)
    return parameter_map(coarse2fine(fine_model, coarse_model), fine_model, coarse_model)


def _typical_hyperparameter(
    inv: InverseModel,
    method: str,
    fwd: ForwardModel | None = None,
    sim: LungFrames | None = None,
) -> float:
    """The L-curve (or GCV) choice for a typical lung-sized change on this model.

    ``fwd``: ``inv.fwd_model`` without ``coarse2fine`` (default: made from it), in a build
    the model the figures solved on (its system and factorisations are shared,
    :func:`solver.forward.cem_system`); ``sim``: its :func:`simulate_lungs` frames, if
    solved already.
    """
    if sim is None:
        sim = simulate_lungs(fwd if fwd is not None else inv.fwd_model.with_(coarse2fine=None))
    hp = select_hyperparameter(inv, sim.vh, sim.vi, method=method).hp
    log.info("inv_model hyperparameter %.3g (%s on simulated lungs at 0.3 S/m)", hp, method)
    return hp


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in (
        "thoraxmesh",
        "numpy",
        "scipy",
        "tetgen",
        "meshio",
        "pyvista",
        "scikit-image",
        "scikit-sparse",
        "nibabel",
        "h5py",
    ):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _rings_text(rings: Sequence) -> str:
    """``1 ring of 16``, ``2 rings of 16`` or ``2 rings of 16, 8`` (no "1 rings")."""
    counts = [r.n_elec for r in rings]
    per = str(counts[0]) if len(set(counts)) == 1 else ", ".join(map(str, counts))
    return f"{len(counts)} ring{'s' if len(counts) != 1 else ''} of {per}"


def _summary(b: BuiltModels, quality: dict, vol: dict) -> list[tuple[str, str]]:
    fm, im = b.meshed.meshes.forward, b.meshed.meshes.inverse
    areas = np.array([e.area for e in b.meshed.fwd_electrodes]) * 1e6
    rows = [
        ("input", str(b.source.info.get("input"))),
        ("forward mesh", f"{fm.elems.shape[0]:,} tets, {fm.nodes.shape[0]:,} nodes"),
        ("inverse mesh", f"{im.elems.shape[0]:,} tets, {im.nodes.shape[0]:,} nodes"),
        (
            "electrodes",
            f"{areas.size} ({_rings_text(b.options.resolved_layout().rings)}), area "
            f"{areas.mean():.1f} mm^2, CV {100 * areas.std() / areas.mean():.3f} %",
        ),
        ("measurements", f"{b.fwd_model.n_meas} in {len(b.fwd_model.stimulation)} patterns"),
        (
            "inv_model",
            f"{b.inv_model.prior} prior, hyperparameter {b.inv_model.hyperparameter:.3g}"
            + (
                f" ({b.options.hyperparameter} on simulated lungs)"
                if isinstance(b.options.hyperparameter, str)
                else ""
            ),
        ),
    ]
    lm = b.source.info.get("landmarks_mm", {})
    for i, r in enumerate(b.options.resolved_layout().rings, start=1):
        if r.z_mm is not None and r.reference in lm:
            # which anatomy the ring was placed at, and where that is
            at = f"{r.reference}{r.z_mm:+g} mm" if r.z_mm else r.reference
            rows.append((f"ring {i} height", f"{at} (z = {lm[r.reference] + r.z_mm:.1f} mm)"))
    slab = b.source.info.get("inverse_2d")
    if b.options.inverse == "2d" and slab:
        rows.append(
            (
                "2D inverse (3D-2D)",
                f"{slab['n_tri']:,} triangles at z = {slab['z0_mm']:.1f} mm, slab "
                f"{slab['slab_mm']:.1f} mm (z_depth {slab['z_depth_mm']:.1f} mm)",
            )
        )
    # plausibility warnings (a suspected left/right swap) belong where users look
    for warning in b.source.info.get("plausibility", {}).get("warnings", []):
        rows.append(("warning", warning))
    for name in ("forward", "inverse"):
        q = quality[name]
        rows.append(
            (
                f"{name} quality",
                f"{100 * q.dihedral_in_band:.3f} % dihedrals in "
                f"[10.7, 164.8] deg, {q.n_aspect_gt10} tets aspect > 10",
            )
        )
    for name, v in vol.items():
        rows.append(
            (
                f"{name} volume",
                f"{v['mesh_ml']:.0f} mL ({100 * v['relative']:+.2f} % vs segmentation)",
            )
        )
    return rows


def mesh_quality(meshed: MeshedThorax) -> dict[str, QualityReport]:
    """The quality reports of both meshes, as ``write_build`` and the figures use them."""
    return {
        "forward": quality_report(meshed.meshes.forward),
        "inverse": quality_report(meshed.meshes.inverse),
    }


def _write_conductivities(path: Path, b: BuiltModels) -> None:
    """The tissue conductivities of the model's regions, for ``thoraxmesh simulate``."""
    values = conductivity_table(b.options.conductivities)
    record = {
        "conductivities_S_per_m": values,
        "source": CONDUCTIVITY_SOURCE,
        "overridden": sorted(b.options.conductivities or {}),
        "regions": list(b.fwd_model.regions),
    }
    atomic_write_text(path, json.dumps(record, indent=2, allow_nan=False) + "\n")


def _labels_on_input_grid(source: LabelInput) -> Volume:
    """The labels in the input file's own voxel order and affine (not the RAS working grid)."""
    labels, ct = source.labels, source.ct
    same_grid = (
        ct is not None and ct.shape == labels.shape and np.allclose(ct.affine, labels.affine)
    )
    return to_storage_grid(labels, ct if same_grid else labels)


def write_build(b: BuiltModels, work: Path, stages: Stages) -> list[tuple[str, str]]:
    """Write every file of a build into ``work``.

    Parameters
    ----------
    b : BuiltModels
        From :func:`build_models`.
    work : Path
        An existing folder (normally the work folder of an atomic output directory).
    stages : Stages
        Progress reporter; the "write files" and "figures and report" stages run here.

    Returns
    -------
    list of (str, str)
        The summary rows (also in ``build.json``).
    """
    return _write_build(b, work, stages)[0]


def _write_model_files(b: BuiltModels, work: Path) -> None:
    """The files of a build that need neither the inverse model nor the hyperparameter:
    ``fwd_model.mat``, both VTUs and electrode files, ``thorax.stl``, ``labels.nii.gz``.

    ``b`` needs ``source``, ``meshed`` and ``fwd_model`` only (:func:`build` writes them in
    a child from the moment the forward model exists).
    """
    meshes = b.meshed.meshes
    write_mat(work / "fwd_model.mat", fwd_model=b.fwd_model)
    write_tetmesh_vtu(work / "fwd_mesh.vtu", meshes.forward)
    write_tetmesh_vtu(work / "inv_mesh.vtu", meshes.inverse)
    write_mesh_electrodes(work, meshes.forward, b.meshed.fwd_electrodes)
    write_mesh_electrodes(work, meshes.inverse, b.meshed.inv_electrodes, "inv_")
    write_stl(work / "thorax.stl", meshes.surfaces.thorax)
    write_labels(work / "labels.nii.gz", _labels_on_input_grid(b.source))


def _write_build(
    b: BuiltModels,
    work: Path,
    stages: Stages,
    server: FigureServer | None = None,
    model_files: ForkedCall | None = None,
) -> tuple[list[tuple[str, str]], dict[str, QualityReport]]:
    """:func:`write_build`, also returning the quality reports of both meshes.

    ``server``: the figure server rendering every figure of the build (collected here
    instead of rendering them now). ``model_files``: the
    :func:`_write_model_files` of ``b`` already under way (collected here instead).
    """
    meshes = b.meshed.meshes
    with stages.stage("write files"):
        quality = b.quality or mesh_quality(b.meshed)
        write_mat(work / "inv_model.mat", inv_model=b.inv_model)
        if model_files is None:
            _write_model_files(b, work)
        else:
            model_files.result()
        volumes = volume_comparison(meshes)
        write_quality_json(
            work / "quality.json",
            quality,
            volumes=volumes,
            regions=b.options.regions,
            organ_volumes=meshes.organ_volumes,
            topology=topology_record(meshes.surfaces, meshes.forward),
        )
        atomic_write_text(work / "quality.txt", quality_table(quality) + "\n")
        if b.options.conductivities is not None or b.options.organs != DEFAULT_REGIONS:
            _write_conductivities(work / CONDUCTIVITY_FILE, b)
    figures: list[tuple[str, str, str]] = []
    if b.options.figures:
        with stages.stage("figures and report"):
            figures = build_figures(b, work) if server is None else server.result()
            # the report lists them in one order, whichever child drew which
            order = {title: i for i, title in enumerate(FIGURE_TITLES)}
            figures.sort(key=lambda row: order.get(row[0], len(order)))
        if server is not None:
            # the server's own working time; the stage above is only the wait for it
            stages.timings["figures (in parallel)"] = server.seconds or 0.0
            stages.timings["figures CPU"] = server.cpu_seconds or 0.0
    summary = _summary(b, quality, volumes)
    record = {
        "command": sys.argv,
        "options": b.options.to_json(),
        "source": b.source.info,
        "versions": _versions(),
        "timings_s": {k: round(v, 3) for k, v in stages.timings.items()},
        "cpu_s": {k: round(v, 3) for k, v in stages.cpu.items()},
        "sizes": {
            "fwd_tets": int(meshes.forward.elems.shape[0]),
            "fwd_nodes": int(meshes.forward.nodes.shape[0]),
            "inv_tets": int(meshes.inverse.elems.shape[0]),
            "inv_nodes": int(meshes.inverse.nodes.shape[0]),
            "n_elec": b.fwd_model.n_elec,
            "n_meas": b.fwd_model.n_meas,
        },
        "mesh_timings_s": {k: round(v, 3) for k, v in meshes.timings.items()},
        "summary": dict(summary),
        "figures": figures,
    }
    text = json.dumps(record, indent=2, default=str, allow_nan=False)
    atomic_write_text(work / "build.json", text)
    if b.options.figures:
        write_folder_report(work)
    return summary, quality


def build(
    ct: str | Path | None,
    out: str | Path,
    options: BuildOptions = DEFAULT_OPTIONS,
    *,
    overwrite: bool = False,
    progress: bool = True,
    command: str = "build",
) -> BuiltModels:
    """Run the whole build into ``out`` (all or nothing).

    Nothing is printed; :func:`build_report` is the text the command line shows.

    Parameters
    ----------
    ct : str, Path or None
        CT, label volume, DICOM folder; ``None`` for the built-in phantom.
    out : str or Path
        Output folder; must not exist (or be empty), or with ``overwrite`` be an earlier
        build (its ``.thoraxmesh-output.json`` says ``build`` or ``demo``).
    options : BuildOptions
    overwrite : bool
    progress : bool
        Show the stage bar on stderr.
    command : str
        Recorded in the output folder's marker (``demo`` for ``thoraxmesh demo``).

    Returns
    -------
    BuiltModels
        With ``quality`` (both meshes) and ``summary`` (the rows of :func:`build_report`,
        ending with the total time) filled in.

    Raises
    ------
    BridgeError
        ``out`` is refused (see :mod:`meshgen.io.atomic`: a file, not an earlier build, no
        ``overwrite``, the input or the working folder, another build writing it), or
        writing failed (disk full, read-only...); nothing partial is left.
    MeshgenError, SolverError
        From the stage that failed; ``out`` is left as it was.
    """
    stages = Stages(STAGES, stream=sys.stderr if progress else None)
    with atomic_directory(
        out, command=command, overwrite=overwrite, replaces=BUILD_COMMANDS, protect=[ct]
    ) as work:
        # one figure server renders every figure (figures.background): forked now, it
        # opens its OpenGL context while this process reads and segments, then draws the
        # segmentation figure during the meshing and the others from the forward model on
        server = start_figure_server(work) if options.figures else None

        quality: dict[str, QualityReport] = {}
        limits: list[threadpool_limits] = []

        def start_segmentation_figure(so_far: BuiltModels) -> None:
            if server is not None and so_far.source.ct is not None:
                server.segmentation(so_far.source.ct, so_far.source.labels)

        def start_model_figures_early(so_far: BuiltModels) -> None:
            # computed once, here: for the quality figure and quality.json
            quality.update(mesh_quality(so_far.meshed))
            if server is not None:
                # the server has the CT of the segmentation job already; the fields are
                # solved here (the server cannot factorise, figures.background), sharing
                # their two factorisations with the simulated lungs
                inputs = figure_inputs(replace(so_far, quality=dict(quality)), segmentation=False)
                server.models(replace(inputs, ct=None), _figure_fields(so_far))
                # the server renders on the second core from now on: threaded BLAS in here
                # would only contend with it (OpenBLAS threads spin on a busy core)
                limits.append(threadpool_limits(limits=1))

        figures = options.figures
        files: list[ForkedCall] = []

        def on_forward(so_far: BuiltModels) -> None:
            if figures:
                start_model_figures_early(so_far)
            # a child writes the files that need no inverse model while this process
            # makes it (in-process, when collected, where no child can be forked)
            files.append(ForkedCall(_write_model_files, so_far, work))

        try:
            b = build_models(
                ct,
                options,
                stages=stages,
                on_labels=start_segmentation_figure if figures else None,
                on_forward=on_forward,
            )
            b = replace(b, quality=dict(quality))
            # without a server (no fork here) everything renders in-process
            summary, quality = _write_build(b, work, stages, server, files[0] if files else None)
        finally:
            for job in [*([server] if server is not None else []), *files]:
                job.close()  # a failed build stops its children too
            for limit in limits:
                limit.restore_original_limits()
    summary.append(("stage times", _stage_times(stages.timings)))
    summary.append(("total time", f"{stages.total:.1f} s"))
    built = BuiltModels(
        b.source,
        b.meshed,
        b.fwd_model,
        b.rec_model,
        b.inv_model,
        b.options,
        dict(stages.timings),
        quality=quality,
        summary=summary,
    )
    log.debug("%s", build_report(built, out))
    return built


def _figure_fields(b: BuiltModels) -> FigureFields | None:
    """:func:`~eidors_bridge.figures.build.figure_fields` of ``b``; ``None`` (a warning)
    if solving failed: pictures are never fatal to a build."""
    try:
        return figure_fields(b)
    except Exception as exc:
        log.warning("solving for the sensitivity and current figures failed: %s", exc)
        return None


def _stage_times(timings: dict[str, float]) -> str:
    """``read and segment 9.1 s, meshes and electrodes 20.3 s, ...`` for the summary."""
    return ", ".join(f"{name} {t:.1f} s" for name, t in timings.items())


def build_report(b: BuiltModels, out: str | Path, *, with_quality_table: bool = False) -> str:
    """The text ``thoraxmesh build`` prints: the summary, optionally after the quality table.

    Parameters
    ----------
    b : BuiltModels
        As returned by :func:`build` (``quality`` and ``summary`` filled in).
    out : str or Path
        The output folder, named in the summary's title.
    with_quality_table : bool
        Put the full TetGen-style quality histograms (about 70 lines, also in
        ``quality.txt``) first; the summary has the headline figures either way.

    Returns
    -------
    str
        One or two tables, no trailing newline.
    """
    summary = format_table(b.summary, title=f"\nthoraxmesh build -> {out}")
    if not with_quality_table:
        return summary.lstrip("\n")
    return "\n".join((quality_table(b.quality), summary))
