"""Synthetic data on a built model: a homogeneous reference and a frame with the lungs at
another conductivity (the paper's section 4.3), solved on the fine forward model.

Writes into DIR: ``sim_ref.mat`` (EIDORS data ``vh``), ``sim_data.mat`` (``vi``),
``sim_truth.mat`` (image of the perturbed conductivity on the fine model) and ``sim.json``,
all four or none; earlier ones are replaced only with ``--overwrite``.
Noise follows EIDORS ``add_noise``: ``||vi - vh|| / ||noise|| = 10^(dB/20)``.

``--conductivities FILE.json`` (or the build's ``conductivities.json``) gives every region
its tissue conductivity in the reference frame (:mod:`meshgen.conductivity`); a model
with a heart region also gets ``sim_cardiac.mat`` (``vc``), the heart's conductivity
changed by ``--cardiac-change`` (default +10 %).
"""

from __future__ import annotations

import argparse

from eidors_bridge.commands._console import say
from eidors_bridge.commands._numbers import finite_float, non_negative_int, positive_float
from eidors_bridge.commands._outputs import add_overwrite_argument
from eidors_bridge.pipeline.simulate import simulate_dir

NAME = "simulate"
HELP = "homogeneous and lung-perturbed EIDORS data on a built model folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``thoraxmesh simulate``."""
    parser.add_argument("dir", help="folder written by thoraxmesh build")
    parser.add_argument(
        "--background",
        type=positive_float,
        default=1.0,
        help="conductivity of soft tissue and of the reference frame, S/m (1)",
    )
    parser.add_argument(
        "--lung-conductivity",
        type=positive_float,
        default=None,
        help="lung conductivity of the data frame, S/m (0.3; with tissue conductivities "
        "their lung_inflated, 0.11)",
    )
    parser.add_argument(
        "--conductivities",
        metavar="FILE.json",
        default=None,
        help="tissue conductivities of the reference frame, a JSON object name -> S/m "
        "(soft_tissue, right_lung, left_lung, lung_inflated, heart, great_vessels, bone; "
        "others keep the Gabriel et al. 1996 defaults); default the build's "
        "conductivities.json when it has one, else a homogeneous --background",
    )
    parser.add_argument(
        "--cardiac-change",
        type=finite_float,
        default=None,
        help="relative change of the heart's conductivity in the cardiac frame "
        "(sim_cardiac.mat; default 0.1 when the model has a heart region)",
    )
    parser.add_argument(
        "--noise-db",
        type=finite_float,
        default=None,
        help="SNR of added white noise in dB (e.g. 60); default noise-free",
    )
    parser.add_argument("--seed", type=non_negative_int, default=0, help="noise seed (0)")
    add_overwrite_argument(parser)


def run(args: argparse.Namespace) -> int:
    """Simulate and write the data files."""
    paths = simulate_dir(
        args.dir,
        background=args.background,
        lung_conductivity=args.lung_conductivity,
        noise_db=args.noise_db,
        seed=args.seed,
        overwrite=args.overwrite,
        conductivities=args.conductivities,
        cardiac_change=args.cardiac_change,
    )
    say(args, "wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
