"""Clinical EIT measures of an image time series: the TREND consensus set.

The TREND statement (Frerichs I et al., "Chest electrical impedance tomography
examination, data analysis, terminology, clinical use and recommendations: consensus
statement of the TRanslational EIT developmeNt stuDy group", Thorax 2017;72:83-93)
names the measures computed here. They work on the reconstructed images on the coarse
mesh, one column per data frame.

Sign: the images are conductivity changes; air raises impedance, so the *impedance
change* of a cell is ``dZ = -image`` (positive on inspiration), the convention of the
clinical literature. A cell's *ventilation* is its tidal ``dZ`` clipped at 0 (a cell that
gains conductivity over a breath, e.g. from blood shifts, counts as unventilated).

Weights: a 3D model's cells differ in size (several fold between the fine mesh near the
electrodes and the centre), so every sum over cells is weighted by the cell volume (area
in 2D), and lung-only sums also by the cell's lung fraction (the share of the cell that
is lung on the CT-derived forward mesh, :func:`eidors_bridge.measured.stats.cell_weights`).
A pixel image's sums are the special case of equal weights.

Scopes: every measure is given for each electrode *plane* (the cells within ``slab_mm`` of
the plane: what a 2D EIT image shows, all cells of the cross-section) and for the *whole
lungs* (every cell, weighted by its lung fraction: a figure only a 3D model gives); a 2D
model has the one scope ``image`` (``plane``, at the slab's height, for a 3D-2D slab model).

Measures (``DEFINITIONS`` holds the text written to ``measured.json``):

* TIV, tidal impedance variation: per breath the scope's global impedance
  ``G(t) = sum_i w_i dZ_i(t)`` at end-inspiration minus at the end-expiration before it
  (Frerichs 2017). Breaths: the troughs/peaks of the recording's global signal
  (:func:`eidors_bridge.measured.breathing.breath_extrema`, plus the end-expiration before
  the first peak of a recording that starts in expiration: :func:`leading_trough`), each
  trough paired with the next peak before the next trough.
* EELI, end-expiratory lung impedance: ``G`` at each end-expiration (Frerichs 2017), and
  its change from the first breath to the last (needs 2 breaths).
* CoV, centre of ventilation: the ventilation-weighted mean cell position (Frerichs 2017),
  left-right (0 = the patient's right edge of the thorax, 1 = the left edge) and
  anterior-posterior (0 = ventral edge, 1 = dorsal edge) as fractions of the thorax width
  and depth measured on the model over the scope's cells, and cranio-caudal for 3D
  models (mm from the plane; for the whole lungs a fraction of the lung height, 0 = base,
  1 = apex).
* GI, global inhomogeneity index (Zhao Z et al., Intensive Care Med 2009;35:1900):
  ``sum_lung w |DZ - median(DZ)| / sum_lung w DZ`` with ``DZ`` the tidal image and a
  weighted median. The lung region is the model's anatomical lungs (Zhao used a lung
  region found in the image).
* RVD, regional ventilation delay (Muders T et al., Crit Care Med 2012;40:903): during a
  slow inflation, the time a cell's ``dZ`` needs to reach 40 % of its own maximal change,
  as a percentage of the inflation time of the global signal; summarised over the
  ventilated lung cells by the weighted mean and standard deviation (RVDI). Muders fitted
  a sigmoid per pixel; here the first crossing is interpolated linearly between frames.
  Defined only when the recording holds a slow inflation (its largest rise of the global
  signal lasts at least ``min_inflation_s`` and ``MIN_INFLATION_FRAMES`` frames). Muders
  used a low-flow inflation by the ventilator; a voluntary slow inspiration to total lung
  capacity is the nearest a spontaneously breathing subject gives, and is used as such.
* Silent spaces (Ukere A et al., Br J Anaesth 2016;117:228): lung cells with less than
  10 % of the maximal cell ventilation, as a share of the lung volume of the scope, split
  into dependent and non-dependent by the ventilation horizon (the horizontal plane
  through the anterior-posterior CoV; dependent = posterior when supine).
* Ventilation per lung and per quadrant: shares of the summed ventilation in the right
  and left lung (lung fractions) and in the four quadrants of the scope (split at the
  middle of the thorax width and depth).

Where a measure is undefined the value is None and ``undefined`` says why (never NaN).

Modules: ``definitions`` (the texts and the record), ``scopes`` (planes, whole lungs),
``timing`` (breaths, slow inflation), ``indices`` (GI, RVD, weighted median),
``measures`` (one scope), ``series`` (a model's cells or a plane's pixels).
"""

from eidors_bridge.measured.clinical.definitions import DEFINITIONS, MIN_INFLATION_FRAMES
from eidors_bridge.measured.clinical.indices import (
    global_inhomogeneity,
    regional_delay,
    weighted_median,
)
from eidors_bridge.measured.clinical.measures import measure_scope
from eidors_bridge.measured.clinical.scopes import Scope, electrode_planes, scopes
from eidors_bridge.measured.clinical.series import clinical_measures, pixel_measures
from eidors_bridge.measured.clinical.timing import breath_pairs, leading_trough, slow_inflation

__all__ = [
    "DEFINITIONS",
    "MIN_INFLATION_FRAMES",
    "Scope",
    "breath_pairs",
    "clinical_measures",
    "electrode_planes",
    "global_inhomogeneity",
    "leading_trough",
    "measure_scope",
    "pixel_measures",
    "regional_delay",
    "scopes",
    "slow_inflation",
    "weighted_median",
]
