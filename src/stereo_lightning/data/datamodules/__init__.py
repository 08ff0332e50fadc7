"""Lightning data modules: patch training (one class per benchmark) and whole pairs for test / predict.

* :mod:`~stereo_lightning.data.datamodules.patch`: :class:`PatchDataModule` (typed base), :class:`ValidationPairs`;
* :mod:`~stereo_lightning.data.datamodules.benchmarks`: ``<Benchmark>PatchDataModule`` and
  ``<Benchmark>PairDataModule`` classes with the benchmark's defaults as class attributes;
* :class:`~stereo_lightning.data.pairs.StereoPairDataModule`: pairs from files, folders, a manifest or a dataset name.
"""

from __future__ import annotations

from stereo_lightning.data.datamodules import benchmarks, patch
from stereo_lightning.data.datamodules.benchmarks import *
from stereo_lightning.data.datamodules.patch import *

__all__: list[str] = []
__all__ += benchmarks.__all__
__all__ += patch.__all__
