"""The electrode layout file (JSON, version 1; format in :mod:`meshgen.electrodes.layout`).

Reading and writing; the JSON form itself (strict keys: a typo is an error, not a silently
ignored option) is :func:`~meshgen.electrodes.layout.layout_to_json` /
:func:`~meshgen.electrodes.layout.layout_from_json`. Writes are atomic.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from meshgen.electrodes.layout import Layout
from meshgen.errors import ElectrodeError
from meshgen.io.atomic import atomic_write_text

__all__ = ["read_layout", "write_layout"]


def read_layout(path: str | os.PathLike) -> Layout:
    """Read a layout JSON file (format in :mod:`meshgen.electrodes.layout`).

    Parameters
    ----------
    path : str or path-like
        The ``.json`` file.

    Returns
    -------
    Layout

    Raises
    ------
    ElectrodeError
        Missing file, invalid JSON, unknown keys or values a layout cannot have.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ElectrodeError(f"layout file {path} does not exist") from None
    except json.JSONDecodeError as exc:
        raise ElectrodeError(f"layout file {path} is not valid JSON: {exc}") from None
    return Layout.from_json(data)


def write_layout(path: str | os.PathLike, layout: Layout) -> None:
    """Write a layout JSON file atomically (indented, newline-terminated).

    Parameters
    ----------
    path : str or path-like
        The ``.json`` file; missing folders are created.
    layout : Layout
        What to write; :func:`read_layout` gives it back.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from meshgen.electrodes.layout import default_layout
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "layout.json"
    >>> write_layout(f, default_layout())
    >>> read_layout(f) == default_layout()
    True
    """
    atomic_write_text(Path(path), json.dumps(layout.to_json(), indent=2) + "\n")
