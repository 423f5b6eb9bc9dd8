"""Tet-mesh improvement after TetGen: smoothing, edge collapse and removal, flips.

``ops`` (quality measure, adjacency, local operations), ``collapse`` (interior edge
collapse), ``flips`` (edge removal, 2-3 flips); ``pipeline`` runs the passes in
:func:`improve_mesh`.
"""

from meshgen.improve.pipeline import (
    ImproveStats,
    improve_mesh,
    orient_positive,
)

__all__ = [
    "ImproveStats",
    "improve_mesh",
    "orient_positive",
]
