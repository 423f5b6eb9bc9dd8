"""PNG figures of a thoraxmesh run, after the paper's figures, made from the user's data.

Each function takes plain project types (:class:`meshgen.types.Volume`,
:class:`meshgen.types.TetMesh`, :class:`solver.model.ForwardModel`) and arrays, writes
one PNG atomically and returns its path:

========================================  =============================================
:func:`plot_segmentation`                 labels over CT slices (paper Fig. 3)
:func:`plot_forward_mesh`                 surface / side / cut views (Fig. 7)
:func:`plot_electrodes`                   numbered electrodes on the surface (Fig. 6)
:func:`plot_sensitivity`                  one drive/pick-up pair at centroids (Fig. 8)
:func:`plot_current_streamlines`          current streamlines over a CT slice (Fig. 9c, d)
:func:`plot_lcurve`                       L-curve with the chosen corner (Fig. 9b)
:func:`plot_reconstruction`               image, thresholded volume, slices (Fig. 11)
:func:`plot_quality_histograms`           mesh-quality histograms (Tables 1, 2)
:func:`plot_time_series`                  tiled slices of frames (+ :func:`animate_time_series`)
========================================  =============================================

3D views are rendered off screen by pyvista through EGL (no X server), with fixed
cameras in patient RAS (see :data:`VIEWS`); without a working OpenGL context
``backend="auto"`` falls back to matplotlib's 3D axes and ``backend="pyvista"`` raises
:class:`FigureError`. Plots use matplotlib's Agg canvas without :mod:`matplotlib.pyplot`.
:mod:`eidors_bridge.figures.sampling` samples element values on regular grids (exact
point location, also for non-convex meshes).
"""

from eidors_bridge.figures._output import FigureError
from eidors_bridge.figures._scene import VIEWS, rendering_backend
from eidors_bridge.figures.conductivity import plot_reconstruction
from eidors_bridge.figures.current import plot_current_streamlines
from eidors_bridge.figures.electrodes import plot_electrodes
from eidors_bridge.figures.forward_mesh import plot_forward_mesh
from eidors_bridge.figures.lcurve import plot_lcurve
from eidors_bridge.figures.quality import plot_quality_histograms
from eidors_bridge.figures.sampling import (
    AxialSlice,
    TetLocator,
    axial_slice,
    interpolate_nodes,
    sample_elements,
)
from eidors_bridge.figures.segmentation import plot_segmentation
from eidors_bridge.figures.sensitivity import plot_sensitivity
from eidors_bridge.figures.timeseries import animate_time_series, plot_time_series

__all__ = [
    "VIEWS",
    "AxialSlice",
    "FigureError",
    "TetLocator",
    "animate_time_series",
    "axial_slice",
    "interpolate_nodes",
    "plot_current_streamlines",
    "plot_electrodes",
    "plot_forward_mesh",
    "plot_lcurve",
    "plot_quality_histograms",
    "plot_reconstruction",
    "plot_segmentation",
    "plot_sensitivity",
    "plot_time_series",
    "rendering_backend",
    "sample_elements",
]
