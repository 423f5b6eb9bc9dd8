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

Measured recordings: ``--ref`` / ``--data`` take any device file thoraxmesh reads (GoeMF
``.get``, Sheffield ``.RAW``, Dräger ``.eit``, Montreal / IIRC / EIDORS ``.mat``) as
``FILE[#VARIABLE][:FRAMES]``, FRAMES being 0-based frames (``100-200``, ``0,5,9``) or
``auto-min[=N]`` / ``auto-max[=N]`` (lowest / highest global impedance: end-expiration /
end-inspiration), ``auto-ee`` / ``auto-ei`` (one end-expiration / end-inspiration frame
per breath). The device protocol is matched to the model, ``--electrode-order`` (or
``--first-electrode`` / ``--reverse-electrodes``) says where device electrode 1 sat, and
every data frame becomes one normalised difference image against the mean reference
frame (:mod:`eidors_bridge.measured.reconstruct`): ``image.mat`` (one column per frame),
``image.vtu``, ``frames.xdmf`` + ``frames.h5`` (time series), ``time_series.png``/``.gif``,
``global_signal.png``, ``ring_images.png``, ``clinical.png`` and ``measured.json`` (frames
per second of the real-time step, lung and left/right statistics, the TREND clinical
measures of :mod:`eidors_bridge.measured.clinical`).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from eidors_bridge.commands._console import say
from eidors_bridge.commands._numbers import (
    non_negative_int,
    positive_float,
    positive_int,
)
from eidors_bridge.commands._outputs import add_overwrite_argument
from eidors_bridge.errors import FormatError
from eidors_bridge.mat.greit_struct import greit_inv_model_to_struct
from eidors_bridge.mat.matfile import read_inverse_model, write_mat
from eidors_bridge.measured.protocol import ORDER_PRESETS
from eidors_bridge.measured.reconstruct import DeviceOptions, prepare_measured, reconstruct_measured
from eidors_bridge.pipeline.eidors_files import load_frames, reconstruct_image
from eidors_bridge.pipeline.greit import (
    build_greit,
    frames_per_second,
    greit_image_struct,
    greit_study,
)
from eidors_bridge.pipeline.hyperparameter import choose_hyperparameter, parse_hyperparameter
from eidors_bridge.pipeline.outdir import atomic_outputs, input_paths
from eidors_bridge.pipeline.progress import format_table
from eidors_bridge.pipeline.reconstruct import reconstruct_study, uses_device_data
from eidors_bridge.pipeline.recovery import recovery_undefined
from eidors_bridge.report.folder import write_folder_report
from solver.checks import check_number
from solver.greit import GreitOptions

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
    add_overwrite_argument(parser)
    parser.add_argument("--var", default="img", help="variable name in the output .mat (img)")
    parser.add_argument(
        "--prior",
        choices=("laplace", "noser", "tikhonov"),
        default=None,
        help="override the model's RtR_prior",
    )
    parser.add_argument(
        "--hyperparameter",
        type=parse_hyperparameter,
        default=None,
        metavar="VALUE|lcurve|gcv",
        help="a value, or choose by L-curve corner / GCV minimum (build "
        "folder default: lcurve; model file default: the model's value)",
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the PNGs")
    parser.add_argument(
        "--iterations",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="simulated data on a build folder: N > 0 iterates non-linear difference "
        "Gauss-Newton (log conductivity) instead of the one-step image (default 0)",
    )
    parser.add_argument(
        "--method",
        choices=("gn", "greit"),
        default="gn",
        help="gn: one-step Gauss-Newton with the model's prior (default); greit: GREIT "
        "(Adler 2009, EIDORS mk_GREIT_model) on a pixel grid at each belt plane, written "
        "as EIDORS solve_use_matrix inv_models (folder: DIR/greit)",
    )
    parser.add_argument(
        "--noise-figure",
        type=lambda s: check_number(s, "--noise-figure", gt=0, error=FormatError),
        default=0.5,
        metavar="NF",
        help="GREIT noise figure the weight is chosen for (default 0.5, as EIDORS)",
    )
    parser.add_argument(
        "--greit-layers",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="GREIT on a build folder: N > 0 reconstructs on one 3D voxel grid of N layers "
        "spanning the belts (EIDORS GREIT3D) instead of a pixel grid per belt plane",
    )
    add_device_arguments(parser)


def add_device_arguments(parser: argparse.ArgumentParser) -> None:
    """Options for measured recordings (device files)."""
    g = parser.add_argument_group(
        "measured data",
        "--ref/--data as FILE[#VARIABLE][:FRAMES|:auto-min[=N]|:auto-max[=N]|:auto-ee|"
        ":auto-ei], e.g. --ref scan.get:auto-min --data scan.get",
    )
    g.add_argument(
        "--format",
        default=None,
        help="device format of both files (default: from extension and content)",
    )
    g.add_argument(
        "--frame-rate",
        type=positive_float,
        default=None,
        metavar="FPS",
        help="frames per second when the file does not say (GoeMF II: 13 or 44)",
    )
    g.add_argument(
        "--electrode-order",
        default=None,
        metavar="NAME|LIST",
        help="where device electrode 1 sat and which way it numbers: "
        f"{', '.join(ORDER_PRESETS)} (placed by the model's electrode positions), or "
        "the model electrode under each device electrode, e.g. 9,10,...,8; default: "
        "device electrode k on model electrode k (for a thoraxmesh model: sternum-right)",
    )
    g.add_argument(
        "--first-electrode",
        type=positive_int,
        default=None,
        metavar="N",
        help="model electrode under device electrode 1",
    )
    g.add_argument(
        "--reverse-electrodes",
        action="store_true",
        help="the device numbers the other way round than the model",
    )
    g.add_argument(
        "--no-normalize",
        action="store_true",
        help="plain differences vi - vh instead of vi / vh - 1 (needs calibrated data)",
    )
    g.add_argument(
        "--background",
        default=None,
        metavar="S_PER_M|fit",
        help="conductivity the model is linearised about, or 'fit' (least squares "
        "on the reference frame; data in volts with the drive current in the "
        "file); default 1, images relative to the background",
    )
    g.add_argument(
        "--scale",
        nargs="+",
        default=None,
        metavar="S|fit",
        help="scale the model: one factor, or three for x (left-right), y (front-back), "
        "z (head-feet); 'fit': stretch front-back to the reference frame's shape",
    )
    g.add_argument(
        "--vtu-step",
        type=positive_int,
        default=None,
        metavar="K",
        help="every K-th frame in frames.xdmf / frames.h5 (default: every frame)",
    )
    g.add_argument(
        "--slab",
        type=positive_float,
        default=50.0,
        metavar="MM",
        help="half thickness of the slab around the ring plane for the statistics",
    )
    g.add_argument(
        "--gif-frames",
        type=positive_int,
        default=120,
        metavar="N",
        help="at most N frames in the animated GIF",
    )


def device_options(args: argparse.Namespace):
    """The :class:`~eidors_bridge.measured.reconstruct.DeviceOptions` of a command line."""

    bg = args.background
    if bg is not None and bg != "fit":
        bg = check_number(bg, "--background", gt=0.0, unit="S/m (or 'fit')", error=FormatError)
    scale = None
    if args.scale == ["fit"]:
        scale = "fit"
    elif args.scale is not None:
        factors = [
            check_number(v, "--scale", gt=0.0, unit="(or 'fit')", error=FormatError)
            for v in args.scale
        ]
        if len(factors) not in (1, 3):
            raise FormatError(f"--scale takes one or three factors, got {len(factors)}")
        scale = tuple(factors * 3 if len(factors) == 1 else factors)
    return DeviceOptions(
        format=args.format,
        frame_rate=args.frame_rate,
        electrode_order=args.electrode_order,
        first_electrode=args.first_electrode,
        reverse_electrodes=args.reverse_electrodes,
        normalize=not args.no_normalize,
        background=bg,
        scale=scale,
    )


def _run_measured(args: argparse.Namespace, device) -> int:

    if args.ref is None or args.data is None:
        raise FormatError("measured data need both --ref and --data (e.g. FILE:auto-min, FILE)")
    hp = args.hyperparameter if args.hyperparameter is not None else "lcurve"
    res = reconstruct_measured(
        args.model,
        args.ref,
        args.data,
        device=device,
        prior=args.prior,
        hyperparameter=hp,
        out=args.out,
        overwrite=args.overwrite,
        figures=not args.no_figures,
        vtu_step=args.vtu_step,
        slab_mm=args.slab,
        gif_frames=args.gif_frames,
    )
    s = res.summary
    p = s["protocol"]
    rows = [
        ("reference", f"{s['reference']['spec']}: {s['reference']['count']} frame(s)"),
        ("data", f"{s['data']['spec']}: {s['data']['count']} frame(s), {s['data']['device']}"),
        ("protocol", f"{p['device_call']} -> {p['n_meas']} measurements"),
        (
            "electrodes",
            f"{p['electrode_map']}: device 1..n on model "
            f"{','.join(str(v) for v in p['model_electrode_of_device_electrode'])}",
        ),
        ("recording says", p["recording_says"] or "-"),
        ("hyperparameter", f"{res.hyperparameter:.4g} ({res.method})"),
        *(
            [("fitted", ", ".join(f"{k} {v:.4g}" for k, v in s["fitted"].items()))]
            if s["fitted"]
            else []
        ),
        (
            "real time",
            f"{res.frames_per_second:,.0f} frames/s ({res.images.shape[0]} elements, "
            "float32, matrix precomputed)",
        ),
    ]
    st = s["statistics"]
    lungs = st["inspiration"].get("lungs", {}).get("slab")
    if lungs:
        rows.append(
            (
                "inspiration image",
                f"frame {st['inspiration']['frame']}: mean change lungs {lungs['mean_lungs']:.4g}, "
                f"outside {lungs['mean_outside']:.4g} (right lung {lungs['mean_right_lung']:.4g}, "
                f"left {lungs['mean_left_lung']:.4g}; slab +-{s['slab_mm']:g} mm)",
            )
        )
    if "tidal" in st:
        sd = st["tidal"]["sides"]
        rows.append(
            (
                "tidal ventilation",
                f"{st['tidal']['breaths']} breaths: left/right "
                f"{sd['ratio_left_right']:.3f} (left share {sd['left_share']:.3f})",
            )
        )
    sd = st["variation"]["sides"]
    rows.append(("variation (std)", f"left/right {sd['ratio_left_right']:.3f}"))
    for scope, m in s["clinical"]["scopes"].items():
        cov, gi = m.get("cov"), m.get("gi")
        if cov:
            rows.append((f"TREND, {scope}", f"CoV right->left {cov['x_right_to_left']:.3f}, "
                         f"ventral->dorsal {cov['y_ventral_to_dorsal']:.3f}"
                         + (f", GI {gi:.3f}" if gi is not None else "")))  # fmt: skip
    rows += [(f"time {k}", f"{v:.3f} s") for k, v in res.timings.items()]
    rows.append(("written", f"{res.out}: {', '.join(res.files)}"))
    shown = (Path(args.model) / "reconstruction").resolve()  # what the folder report shows
    if (Path(args.model) / "build.json").exists() and res.out.resolve() == shown:
        # also without figures: the page must drop the replaced run's images and numbers
        rows.append(("report", str(write_folder_report(args.model))))
    say(args, format_table(rows, title="thoraxmesh reconstruct (measured data)"))
    return 0


_MERIT_KEYS = ("amplitude", "position_error", "resolution", "shape_deformation", "ringing")


def _greit_options(args: argparse.Namespace) -> GreitOptions:
    if args.hyperparameter is not None or args.prior is not None or args.iterations:
        raise FormatError(
            "--method greit chooses its weight by --noise-figure; --hyperparameter, --prior "
            "and --iterations belong to --method gn"
        )
    return GreitOptions(noise_figure=args.noise_figure)


def _run_greit_folder(args: argparse.Namespace, prep=None) -> int:
    """``--method greit`` on a build folder: its simulated or given data, or device
    recordings already matched to the model (``prep``: also their TREND measures)."""
    res = greit_study(
        args.model,
        ref=args.ref,
        data=args.data,
        measured=prep,
        out=args.out,
        options=_greit_options(args),
        voxel_layers=args.greit_layers,
        figures=not args.no_figures,
        overwrite=args.overwrite,
    )
    rows = []
    for p in res.record["planes"]:
        fom = p["figures_of_merit"]
        rows.append(
            (
                f"GREIT z = {1000 * p['z']:.0f} mm"
                + ("" if p["z_edges"] is None else f", {len(p['z_edges']) - 1} voxel layers"),
                f"{p['n_pixels']} pixels, {p['n_targets']} targets, weight {p['weight']:.4g}, "
                f"NF {p['noise_figure']:.3f}, built in {p['build_s']:.2f} s, "
                f"{p['frames_per_second']:.0f} frames/s",
            )
        )
        merit = ", ".join(f"{k} {fom[k]['mean']:.3g}" for k in _MERIT_KEYS)
        rows.append(("  figures of merit (mean)", merit))
    for scope, m in res.measured.get("clinical", {}).get("scopes", {}).items():
        cov, gi = m.get("cov"), m.get("gi")
        if cov:
            rows.append((f"TREND, GREIT {scope}", f"CoV right->left {cov['x_right_to_left']:.3f}, "
                         f"ventral->dorsal {cov['y_ventral_to_dorsal']:.3f}"
                         + (f", GI {gi:.3f}" if gi is not None else "")))  # fmt: skip
    rows.append(("written", f"{res.out}: {', '.join(res.files)}"))
    if (Path(args.model) / "build.json").exists() and res.out == Path(args.model) / "greit":
        rows.append(("report", str(write_folder_report(args.model))))
    say(args, format_table(rows, title="thoraxmesh reconstruct --method greit"))
    return 0


def _run_folder(args: argparse.Namespace) -> int:

    device = device_options(args)
    extra = not device.is_default() or args.vtu_step is not None
    if uses_device_data(args.ref, args.data, extra):
        if args.method == "greit":
            if args.ref is None or args.data is None:
                raise FormatError("GREIT on device recordings needs both --ref and --data")
            imdl = read_inverse_model(Path(args.model) / "inv_model.mat")
            prep = prepare_measured(imdl, args.ref, args.data, device)
            return _run_greit_folder(args, prep)
        return _run_measured(args, device)
    if args.method == "greit":
        return _run_greit_folder(args)
    hp = args.hyperparameter if args.hyperparameter is not None else "lcurve"
    res = reconstruct_study(
        args.model,
        ref=args.ref,
        data=args.data,
        prior=args.prior,
        hyperparameter=hp,
        out=args.out,
        overwrite=args.overwrite,
        figures=not args.no_figures,
        iterations=args.iterations,
    )
    rows = [
        ("hyperparameter", f"{res.hyperparameter:.4g} ({res.method})"),
        (
            "image",
            f"{res.image.shape[0]} coarse elements"
            + (f" x {res.image.shape[1]} frames" if res.image.ndim == 2 else ""),
        ),
    ]
    why = recovery_undefined(res.image) if res.image.ndim == 1 else None
    if why and not res.recovery:
        rows.append(("lungs", f"recovery undefined: {why}"))
    for rule, r in res.recovery.items():
        com = [
            "-" if r[k] is None else f"{r[k]:.1f}"
            for k in ("com_error_right_mm", "com_error_left_mm")
        ]
        rows.append(
            (
                f"lungs, {rule}",
                f"recovered {100 * r['recovered_share']:.1f} % of {r['true_volume_ml']:.0f}"
                f" mL, Dice {r['dice']:.3f}, centre error right {com[0]}"
                f" mm / left {com[1]} mm",
            )
        )
    rows += [(f"time {k}", f"{v:.2f} s") for k, v in res.timings.items()]
    rows.append(("written", f"{res.out}: {', '.join(res.files)}"))
    if (Path(args.model) / "build.json").exists():
        # Also without figures: the page must drop the replaced run's images and numbers.
        rows.append(("report", str(write_folder_report(args.model))))
    say(args, format_table(rows, title="thoraxmesh reconstruct"))
    return 0


def run(args: argparse.Namespace) -> int:
    """Read model and data, reconstruct, write the image."""
    if Path(args.model).is_dir():
        return _run_folder(args)
    missing = [f"--{n}" for n in ("ref", "data", "out") if getattr(args, n) is None]
    if missing:
        raise FormatError(f"with an inv_model file, give {', '.join(missing)}")
    protect = input_paths(args.model, args.ref, args.data)
    with atomic_outputs(
        {"out": args.out}, command=NAME, overwrite=args.overwrite, protect=protect
    ) as tmp:
        return _run_file(args, tmp["out"])


def _run_file(args: argparse.Namespace, out: Path) -> int:
    """:func:`run` with an inv_model file, writing the image to the temporary ``out``."""
    imdl = read_inverse_model(args.model)
    if args.prior is not None:
        imdl = imdl.with_(prior=args.prior)

    device = device_options(args)
    if args.method == "greit":
        return _run_greit_file(args, imdl, out, device)
    if uses_device_data(args.ref, args.data, not device.is_default()):
        prep = prepare_measured(imdl, args.ref, args.data, device)
        imdl, ref, data = prep.imdl, prep.vh, prep.vi
        if args.hyperparameter is None and device.normalize:
            raise FormatError(
                "normalised measured data need their own hyperparameter (the model's is "
                "for plain differences): give --hyperparameter VALUE, lcurve or gcv"
            )
    else:
        n_meas = imdl.fwd_model.n_meas or None
        ref = load_frames(args.ref, n_meas)
        data = load_frames(args.data, n_meas)
    if args.hyperparameter is not None:
        r = ref.mean(axis=1) if ref.ndim == 2 else ref
        imdl = imdl.with_(
            hyperparameter=choose_hyperparameter(imdl, r, data, args.hyperparameter).value
        )
    t0 = time.perf_counter()
    img = reconstruct_image(imdl, ref, data)
    seconds = time.perf_counter() - t0
    write_mat(out, **{args.var: img})
    frames = 1 if img.elem_data.ndim == 1 else img.elem_data.shape[1]
    say(
        args,
        f"{args.out}: {frames} frame(s) on {img.elem_data.shape[0]} elements ({seconds:.2f} s)",
    )
    return 0


def _run_greit_file(args: argparse.Namespace, imdl, out: Path, device) -> int:
    """``--method greit`` with an inv_model file: GREIT on its fwd_model, image to ``out``.

    ``out`` holds ``img`` (pixel values on the GREIT ``rec_model``), ``slices`` (EIDORS
    ``calc_slices`` layout) and ``inv_model`` (the GREIT ``solve_use_matrix`` model).
    Device recordings are matched to the model first (protocol, normalisation, background).
    """
    opt = _greit_options(args)
    if uses_device_data(args.ref, args.data, not device.is_default()):
        prep = prepare_measured(imdl, args.ref, args.data, device)
        imdl, ref, data = prep.imdl, prep.vh, prep.vi
        bk = np.asarray(imdl.jacobian_bkgnd, dtype=float)
        if bk.size == 1:
            opt = dataclasses.replace(opt, background=float(bk))
    else:
        n_meas = imdl.fwd_model.n_meas or None
        ref = load_frames(args.ref, n_meas)
        data = load_frames(args.data, n_meas)
    ref = ref.mean(axis=1) if ref.ndim == 2 else ref
    (g,) = build_greit(imdl.fwd_model, opt, planes="mean")
    x = g.solve(ref, data)
    write_mat(
        out,
        **{
            args.var: greit_image_struct(g, x, "thoraxmesh GREIT"),
            "slices": g.grid.image(x),
            "inv_model": greit_inv_model_to_struct(g),
        },
    )
    say(
        args,
        f"{args.out}: {x.shape[1]} GREIT frame(s) on {x.shape[0]} pixels (weight "
        f"{g.weight:.4g}, NF {g.noise_figure:.3f}, built in {g.seconds:.2f} s, "
        f"{frames_per_second(g):.0f} frames/s)",
    )
    return 0
