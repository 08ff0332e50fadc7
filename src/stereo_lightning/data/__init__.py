"""Datasets, paired transforms, patch files, patch-pair sampling and data modules.

The names below are imported on first access, so that ``import stereo_lightning.data.datasets`` does not pull
in Lightning. Dataset classes (``Kitti2015Dataset``, ``SyntheticStereoDataset``, ...) and the benchmark data
modules (``Kitti2015PatchDataModule``, ``MiddEval3PairDataModule``, ...) are importable from here as well; they come
from :mod:`stereo_lightning.data.datasets` and :mod:`stereo_lightning.data.datamodules`, so a config can name
``stereo_lightning.data.Kitti2015PatchDataModule``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from stereo_lightning.data.augmentation import PatchAugmentation
    from stereo_lightning.data.cost_patch_datamodule import CostPatchDataModule, CostPatchDataset
    from stereo_lightning.data.datamodules import PatchDataModule, ValidationPairs
    from stereo_lightning.data.pairs import (
        DatasetPairDataModule,
        ImagePairDataset,
        PairDataModule,
        StereoPairDataModule,
        scan_pair_folder,
    )
    from stereo_lightning.data.patch_builder import build_patch_file, patch_file_status, read_patch_file_info
    from stereo_lightning.data.patches import PatchPairDataset
    from stereo_lightning.data.registry import dataset_names, make_dataset
    from stereo_lightning.data.samplers import EpochShuffleSampler

_DATAMODULES = "stereo_lightning.data.datamodules"
_EXPORTS = {
    "CostPatchDataModule": "stereo_lightning.data.cost_patch_datamodule",
    "CostPatchDataset": "stereo_lightning.data.cost_patch_datamodule",
    "DatasetPairDataModule": "stereo_lightning.data.pairs",
    "EpochShuffleSampler": "stereo_lightning.data.samplers",
    "ImagePairDataset": "stereo_lightning.data.pairs",
    "PatchAugmentation": "stereo_lightning.data.augmentation",
    "PatchDataModule": _DATAMODULES,
    "PairDataModule": "stereo_lightning.data.pairs",
    "PatchPairDataset": "stereo_lightning.data.patches",
    "StereoPairDataModule": "stereo_lightning.data.pairs",
    "ValidationPairs": _DATAMODULES,
    "build_patch_file": "stereo_lightning.data.patch_builder",
    "dataset_names": "stereo_lightning.data.registry",
    "make_dataset": "stereo_lightning.data.registry",
    "patch_file_status": "stereo_lightning.data.patch_builder",
    "read_patch_file_info": "stereo_lightning.data.patch_builder",
    "scan_pair_folder": "stereo_lightning.data.pairs",
}

__all__ = [  # resolved lazily by __getattr__, as are the benchmark data modules and the dataset classes
    "CostPatchDataModule",
    "CostPatchDataset",
    "DatasetPairDataModule",
    "EpochShuffleSampler",
    "ImagePairDataset",
    "PairDataModule",
    "PatchAugmentation",
    "PatchDataModule",
    "PatchPairDataset",
    "StereoPairDataModule",
    "ValidationPairs",
    "build_patch_file",
    "dataset_names",
    "make_dataset",
    "patch_file_status",
    "read_patch_file_info",
    "scan_pair_folder",
]

#: Name suffix -> the package that defines those classes (``Kitti2015PatchDataModule``, ``Kitti2015Dataset``, ...).
_BY_SUFFIX = (("DataModule", _DATAMODULES), ("Dataset", "stereo_lightning.data.datasets"))


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is not None:
        return getattr(importlib.import_module(module), name)
    for suffix, package in _BY_SUFFIX:
        if name.endswith(suffix) and not name.startswith("_"):
            found = importlib.import_module(package)
            if hasattr(found, name):
                return getattr(found, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
