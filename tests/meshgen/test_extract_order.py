"""extract_surfaces forks the organ masks and surfaces: errors still come in organ order."""

from __future__ import annotations

import pytest

from meshgen import childproc
from meshgen import labels as L
from meshgen.errors import SurfaceError
from meshgen.surface import extract
from tests.meshgen.synthetic_labels import ellipsoid_labels


@pytest.mark.parametrize("forks", [True, False])
def test_the_first_failing_organ_mask_is_the_error_raised(monkeypatch, forks):
    if not forks:
        monkeypatch.setattr(childproc, "can_fork", lambda: False)
    calls = []

    def failing(labels, o, *args, **kwargs):
        calls.append(o)  # (in this process: the last organ, or every one without forks)
        raise SurfaceError(f"mask of organ {o} failed")

    monkeypatch.setattr(extract, "_organ_mask", failing)
    with pytest.raises(SurfaceError, match=f"organ {L.RIGHT_LUNG} failed"):
        extract.extract_surfaces(ellipsoid_labels(), "coarse")
    assert L.LEFT_LUNG in calls  # the last organ was made here, and its error held back
