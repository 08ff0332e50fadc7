"""GDN training data: the generic :class:`CostPatchDataModule` (cost patches of any stereo dataset).

``stereo-lightning fit --config configs/gdn.yaml --data.root <KITTI 2015 tree> --data.matching <ckpt | name>``
selects :class:`~stereo_lightning.data.Kitti2015CostPatchDataModule`, a few lines that pass
:class:`~stereo_lightning.data.datasets.Kitti2015Dataset` here. The module splits the dataset as the matching-cost
modules do (the seeded 80/20 split, KITTI: 40 validation frames), has the training images' cost-patch file and the
validation images' volumes built on first use (``prepare_data``), and serves dense training tiles
(``sampling="tiles"``, the default: :class:`~stereo_lightning.data.cost_patches.CostTileDataset`) or 9×9×D training
windows (``sampling="patches"``: :class:`~stereo_lightning.data.cost_patches.CostPatchDataset`) and whole validation
volumes
(:class:`~stereo_lightning.data.cost_patches.CostVolumeDataset`). It shuffles every sample once per epoch with
:class:`~stereo_lightning.data.samplers.EpochShuffleSampler` (seeded with ``seed + epoch``, split across DDP ranks).

Building a file runs the matching network and the pipeline: that is the injected ``builder``
(:class:`~stereo_lightning.data.cost_patches.CostPatchBuilder`, implemented by
:class:`~stereo_lightning.tasks.cost_patches.CostVolumeBuilder`). A module configured with ``matching`` and
``pipeline`` only gets its builder from the command line (:func:`~stereo_lightning.tasks.cost_patches.attach_builder`),
or from Python as ``builder=CostVolumeBuilder(matching, pipeline)``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset
from typing_extensions import override

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt
from stereo_lightning.checks import check_choice, check_optional_int, check_positive_int
from stereo_lightning.data.cost_patches import (
    COMPRESSIONS,
    CostPatchBuilder,
    CostPatchDataset,
    CostTileDataset,
    CostVolumeDataset,
    default_cost_patch_path,
)
from stereo_lightning.data.datamodules.patch import DatasetChoice, EmptyPairs, resolve_dataset
from stereo_lightning.data.datasets.base import StereoDataset
from stereo_lightning.data.mirrored import MirroredRightViews
from stereo_lightning.data.samplers import EpochShuffleSampler
from stereo_lightning.errors import InputError

if TYPE_CHECKING:  # for the annotation only: the data layer never runs a pipeline
    from stereo_lightning.postprocess.pipeline import StereoPipeline

log = logging.getLogger(__name__)

__all__ = ["CostPatchDataModule"]


def _has_ground_truth(files: Any) -> bool:
    """Whether a scan record has a left ground-truth file (``disp``, KITTI's ``disp_occ`` / ``disp_noc``, ...)."""
    return any(role == "disp" or (role.startswith("disp_") and role != "disp_right") for role in files)


class CostPatchDataModule(LightningDataModule):
    """Cost patches of a dataset's training split, whole volumes of its validation split.

    Args:
        dataset: the :class:`~stereo_lightning.data.datasets.StereoDataset` class (or its name) read from ``root``;
            its ``bottom_crop`` and ``pipeline_preset`` are the defaults of ``crop_bottom`` and ``pipeline``.
        root: the dataset root (for a manifest: the ``scenes.json`` file; ``None`` for generated data).
        matching: the matching-cost source for the builder: a ``MatchingCostTask`` checkpoint or a pretrained name
            (``mccnn_fast_mb``, ``mccnn_acrt_mb``).
        builder: what names and builds the files (default: made from ``matching`` and ``pipeline`` by the
            command line).
        pipeline: the post-processing whose CBCA + SGM + CBCA produce the volumes (its refinement is unused);
            default the dataset's ``pipeline_preset``.
        dataset_options: the dataset's own constructor arguments (``ground_truth``, ``resolution``, ...).
        train_dataset: explicit training images instead of ``dataset`` (map-style, with ground truth).
        val_dataset: explicit validation pairs (with ``train_dataset``; ``None``: no validation).
        num_disp: ``D`` of the GDN (KITTI 228, Middlebury half size 128); volumes with fewer disparities are padded,
            more is an error.
        channels: image channels read (the matching network converts to its own).
        train_ids: training scene ids (default: the seeded split's training part, or, with ``val_ids``, every scene
            not in ``val_ids`` whose ``max_disp`` (when the scan knows it) fits ``num_disp``: "the rest that
            fits"; the scenes left out are logged).
        val_ids: validation scene ids (default: the seeded split's validation part).
        val_fraction: validation fraction of the seeded split.
        split_seed: seed of the split.
        max_val_pairs: validate on at most this many validation pairs (the first ones), to bound the time.
        crop_bottom: bottom rows kept (KITTI: 350, the reference preprocessing; ``None``: whole images); -1: the
            dataset's ``bottom_crop``.
        mirror_right: train on the mirrored right views as well
            (:class:`~stereo_lightning.data.mirrored.MirroredRightViews`): every training scene with right-view
            ground truth (``disp_right``) adds its right volume flipped along x, with that ground truth flipped, as
            one more training image (the volume ``right_selector: gdn_mirrored`` selects on at test time).
        sampling: ``"tiles"`` (dense training: random ``tile_size``² output tiles, the loss over their stored
            samples; the default) or ``"patches"`` (one 9×9×D window per sample, the paper's).
        tile_size: output pixels per tile side (``sampling="tiles"``).
        batch_size: items per batch: tiles (default 4) or patches (default 128, the paper's).
        num_workers: data-loader workers (each opens its own HDF5 handle).
        cost_patches: the cost-patch file; default ``<cache_dir>/<dataset>_<fingerprint8>.h5``. A default-named
            file is rebuilt whenever it is stale; a file given here that holds another build (or is not a
            cost-patch file) is an error unless ``force_rebuild`` is set.
        cache_dir: directory of default-named files.
        force_rebuild: recompute the cost-patch files even when they are current, replacing whatever is at
            ``cost_patches``.
        max_disp: disparities computed per volume (``None``: every sample's own ``max_disp``).
        patch_size: window size (9).
        seed: shuffle seed (epoch ``e`` uses ``seed + e``).
        return_position: add ``"image"`` and ``"pos"`` to the batches.
        compression: compression of a file built here.
        build_accelerator: the device of the build in ``prepare_data`` (``auto``: the first GPU when there is one;
            use the ``build-cost-patches`` command to build on several devices).
        pin_memory: pin the training batches.
        progress: show a progress bar while building.
    """

    def __init__(
        self,
        dataset: DatasetChoice | None = None,
        root: str | None = None,
        matching: str | None = None,
        *,
        builder: CostPatchBuilder | None = None,
        pipeline: StereoPipeline | None = None,
        dataset_options: dict[str, Any] | None = None,
        train_dataset: Dataset[Any] | None = None,
        val_dataset: Dataset[Any] | None = None,
        num_disp: PositiveInt = 228,
        channels: Literal[1, 3] = 3,
        train_ids: list[str] | None = None,
        val_ids: list[str] | None = None,
        val_fraction: float = 0.2,
        split_seed: int = 42,
        max_val_pairs: NonNegativeInt | None = None,
        mirror_right: bool = False,
        crop_bottom: int | None = -1,
        sampling: Literal["tiles", "patches"] = "tiles",
        tile_size: PositiveInt = 64,
        batch_size: PositiveInt | None = None,
        num_workers: NonNegativeInt = 0,
        cost_patches: str | None = None,
        cache_dir: str = "data/cost_patches",
        force_rebuild: bool = False,
        max_disp: PositiveInt | None = None,
        patch_size: PositiveInt = 9,
        seed: int = 0,
        return_position: bool = False,
        compression: str | None = "lzf",
        build_accelerator: str = "auto",
        pin_memory: bool = False,
        progress: bool = True,
    ) -> None:
        super().__init__()
        fn = type(self).__name__
        if (dataset is None) == (train_dataset is None):
            raise InputError(f"{fn}: give dataset (a StereoDataset class or name, with root) or train_dataset")
        self.num_disp = check_positive_int(num_disp, "num_disp", fn, 1)
        check_choice(sampling, ("tiles", "patches"), "sampling", fn)
        self.sampling = sampling
        self.tile_size = check_positive_int(tile_size, "tile_size", fn, 1)
        default_batch = 4 if sampling == "tiles" else 128
        self.batch_size = check_positive_int(default_batch if batch_size is None else batch_size, "batch_size", fn, 1)
        self.num_workers = check_positive_int(num_workers, "num_workers", fn)
        self.patch_size = check_positive_int(patch_size, "patch_size", fn, 1)
        check_optional_int(max_val_pairs, "max_val_pairs", fn)
        check_optional_int(max_disp, "max_disp", fn, 1)
        check_choice(compression, COMPRESSIONS, "compression", fn)
        self.dataset_class = None if dataset is None else resolve_dataset(dataset)
        self.root, self.channels = root, channels
        self.dataset_options = dict(dataset_options or {})
        self.val_fraction, self.split_seed = val_fraction, split_seed
        self.matching, self.builder, self.pipeline = matching, builder, pipeline
        #: The :meth:`~stereo_lightning.postprocess.pipeline.StereoPipeline.preset` used when ``pipeline`` is None.
        self.pipeline_preset = "middlebury_fast" if self.dataset_class is None else self.dataset_class.pipeline_preset
        default_crop = None if self.dataset_class is None else self.dataset_class.bottom_crop
        crop = default_crop if crop_bottom == -1 else crop_bottom
        self.crop_bottom = None if not crop else int(crop)
        self.train_images: Dataset[Any]
        self.val_images: Dataset[Any] | None
        if train_dataset is not None:
            self.train_images, self.val_images = train_dataset, val_dataset
        else:
            self.train_images, self.val_images = self._split(train_ids, val_ids, max_val_pairs)
        self.mirror_right = bool(mirror_right)
        if self.mirror_right:
            self.train_images = MirroredRightViews(self.train_images)
            if not self.train_images.mirrored:
                log.warning("%s: mirror_right is set but no training scene has right-view ground truth "
                            "(disp_right); only the left views train", fn)
        self.seed = int(seed)
        self.cost_patches, self.cache_dir = cost_patches, cache_dir
        self.force_rebuild = bool(force_rebuild)
        self.max_disp = max_disp
        self.return_position = bool(return_position)
        self.compression = compression
        self.build_accelerator = build_accelerator
        self.pin_memory = bool(pin_memory)
        self.progress = bool(progress)
        self._fingerprint: str | None = None
        self.train_set: CostPatchDataset | CostTileDataset | None = None
        self.val_set: CostVolumeDataset | None = None

    # -- datasets ----------------------------------------------------------------------------------------------

    def make_dataset(self, split: Literal["all", "train", "val"] = "all", ids: list[str] | None = None
                     ) -> StereoDataset:
        """The dataset with this module's channels, split and dataset options (``ids`` override ``split``)."""
        assert self.dataset_class is not None
        return self.dataset_class(self.root, split=split, ids=ids, channels=self.channels,
                                  val_fraction=self.val_fraction, split_seed=self.split_seed, **self.dataset_options)

    def _split(self, train_ids: list[str] | None, val_ids: list[str] | None,
               max_val_pairs: int | None) -> tuple[Dataset[Any], Dataset[Any] | None]:
        val: StereoDataset | None
        if train_ids is None and val_ids is None:
            train, val = self.make_dataset("train"), self.make_dataset("val")
        else:
            every = list(self.make_dataset("all").ids)
            chosen_val = list(val_ids) if val_ids is not None else [i for i in every if i not in set(train_ids or [])]
            chosen_train = list(train_ids) if train_ids is not None else self._rest_that_fits(chosen_val)
            overlap = sorted(set(chosen_train) & set(chosen_val))
            if overlap:
                raise InputError(f"{type(self).__name__}: scenes in both train_ids and val_ids: {overlap}")
            train = self.make_dataset("all", chosen_train)
            val = self.make_dataset("all", chosen_val) if chosen_val else None
        train = self._with_ground_truth(train, "training")
        val = self._with_ground_truth(val, "validation") if val is not None else None
        if val is not None and max_val_pairs is not None:
            ids = list(val.ids)[:max_val_pairs]
            val = self.make_dataset("all", ids) if ids else None
        if val is not None and len(val) == 0:
            val = None
        return train, val

    def _rest_that_fits(self, val_ids: list[str]) -> list[str]:
        """Every scene outside ``val_ids`` whose known ``max_disp`` fits ``num_disp`` (the others are logged)."""
        records = [r for r in self.make_dataset("all").records if r.id not in set(val_ids)]
        too_wide = [r.id for r in records if r.max_disp is not None and int(r.max_disp) > self.num_disp]
        if too_wide:
            log.info("%s: %d scene(s) outside val_ids need more than num_disp=%d disparities and do not train: %s",
                     type(self).__name__, len(too_wide), self.num_disp, ", ".join(too_wide))
        return [r.id for r in records if r.id not in set(too_wide)]

    def _with_ground_truth(self, dataset: StereoDataset, what: str) -> StereoDataset:
        """``dataset`` without the scenes that have no ground-truth file (they give no GDN sample), with a warning."""
        records = dataset.records
        if not any(r.files for r in records):  # generated pairs read no file
            return dataset
        keep = [r.id for r in records if _has_ground_truth(r.files)]
        if len(keep) == len(records):
            return dataset
        dropped = sorted(r.id for r in records if not _has_ground_truth(r.files))
        log.warning("%s: %d %s scene(s) without ground truth left out: %s", type(self).__name__, len(dropped), what,
                    ", ".join(dropped))
        return self.make_dataset("all", keep)

    # -- files ---------------------------------------------------------------------------------------------------

    def _require_builder(self) -> CostPatchBuilder:
        if self.builder is None:
            raise InputError(f"{type(self).__name__}: no cost-patch builder; pass builder=CostVolumeBuilder(matching, "
                             "pipeline) (stereo_lightning.tasks.cost_patches), or run through the command line with "
                             "--data.matching")
        return self.builder

    @property
    def network(self) -> Any:
        """The builder's matching network."""
        return self._require_builder().network

    @property
    def fingerprint(self) -> str:
        """Fingerprint of the training file for the builder's network and pipeline and the training images."""
        if self._fingerprint is None:
            self._fingerprint = self._require_builder().fingerprint(self.train_images, max_disp=self.max_disp,
                                                                    crop_bottom=self.crop_bottom)
        return self._fingerprint

    @property
    def cost_patch_path(self) -> Path:
        """The cost-patch file used for training."""
        if self.cost_patches is not None:
            return Path(self.cost_patches)
        images = self.train_images.base if isinstance(self.train_images, MirroredRightViews) else self.train_images
        name = type(images).__name__.removesuffix("Dataset").removesuffix("Stereo").lower() or "dataset"
        return default_cost_patch_path(name, self.fingerprint, self.cache_dir)

    @property
    def val_volume_path(self) -> Path | None:
        """The file of the validation volumes (next to the training file, named by its own fingerprint)."""
        if self.val_images is None:
            return None
        fingerprint = self._require_builder().fingerprint(self.val_images, max_disp=self.max_disp,
                                                          crop_bottom=self.crop_bottom)
        train = self.cost_patch_path
        return default_cost_patch_path(f"{train.stem.rsplit('_', 1)[0]}_val", fingerprint, train.parent)

    def build_jobs(self, validation: bool = True) -> list[tuple[Dataset[Any], Path, bool]]:
        """``(images, file, default-named)`` of the training file and (``validation``) the validation volumes.

        The validation file is always default-named (next to the training file); only ``cost_patches`` is the
        user's.
        """
        jobs = [(self.train_images, self.cost_patch_path, self.cost_patches is None)]
        path = self.val_volume_path
        if validation and self.val_images is not None and path is not None:
            jobs.append((self.val_images, path, True))
        return jobs

    # -- Lightning hooks ---------------------------------------------------------------------------------------

    @override
    def prepare_data(self) -> None:
        """Build (or finish, or reuse) the cost-patch files with the builder (one device, no ``Trainer``)."""
        builder = self._require_builder()
        for images, path, default_named in self.build_jobs():
            builder.build(images, path, max_disp=self.max_disp, crop_bottom=self.crop_bottom,
                          compression=self.compression, force=self.force_rebuild, overwrite=default_named,
                          progress=self.progress)

    @override
    def setup(self, stage: str | None = None) -> None:
        """Open the training file (``fit``) and the validation volumes (``fit`` and ``validate``)."""
        if stage in (None, "fit") and self.train_set is None:
            if self.sampling == "tiles":
                self.train_set = CostTileDataset(self.cost_patch_path, self.num_disp, self.tile_size,
                                                 self.patch_size // 2, self.seed)
            else:
                self.train_set = CostPatchDataset(self.cost_patch_path, self.num_disp, self.patch_size,
                                                  self.return_position)
        path = self.val_volume_path
        if stage in (None, "fit", "validate") and self.val_set is None and path is not None:
            assert self.val_images is not None
            self.val_set = CostVolumeDataset(path, self.val_images, self.num_disp, self.crop_bottom)

    @override
    def train_dataloader(self) -> DataLoader[Any]:
        """Seeded shuffle of every sample (tile) once per epoch (per rank: its share)."""
        if self.train_set is None:
            self.setup("fit")
        assert self.train_set is not None
        sampler = EpochShuffleSampler(self.train_set, shuffle=True, seed=self.seed)
        return DataLoader(self.train_set, batch_size=self.batch_size, sampler=sampler, num_workers=self.num_workers,
                          persistent_workers=self.num_workers > 0, pin_memory=self.pin_memory)

    @override
    def val_dataloader(self) -> DataLoader[Any]:
        """Whole validation volumes with their ground truth, one pair per batch."""
        if self.val_set is None and self.val_images is not None:
            self.setup("validate")
        volumes: Dataset[Any] = self.val_set if self.val_set is not None else EmptyPairs()
        return DataLoader(volumes, batch_size=1, shuffle=False, num_workers=0)
