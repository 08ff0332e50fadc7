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

A config names the data modules as ``stereo_lightning.data.<Name>`` (e.g.
``stereo_lightning.data.Kitti2015PatchDataModule``).
"""

from stereo_lightning.data import datasets
from stereo_lightning.data.augmentation import PatchAugmentation
from stereo_lightning.data.cost_patches import CostPatchBuilder, CostPatchDataset, CostVolumeDataset
from stereo_lightning.data.datamodules import benchmarks as _benchmarks
from stereo_lightning.data.datamodules import cost_patches as _cost_patch_module
from stereo_lightning.data.datamodules import pairs as _pairs
from stereo_lightning.data.datamodules import patch as _patch
from stereo_lightning.data.datamodules.benchmarks import *
from stereo_lightning.data.datamodules.cost_patches import *
from stereo_lightning.data.datamodules.pairs import *
from stereo_lightning.data.datamodules.patch import *
from stereo_lightning.data.datasets import *
from stereo_lightning.data.patch_builder import build_patch_file
from stereo_lightning.data.patches import PatchPairDataset, patch_file_status, read_patch_file_info
from stereo_lightning.data.samplers import EpochShuffleSampler

__all__ = [
    "CostPatchBuilder",
    "CostPatchDataset",
    "CostVolumeDataset",
    "EpochShuffleSampler",
    "PatchAugmentation",
    "PatchPairDataset",
    "build_patch_file",
    "patch_file_status",
    "read_patch_file_info",
]
__all__ += _benchmarks.__all__
__all__ += _cost_patch_module.__all__
__all__ += _pairs.__all__
__all__ += _patch.__all__
__all__ += datasets.__all__
