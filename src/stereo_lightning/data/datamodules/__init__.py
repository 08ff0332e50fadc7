"""Lightning data modules: three generic ones that take a dataset, and the per-benchmark ones of the configs.

* :mod:`~stereo_lightning.data.datamodules.patch`: :class:`PatchDataModule` (matching-cost patch pairs) and
  :class:`ValidationPairs`;
* :mod:`~stereo_lightning.data.datamodules.pairs`: :class:`StereoPairDataModule` (whole pairs for test / predict:
  one pair, a folder, a manifest or a dataset);
* :mod:`~stereo_lightning.data.datamodules.cost_patches`: :class:`CostPatchDataModule` (GDN cost patches, built by
  an injected builder);
* :mod:`~stereo_lightning.data.datamodules.benchmarks`: ``<Benchmark>PatchDataModule`` /
  ``<Benchmark>CostPatchDataModule``, a dataset class and its typed options each.
"""

from stereo_lightning.data.datamodules import benchmarks, cost_patches, pairs, patch
from stereo_lightning.data.datamodules.benchmarks import *
from stereo_lightning.data.datamodules.cost_patches import *
from stereo_lightning.data.datamodules.pairs import *
from stereo_lightning.data.datamodules.patch import *

__all__: list[str] = []
__all__ += benchmarks.__all__
__all__ += cost_patches.__all__
__all__ += pairs.__all__
__all__ += patch.__all__
