"""GREIT reconstruction matrices on any 3D forward model (EIDORS ``mk_GREIT_model``).

Adler et al. 2009, Physiol Meas 30:S35.  The steps follow EIDORS 3.x exactly, so that on the
same ``fwd_model``, targets and options the matrix equals ``mk_GREIT_model``'s:

1. **Image grid** (``mk_pixel_slice``): a ``imgsz`` pixel grid spanning the model's
   cross-section at the target plane (by default the mean electrode height); pixels whose
   centre lies outside the section are dropped.  Pixels are numbered x fastest.
2. **Training targets** (``opt.distr = 3``): a regular grid of small spheres inside the
   section (``n_sim`` of them on average), radius ``target_size`` times the mean model
   half-width; or any explicit list.
3. **Training data** (``simulate_movement``): each sphere is mapped onto the elements by
   interpolation points (``mk_c2f_circ_mapping``), and its data are the *linearised*
   change ``vi = vh + J c2f`` (one factorisation for all targets).
4. **Desired images** (``GREIT_desired_img_sigmoid``): the pixel average of a sigmoid
   ``1 / (1 + exp(s (|r - r0| - radius)))`` with ``s = 10 / radius``, in coordinates where
   the grid's larger side spans [-1, 1].
5. **Matrix** (``calc_GREIT_RM``): ``RM = D Y^T (Y Y^T + (w mean|Y|)^2 I)^-1`` with ``Y`` the
   (normalised) difference data; the weight ``w`` is chosen so that the noise figure of
   one central target equals ``noise_figure`` (EIDORS default 0.5), by the same bounded
   golden-section / parabolic search over ``log10 w`` as Octave's ``fminbnd``.

With ``GreitOptions.z_edges`` the grid is a 3D voxel grid instead (EIDORS GREIT3D:
``mk_voxel_volume`` grid, targets at the voxel centres as ``GREIT3D_distribution``, 3D
sigmoid desired images); :func:`belt_planes` / :func:`belt_z_edges` place pixel planes or
voxel layers at the electrode belts.

Difference from EIDORS 3.x: its ``mdl_slice_mesher`` ignores the level it is given and
slices at z = 0, so EIDORS's own ``distr = 3`` targets come from the z = 0 section (or fail
when the model does not cross z = 0); here the section is taken at the target plane.
With explicit targets (or a model whose target plane is z = 0) the matrices agree.

Modules: :mod:`~solver.greit.options` (``GreitOptions``), :mod:`~solver.greit.section`
(mesh cross-sections), :mod:`~solver.greit.planes` (electrode and belt heights),
:mod:`~solver.greit.grids` (pixel and voxel grids), :mod:`~solver.greit.targets`
(training targets and their element mapping), :mod:`~solver.greit.training` (their
linearised data), :mod:`~solver.greit.desired` (desired images), :mod:`~solver.greit.noise`
(noise figure and weight search), :mod:`~solver.greit.matrix` (the matrix and the model).
The public names are importable from ``solver.greit``.
"""

from solver.greit.desired import desired_images
from solver.greit.grids import PixelGrid, VoxelGrid, pixel_grid, voxel_grid
from solver.greit.matrix import GreitModel, greit_matrix, greit_model
from solver.greit.noise import noise_figure
from solver.greit.options import GreitOptions
from solver.greit.planes import belt_planes, belt_z_edges, electrode_plane
from solver.greit.section import plane_section
from solver.greit.targets import circle_mapping, training_targets
from solver.greit.training import simulate_targets

__all__ = [
    "GreitModel",
    "GreitOptions",
    "PixelGrid",
    "VoxelGrid",
    "belt_planes",
    "belt_z_edges",
    "circle_mapping",
    "desired_images",
    "electrode_plane",
    "greit_matrix",
    "greit_model",
    "noise_figure",
    "pixel_grid",
    "plane_section",
    "simulate_targets",
    "training_targets",
    "voxel_grid",
]
