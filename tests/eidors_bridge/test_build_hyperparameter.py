"""The build's eager L-curve keeps its value (issue 15: the scan no longer forms images)."""

from __future__ import annotations

import pytest

from eidors_bridge.cli import build_parser
from eidors_bridge.commands.build import options_from_args
from eidors_bridge.pipeline.build import _typical_hyperparameter, build_models


@pytest.mark.slow
def test_phantom_build_keeps_its_lcurve_value(tmp_path):
    # the value the build stored in inv_model.mat before the scan stopped forming images,
    # on the phantom's meshes since the electrode coarsening's change (session 7: no
    # valence flips, 4 rounds); with the coarsening before it this tree still gives the
    # earlier meshes' 3.9810717055349695e-05, one step up the L-curve's 10^(1/10) grid
    args = build_parser().parse_args(
        ["build", "--phantom", "--out", str(tmp_path / "b"), "--preset", "coarse",
         "--hyperparameter", "0.03"]
    )  # fmt: skip
    inv = build_models(None, options_from_args(args)).inv_model
    hp = _typical_hyperparameter(inv, "lcurve")
    assert hp == pytest.approx(3.1622776601683795e-05, rel=1e-10)
