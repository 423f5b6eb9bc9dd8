"""``thoraxmesh dataset``: simulated EIT data sets on built models, on Dask.

* :mod:`~eidors_bridge.dataset.scenarios`: the scenario table (breathing, atelectasis,
  overdistension, pneumothorax, effusion, injury, heart, contact, random) with documented
  parameter ranges, and the per-sample generators;
* :mod:`~eidors_bridge.dataset.simulate`: what one task computes (a chunk of samples on
  one model, reusing the model's symbolic factorisation);
* :mod:`~eidors_bridge.dataset.store`: the Zarr / HDF5 store layout and its manifest;
* :mod:`~eidors_bridge.dataset.run`: :func:`make_dataset`, planning, writing, resuming.

The cluster helper shared with ``build-many`` is :mod:`eidors_bridge.pipeline.cluster`.
"""

from eidors_bridge.dataset.run import DatasetOptions, DatasetRun, make_dataset
from eidors_bridge.dataset.scenarios import SCENARIOS

__all__ = ["SCENARIOS", "DatasetOptions", "DatasetRun", "make_dataset"]
