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

from __future__ import annotations

from stereo_lightning.data.datamodules.benchmarks import (
    MIDDLEBURY_YEARS,
    Kitti2012PatchDataModule,
    Kitti2015CostPatchDataModule,
    Kitti2015PatchDataModule,
    ManifestCostPatchDataModule,
    ManifestPatchDataModule,
    MiddEval3PatchDataModule,
    MiddleburyPatchDataModule,
    SyntheticCostPatchDataModule,
    SyntheticPatchDataModule,
)
from stereo_lightning.data.datamodules.cost_patches import CostPatchDataModule
from stereo_lightning.data.datamodules.pairs import StereoPairDataModule
from stereo_lightning.data.datamodules.patch import PatchDataModule, ValidationPairs, default_patch_path

__all__ = [
    "MIDDLEBURY_YEARS",
    "CostPatchDataModule",
    "Kitti2012PatchDataModule",
    "Kitti2015CostPatchDataModule",
    "Kitti2015PatchDataModule",
    "ManifestCostPatchDataModule",
    "ManifestPatchDataModule",
    "MiddEval3PatchDataModule",
    "MiddleburyPatchDataModule",
    "PatchDataModule",
    "StereoPairDataModule",
    "SyntheticCostPatchDataModule",
    "SyntheticPatchDataModule",
    "ValidationPairs",
    "default_patch_path",
]
