"""Shared fixtures and skip rules.

Real data lives outside the repository in ``../shared/data`` (or ``$THORAXMESH_DATA``);
tests that need it skip with the reason when it is absent.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA_DIR = Path(os.environ.get("THORAXMESH_DATA", REPO.parent / "shared" / "data"))


def data_file(*parts: str) -> Path:
    """Path of a real-data file; skips the calling test when it is missing."""
    path = DATA_DIR.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data {path} not present (set THORAXMESH_DATA to the shared data folder)")
    return path


@pytest.fixture
def shared_data():
    """The data-file lookup as a fixture: ``shared_data('ct', 'lidc_chest_ct_3mm.nii.gz')``."""
    return data_file


def octave_available() -> bool:
    exe = os.environ.get("OCTAVE_EXECUTABLE") or shutil.which("octave-cli")
    return bool(exe)


def pytest_collection_modifyitems(config, items):
    skip_oct = pytest.mark.skip(
        reason="GNU Octave (octave-cli) not found on PATH; apt-get install -y octave"
    )
    for item in items:
        if "octave" in item.keywords and not octave_available():
            item.add_marker(skip_oct)
