"""The one ``VALUE|lcurve|gcv`` parser and chooser (eidors_bridge.pipeline.hyperparameter)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from eidors_bridge.cli import main
from eidors_bridge.errors import FormatError
from eidors_bridge.pipeline.hyperparameter import choose_hyperparameter, parse_hyperparameter
from solver import InverseModel, forward, select_hyperparameter
from solver.examples import box_ring_model


def test_parse_values_and_rules():
    assert parse_hyperparameter("0.03") == 0.03
    assert parse_hyperparameter("1e-4") == 1e-4
    assert parse_hyperparameter("lcurve") == "lcurve"
    assert parse_hyperparameter("gcv") == "gcv"
    for bad in ("fast", "nan", "inf", ""):
        with pytest.raises(argparse.ArgumentTypeError, match="lcurve or gcv"):
            parse_hyperparameter(bad)


def test_cli_names_the_value_and_the_choices(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["reconstruct", "somewhere", "--hyperparameter", "fast"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--hyperparameter" in err and "'fast'" in err and "lcurve or gcv" in err


def test_choose_fixed_model_value_and_rules():
    box = box_ring_model()
    imdl = InverseModel(box, hyperparameter=0.05, prior="noser")
    vh = forward(box, 1.0).meas
    s = np.ones(box.n_elems)
    s[: box.n_elems // 4] = 0.5
    vi = forward(box, s).meas
    assert choose_hyperparameter(imdl, vh, vi, 0.01) == (0.01, "fixed", None)
    assert choose_hyperparameter(imdl, vh, vi, "0.01") == (0.01, "fixed", None)
    assert choose_hyperparameter(imdl, vh, vi, None) == (0.05, "fixed", None)
    value, method, curve = choose_hyperparameter(imdl, vh, vi, "gcv")
    assert method == "gcv" and value == select_hyperparameter(imdl, vh, vi, method="gcv").hp
    assert curve.method == "gcv"
    # "farthest": the rule sees only the data frame farthest from the reference
    frames = np.c_[vh * 1.0001, vi]
    far = choose_hyperparameter(imdl, vh, frames, "lcurve", frame="farthest")
    assert far.value == select_hyperparameter(imdl, vh, vi, method="lcurve").hp
    with pytest.raises(FormatError, match=r"'fast'.*lcurve or gcv"):
        choose_hyperparameter(imdl, vh, vi, "fast")
