"""Datasets, patch files, patch-pair sampling and data modules.

The names below are imported on first access, so that ``import stereo_lightning.data.datasets`` does not pull
in Lightning. Dataset classes (``Kitti2015Dataset``, ``SyntheticStereoDataset``, ...) are importable from here
as well; they come from :mod:`stereo_lightning.data.datasets`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from stereo_lightning.data.datamodules import PatchPairDataModule, ValidationPairs
    from stereo_lightning.data.patch_builder import build_patch_file, patch_file_status, read_patch_file_info
    from stereo_lightning.data.patches import EpochShuffleSampler, PatchAugmentation, PatchPairDataset
    from stereo_lightning.data.registry import dataset_names, make_dataset

_EXPORTS = {
    "PatchPairDataModule": "stereo_lightning.data.datamodules",
    "ValidationPairs": "stereo_lightning.data.datamodules",
    "build_patch_file": "stereo_lightning.data.patch_builder",
    "patch_file_status": "stereo_lightning.data.patch_builder",
    "read_patch_file_info": "stereo_lightning.data.patch_builder",
    "EpochShuffleSampler": "stereo_lightning.data.samplers",
    "PatchAugmentation": "stereo_lightning.data.augmentation",
    "PatchPairDataset": "stereo_lightning.data.patches",
    "dataset_names": "stereo_lightning.data.registry",
    "make_dataset": "stereo_lightning.data.registry",
}

__all__ = sorted(_EXPORTS)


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

_EXPORTS.update({
    "ImagePairDataset": "stereo_lightning.data.pairs",
    "StereoPairDataModule": "stereo_lightning.data.pairs",
    "scan_pair_folder": "stereo_lightning.data.pairs",
})
__all__ = sorted(_EXPORTS)
