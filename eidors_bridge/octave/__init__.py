"""GNU Octave and EIDORS: find them, run the project's scripts, cross-check the solver.

``runner`` finds Octave (``OCTAVE_EXECUTABLE``) and EIDORS (``EIDORS_DIR``) and runs scripts
with a hard timeout; ``crosscheck`` compares thoraxmesh with EIDORS on the same model files.
"""

from eidors_bridge.octave.crosscheck import (
    TOLERANCES,
    CrosscheckReport,
    CrosscheckRow,
    crosscheck,
    load_models,
)
from eidors_bridge.octave.runner import (
    DEFAULT_TIMEOUT,
    OctaveRun,
    check_file,
    eidors_dir,
    octave_executable,
    run_script,
    scripts_dir,
)

__all__ = [
    "DEFAULT_TIMEOUT",
    "TOLERANCES",
    "CrosscheckReport",
    "CrosscheckRow",
    "OctaveRun",
    "check_file",
    "crosscheck",
    "eidors_dir",
    "load_models",
    "octave_executable",
    "run_script",
    "scripts_dir",
]
