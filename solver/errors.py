"""Exceptions raised by :mod:`solver`.

Every message names the offending input and, where there is one, the fix.
"""

from __future__ import annotations


class SolverError(Exception):
    """Base class of every error raised by :mod:`solver`."""


class ModelError(SolverError, ValueError):
    """A forward or inverse model is inconsistent (shapes, indices, electrodes, patterns)."""


class ConductivityError(SolverError, ValueError):
    """A conductivity vector has the wrong size or non-positive / non-finite entries."""
