"""Lightning data modules: patch training (one class per benchmark) and whole pairs for test / predict.

* :mod:`~stereo_lightning.data.datamodules.patch`: :class:`PatchDataModule` (typed base), :class:`PatchPairDataModule`
  (dataset by registry name), :class:`ValidationPairs`;
* :mod:`~stereo_lightning.data.datamodules.benchmarks`: ``<Benchmark>PatchDataModule`` and
  ``<Benchmark>PairDataModule`` classes with the benchmark's defaults as class attributes;
* :class:`~stereo_lightning.data.pairs.StereoPairDataModule`: pairs from files, folders, a manifest or a dataset name.
"""

from __future__ import annotations

from stereo_lightning.data.datamodules.benchmarks import (
    ETH3DPairDataModule,
    ETH3DPatchDataModule,
    Kitti2012PairDataModule,
    Kitti2012PatchDataModule,
    Kitti2015PairDataModule,
    Kitti2015PatchDataModule,
    ManifestPatchDataModule,
    MiddEval3PairDataModule,
    MiddEval3PatchDataModule,
    Middlebury2014PairDataModule,
    Middlebury2014PatchDataModule,
    MiddleburyLegacyPairDataModule,
    MiddleburyLegacyPatchDataModule,
    SyntheticPatchDataModule,
)
from stereo_lightning.data.datamodules.patch import (
    AugmentationPreset,
    PatchDataModule,
    PatchPairDataModule,
    ValidationPairs,
    default_patch_path,
    preset_augmentation,
)

__all__ = [
    "AugmentationPreset",
    "ETH3DPairDataModule",
    "ETH3DPatchDataModule",
    "Kitti2012PairDataModule",
    "Kitti2012PatchDataModule",
    "Kitti2015PairDataModule",
    "Kitti2015PatchDataModule",
    "ManifestPatchDataModule",
    "MiddEval3PairDataModule",
    "MiddEval3PatchDataModule",
    "Middlebury2014PairDataModule",
    "Middlebury2014PatchDataModule",
    "MiddleburyLegacyPairDataModule",
    "MiddleburyLegacyPatchDataModule",
    "PatchDataModule",
    "PatchPairDataModule",
    "SyntheticPatchDataModule",
    "ValidationPairs",
    "default_patch_path",
    "preset_augmentation",
]
