"""All-or-nothing output folders of the pipeline, refused with a ``BridgeError``.

The implementation is :func:`meshgen.io.atomic.atomic_directory` (build in a hidden
sibling ``.DIR.partial-XXXX``, rename to ``DIR`` when complete, remove on error); this
module only binds its error type to this package's, so that the CLI and callers catching
:class:`BridgeError` see a refused ``--out`` as one of ours.

>>> import tempfile, pathlib
>>> base = pathlib.Path(tempfile.mkdtemp())
>>> with atomic_directory(base / "run") as work:
...     _ = (work / "a.txt").write_text("x")
>>> sorted(p.name for p in (base / "run").iterdir())
['a.txt']
"""

from __future__ import annotations

from functools import partial

from eidors_bridge.errors import BridgeError
from meshgen.io.atomic import atomic_directory as _meshgen_atomic_directory

__all__ = ["atomic_directory"]

#: ``atomic_directory(out, *, overwrite=False)``: :func:`meshgen.io.atomic.atomic_directory`
#: raising :class:`BridgeError` when ``out`` is a file, or full and ``overwrite`` is false.
atomic_directory = partial(_meshgen_atomic_directory, error=BridgeError)
