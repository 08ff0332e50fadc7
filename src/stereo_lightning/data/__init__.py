"""Datasets, paired transforms, patch and cost-patch files, and the data modules.

Layout:

* :mod:`~stereo_lightning.data.datasets`: one :class:`~stereo_lightning.data.datasets.StereoDataset` per benchmark
  layout; the class attributes ``name``, ``bottom_crop``, ``augmentation_preset`` and ``pipeline_preset`` hold the
  benchmark's defaults, and ``name`` is the ``--dataset`` choice of the tools;
* :mod:`~stereo_lightning.data.datamodules`: three generic data modules that take a dataset (TorchGeo style) --
  :class:`PatchDataModule` (matching-cost patch pairs), :class:`StereoPairDataModule` (whole pairs for test /
  predict), :class:`CostPatchDataModule` (GDN cost patches) -- and the per-benchmark modules the configs name, a
  dataset class and its typed options each;
* :mod:`~stereo_lightning.data.patches` (patch-file format and its :class:`PatchPairDataset` reader) and
  :mod:`~stereo_lightning.data.patch_builder` (building a patch file);
* :mod:`~stereo_lightning.data.cost_patches`: the cost-patch format and its readers; building one runs a network,
  which is :mod:`stereo_lightning.tasks.cost_patches`, injected as a
  :class:`~stereo_lightning.data.cost_patches.CostPatchBuilder`;
* :mod:`~stereo_lightning.data.storage` (atomic writes, fingerprints, file status), :mod:`~stereo_lightning.data.
  validation` (scene-file checks), transforms, augmentation, warps, samplers and splits.

The names below are imported on first access, so that ``import stereo_lightning.data.datasets`` does not pull in
Lightning; a config names them as ``stereo_lightning.data.Kitti2015PatchDataModule``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from stereo_lightning.data.augmentation import PatchAugmentation
    from stereo_lightning.data.cost_patches import CostPatchBuilder, CostPatchDataset, CostVolumeDataset
    from stereo_lightning.data.datamodules import (
        CostPatchDataModule,
        Kitti2012PatchDataModule,
        Kitti2015CostPatchDataModule,
        Kitti2015PatchDataModule,
        ManifestCostPatchDataModule,
        ManifestPatchDataModule,
        MiddEval3PatchDataModule,
        MiddleburyPatchDataModule,
        PatchDataModule,
        StereoPairDataModule,
        SyntheticCostPatchDataModule,
        SyntheticPatchDataModule,
        ValidationPairs,
    )
    from stereo_lightning.data.datamodules.pairs import ImagePairDataset, scan_pair_folder
    from stereo_lightning.data.datasets import (
        ETH3DDataset,
        Kitti2012Dataset,
        Kitti2015Dataset,
        ManifestDataset,
        MiddEval3Dataset,
        Middlebury2014Dataset,
        MiddleburyLegacyDataset,
        StereoDataset,
        SyntheticStereoDataset,
        dataset_class,
        dataset_names,
        make_dataset,
    )
    from stereo_lightning.data.patch_builder import build_patch_file
    from stereo_lightning.data.patches import PatchPairDataset, patch_file_status, read_patch_file_info
    from stereo_lightning.data.samplers import EpochShuffleSampler

_DATAMODULES = "stereo_lightning.data.datamodules"
_DATASETS = "stereo_lightning.data.datasets"
_EXPORTS = {
    "CostPatchBuilder": "stereo_lightning.data.cost_patches",
    "CostPatchDataModule": _DATAMODULES,
    "CostPatchDataset": "stereo_lightning.data.cost_patches",
    "CostVolumeDataset": "stereo_lightning.data.cost_patches",
    "ETH3DDataset": _DATASETS,
    "EpochShuffleSampler": "stereo_lightning.data.samplers",
    "ImagePairDataset": "stereo_lightning.data.datamodules.pairs",
    "Kitti2012Dataset": _DATASETS,
    "Kitti2012PatchDataModule": _DATAMODULES,
    "Kitti2015CostPatchDataModule": _DATAMODULES,
    "Kitti2015Dataset": _DATASETS,
    "Kitti2015PatchDataModule": _DATAMODULES,
    "ManifestCostPatchDataModule": _DATAMODULES,
    "ManifestDataset": _DATASETS,
    "ManifestPatchDataModule": _DATAMODULES,
    "MiddEval3Dataset": _DATASETS,
    "MiddEval3PatchDataModule": _DATAMODULES,
    "Middlebury2014Dataset": _DATASETS,
    "MiddleburyLegacyDataset": _DATASETS,
    "MiddleburyPatchDataModule": _DATAMODULES,
    "PatchAugmentation": "stereo_lightning.data.augmentation",
    "PatchDataModule": _DATAMODULES,
    "PatchPairDataset": "stereo_lightning.data.patches",
    "StereoDataset": _DATASETS,
    "StereoPairDataModule": _DATAMODULES,
    "SyntheticCostPatchDataModule": _DATAMODULES,
    "SyntheticPatchDataModule": _DATAMODULES,
    "SyntheticStereoDataset": _DATASETS,
    "ValidationPairs": _DATAMODULES,
    "build_patch_file": "stereo_lightning.data.patch_builder",
    "dataset_class": _DATASETS,
    "dataset_names": _DATASETS,
    "make_dataset": _DATASETS,
    "patch_file_status": "stereo_lightning.data.patches",
    "read_patch_file_info": "stereo_lightning.data.patches",
    "scan_pair_folder": "stereo_lightning.data.datamodules.pairs",
}

__all__ = [
    "CostPatchBuilder",
    "CostPatchDataModule",
    "CostPatchDataset",
    "CostVolumeDataset",
    "ETH3DDataset",
    "EpochShuffleSampler",
    "ImagePairDataset",
    "Kitti2012Dataset",
    "Kitti2012PatchDataModule",
    "Kitti2015CostPatchDataModule",
    "Kitti2015Dataset",
    "Kitti2015PatchDataModule",
    "ManifestCostPatchDataModule",
    "ManifestDataset",
    "ManifestPatchDataModule",
    "MiddEval3Dataset",
    "MiddEval3PatchDataModule",
    "Middlebury2014Dataset",
    "MiddleburyLegacyDataset",
    "MiddleburyPatchDataModule",
    "PatchAugmentation",
    "PatchDataModule",
    "PatchPairDataset",
    "StereoDataset",
    "StereoPairDataModule",
    "SyntheticCostPatchDataModule",
    "SyntheticPatchDataModule",
    "SyntheticStereoDataset",
    "ValidationPairs",
    "build_patch_file",
    "dataset_class",
    "dataset_names",
    "make_dataset",
    "patch_file_status",
    "read_patch_file_info",
    "scan_pair_folder",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
