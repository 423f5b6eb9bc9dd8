"""What the benchmarks share: where the real data lives, and where their results go.

Not a benchmark itself. Scripts run as ``python benchmarks/bench_X.py`` find this module
because Python puts the script's folder first on the import path; the project itself is
imported as the installed package (``pip install -e .``).
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import io
import os
import platform
import re
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

import numpy as np

from eidors_bridge.figures.sampling import TetLocator
from meshgen.io.atomic import atomic_write_text

REPO = Path(__file__).resolve().parents[1]

#: The shared real-data folder: ``$THORAXMESH_DATA``, else ``../shared/data`` beside the
#: project (the same rule as ``tests/conftest.py``).
DATA_DIR = Path(os.environ.get("THORAXMESH_DATA", REPO.parent / "shared" / "data"))

#: Where each benchmark leaves the text it printed, with the machine it ran on; README's
#: numbers are copied from these files (``docs/results.md`` is the index).
RESULTS_DIR = REPO / "docs" / "results"


def load() -> str:
    """The load averages (1, 5, 15 min) as benchmarks print them next to a timing."""
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def voxel_regions(mesh, labels, idx: np.ndarray) -> np.ndarray:
    """Region of the forward tet each voxel centre ``idx`` (k, 3) of the label grid lies in
    (0 outside the mesh), to compare meshed regions with the labels voxel by voxel."""
    x = (idx @ labels.affine[:3, :3].T + labels.affine[:3, 3]) * 1e-3
    elem, _ = TetLocator.from_mesh(mesh.nodes, mesh.elems).locate(x)
    return np.where(elem >= 0, mesh.elem_regions[np.maximum(elem, 0)], 0)


def mesh_hash(mesh) -> str:
    """A short hash of a tet mesh's nodes and elements (bit for bit)."""
    h = hashlib.sha256(mesh.nodes.tobytes())
    h.update(mesh.elems.tobytes())
    return h.hexdigest()[:16]


def machine() -> dict[str, str]:
    """What the numbers were measured on: CPU, cores, memory, OS, Python, BLAS threads."""
    cpu = platform.processor() or "unknown CPU"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    mem = "unknown"
    with contextlib.suppress(OSError, ValueError, IndexError):
        kb = int(Path("/proc/meminfo").read_text().split("MemTotal:")[1].split()[0])
        mem = f"{kb / 2**20:.0f} GiB"
    return {
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "memory": mem,
        "os": platform.platform(terse=True),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class _Tee(io.TextIOBase):
    def __init__(self, stream: TextIO) -> None:
        self.stream, self.parts = stream, []

    def write(self, text: str) -> int:
        self.parts.append(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


def _is_path(arg: str) -> bool:
    """Whether a command-line argument names a file or folder (kept out of result names)."""
    return not arg.startswith("-") and (os.sep in arg or Path(arg).exists())


def run_recorded(script: str, main: Callable[[], int | None]) -> int:
    """Run a benchmark's ``main()``, printing as usual, and keep what it printed.

    When ``main`` returns 0 or ``None``, the text goes to ``docs/results/<script>[_<args>].md``
    (replacing the previous run's), headed by the command line, the date, the git commit
    and :func:`machine`, so that every number README.md quotes can be traced to the run
    that printed it. Set ``THORAXMESH_NO_RECORD=1`` to skip the file (e.g. for a quick
    partial run).

    Parameters
    ----------
    script : str
        ``__file__`` of the benchmark.
    main : callable
        Its entry point; reads ``sys.argv`` itself.

    Returns
    -------
    int
        The exit status for :func:`sys.exit`.
    """
    args = list(sys.argv[1:])
    # one file per command line, so that e.g. ``bench_mesh.py --table`` keeps its own; path
    # arguments (input folders, temporary outputs) are left out of the name, which would
    # otherwise change with where the data happened to be
    slug = re.sub(r"[^A-Za-z0-9.]+", "-", " ".join(a for a in args if not _is_path(a)))
    slug = slug.strip("-")
    name = Path(script).stem + (f"_{slug}" if slug else "")
    tee = _Tee(sys.stdout)
    started = datetime.datetime.now(datetime.timezone.utc)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(tee):
        rc = int(main() or 0)
    if rc or os.environ.get("THORAXMESH_NO_RECORD"):
        return rc
    m = machine()
    header = [
        f"# `{name}`",
        "",
        f"- command: `{' '.join(['python', f'benchmarks/{Path(script).name}', *args])}`",
        f"- run: {started:%Y-%m-%d %H:%M} UTC, {time.perf_counter() - t0:.0f} s, "
        f"commit {_git_commit()}",
        f"- machine: {m['cpu']}, {m['cores']} cores, {m['memory']}; {m['os']}; "
        f"Python {m['python']}, numpy {m['numpy']}",
        "",
        "```text",
    ]
    text = "\n".join(header) + "\n" + "".join(tee.parts).rstrip("\n") + "\n```\n"
    atomic_write_text(RESULTS_DIR / f"{name}.md", text)
    print(f"(recorded in {RESULTS_DIR / f'{name}.md'})")
    return 0
