"""Reconstruct a difference image with an EIDORS inv_model, or on a built model folder.

Two forms:

* ``thoraxmesh reconstruct INV_MODEL.mat --ref DATA.mat --data DATA.mat --out IMG.mat``:
  the output holds ``img`` (``type='image'``, ``elem_data`` on the reconstruction mesh, one
  column per frame, that mesh as ``fwd_model``), as EIDORS ``inv_solve`` returns it.
* ``thoraxmesh reconstruct DIR [--ref REF --data DATA]`` on a ``thoraxmesh build`` folder:
  ``--ref``/``--data`` default to the ``thoraxmesh simulate`` files; writes
  ``DIR/reconstruction/`` (or ``--out``) with ``image.mat``, ``image.vtu``, PNGs and
  ``recovery.json`` (recovered lung volume, Dice, centre-of-mass errors for simulated
  data).

Data files are EIDORS data structs (``meas``) or a single numeric array (measurements x
frames); a multi-frame reference is averaged.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from eidors_bridge.errors import FormatError
from eidors_bridge.matfile import read_inverse_model, write_mat
from eidors_bridge.progress import format_table
from eidors_bridge.simulate import load_frames, reconstruct_image

NAME = "reconstruct"
HELP = "difference image from data files with an inv_model file or a built model folder"

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``thoraxmesh reconstruct``."""
    parser.add_argument(
        "model", help="EIDORS .mat file with an inv_model, or a folder written by thoraxmesh build"
    )
    parser.add_argument(
        "--ref",
        default=None,
        help="reference data (.mat data struct); with a folder default its sim_ref.mat",
    )
    parser.add_argument(
        "--data",
        default=None,
        help="data to image (.mat data struct); with a folder default its sim_data.mat",
    )
    parser.add_argument(
        "--out",
        default=None,
        help="output .mat (EIDORS image 'img') for a "
        "model file; output folder for a build folder (DIR/reconstruction)",
    )
    parser.add_argument("--var", default="img", help="variable name in the output .mat (img)")
    parser.add_argument(
        "--prior",
        choices=("laplace", "noser", "tikhonov"),
        default=None,
        help="override the model's RtR_prior",
    )
    parser.add_argument(
        "--hyperparameter",
        default=None,
        metavar="VALUE|lcurve|gcv",
        help="a value, or choose by L-curve corner / GCV minimum (build "
        "folder default: lcurve; model file default: the model's value)",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the PNGs")


def _hp(text: str | None):
    if text is None or text in ("lcurve", "gcv"):
        return text
    try:
        return float(text)
    except ValueError:
        raise FormatError(f"--hyperparameter {text!r}: give a number, lcurve or gcv") from None


def _run_folder(args: argparse.Namespace) -> int:
    from eidors_bridge.study import reconstruct_study

    hp = _hp(args.hyperparameter) if args.hyperparameter is not None else "lcurve"
    res = reconstruct_study(
        args.model,
        ref=args.ref,
        data=args.data,
        prior=args.prior,
        hyperparameter=hp,
        out=args.out,
        figures=not args.no_figures,
    )
    rows = [
        ("hyperparameter", f"{res.hyperparameter:.4g} ({res.method})"),
        (
            "image",
            f"{res.image.shape[0]} coarse elements"
            + (f" x {res.image.shape[1]} frames" if res.image.ndim == 2 else ""),
        ),
    ]
    for rule, r in res.recovery.items():
        rows.append(
            (
                f"lungs, {rule}",
                f"recovered {100 * r['recovered_share']:.1f} % of {r['true_volume_ml']:.0f}"
                f" mL, Dice {r['dice']:.3f}, centre error right {r['com_error_right_mm']:.1f}"
                f" mm / left {r['com_error_left_mm']:.1f} mm",
            )
        )
    rows += [(f"time {k}", f"{v:.2f} s") for k, v in res.timings.items()]
    rows.append(("written", f"{res.out}: {', '.join(res.files)}"))
    if (Path(args.model) / "build.json").exists() and not args.no_figures:
        from eidors_bridge.folder_report import write_folder_report

        rows.append(("report", str(write_folder_report(args.model))))
    print(format_table(rows, title="thoraxmesh reconstruct"))
    return 0


def run(args: argparse.Namespace) -> int:
    """Read model and data, reconstruct, write the image."""
    if Path(args.model).is_dir():
        return _run_folder(args)
    missing = [f"--{n}" for n in ("ref", "data", "out") if getattr(args, n) is None]
    if missing:
        raise FormatError(f"with an inv_model file, give {', '.join(missing)}")
    imdl = read_inverse_model(args.model)
    if args.prior is not None:
        imdl = imdl.with_(prior=args.prior)
    n_meas = imdl.fwd_model.n_meas or None
    ref = load_frames(args.ref, n_meas)
    data = load_frames(args.data, n_meas)
    hp = _hp(args.hyperparameter)
    if hp is not None:
        if isinstance(hp, str):
            from solver.hyperparameter import select_hyperparameter

            r = ref.mean(axis=1) if ref.ndim == 2 else ref
            hp = select_hyperparameter(imdl, r, data, method=hp).hp
        imdl = imdl.with_(hyperparameter=hp)
    t0 = time.perf_counter()
    img = reconstruct_image(imdl, ref, data)
    seconds = time.perf_counter() - t0
    write_mat(args.out, **{args.var: img})
    frames = 1 if img.elem_data.ndim == 1 else img.elem_data.shape[1]
    print(f"{args.out}: {frames} frame(s) on {img.elem_data.shape[0]} elements ({seconds:.2f} s)")
    return 0
