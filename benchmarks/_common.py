"""What the benchmarks share: where the real data lives.

Not a benchmark itself. Scripts run as ``python benchmarks/bench_X.py`` find this module
because Python puts the script's folder first on the import path; the project itself is
imported as the installed package (``pip install -e .``).
"""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: The shared real-data folder: ``$THORAXMESH_DATA``, else ``../shared/data`` beside the
#: project (the same rule as ``tests/conftest.py``).
DATA_DIR = Path(os.environ.get("THORAXMESH_DATA", REPO.parent / "shared" / "data"))
