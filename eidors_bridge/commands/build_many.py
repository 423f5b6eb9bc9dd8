"""Many CTs to one EIDORS build folder each, in parallel on Dask (a LocalCluster on this
machine by default, or an existing cluster with ``--scheduler``).

Each input (a file, a DICOM folder, or every input inside a folder given) is built exactly
as ``thoraxmesh build`` would, with the same options, into ``DIR/<file stem>``. An input
that fails is reported (status ``failed`` and its error) and the others go on. ``DIR`` gets
``summary.csv`` and ``summary.html`` (input, tets and nodes of both meshes, quality,
electrodes, time, status) and ``build-many.json``. ``--resume`` finishes an interrupted
run: inputs whose folder holds a finished build are skipped.

Workers of an external cluster must be non-daemonic processes (TetGen runs in a child
process)::

    dask scheduler &
    DASK_DISTRIBUTED__WORKER__DAEMON=False dask worker tcp://HOST:8786 --nthreads 1 &
    thoraxmesh build-many cts/ --out runs --scheduler tcp://HOST:8786
"""

from __future__ import annotations

import argparse
import sys

from eidors_bridge.commands._console import progress_enabled, say
from eidors_bridge.commands._mesh_options import add_input_arguments
from eidors_bridge.commands._numbers import positive_int
from eidors_bridge.commands._outputs import add_overwrite_argument
from eidors_bridge.commands.build import add_build_options, options_from_args
from eidors_bridge.pipeline.build_many import PHANTOM, BuildManyError, build_many, find_inputs
from eidors_bridge.pipeline.progress import format_table

NAME = "build-many"
HELP = "many CTs to one build folder each, in parallel on Dask, with a summary table"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``thoraxmesh build-many``."""
    parser.add_argument(
        "inputs",
        nargs="*",
        metavar="INPUT",
        help="CT or label files, DICOM folders, or folders holding them (each entry is one "
        "input, named after its file stem)",
    )
    parser.add_argument(
        "--phantom",
        action="store_true",
        help=f"also build the built-in synthetic phantom (folder DIR/{PHANTOM})",
    )
    add_input_arguments(parser, positional=False)
    parser.add_argument("--out", required=True, metavar="DIR", help="run folder")
    add_overwrite_argument(parser)
    parser.add_argument(
        "--resume",
        action="store_true",
        help="finish an earlier run in DIR: inputs with a finished build folder are skipped",
    )
    g = parser.add_argument_group("Dask")
    g.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="K",
        help="worker processes of the local cluster (default: one per core)",
    )
    g.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address of a running dask.distributed scheduler (tcp://host:8786) instead "
        "of a local cluster",
    )
    add_build_options(parser)


def run(args: argparse.Namespace) -> int:
    """Build every input; print the summary. An error (exit 2) if any input failed."""
    inputs = [(name, path) for name, path in find_inputs(args.inputs, args.input_kind)]
    if args.phantom:
        inputs.append((PHANTOM, None))
    options = options_from_args(args)
    rows = build_many(
        inputs,
        args.out,
        options,
        workers=args.workers,
        scheduler=args.scheduler,
        resume=args.resume,
        overwrite=args.overwrite,
        stream=sys.stderr if progress_enabled(args) else None,
    )
    table = [
        (
            r.name,
            f"{r.status:<7} "
            + (
                f"{r.fwd_tets:,}/{r.inv_tets:,} tets, {r.n_elec} electrodes, {r.time_s:.1f} s"
                if r.status != "failed"
                else r.error
            ),
        )
        for r in rows
    ]
    say(args, format_table(table, title=f"thoraxmesh build-many -> {args.out}"))
    say(args, f"summary: {args.out}/summary.csv, {args.out}/summary.html")
    failed = [r.name for r in rows if r.status == "failed"]
    if failed:
        # the others are built; the exit status still tells scripts that some are not
        raise BuildManyError(
            f"{len(failed)} of {len(rows)} inputs failed: {', '.join(failed)} (errors in "
            f"{args.out}/summary.csv)"
        )
    return 0
