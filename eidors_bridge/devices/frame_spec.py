"""``FILE[#VARIABLE][:SELECTION]`` arguments of ``thoraxmesh reconstruct``.

SELECTION is what :func:`eidors_bridge.devices.parse_data_spec` reads (0-based frames:
``100-200``, ``0,5,9``, ``100-``) or an automatic selection from the breathing signal
(:mod:`eidors_bridge.measured.breathing`): ``auto-min[=N]`` / ``auto-max[=N]`` (the N frames of
lowest / highest global impedance), ``auto-ee`` / ``auto-ei`` (one end-expiration /
end-inspiration frame per breath).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from eidors_bridge.devices import parse_data_spec
from eidors_bridge.errors import FormatError

__all__ = ["AUTO_SELECTIONS", "FrameSpec", "parse_frame_spec"]

#: Frame selections chosen from the breathing signal (see :mod:`eidors_bridge.measured.breathing`).
AUTO_SELECTIONS = ("auto-min", "auto-max", "auto-ee", "auto-ei")


@dataclass(frozen=True)
class FrameSpec:
    """A parsed ``FILE[#VARIABLE][:SELECTION]`` argument.

    Attributes
    ----------
    path : Path
    variable : str or None
    frames : str or None
        Explicit 0-based frames (``'100-200'``); None for all or an automatic selection.
    auto : str or None
        One of ``AUTO_SELECTIONS``: ``auto-min`` / ``auto-max`` (the ``count`` frames of
        lowest / highest global impedance), ``auto-ee`` / ``auto-ei`` (one end-expiration /
        end-inspiration frame per breath).
    count : int or None
        For ``auto-min=N`` / ``auto-max=N``.
    """

    path: Path
    variable: str | None = None
    frames: str | None = None
    auto: str | None = None
    count: int | None = None

    def __str__(self) -> str:
        var = f"#{self.variable}" if self.variable else ""
        sel = self.frames or self.auto or ""
        if self.count is not None:
            sel += f"={self.count}"
        return f"{self.path}{var}" + (f":{sel}" if sel else "")


_AUTO = re.compile(r"^auto-(min|max|ee|ei)(?:=(\d+))?$")


def parse_frame_spec(text: str) -> FrameSpec:
    """Split ``FILE[#VARIABLE][:FRAMES|:auto-min[=N]|:auto-max[=N]|:auto-ee|:auto-ei]``.

    Examples
    --------
    >>> s = parse_frame_spec('scan.get:auto-min=5')
    >>> str(s.path), s.auto, s.count
    ('scan.get', 'auto-min', 5)
    >>> parse_frame_spec('montreal.mat#zc_resp:0-3').frames
    '0-3'
    """
    head, sep, tail = text.rpartition(":")
    t = tail.strip().lower()
    if sep and head and t.startswith("auto") and not Path(text).exists():
        m = _AUTO.match(t)
        if not m:
            raise FormatError(
                f"{text!r}: frame selection {tail!r} not understood; automatic ones are "
                "auto-min[=N], auto-max[=N], auto-ee, auto-ei"
            )
        if m.group(2) is not None and m.group(1) in ("ee", "ei"):
            raise FormatError(f"{text!r}: auto-{m.group(1)} takes no count (one frame per breath)")
        if m.group(2) is not None and int(m.group(2)) < 1:
            raise FormatError(f"{text!r}: the frame count must be at least 1")
        s = parse_data_spec(head)
        count = int(m.group(2)) if m.group(2) is not None else None
        return FrameSpec(s.path, s.variable, None, f"auto-{m.group(1)}", count)
    s = parse_data_spec(text)
    return FrameSpec(s.path, s.variable, s.frames)
