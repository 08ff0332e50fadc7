"""Lightning data modules: patch training (one class per benchmark) and whole pairs for test / predict.

* :mod:`~stereo_lightning.data.datamodules.patch`: :class:`PatchDataModule` (typed base), :class:`ValidationPairs`;
* :mod:`~stereo_lightning.data.datamodules.benchmarks`: ``<Benchmark>PatchDataModule`` and
  ``<Benchmark>PairDataModule`` classes with the benchmark's defaults as class attributes;
* :mod:`~stereo_lightning.data.datamodules.cost_patches`: ``<Benchmark>CostPatchDataModule`` classes (GDN
  training data from a dataset root and a matching-cost source);
* :class:`~stereo_lightning.data.pairs.StereoPairDataModule`: pairs from files, folders, a manifest or a dataset name.
"""

from __future__ import annotations

from stereo_lightning.data.datamodules import benchmarks, cost_patches, patch
from stereo_lightning.data.datamodules.benchmarks import *
from stereo_lightning.data.datamodules.cost_patches import *
from stereo_lightning.data.datamodules.patch import *

__all__: list[str] = []
__all__ += benchmarks.__all__
__all__ += cost_patches.__all__
__all__ += patch.__all__
