"""The meshgen half of the pipeline: CT or labels in, thorax meshes with electrodes out.

:func:`load_labels` reads a label volume or segments a CT (or makes the built-in phantom);
:func:`mesh_thorax` builds the forward and inverse tetrahedral meshes with the same
electrode layout imprinted in both skins; :func:`forward_model` turns a meshed thorax into
a :class:`solver.model.ForwardModel`. ``thoraxmesh mesh`` and ``thoraxmesh build`` both
run through here.
"""

from __future__ import annotations

import inspect
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from meshgen import labels as L
from meshgen.electrodes import (
    ElectrodeInfo,
    Layout,
    electrodes_from_mesh,
    imprint_thorax_surfaces,
    mesh_electrode_infos,
)
from meshgen.electrodes.placement import check_crop_faces
from meshgen.errors import ElectrodeError, SegmentationError
from meshgen.io import read_volume
from meshgen.phantom import make_phantom
from meshgen.regions import DEFAULT_REGIONS, check_regions_present
from meshgen.segment.pipeline import segment_ct
from meshgen.segment.plausibility import check_plausibility, check_spacing_plausible
from meshgen.segment.totalseg import (
    is_totalseg_folder,
    looks_like_totalseg,
    read_totalseg,
    totalseg_to_labels,
)
from meshgen.sizes import MeshSizes
from meshgen.surface.extract import ThoraxMaskJob
from meshgen.tetra.mesh import ThoraxMeshes, mesh_labels
from meshgen.types import TetMesh, Volume
from solver.model import ForwardModel, Stimulation
from solver.stim import mk_stim_patterns

__all__ = [
    "LabelInput",
    "MeshedThorax",
    "forward_model",
    "load_labels",
    "mesh_thorax",
    "ring_stimulation",
]

log = logging.getLogger(__name__)

#: Options of :func:`segment_ct` (the heart segmenter is an option there once it exists).
_SEGMENT_OPTIONS = frozenset(inspect.signature(segment_ct).parameters)

#: Region names of the forward model, in the order of ``ForwardModel.regions``.
REGION_NAMES = {
    L.SOFT_TISSUE: "soft_tissue",
    L.RIGHT_LUNG: "right_lung",
    L.LEFT_LUNG: "left_lung",
    L.BONE: "bone",
    L.AIRWAY: "airway",
    L.HEART: "heart",
    L.GREAT_VESSELS: "great_vessels",
}


@dataclass(frozen=True, eq=False)
class LabelInput:
    """A label volume and where it came from.

    Attributes
    ----------
    labels : Volume
        :mod:`meshgen.labels` values on the CT grid.
    ct : Volume or None
        The CT in HU when the input was a CT (or the phantom), for figures.
    info : dict
        Source (``"phantom (...)"`` for the built-in one), kind (``"labels"`` or ``"ct"``),
        segmentation time, volumes, thresholds.
    thorax_mask : ThoraxMaskJob or None
        The thorax mask started during the segmentation (``load_labels(on_body=)``), for
        :func:`mesh_thorax` (``thorax_mask=``).
    """

    labels: Volume
    ct: Volume | None
    info: dict[str, Any] = field(default_factory=dict)
    thorax_mask: ThoraxMaskJob | None = field(default=None, repr=False)


def _describe_labels() -> str:
    return ", ".join(f"{k} {v}" for k, v in L.NAMES.items())


def load_labels(
    path: str | Path | None,
    *,
    kind: str = "auto",
    spacing: float | Sequence[float] | None = None,
    phantom_spacing: float = 3.0,
    allow_implausible: bool = False,
    heart: bool = False,
    ct_path: str | Path | None = None,
    on_body: Callable[[Volume], Any] | None = None,
) -> LabelInput:
    """Read a label volume, or read and segment a CT; ``None`` gives the built-in phantom.

    Parameters
    ----------
    path : str, Path or None
        Label volume (integers 0..5) or CT (.nii/.nii.gz, .nrrd, .mha/.mhd, .npy with
        ``spacing``, a DICOM folder). ``None``: the synthetic phantom of
        :mod:`meshgen.phantom`, segmented like a CT.
    kind : {"auto", "ct", "labels", "totalseg"}
        What the file is; ``"auto"`` takes integer volumes with values in 0..7 as labels,
        integer volumes with TotalSegmentator v2 lung lobes (and folders of masks named
        like its structures) as TotalSegmentator output
        (:mod:`meshgen.segment.totalseg`), anything else as a CT.
    spacing : float or sequence of 3 floats, optional
        Voxel size in mm, for ``.npy``.
    phantom_spacing : float
        Voxel size of the phantom, mm.
    allow_implausible : bool
        Go on (with a logged warning) when the voxel size or the body volume is outside
        the plausible range of :mod:`meshgen.segment.plausibility`.
    heart : bool
        Segment the heart too when the input is a CT (``--regions ...,heart``), with the
        heart segmenter of :func:`~meshgen.segment.pipeline.segment_ct` when it has one.
    ct_path : str or Path, optional
        The CT alongside a label or TotalSegmentator input (same grid): for figures and,
        with TotalSegmentator labels, for the body outline.
    on_body : callable, optional
        When a CT is segmented: called with its final body mask as soon as it is known
        (``segment_ct(on_body=)``).

    Returns
    -------
    LabelInput

    Raises
    ------
    CTReadError
        The file is missing or unreadable.
    SegmentationError
        A label volume in another numbering, segmentation failed (no body, no lungs), or
        an implausible voxel size or body volume (unless ``allow_implausible``).

    Notes
    -----
    ``info["plausibility"]`` holds the body volume and the left/right check
    (:func:`~meshgen.segment.plausibility.check_plausibility`); a suspected left/right
    swap is a logged warning there, not an error.
    """

    info: dict[str, Any] = {}
    if path is None:
        ct = make_phantom(spacing_mm=phantom_spacing).ct
        log.info("no input given: the built-in synthetic thorax phantom")
        info.update(input=f"phantom (spacing {phantom_spacing:g} mm)", kind="ct")
    else:
        info["input"] = str(path)
        ct_given = _read_ct_alongside(ct_path, spacing)
        if kind == "totalseg" or (kind == "auto" and is_totalseg_folder(path)):
            return _totalseg_input(path, ct_given, info, allow_implausible)
        vol = read_volume(path, spacing=spacing)
        check_spacing_plausible(vol, str(path), allow_implausible=allow_implausible)
        data = np.asarray(vol.data)
        integer = np.issubdtype(data.dtype, np.integer) and data.size > 0
        lo, hi = (int(data.min()), int(data.max())) if integer else (-1, -1)
        is_labels = integer and lo >= 0 and hi <= max(L.NAMES)
        if kind == "auto" and integer and hi > max(L.NAMES) and looks_like_totalseg(data):
            log.info("%s: TotalSegmentator v2 labels (lung lobes 10-14 present)", path)
            return _totalseg_input(vol, ct_given, info, allow_implausible)
        if kind == "auto" and integer and lo >= 0 and max(L.NAMES) < hi < 1024:
            n_values = int(np.count_nonzero(np.bincount(data.ravel())))
            if n_values <= 256:
                raise SegmentationError(
                    f"{path} looks like a label volume in another numbering ({n_values} "
                    f"values up to {hi}, e.g. TotalSegmentator); convert it to thoraxmesh "
                    f"labels ({_describe_labels()}) or pass --input-kind ct if it is a CT"
                )
        if kind == "labels" and not is_labels:
            raise SegmentationError(
                f"{path}: not a thoraxmesh label volume (integers 0..{max(L.NAMES)}: "
                f"{_describe_labels()}); got {data.dtype} values {data.min()}..{data.max()}"
            )
        if kind in ("auto", "labels") and is_labels:
            info["kind"] = "labels"
            labels = vol.with_data(data.astype(np.uint8, copy=False))
            info["plausibility"] = check_plausibility(
                labels, str(path), allow_implausible=allow_implausible
            )
            return LabelInput(labels, _same_grid(ct_given, labels), info)
        if not (np.issubdtype(data.dtype, np.integer) or np.issubdtype(data.dtype, np.floating)):
            raise SegmentationError(f"{path}: voxels of type {data.dtype} are not CT numbers")
        ct = vol.with_data(data.astype(np.float32, copy=False))
        info["kind"] = "ct"
    t0 = time.perf_counter()
    res = segment_ct(
        ct,
        **({"heart": True} if heart and "heart" in _SEGMENT_OPTIONS else {}),
        on_body=on_body,
    )
    info.update(
        segmentation_s=round(time.perf_counter() - t0, 3),
        segmented_volumes_ml=res.volumes_ml,
        thresholds=res.thresholds,
        plausibility=check_plausibility(
            res.labels, info["input"], allow_implausible=allow_implausible
        ),
    )
    return LabelInput(res.labels, ct, info)


def _read_ct_alongside(ct_path: str | Path | None, spacing) -> Volume | None:
    """The ``--ct`` volume in HU (float32), or None."""
    if ct_path is None:
        return None
    vol = read_volume(ct_path, spacing=spacing)
    return vol.with_data(np.asarray(vol.data, dtype=np.float32))


def _same_grid(ct: Volume | None, labels: Volume) -> Volume | None:
    """``ct`` if it is on the grid of ``labels``; refuses a CT on another grid."""
    if ct is not None and (
        ct.shape != labels.shape or not np.allclose(ct.affine, labels.affine, atol=1e-3)
    ):
        raise SegmentationError(
            f"--ct: the CT grid {ct.shape} differs from the labels' {labels.shape} (affines "
            "must match too); give the CT the labels were made from"
        )
    return ct


def _totalseg_input(
    src: str | Path | Volume, ct: Volume | None, info: dict[str, Any], allow_implausible: bool
) -> LabelInput:
    """TotalSegmentator output (file, folder or an already read volume) as a LabelInput."""
    if isinstance(src, Volume):
        labels = totalseg_to_labels(src, ct=ct)
        ts_info = {"body": "CT body segmentation" if ct is not None else "hull of the labels"}
    else:
        labels, ts_info = read_totalseg(src, ct=ct)
    info.update(kind="totalseg", totalseg=ts_info)
    info["plausibility"] = check_plausibility(
        labels, info["input"], allow_implausible=allow_implausible
    )
    return LabelInput(labels, ct, info)


@dataclass(frozen=True, eq=False)
class MeshedThorax:
    """Forward and inverse meshes with the electrodes measured on each.

    Attributes
    ----------
    meshes : ThoraxMeshes
        Surfaces, forward and inverse :class:`~meshgen.types.TetMesh`, stage timings.
    fwd_electrodes, inv_electrodes : list of ElectrodeInfo
        Electrodes as imprinted and measured on each mesh (empty without a layout).
    layout : Layout or None
    """

    meshes: ThoraxMeshes
    fwd_electrodes: list[ElectrodeInfo]
    inv_electrodes: list[ElectrodeInfo]
    layout: Layout | None


def mesh_thorax(
    labels: Volume,
    sizes: str | MeshSizes = "default",
    *,
    layout: Layout | None = None,
    improve: bool = True,
    electrode_mesh_size: float | None = None,
    inverse_electrode_mesh_size: float | None = None,
    landmarks: dict[str, float] | None = None,
    allow_implausible: bool = False,
    organs: Sequence[int] = DEFAULT_REGIONS,
    thorax_mask: ThoraxMaskJob | None = None,
) -> MeshedThorax:
    """Surfaces, electrodes and both tetrahedral meshes of a segmented thorax.

    Parameters
    ----------
    labels : Volume
        :mod:`meshgen.labels` values.
    sizes : str or MeshSizes
        Preset (``"coarse"``, ``"default"``, ``"ultra-fine"``) or explicit sizes.
    layout : Layout, optional
        Electrodes to imprint in both skins (the same layout; the inverse skin gets the
        forward electrodes re-placed at the same ring heights and arc fractions).
    improve : bool
        Run the mesh-improvement pass after TetGen.
    electrode_mesh_size, inverse_electrode_mesh_size : float, optional
        Electrode triangle size (metres) on the forward / inverse skin.
    landmarks : dict of str to float, optional
        Landmark heights (RAS mm) that ring heights may refer to (``carina-70mm``).
    allow_implausible : bool
        Go on (with a warning) when electrodes land on the flat faces where the image
        cuts through the body (:func:`~meshgen.electrodes.placement.check_crop_faces`).
    organs : sequence of int
        Organ labels meshed as forward-mesh regions (:func:`meshgen.regions.parse_regions`;
        default the lungs).
    thorax_mask : ThoraxMaskJob, optional
        The thorax mask started before (:func:`~meshgen.surface.extract.start_thorax_mask`);
        see :func:`~meshgen.surface.extract.extract_surfaces`.

    Returns
    -------
    MeshedThorax

    Raises
    ------
    SurfaceError, TetgenError, ElectrodeError
    RegionError
        A chosen organ has no voxels in ``labels``.
    """
    check_regions_present(labels, organs)
    found: dict[str, list[ElectrodeInfo]] = {}

    def refuse_crop_faces(sites) -> None:
        # before imprinting and TetGen: a ring on a crop face is refused in seconds
        check_crop_faces(
            labels,
            [e.number for e in sites],
            np.array([e.centre for e in sites]),
            allow_implausible=allow_implausible,
        )

    def imprint(surfaces):
        surfaces, found["fwd"], found["inv"] = imprint_thorax_surfaces(
            surfaces,
            layout,
            landmarks=landmarks,
            mesh_size=electrode_mesh_size,
            inverse_mesh_size=inverse_electrode_mesh_size,
            on_placed=refuse_crop_faces,
        )
        return surfaces

    meshes = mesh_labels(
        labels,
        sizes,
        improve=improve,
        prepare_surfaces=imprint if layout is not None else None,
        organs=organs,
        thorax_mask=thorax_mask,
    )
    if layout is None:
        return MeshedThorax(meshes, [], [], None)
    return MeshedThorax(
        meshes,
        mesh_electrode_infos(meshes.forward, found["fwd"]),
        mesh_electrode_infos(meshes.inverse, found["inv"]),
        layout,
    )


def ring_stimulation(
    layout: Layout | None,
    n_elec: int,
    *,
    inj: str = "{ad}",
    meas: str = "{ad}",
    meas_current: bool = False,
    amplitude: float = 0.01,
) -> tuple[list[Stimulation], np.ndarray]:
    """EIDORS-style patterns for a layout: per ring when the rings are alike.

    Rings of equal size without extra explicit electrodes get
    ``mk_stim_patterns(n_per_ring, n_rings, inj, meas, opts, amplitude)`` (each ring driven
    and measured on its own, as EIDORS does for several rings); anything else is treated
    as one ring of all ``n_elec`` electrodes in device order.

    Returns
    -------
    stimulation : list of Stimulation
    meas_select : ndarray of bool
        Which of the full measurement set are kept.
    """
    opts = ["meas_current" if meas_current else "no_meas_current"]
    rings = list(layout.rings) if layout is not None else []
    sizes = {r.n_elec for r in rings}
    alike = rings and len(sizes) == 1 and sum(r.n_elec for r in rings) == n_elec
    if alike:
        return mk_stim_patterns(sizes.pop(), len(rings), inj, meas, opts, amplitude)
    return mk_stim_patterns(n_elec, 1, inj, meas, opts, amplitude)


def _ground_node(nodes: np.ndarray) -> int:
    # Any node will do for measurements (they are differences); the one nearest the
    # centroid keeps the potentials symmetric and is what users expect to see.
    return int(np.argmin(np.linalg.norm(nodes - nodes.mean(axis=0), axis=1)))


def forward_model(
    mesh: TetMesh,
    electrodes: Sequence[ElectrodeInfo],
    stimulation: Sequence[Stimulation],
    *,
    name: str,
    meas_select: np.ndarray | None = None,
) -> ForwardModel:
    """A solver forward model of a meshed thorax.

    Parameters
    ----------
    mesh : TetMesh
        Boundary markers ``k`` mark electrode ``k``.
    electrodes : sequence of ElectrodeInfo
        In device order (contact impedances and names come from here).
    stimulation : sequence of Stimulation
    name : str
    meas_select : ndarray of bool, optional

    Returns
    -------
    ForwardModel
        Regions named ``soft_tissue``, ``right_lung``, ``left_lung`` (those present), in
        label order; boundary = the mesh's outer triangles.

    Raises
    ------
    ElectrodeError
        Fewer electrodes in the mesh than described.
    """
    if not electrodes:
        raise ElectrodeError("a forward model needs electrodes; give a layout")
    elecs = electrodes_from_mesh(mesh, infos=electrodes)
    regions = {
        REGION_NAMES.get(int(r), f"region_{int(r)}"): np.flatnonzero(mesh.elem_regions == r)
        for r in np.unique(mesh.elem_regions)
    }
    return ForwardModel(
        nodes=mesh.nodes,
        elems=mesh.elems,
        electrodes=elecs,
        stimulation=stimulation,
        gnd_node=_ground_node(mesh.nodes),
        regions=regions,
        boundary=mesh.boundary,
        meas_select=meas_select,
        name=name,
    )
