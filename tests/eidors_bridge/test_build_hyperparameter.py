"""The build's eager L-curve choice equals the plain one (issue 15: the scan no longer forms
images, and the build prepares its Jacobian while the coarse-to-fine map is made)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import _typical_hyperparameter, build_models


@pytest.mark.slow
def test_phantom_build_chooses_what_a_fresh_model_chooses(tmp_path):
    # The value itself is not pinned: the phantom's meshes differ in their last bits between
    # CPU types (numpy's SIMD loops, OpenBLAS's kernels), and the L-curve's corner moved one
    # step of its 10^(1/10) grid between an Intel Xeon (3.16e-5) and an AMD EPYC (3.98e-5).
    args = build_parser().parse_args(
        ["build", "--phantom", "--out", str(tmp_path / "b"), "--preset", "coarse",
         "--hyperparameter", "lcurve"]
    )  # fmt: skip
    inv = build_models(None, options_from_args(args)).inv_model
    # the same inverse model with electrodes of its own: no system, factorisation or
    # linearisation shared with the build's
    fwd = inv.fwd_model
    fresh = inv.with_(fwd_model=fwd.with_(electrodes=[copy.copy(e) for e in fwd.electrodes]))
    hp = _typical_hyperparameter(fresh, "lcurve")
    assert inv.hyperparameter == pytest.approx(hp, rel=1e-10)
    grid_step = np.log10(hp) * 10  # the scan's grid: 10 values per decade from 1e-5
    assert grid_step == pytest.approx(round(grid_step), abs=1e-9)
    assert 1e-5 < hp < 10.0
