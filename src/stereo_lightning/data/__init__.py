"""Datasets, paired transforms, patch files, patch-pair sampling and data modules.

The names below are imported on first access, so that ``import stereo_lightning.data.datasets`` does not pull
in Lightning. Dataset classes (``Kitti2015Dataset``, ``SyntheticStereoDataset``, ...) are importable from here
as well; they come from :mod:`stereo_lightning.data.datasets`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from stereo_lightning.data.augmentation import PatchAugmentation
    from stereo_lightning.data.datamodules import (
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
        PatchDataModule,
        PatchPairDataModule,
        SyntheticPatchDataModule,
        ValidationPairs,
    )
    from stereo_lightning.data.pairs import (
        DatasetPairDataModule,
        ImagePairDataset,
        StereoPairDataModule,
        scan_pair_folder,
    )
    from stereo_lightning.data.patch_builder import build_patch_file, patch_file_status, read_patch_file_info
    from stereo_lightning.data.patches import PatchPairDataset
    from stereo_lightning.data.registry import dataset_names, make_dataset
    from stereo_lightning.data.samplers import EpochShuffleSampler

_DATAMODULES = "stereo_lightning.data.datamodules"
_EXPORTS = {
    "DatasetPairDataModule": "stereo_lightning.data.pairs",
    "ETH3DPairDataModule": _DATAMODULES,
    "ETH3DPatchDataModule": _DATAMODULES,
    "EpochShuffleSampler": "stereo_lightning.data.samplers",
    "ImagePairDataset": "stereo_lightning.data.pairs",
    "Kitti2012PairDataModule": _DATAMODULES,
    "Kitti2012PatchDataModule": _DATAMODULES,
    "Kitti2015PairDataModule": _DATAMODULES,
    "Kitti2015PatchDataModule": _DATAMODULES,
    "ManifestPatchDataModule": _DATAMODULES,
    "MiddEval3PairDataModule": _DATAMODULES,
    "MiddEval3PatchDataModule": _DATAMODULES,
    "Middlebury2014PairDataModule": _DATAMODULES,
    "Middlebury2014PatchDataModule": _DATAMODULES,
    "MiddleburyLegacyPairDataModule": _DATAMODULES,
    "MiddleburyLegacyPatchDataModule": _DATAMODULES,
    "PatchAugmentation": "stereo_lightning.data.augmentation",
    "PatchDataModule": _DATAMODULES,
    "PatchPairDataModule": _DATAMODULES,
    "PatchPairDataset": "stereo_lightning.data.patches",
    "StereoPairDataModule": "stereo_lightning.data.pairs",
    "SyntheticPatchDataModule": _DATAMODULES,
    "ValidationPairs": _DATAMODULES,
    "build_patch_file": "stereo_lightning.data.patch_builder",
    "dataset_names": "stereo_lightning.data.registry",
    "make_dataset": "stereo_lightning.data.registry",
    "patch_file_status": "stereo_lightning.data.patch_builder",
    "read_patch_file_info": "stereo_lightning.data.patch_builder",
    "scan_pair_folder": "stereo_lightning.data.pairs",
}

__all__ = [  # resolved lazily by __getattr__
    "DatasetPairDataModule",
    "ETH3DPairDataModule",
    "ETH3DPatchDataModule",
    "EpochShuffleSampler",
    "ImagePairDataset",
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
    "PatchAugmentation",
    "PatchDataModule",
    "PatchPairDataModule",
    "PatchPairDataset",
    "StereoPairDataModule",
    "SyntheticPatchDataModule",
    "ValidationPairs",
    "build_patch_file",
    "dataset_names",
    "make_dataset",
    "patch_file_status",
    "read_patch_file_info",
    "scan_pair_folder",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is not None:
        return getattr(importlib.import_module(module), name)
    if name.endswith("Dataset") and not name.startswith("_"):
        datasets = importlib.import_module("stereo_lightning.data.datasets")
        if hasattr(datasets, name):
            return getattr(datasets, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
