"""Plain numpy arrays (``.npy``) with the voxel spacing given by the caller."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from meshgen.errors import CTReadError
from meshgen.io._orient import as_3d
from meshgen.io._registry import register_format
from meshgen.io.atomic import atomic_path
from meshgen.types import Volume

__all__ = ["read", "write"]


def _spacing(spacing: float | Sequence[float] | None, src: str) -> np.ndarray:
    if spacing is None:
        raise CTReadError(
            f"{src}: a .npy file has no voxel size; pass spacing=(sx, sy, sz) in mm "
            "(CLI: --spacing SX SY SZ)"
        )
    sp = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,)).copy()
    if not np.all(np.isfinite(sp)) or np.any(sp <= 0):
        raise CTReadError(f"{src}: spacing must be 3 positive numbers in mm, got {spacing!r}")
    return sp


def read(path: str | Path, spacing: float | Sequence[float] | None = None) -> Volume:
    """Read a 3D ``.npy`` array indexed ``[i, j, k]`` = (right, anterior, head).

    Parameters
    ----------
    path : str or Path
        ``.npy`` file (no pickles).
    spacing : float or sequence of 3 floats
        Voxel size in mm along ``i, j, k``; required. The origin is put at ``(0, 0, 0)``.
    """
    path = Path(path)
    src = str(path)
    sp = _spacing(spacing, src)
    try:
        raw = np.load(path, allow_pickle=False)
    except FileNotFoundError as exc:
        raise CTReadError(f"{path}: no such file") from exc
    except (OSError, ValueError, EOFError) as exc:
        raise CTReadError(f"{path}: not a readable .npy file ({exc})") from exc
    data = as_3d(raw, src)
    return Volume(data, np.diag([*sp, 1.0]), {"source": src, "format": "npy", "orientation": "RAS"})


def write(path: str | Path, volume: Volume) -> Path:
    """Save the voxel array only (the affine is lost; keep the spacing yourself)."""

    path = Path(path)
    with atomic_path(path) as tmp:
        np.save(tmp, np.asarray(volume.data))
    return path


register_format("npy", (".npy",), read, write)
