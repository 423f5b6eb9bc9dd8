"""Reconstruct a difference image from EIDORS data files with an EIDORS inv_model.

INV_MODEL.mat holds an ``inv_model`` (dual 3D-3D with ``rec_model``, or single mesh).
``--ref`` and ``--data`` are .mat files with an EIDORS data struct (``meas``) or a single
numeric array (measurements x frames; a multi-frame reference is averaged). The output
holds ``img`` (``type='image'``, ``elem_data`` on the reconstruction mesh, one column per
frame, and that mesh as ``fwd_model``), as EIDORS ``inv_solve`` returns it.
"""

from __future__ import annotations

import argparse
import logging
import time

from eidors_bridge.matfile import read_inverse_model, write_mat
from eidors_bridge.simulate import load_frames, reconstruct_image

NAME = "reconstruct"
HELP = "difference image from EIDORS data files with an EIDORS inv_model"

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``thoraxmesh reconstruct``."""
    parser.add_argument("inv_model", help="EIDORS .mat file with an inv_model")
    parser.add_argument("--ref", required=True, help="reference data .mat (data struct)")
    parser.add_argument("--data", required=True, help="data .mat to image (data struct)")
    parser.add_argument("--out", required=True, help="output .mat (EIDORS image 'img')")
    parser.add_argument("--var", default="img", help="variable name in the output (img)")


def run(args: argparse.Namespace) -> int:
    """Read model and data, reconstruct, write the image."""
    imdl = read_inverse_model(args.inv_model)
    n_meas = imdl.fwd_model.n_meas or None
    ref = load_frames(args.ref, n_meas)
    data = load_frames(args.data, n_meas)
    t0 = time.perf_counter()
    img = reconstruct_image(imdl, ref, data)
    seconds = time.perf_counter() - t0
    write_mat(args.out, **{args.var: img})
    frames = 1 if img.elem_data.ndim == 1 else img.elem_data.shape[1]
    print(f"{args.out}: {frames} frame(s) on {img.elem_data.shape[0]} elements ({seconds:.2f} s)")
    return 0
