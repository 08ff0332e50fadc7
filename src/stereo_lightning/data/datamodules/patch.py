"""Patch training: the generic :class:`PatchDataModule` (any stereo dataset) and full-image :class:`ValidationPairs`.

:class:`PatchDataModule` trains a matching-cost network on MC-CNN patch pairs and validates it on full images. It
takes the dataset (TorchGeo style): a :class:`~stereo_lightning.data.datasets.StereoDataset` class or its name,
with ``root`` and the dataset's own options; the benchmark's defaults (KITTI's bottom crop, the Middlebury
augmentation preset) are class attributes of the dataset. The per-benchmark modules of the configs
(:mod:`stereo_lightning.data.datamodules.benchmarks`) are a few lines each that pass their dataset class and type
its options, so LightningCLI exposes and checks every value as ``--data.<name>`` (and ``--data.augmentation.rotate``
etc. for the :class:`~stereo_lightning.data.augmentation.PatchAugmentation` fields).
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal

import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset, Subset
from typing_extensions import override

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt, plain_hyperparameters
from stereo_lightning.checks import check_channels, check_fraction, check_optional_int, check_positive_int, check_size
from stereo_lightning.data.augmentation import PatchAugmentation
from stereo_lightning.data.datasets import ManifestDataset, Middlebury2014Dataset, StereoDataset
from stereo_lightning.data.datasets.base import dataset_class, dataset_length
from stereo_lightning.data.patch_builder import build_patch_file
from stereo_lightning.data.patches import (
    PatchPairDataset,
    patch_file_fingerprint,
    patch_file_status,
    read_patch_file_info,
)
from stereo_lightning.data.samplers import EpochShuffleSampler
from stereo_lightning.data.transforms import BottomCrop, CenterCrop, Compose, ToChannels
from stereo_lightning.errors import InputError, MissingFileError


class EmptyPairs(Dataset[Any]):
    """No pair (a split side without scenes, a module without validation pairs)."""

    ids: ClassVar[list[str]] = []

    def __len__(self) -> int:
        return 0

    def __getitem__(self, index: int) -> Any:
        raise IndexError(index)


class ValidationPairs(Dataset[Any]):
    """Full validation pairs of a stereo dataset: a subset, bottom / centre cropped, in the requested channels.

    Args:
        dataset: the dataset of :class:`~stereo_lightning.types.StereoSample` dicts.
        indices: which items (``None``: all).
        crop_bottom: keep the bottom rows (``None``: all).
        crop: centre crop ``(H, W)`` after the bottom crop (``None``: none; a side larger than the image keeps
            the image's).
        channels: 1 or 3; images are converted when the dataset gives the other count.
    """

    def __init__(
        self,
        dataset: Dataset[Any],
        indices: Sequence[int] | None = None,
        crop_bottom: int | None = None,
        crop: tuple[int, int] | None = None,
        channels: int = 1,
    ) -> None:
        """See the class docstring."""
        self.dataset = dataset
        if isinstance(dataset, Middlebury2014Dataset):
            dataset.with_lightings = False  # validation reads the main pair only
        count = dataset_length(dataset)
        self.indices = list(range(count)) if indices is None else [int(i) for i in indices]
        self.crop_bottom = crop_bottom
        self.crop = None if crop is None else (int(crop[0]), int(crop[1]))
        self.channels = channels
        self.transform = Compose([ToChannels(channels), BottomCrop(crop_bottom or None),
                                  CenterCrop(self.crop) if self.crop is not None else None])

    def __len__(self) -> int:
        """Number of pairs."""
        return len(self.indices)

    def __getitem__(self, index: int) -> dict[str, Any]:
        """The cropped sample."""
        sample = dict(self.dataset[self.indices[index]])
        sample.pop("lightings", None)
        return self.transform(sample)


def _dataset_ids(dataset: Dataset[Any]) -> list[str]:
    ids = getattr(dataset, "ids", None)
    if ids is not None:
        return [str(i) for i in ids]
    if isinstance(dataset, Subset):
        base = _dataset_ids(dataset.dataset)
        return [base[i] for i in dataset.indices]
    return [str(dataset[i]["id"]) for i in range(dataset_length(dataset))]


#: A dataset given to a data module: a :class:`~stereo_lightning.data.datasets.StereoDataset` class, or its name
#: (:attr:`~stereo_lightning.data.datasets.StereoDataset.name`, e.g. ``"kitti2015"``) or import path.
DatasetChoice = str | type[StereoDataset]


def resolve_dataset(dataset: DatasetChoice) -> type[StereoDataset]:
    """The dataset class of a :data:`DatasetChoice`."""
    if isinstance(dataset, str):
        return dataset_class(dataset)
    if isinstance(dataset, type) and issubclass(dataset, StereoDataset):
        return dataset
    raise InputError(f"dataset: expected a StereoDataset class or a dataset name, got {dataset!r}")


class PatchDataModule(LightningDataModule):
    """Patch-pair training and full-image validation for matching-cost networks.

    ``prepare_data`` builds (or reuses) the HDF5 patch file of the training split plus any extra manifests;
    ``train_dataloader`` samples :class:`~stereo_lightning.data.patches.PatchPairDataset` items with
    :class:`~stereo_lightning.data.patches.EpochShuffleSampler` (new augmentation every epoch, the same with
    any number of workers or DDP ranks); ``val_dataloader`` gives full validation pairs, one per batch, as the
    dataset returns them (``left`` / ``right`` in ``[0, 1]``), after ``crop_bottom`` and ``val_crop``.

    ``batch_size`` counts *positions*: each gives one positive and one negative pair, so the paper's batch of
    128 examples is ``batch_size=64``.

    Args:
        dataset: the :class:`~stereo_lightning.data.datasets.StereoDataset` class (or its name) read; its
            ``bottom_crop`` and ``augmentation_preset`` are the defaults of ``crop_bottom`` and ``augmentation``,
            its ``name`` names the default patch file ``data/patches/<name>_<fp8>.h5``.
        root: dataset root (for a manifest: the JSON file; ``None`` for generated data).
        dataset_options: the dataset's own constructor arguments (``ground_truth``, ``resolution``, ...).
        extra_manifests: manifest files whose pairs (all of them) are added to the training images.
        skip_missing_extra: skip a missing extra manifest with a warning instead of failing.
        extra_exclude: regex on scene id / family passed as ``exclude`` to the extra manifests.
        train_ids: training scene ids (default: the dataset's ``train`` split, or all ids not in ``val_ids``).
        val_ids: validation scene ids (default: the dataset's ``val`` split, or all ids not in ``train_ids``).
        val_fraction: fraction of the scenes in the ``val`` split (dataset seeded split).
        split_seed: seed of that split.
        channels: 1 (gray) or 3 (RGB) network input.
        crop_bottom: keep the bottom rows of every image of the main dataset, for patches and validation
            (``None``: the dataset's ``bottom_crop``, 350 for KITTI; 0: no crop).
        patch_file: HDF5 file (default ``data/patches/<dataset>_<fingerprint8>.h5``, relative to the working
            directory). A default-named file is rebuilt whenever it is stale; a file given here that holds a patch
            file of other data (or is not a patch file) is an error unless ``force_rebuild`` is set.
        force_rebuild: rebuild the patch file even when it is current, replacing whatever is at ``patch_file``.
        augmentation: sampling offsets and augmentation (``None``: the dataset's ``augmentation_preset``). The
            benchmark classes default to their preset's values, so a config that changes one field
            (``neg_high: 18``) keeps the others of the preset.
        patch_size: patch side (9 for MC-CNN KITTI, 11 for MC-CNN Middlebury and λ-ResMatch).
        batch_size: positions per training batch.
        num_workers: DataLoader workers.
        seed: seed of the shuffling and of the per-item augmentation.
        max_val_pairs: use only the first validation pairs.
        val_crop: centre crop ``(H, W)`` of validation pairs, after ``crop_bottom``.
        max_disp: exclusive disparity bound for validation (``None``: the maximum over the validation pairs).
        in_memory: workers keep whole images in memory (fast) instead of reading windows from the file.
    """

    def __init__(
        self,
        dataset: DatasetChoice,
        root: str | None = None,
        *,
        dataset_options: dict[str, Any] | None = None,
        extra_manifests: list[str] | None = None,
        skip_missing_extra: bool = True,
        extra_exclude: str | None = None,
        train_ids: list[str] | None = None,
        val_ids: list[str] | None = None,
        val_fraction: float = 0.2,
        split_seed: int = 42,
        channels: int = 1,
        crop_bottom: int | None = None,
        patch_file: str | None = None,
        force_rebuild: bool = False,
        augmentation: PatchAugmentation | None = None,
        patch_size: PositiveInt = 11,
        batch_size: PositiveInt = 64,
        num_workers: NonNegativeInt = 0,
        seed: int = 42,
        max_val_pairs: NonNegativeInt | None = None,
        val_crop: tuple[int, int] | None = None,
        max_disp: PositiveInt | None = None,
        in_memory: bool = True,
    ) -> None:
        """See the class docstring."""
        super().__init__()
        fn = type(self).__name__
        self.dataset_class = resolve_dataset(dataset)
        self.dataset_name = self.dataset_class.name or self.dataset_class.__name__
        check_channels(channels, fn)
        check_positive_int(batch_size, "batch_size", fn, 1)
        check_positive_int(num_workers, "num_workers", fn)
        check_positive_int(patch_size, "patch_size", fn, 1)
        check_fraction(val_fraction, "val_fraction", fn)
        check_optional_int(max_val_pairs, "max_val_pairs", fn)
        check_optional_int(max_disp, "max_disp", fn, 1)
        if val_crop is not None:
            check_size(val_crop, "val_crop", fn)
        check_optional_int(crop_bottom, "crop_bottom", fn)
        if augmentation is not None and not isinstance(augmentation, PatchAugmentation):
            raise TypeError(f"augmentation: expected a PatchAugmentation, got {type(augmentation).__name__}")
        if extra_exclude is not None:
            try:
                re.compile(extra_exclude)
            except re.error as err:
                raise InputError(f"{fn}: extra_exclude is not a regex: {err}") from err
        if train_ids is not None and val_ids is not None:
            overlap = sorted(set(train_ids) & set(val_ids))
            if overlap:
                warnings.warn(f"train_ids and val_ids share {overlap}: those scenes are trained on", stacklevel=2)
        # Checkpoints are loaded with ``weights_only=True``: keep the hyperparameters plain Python values.
        self.save_hyperparameters(ignore=["augmentation", "dataset"])
        self.hparams["augmentation"] = None if augmentation is None else dataclasses.asdict(augmentation)
        self.hparams["dataset"] = self.dataset_name
        plain_hyperparameters(self)  # command-line numbers are int / float subclasses

        self.root = root
        self.dataset_options = dict(dataset_options or {})
        self.extra_manifests = list(extra_manifests or [])
        self.skip_missing_extra = skip_missing_extra
        self.extra_exclude = extra_exclude
        self.train_ids = None if train_ids is None else [str(i) for i in train_ids]
        self.requested_val_ids = None if val_ids is None else [str(i) for i in val_ids]
        self.val_fraction = val_fraction
        self.split_seed = split_seed
        self.channels = channels
        default_crop = self.dataset_class.bottom_crop if crop_bottom is None else crop_bottom
        self.crop_bottom: int | None = default_crop if default_crop else None
        self._patch_file = patch_file
        self.force_rebuild = bool(force_rebuild)
        self._rebuilt = False
        preset = self.dataset_class.augmentation_preset
        self.augmentation = augmentation if augmentation is not None else (
            PatchAugmentation.middlebury() if preset == "middlebury" else PatchAugmentation.kitti())
        self.patch_size = int(patch_size)
        self.batch_size = int(batch_size)
        self.num_workers = int(num_workers)
        self.seed = int(seed)
        self.max_val_pairs = max_val_pairs
        self.val_crop = None if val_crop is None else (int(val_crop[0]), int(val_crop[1]))
        self._max_disp_override = max_disp
        self.in_memory = in_memory

        self._splits: tuple[Dataset[Any], Dataset[Any]] | None = None
        self._train_sets: list[Dataset[Any]] | None = None
        self._fingerprint: str | None = None
        self._max_disp: int | None = None
        self.train_set: PatchPairDataset | None = None
        self.val_set: ValidationPairs | None = None

    # -- datasets ----------------------------------------------------------------------------------------------

    def make_dataset(self, split: Literal["all", "train", "val"] = "all", ids: list[str] | None = None) -> Dataset[Any]:
        """The main dataset with this module's channels, split and dataset options (``ids`` override ``split``)."""
        return self.dataset_class(self.root, split=split, ids=ids, channels=1 if self.channels == 1 else 3,
                                  val_fraction=self.val_fraction, split_seed=self.split_seed, **self.dataset_options)

    def _make(self, split: Literal["all", "train", "val"], ids: list[str] | None = None) -> Dataset[Any]:
        return self.make_dataset(split, ids)

    def split_datasets(self) -> tuple[Dataset[Any], Dataset[Any]]:
        """The main dataset's ``(train, val)`` datasets (created once)."""
        if self._splits is None:
            if self.train_ids is None and self.requested_val_ids is None:
                self._splits = (self._make("train"), self._make("val"))
            else:
                # Explicit ids may name scene groups; resolve them through the dataset, then take the complement.
                all_ids = _dataset_ids(self._make("all"))
                train = self._make("all", self.train_ids) if self.train_ids is not None else None
                val = self._make("all", self.requested_val_ids) if self.requested_val_ids is not None else None
                if train is None:
                    assert val is not None
                    taken = set(_dataset_ids(val))
                    train = self._make("all", [i for i in all_ids if i not in taken])
                if val is None:
                    taken = set(_dataset_ids(train))
                    rest = [i for i in all_ids if i not in taken]
                    val = self._make("all", rest) if rest else Subset(train, [])
                self._splits = (train, val)
        return self._splits

    def _extra_datasets(self, val_ids: set[str]) -> list[Dataset[Any]]:
        extras: list[Dataset[Any]] = []
        for manifest in self.extra_manifests:
            if not Path(manifest).exists():
                if self.skip_missing_extra:
                    warnings.warn(f"extra_manifests: {manifest} not found, skipped", stacklevel=3)
                    continue
                raise MissingFileError(f"extra_manifests: {manifest} not found")
            ds: Dataset[Any] = ManifestDataset(manifest, split="all", channels=1 if self.channels == 1 else 3,
                                               exclude=self.extra_exclude)
            ids = _dataset_ids(ds)
            keep = [i for i, scene in enumerate(ids) if scene not in val_ids]
            if len(keep) < len(ids):
                dropped = sorted(set(ids) & val_ids)
                warnings.warn(f"extra_manifests: {manifest}: left out validation scenes {dropped}", stacklevel=3)
                ds = Subset(ds, keep)
            if dataset_length(ds) == 0:
                warnings.warn(f"extra_manifests: {manifest} selects no pair, skipped", stacklevel=3)
                continue
            extras.append(ds)
        return extras

    def train_datasets(self) -> list[Dataset[Any]]:
        """Datasets whose images go into the patch file: the training split, then the extra manifests."""
        if self._train_sets is None:
            train, val = self.split_datasets()
            self._train_sets = [train, *self._extra_datasets(set(_dataset_ids(val)))]
        return self._train_sets

    def train_crops(self) -> list[int | None]:
        """The bottom crop of each of :meth:`train_datasets` (``crop_bottom`` for the main one, none for extras)."""
        return [self.crop_bottom] + [None] * (len(self.train_datasets()) - 1)

    @property
    def fingerprint(self) -> str:
        """Fingerprint of the patch file for the current datasets and options."""
        if self._fingerprint is None:
            self._fingerprint = patch_file_fingerprint(self.train_datasets(), channels=self.channels,
                                                       crop_bottom=self.train_crops())
        return self._fingerprint

    @property
    def patch_path(self) -> Path:
        """The patch file (``patch_file`` or ``data/patches/<dataset>_<fingerprint8>.h5``)."""
        if self._patch_file is not None:
            return Path(self._patch_file)
        return default_patch_path(self.dataset_name, self.fingerprint)

    # -- Lightning hooks ---------------------------------------------------------------------------------------

    def _fitting(self) -> bool:
        trainer = self.trainer
        if trainer is None:
            return True
        fn = getattr(getattr(trainer, "state", None), "fn", None)
        return fn is None or str(getattr(fn, "value", fn)) == "fit"

    def build_patches(self, force: bool = False, progress: bool = True) -> Path:
        """Build (or reuse, unless ``force``) the patch file of :meth:`train_datasets` at :attr:`patch_path`.

        A stale file at the default cache path is replaced; a file given as ``patch_file`` that holds other data
        only with ``force`` or ``force_rebuild`` (otherwise
        :class:`~stereo_lightning.data.patch_builder.ExistingFileError`).
        """
        force = force or (self.force_rebuild and not self._rebuilt)
        out = build_patch_file(self.train_datasets(), self.patch_path, channels=self.channels,
                               crop_bottom=self.train_crops(), force=force, overwrite=self._patch_file is None,
                               progress=progress)
        self._rebuilt = self._rebuilt or force
        return out

    @override
    def prepare_data(self) -> None:
        """Build (or reuse) the patch file; Lightning calls this on one process per node before ``setup``."""
        if self._fitting():
            self.build_patches()

    @override
    def setup(self, stage: str | None = None) -> None:
        """Open the patch-pair dataset (``fit``) and the validation pairs (``fit`` / ``validate``)."""
        if stage in (None, "fit") and self.train_set is None:
            path = self.patch_path
            status = patch_file_status(path, self.fingerprint)
            if status != "current":
                distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
                if distributed and torch.distributed.get_world_size() > 1:
                    raise RuntimeError(f"patch file {path} is {status}; prepare_data() must build it before setup()")
                self.build_patches()
            self.train_set = PatchPairDataset(path, patch_size=self.patch_size, augmentation=self.augmentation,
                                              seed=self.seed, in_memory=self.in_memory)
        if stage in (None, "fit", "validate") and self.val_set is None:
            self.val_set = self._validation_pairs()

    def _validation_pairs(self) -> ValidationPairs:
        _, val = self.split_datasets()
        n = dataset_length(val)
        if self.max_val_pairs is not None:
            n = min(n, self.max_val_pairs)
        return ValidationPairs(val, range(n), crop_bottom=self.crop_bottom, crop=self.val_crop,
                               channels=self.channels)

    @override
    def train_dataloader(self) -> DataLoader[Any]:
        """Shuffled patch triplets, ``batch_size`` positions per batch (dicts of ``(B, C, p, p)`` tensors)."""
        if self.train_set is None:
            self.setup("fit")
        assert self.train_set is not None
        kwargs = getattr(self.trainer, "distributed_sampler_kwargs", None) if self.trainer is not None else None
        kwargs = kwargs or {}
        sampler = EpochShuffleSampler(self.train_set, num_replicas=kwargs.get("num_replicas"),
                                      rank=kwargs.get("rank"), shuffle=True, seed=self.seed)
        if self.in_memory and self.num_workers > 0:
            self.train_set.preload()  # one copy shared by the forked workers
        return DataLoader(self.train_set, batch_size=self.batch_size, sampler=sampler, num_workers=self.num_workers,
                          persistent_workers=self.num_workers > 0)

    @override
    def val_dataloader(self) -> DataLoader[Any]:
        """Full validation pairs, one :class:`~stereo_lightning.types.StereoSample` per batch."""
        if self.val_set is None:
            self.val_set = self._validation_pairs()
        return DataLoader(self.val_set, batch_size=1, shuffle=False, num_workers=self.num_workers,
                          persistent_workers=self.num_workers > 0)

    # -- facts for the model -----------------------------------------------------------------------------------

    @property
    def val_ids(self) -> list[str]:
        """Ids of the validation pairs actually used (after ``max_val_pairs``)."""
        pairs = self.val_set if self.val_set is not None else self._validation_pairs()
        ids = _dataset_ids(pairs.dataset)
        return [ids[i] for i in pairs.indices]

    @property
    def max_disp(self) -> int:
        """Exclusive disparity bound: the ``max_disp`` override, else the maximum over the validation pairs.

        Without validation pairs, the maximum over the training images is used.
        """
        if self._max_disp_override is not None:
            return int(self._max_disp_override)
        if self._max_disp is None:
            pairs = self.val_set if self.val_set is not None else self._validation_pairs()
            values = [int(pairs.dataset[i]["max_disp"]) for i in pairs.indices]
            if not values:
                path = self.patch_path
                if patch_file_status(path, self.fingerprint) == "current":
                    values = [int(v) for v in read_patch_file_info(path)["max_disp"]]
                else:
                    values = [int(ds[i]["max_disp"]) for ds in self.train_datasets()
                              for i in range(dataset_length(ds))]
            if not values:
                raise InputError(f"max_disp: dataset {self.dataset_name!r} has no pair to take it from; set max_disp")
            self._max_disp = max(values)
        return self._max_disp


def default_patch_path(dataset: str, fingerprint: str, folder: str | Path = "data/patches") -> Path:
    """``<folder>/<dataset>_<fingerprint[:8]>.h5``, with the dataset name made file-system safe."""
    safe = re.sub(r"[^A-Za-z0-9_-]+", "_", dataset).strip("_") or "dataset"
    return Path(folder) / f"{safe}_{fingerprint[:8]}.h5"


__all__ = ["DatasetChoice", "EmptyPairs", "PatchDataModule", "ValidationPairs", "default_patch_path", "resolve_dataset"]
