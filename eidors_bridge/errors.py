"""Exceptions raised by :mod:`eidors_bridge`; messages name the file, the field and the fix."""

from __future__ import annotations


class BridgeError(Exception):
    """Base class of every error raised by :mod:`eidors_bridge`."""


class FormatError(BridgeError, ValueError):
    """A file is not what it should be: not a .mat, no fwd_model, missing or bad fields."""


class OctaveError(BridgeError, RuntimeError):
    """GNU Octave or EIDORS is missing, or an Octave script failed."""
