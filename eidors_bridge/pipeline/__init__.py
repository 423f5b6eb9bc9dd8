"""The model-folder pipeline: build, simulate, reconstruct.

``build`` (CT to EIDORS models in a folder; ``models`` holds its options and result),
``simulate`` (homogeneous and lung frames on a built folder), ``reconstruct`` (images on a
built folder, with the paper's lung-volume ``recovery``), ``eidors_files`` (forward data
and images from EIDORS files alone); ``hyperparameter`` (the ``VALUE|lcurve|gcv`` choice
of every command), ``outdir`` (all-or-nothing output folders) and ``progress`` (stage
bars and log lines).
"""

from eidors_bridge.pipeline.build import (
    build,
    build_models,
    build_report,
    write_build,
)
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
from eidors_bridge.pipeline.recovery import (
    LungRecovery,
    lung_recovery,
    otsu_threshold,
)
from eidors_bridge.pipeline.simulate import (
    SIM_FILES,
    LungFrames,
    add_noise,
    simulate_dir,
    simulate_lungs,
)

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
