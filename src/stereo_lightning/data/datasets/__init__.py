"""Stereo datasets: benchmark readers, a JSON manifest reader and a procedural generator.

Every class yields :class:`~stereo_lightning.types.StereoSample` dicts and shares the
constructor arguments ``root, split, ids, channels, val_fraction, split_seed`` of
:class:`StereoDataset`, and the class attributes ``name`` (the tools' ``--dataset`` choice, resolved by
:func:`dataset_class`), ``bottom_crop``, ``augmentation_preset`` and ``pipeline_preset`` (the benchmark's
defaults, read by the data modules). The on-disk trees are documented in each class and in ``data/README.md``.
"""

from stereo_lightning.data.datasets.base import (
    DatasetLayoutError,
    SceneRecord,
    StereoDataset,
    dataset_class,
    dataset_names,
    make_dataset,
)
from stereo_lightning.data.datasets.eth3d import ETH3DDataset
from stereo_lightning.data.datasets.kitti import Kitti2012Dataset, Kitti2015Dataset
from stereo_lightning.data.datasets.manifest import ManifestDataset
from stereo_lightning.data.datasets.middlebury import (
    MiddEval3Dataset,
    Middlebury2014Dataset,
    MiddleburyLegacyDataset,
)
from stereo_lightning.data.datasets.synthetic import SyntheticStereoDataset, render_synthetic_pair

__all__ = [
    "DatasetLayoutError",
    "ETH3DDataset",
    "Kitti2012Dataset",
    "Kitti2015Dataset",
    "ManifestDataset",
    "MiddEval3Dataset",
    "Middlebury2014Dataset",
    "MiddleburyLegacyDataset",
    "SceneRecord",
    "StereoDataset",
    "SyntheticStereoDataset",
    "dataset_class",
    "dataset_names",
    "make_dataset",
    "render_synthetic_pair",
]
