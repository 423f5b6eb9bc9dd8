"""The model-folder pipeline: build, simulate, reconstruct.

``build`` (CT to EIDORS models in a folder; ``models`` holds its options and result),
``simulate`` (homogeneous and lung frames on a built folder), ``reconstruct`` (images on a
built folder, with the paper's lung-volume ``recovery``), ``eidors_files`` (forward data
and images from EIDORS files alone); ``hyperparameter`` (the ``VALUE|lcurve|gcv`` choice
of every command), ``outdir`` (all-or-nothing output folders) and ``progress`` (stage
bars and log lines).

Names are imported at their first use (:mod:`meshgen.lazy`): ``import
eidors_bridge.pipeline.models`` (``thoraxmesh build --help``) does not pull in the
reconstruction, the measured-data readers and the figures.
"""

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

from meshgen.lazy import lazy_attributes

if TYPE_CHECKING:  # the names for type checkers and linters; at run time see below
    from eidors_bridge.pipeline.build import build, build_models, build_report, write_build
    from eidors_bridge.pipeline.eidors_files import (
        check_solvable,
        forward_data,
        load_conductivity,
        load_frames,
        reconstruct_image,
    )
    from eidors_bridge.pipeline.models import BuildOptions, BuiltModels
    from eidors_bridge.pipeline.reconstruct import (
        StudyResult,
        reconstruct_study,
        uses_device_data,
    )
    from eidors_bridge.pipeline.recovery import LungRecovery, lung_recovery, otsu_threshold
    from eidors_bridge.pipeline.simulate import (
        SIM_FILES,
        LungFrames,
        add_noise,
        simulate_dir,
        simulate_lungs,
    )

_MODULES = {
    "eidors_bridge.pipeline.build": ("build_models", "build_report", "write_build"),
    "eidors_bridge.pipeline.eidors_files": (
        "check_solvable",
        "forward_data",
        "load_conductivity",
        "load_frames",
        "reconstruct_image",
    ),
    "eidors_bridge.pipeline.models": ("BuildOptions", "BuiltModels"),
    "eidors_bridge.pipeline.reconstruct": ("StudyResult", "reconstruct_study", "uses_device_data"),
    "eidors_bridge.pipeline.recovery": ("LungRecovery", "lung_recovery", "otsu_threshold"),
    "eidors_bridge.pipeline.simulate": (
        "SIM_FILES",
        "LungFrames",
        "add_noise",
        "simulate_dir",
        "simulate_lungs",
    ),
}
# ``build`` is both a submodule and its main function: not in the table (lazy_attributes
# refuses such a name), resolved by ``__getattr__`` below and kept by ``_Package``
_lazy_getattr, _lazy_dir = lazy_attributes(
    __name__, {name: mod for mod, names in _MODULES.items() for name in names}
)


class _Package(types.ModuleType):
    """This package's module type: ``build`` stays the function.

    Importing a submodule sets the package attribute of its name to the module; for
    ``pipeline.build`` that would hide the function ``from eidors_bridge.pipeline import
    build`` has always given (the module stays ``sys.modules["eidors_bridge.pipeline.build"]``
    for ``from eidors_bridge.pipeline.build import ...``).
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "build" and isinstance(value, types.ModuleType):
            value = value.build
        super().__setattr__(name, value)


def __getattr__(name: str) -> Any:
    if name == "build":
        importlib.import_module(f"{__name__}.build")  # sets the attribute (see _Package)
        return sys.modules[__name__].__dict__["build"]
    return _lazy_getattr(name)


def __dir__() -> list[str]:
    return sorted({*_lazy_dir(), "build"})


sys.modules[__name__].__class__ = _Package

__all__ = [
    "SIM_FILES",
    "BuildOptions",
    "BuiltModels",
    "LungFrames",
    "LungRecovery",
    "StudyResult",
    "add_noise",
    "build",
    "build_models",
    "build_report",
    "check_solvable",
    "forward_data",
    "load_conductivity",
    "load_frames",
    "lung_recovery",
    "otsu_threshold",
    "reconstruct_image",
    "reconstruct_study",
    "simulate_dir",
    "simulate_lungs",
    "uses_device_data",
    "write_build",
]
