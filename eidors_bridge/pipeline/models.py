"""What ``thoraxmesh build`` is asked for and what it makes: :class:`BuildOptions`,
:class:`BuiltModels`.

A module of its own so that the build (:mod:`eidors_bridge.pipeline.build`) and its
figures (:mod:`eidors_bridge.figures.build`) both import it and neither imports the other.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from eidors_bridge.errors import FormatError
from eidors_bridge.pipeline.hyperparameter import RULES
from meshgen.conductivity import conductivities as conductivity_table
from meshgen.electrodes import Layout, default_layout
from meshgen.electrodes.layout import layout_to_json
from meshgen.quality import QualityReport
from meshgen.regions import parse_regions
from meshgen.sizes import MeshSizes, get_sizes
from meshgen.thorax import LabelInput, MeshedThorax, ring_stimulation
from solver.checks import check_number
from solver.errors import SolverError
from solver.model import ForwardModel, InverseModel

__all__ = ["INPUT_KINDS", "INVERSE_KINDS", "PRIORS", "BuildOptions", "BuiltModels"]

#: ``RtR_prior`` choices of the inverse model.
PRIORS = ("laplace", "noser", "tikhonov")
#: What the input file is.
INPUT_KINDS = ("auto", "ct", "labels", "totalseg")
#: Reconstruction meshes of the dual model: 3D-3D or 3D-2D (slab).
INVERSE_KINDS = ("3d", "2d")


@dataclass(frozen=True)
class BuildOptions:
    """Every choice ``thoraxmesh build`` makes (all recorded in ``build.json``).

    Parameters
    ----------
    sizes : MeshSizes or str
        Mesh preset name or explicit sizes (:mod:`meshgen.sizes`).
    layout : Layout, optional
        Electrodes; default 2 rings x 16 circles of radius 10 mm.
    improve : bool
        Mesh improvement after TetGen.
    electrode_mesh_size, inverse_electrode_mesh_size : float, optional
        Electrode triangle sizes in metres.
    inj, meas : str
        Drive and measurement patterns (EIDORS ``mk_stim_patterns`` syntax).
    meas_current : bool
        Keep measurements on driven electrodes.
    amplitude : float
        Drive current, A.
    hyperparameter : float or {"lcurve", "gcv"}
        One-step GN hyperparameter written into ``inv_model`` (EIDORS squares it).
        ``"lcurve"`` / ``"gcv"``: chosen on a simulated frame (lungs at 0.3 S/m in 1 S/m),
        so that EIDORS's ``inv_solve`` gives a sensible image of lung-sized changes
        straight away (its default 0.03 is far too strong for 0.01 A drives).
    prior : str
        ``RtR_prior`` of the inverse model: ``"laplace"``, ``"noser"``, ``"tikhonov"``.
    input_kind : str
        ``"auto"``, ``"ct"``, ``"labels"`` or ``"totalseg"``.
    ct_path : str, optional
        ``--ct``: the CT alongside a label or TotalSegmentator input.
    spacing : tuple of float, optional
        Voxel size (mm) for ``.npy`` input.
    figures : bool
        Make the PNGs and ``report.html``.
    phantom_spacing : float
        Voxel size (mm) of the built-in phantom, when no input is given.
    allow_implausible : bool
        Go on (with warnings) past the plausibility checks: voxel size, body volume,
        electrodes on the faces where the image cuts through the body
        (:mod:`meshgen.segment.plausibility`).
    inverse : {"3d", "2d"}
        Reconstruction mesh of the dual model: the coarse 3D thorax (3D-3D) or triangles
        of the cross-section at the belt plane with the conductivity constant in z
        through a slab (3D-2D, :mod:`meshgen.tetra.slab2d`, :mod:`solver.c2f_slab`).
    slab : float, optional
        Full slab thickness in mm for ``inverse="2d"`` (EIDORS ``z_depth`` is half of
        it); default: the inverse edge length plus the distance between the outer rings.
    regions : str
        Organs of the forward mesh, comma-separated groups of :mod:`meshgen.regions`
        (``"lungs,heart,bone"``; the lungs always).
    conductivities : dict of str to float, optional
        Tissue conductivities (S/m) overriding the defaults of :mod:`meshgen.conductivity`;
        recorded in ``conductivities.json`` (written whenever this is given or the mesh
        has organs besides the lungs) for ``thoraxmesh simulate``.

    Raises
    ------
    BridgeError
        On construction, for any value that cannot work: a non-positive or non-finite
        amplitude, hyperparameter, spacing or mesh size, an unknown prior or input kind,
        or drive / measurement patterns that do not fit the layout; contact impedances
        are checked by :class:`~meshgen.electrodes.Layout`. Nothing is meshed before.
    """

    sizes: MeshSizes | str = "default"
    layout: Layout | None = None
    improve: bool = True
    electrode_mesh_size: float | None = None
    inverse_electrode_mesh_size: float | None = None
    inj: str = "{ad}"
    meas: str = "{ad}"
    meas_current: bool = False
    amplitude: float = 0.01
    hyperparameter: float | str = "lcurve"
    prior: str = "laplace"
    input_kind: str = "auto"
    ct_path: str | None = None
    spacing: tuple[float, float, float] | None = None
    figures: bool = True
    phantom_spacing: float = 3.0
    allow_implausible: bool = False
    inverse: str = "3d"
    slab: float | None = None
    regions: str = "lungs"
    conductivities: dict[str, float] | None = None

    def __post_init__(self) -> None:
        # every value is checked here, before any reading or meshing (a zero amplitude
        # used to give NaN data after minutes of meshing)
        def number(value: object, name: str, unit: str) -> float:
            return check_number(value, name, gt=0.0, unit=unit, error=FormatError)

        number(self.amplitude, "amplitude", "A")
        number(self.phantom_spacing, "phantom_spacing", "mm")
        if not (isinstance(self.hyperparameter, str) and self.hyperparameter in RULES):
            if isinstance(self.hyperparameter, str):
                raise FormatError(
                    f"hyperparameter {self.hyperparameter!r}: give a number (e.g. 0.03), "
                    f"{' or '.join(RULES)}"
                )
            number(self.hyperparameter, "hyperparameter", "(e.g. 0.03), lcurve or gcv")
        for name in ("electrode_mesh_size", "inverse_electrode_mesh_size"):
            if getattr(self, name) is not None:
                number(getattr(self, name), name, "m")
        if self.spacing is not None:
            if len(self.spacing) != 3:
                raise FormatError(f"spacing needs 3 voxel sizes in mm, got {self.spacing!r}")
            for axis, v in zip("xyz", self.spacing, strict=True):
                number(v, f"spacing {axis}", "mm")
        if self.slab is not None:
            number(self.slab, "slab", "mm")
            if self.inverse != "2d":
                raise FormatError("slab: a slab thickness needs inverse='2d' (--inverse 2d)")
        for name, allowed in (
            ("prior", PRIORS),
            ("input_kind", INPUT_KINDS),
            ("inverse", INVERSE_KINDS),
        ):
            if getattr(self, name) not in allowed:
                raise FormatError(
                    f"{name} {getattr(self, name)!r}: choose from {', '.join(allowed)}"
                )
        get_sizes(self.sizes)  # a preset name or valid sizes, else a clear error now
        parse_regions(self.regions)
        if self.conductivities is not None:
            conductivity_table(self.conductivities, "conductivities")
        layout = self.resolved_layout()
        try:
            ring_stimulation(
                layout,
                layout.n_elec,
                inj=self.inj,
                meas=self.meas,
                meas_current=self.meas_current,
                amplitude=self.amplitude,
            )
        except SolverError as exc:
            raise FormatError(
                f"stimulation --inj {self.inj!r} --meas {self.meas!r}: {exc}"
            ) from None

    @property
    def organs(self) -> tuple[int, ...]:
        """Organ labels of the forward mesh (:func:`meshgen.regions.parse_regions`)."""
        return parse_regions(self.regions)

    def resolved_layout(self) -> Layout:
        """The layout, the default 2 x 16 ring set-up when none was given."""
        return self.layout if self.layout is not None else default_layout()

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready record of the options."""
        d = {k: v for k, v in asdict(self).items() if k not in ("sizes", "layout")}
        d["sizes"] = asdict(get_sizes(self.sizes))
        d["preset"] = self.sizes if isinstance(self.sizes, str) else "custom"
        d["layout"] = layout_to_json(self.resolved_layout())
        return d


@dataclass(frozen=True, eq=False)
class BuiltModels:
    """What :func:`build_models` makes.

    Attributes
    ----------
    source : LabelInput
        Labels (and CT) the meshes came from.
    meshed : MeshedThorax
        Surfaces, both tet meshes, electrodes as measured on each.
    fwd_model : ForwardModel
        Fine model with lungs as regions (no ``coarse2fine``).
    rec_model : ForwardModel
        Coarse thorax-only model with the same electrode layout; with
        ``options.inverse == "2d"`` the 2D triangle mesh of the belt-plane section (no
        electrodes).
    inv_model : InverseModel
        Dual model: ``fwd_model`` with ``coarse2fine``, ``rec_model`` coarse (3D-3D, or
        3D-2D with the slab map).
    options : BuildOptions
        The choices the models were made with.
    timings : dict
        Seconds per stage.
    quality : dict of str to QualityReport
        ``{"forward": ..., "inverse": ...}`` once the files are written
        (:func:`~eidors_bridge.pipeline.build.write_build`), else empty.
    summary : list of (str, str)
        The rows of the build summary once the files are written, else empty.
    """

    source: LabelInput
    meshed: MeshedThorax
    fwd_model: ForwardModel
    rec_model: ForwardModel
    inv_model: InverseModel
    options: BuildOptions
    timings: dict[str, float] = field(default_factory=dict)
    quality: dict[str, QualityReport] = field(default_factory=dict)
    summary: list[tuple[str, str]] = field(default_factory=list)
