"""One cost-patch data module per benchmark: GDN training data from a dataset root and a matching-cost source.

``stereo-lightning fit --config configs/gdn.yaml --data.root <KITTI 2015 tree> --data.matching <ckpt | name>``
selects :class:`Kitti2015CostPatchDataModule`: it splits the benchmark as the matching-cost modules do (the seeded
80/20 split, KITTI: 40 validation frames), builds the training images' cost-patch file and the validation images'
volumes on first use (:meth:`~stereo_lightning.data.cost_patch_datamodule.CostPatchDataModule.prepare_data`) and
serves 9×9×D training windows and whole validation volumes. The benchmark's defaults (dataset class, bottom crop)
are class attributes; its options are typed ``__init__`` arguments, as in
:mod:`~stereo_lightning.data.datamodules.benchmarks`.
"""

from __future__ import annotations

import logging
from typing import Any, ClassVar, Literal

from torch.utils.data import Dataset

from stereo_lightning.data.cost_patch_datamodule import CostPatchDataModule
from stereo_lightning.data.datamodules.benchmarks import (
    ManifestPatchDataModule,
    SyntheticPatchDataModule,
    _ETH3DOptions,
    _Kitti2012Options,
    _Kitti2015Options,
    _MiddEval3Options,
    _Middlebury2014Options,
    _MiddleburyLegacyOptions,
)
from stereo_lightning.data.datamodules.patch import benchmark_dataset
from stereo_lightning.data.datasets import ManifestDataset, SyntheticStereoDataset
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.postprocess.pipeline import StereoPipeline

log = logging.getLogger(__name__)

__all__ = [
    "COST_PATCH_MODULES",
    "BenchmarkCostPatchDataModule",
    "ETH3DCostPatchDataModule",
    "Kitti2012CostPatchDataModule",
    "Kitti2015CostPatchDataModule",
    "ManifestCostPatchDataModule",
    "MiddEval3CostPatchDataModule",
    "Middlebury2014CostPatchDataModule",
    "MiddleburyLegacyCostPatchDataModule",
    "SyntheticCostPatchDataModule",
]


def _has_ground_truth(files: Any) -> bool:
    """Whether a scan record has a left ground-truth file (``disp``, KITTI's ``disp_occ`` / ``disp_noc``, ...)."""
    return any(role == "disp" or (role.startswith("disp_") and role != "disp_right") for role in files)


class BenchmarkCostPatchDataModule(CostPatchDataModule):
    """Cost patches of a benchmark's training split, whole volumes of its validation split.

    Args:
        root: the dataset root (for a manifest: the ``scenes.json`` file).
        matching: the matching-cost source: a ``MatchingCostTask`` checkpoint or a pretrained name
            (``mccnn_fast_mb``, ``mccnn_acrt_mb``).
        pipeline: the post-processing whose CBCA + SGM + CBCA produce the volumes (its refinement is unused);
            default the benchmark's fast preset (:attr:`preset_name`).
        num_disp: ``D`` of the GDN (KITTI 228, Middlebury half size 128).
        channels: image channels read (the matching network converts to its own).
        train_ids: training scene ids (default: the seeded split's training part, or every scene not in
            ``val_ids``).
        val_ids: validation scene ids (default: the seeded split's validation part).
        val_fraction: validation fraction of the seeded split.
        split_seed: seed of the split.
        max_val_pairs: validate on at most this many validation pairs (the first ones), to bound the time.
        crop_bottom: bottom rows kept (KITTI: 350, the reference preprocessing); default :attr:`bottom_crop`.
        **kwargs: the :class:`~stereo_lightning.data.cost_patch_datamodule.CostPatchDataModule` arguments
            (``batch_size``, ``num_workers``, ``cost_patches``, ``cache_dir``, ``seed``, ...).
    """

    dataset_class: ClassVar[type[Dataset[Any]] | None] = None
    dataset_name: ClassVar[str] = ""
    preset_name: ClassVar[str] = "middlebury_fast"
    bottom_crop: ClassVar[int | None] = None

    def __init__(
        self,
        root: str,
        matching: str | MatchingNetwork,
        *,
        pipeline: StereoPipeline | None = None,
        num_disp: int = 228,
        channels: Literal[1, 3] = 3,
        train_ids: list[str] | None = None,
        val_ids: list[str] | None = None,
        val_fraction: float = 0.2,
        split_seed: int = 42,
        max_val_pairs: int | None = None,
        crop_bottom: int | None = -1,
        **kwargs: Any,
    ) -> None:
        self.root, self.channels = root, channels
        self.val_fraction, self.split_seed = val_fraction, split_seed
        if max_val_pairs is not None and (isinstance(max_val_pairs, bool) or int(max_val_pairs) < 0):
            raise ValueError(f"{type(self).__name__}: max_val_pairs must be None or >= 0, got {max_val_pairs!r}")
        train, val = self._split(train_ids, val_ids, max_val_pairs)
        crop = self.bottom_crop if crop_bottom == -1 else crop_bottom
        super().__init__(matching, train, pipeline if pipeline is not None else StereoPipeline.preset(self.preset_name),
                         val_dataset=val, num_disp=num_disp, crop_bottom=crop, **kwargs)

    def dataset_kwargs(self) -> dict[str, Any]:
        """The dataset's own constructor arguments (the subclasses' typed options)."""
        return {}

    def make_dataset(self, split: Literal["all", "train", "val"] = "all", ids: list[str] | None = None) -> Dataset[Any]:
        """The benchmark's dataset with this module's channels and split options (``ids`` override ``split``)."""
        return benchmark_dataset(self, split, ids)

    def _split(self, train_ids: list[str] | None, val_ids: list[str] | None,
               max_val_pairs: int | None) -> tuple[Dataset[Any], Dataset[Any] | None]:
        val: Dataset[Any] | None
        if train_ids is None and val_ids is None:
            train, val = self.make_dataset("train"), self.make_dataset("val")
        else:
            every = list(self.make_dataset("all").ids)  # type: ignore[attr-defined]
            chosen_val = list(val_ids) if val_ids is not None else [i for i in every if i not in set(train_ids or [])]
            chosen_train = list(train_ids) if train_ids is not None else [i for i in every if i not in set(chosen_val)]
            overlap = sorted(set(chosen_train) & set(chosen_val))
            if overlap:
                raise ValueError(f"{type(self).__name__}: scenes in both train_ids and val_ids: {overlap}")
            train = self.make_dataset("all", chosen_train)
            val = self.make_dataset("all", chosen_val) if chosen_val else None
        train = self._with_ground_truth(train, "training")
        val = self._with_ground_truth(val, "validation") if val is not None else None
        if val is not None and max_val_pairs is not None:
            ids = list(val.ids)[:max_val_pairs]  # type: ignore[attr-defined]
            val = self.make_dataset("all", ids) if ids else None
        if val is not None and len(val) == 0:  # type: ignore[arg-type]
            val = None
        return train, val


    def _with_ground_truth(self, dataset: Dataset[Any], what: str) -> Dataset[Any]:
        """``dataset`` without the scenes that have no ground-truth file (they give no GDN sample), with a warning."""
        records = getattr(dataset, "records", None)
        if records is None or not any(r.files for r in records):  # generated pairs read no file
            return dataset
        keep = [r.id for r in records if _has_ground_truth(r.files)]
        if len(keep) == len(records):
            return dataset
        dropped = sorted(r.id for r in records if not _has_ground_truth(r.files))
        log.warning("%s: %d %s scene(s) without ground truth left out: %s", type(self).__name__, len(dropped), what,
                    ", ".join(dropped))
        return self.make_dataset("all", keep)


class Kitti2012CostPatchDataModule(_Kitti2012Options, BenchmarkCostPatchDataModule):
    """GDN training data of KITTI 2012: bottom 350 rows, the KITTI 2012 fast preset by default.

    The dataset options (``gray_source``, ``ground_truth``, ``num_val``) are those of
    :class:`~stereo_lightning.data.Kitti2012PatchDataModule`; the GDN samples are the non-occluded pixels whatever
    ``ground_truth`` says. The other arguments are :class:`BenchmarkCostPatchDataModule`'s.
    """

    preset_name: ClassVar[str] = "kitti2012_fast"
    bottom_crop: ClassVar[int | None] = 350


class Kitti2015CostPatchDataModule(_Kitti2015Options, BenchmarkCostPatchDataModule):
    """GDN training data of KITTI 2015 (``configs/gdn.yaml``): bottom 350 rows, the KITTI 2015 fast preset.

    Dataset options as :class:`~stereo_lightning.data.Kitti2015PatchDataModule` (``ground_truth``, ``num_val``);
    the other arguments are :class:`BenchmarkCostPatchDataModule`'s.
    """

    preset_name: ClassVar[str] = "kitti2015_fast"
    bottom_crop: ClassVar[int | None] = 350


class MiddEval3CostPatchDataModule(_MiddEval3Options, BenchmarkCostPatchDataModule):
    """GDN training data of MiddEval3 (``resolution`` as the patch module; the Middlebury fast preset)."""


class Middlebury2014CostPatchDataModule(_Middlebury2014Options, BenchmarkCostPatchDataModule):
    """GDN training data of the Middlebury 2014 scenes (options as the patch module; the Middlebury fast preset)."""


class MiddleburyLegacyCostPatchDataModule(_MiddleburyLegacyOptions, BenchmarkCostPatchDataModule):
    """GDN training data of Middlebury 2001-2006 (``year`` and the options of the patch module)."""


class ETH3DCostPatchDataModule(_ETH3DOptions, BenchmarkCostPatchDataModule):
    """GDN training data of ETH3D two-view (the Middlebury fast preset by default)."""


class ManifestCostPatchDataModule(BenchmarkCostPatchDataModule):
    """GDN training data of the pairs of a ``scenes.json`` manifest (the Middlebury fast preset by default).

    Args:
        root: the manifest file.
        include: regex on scene id / family to keep.
        exclude: regex on scene id / family to drop.
        **kwargs: the :class:`BenchmarkCostPatchDataModule` arguments (``train_ids`` / ``val_ids`` for a fixed
            split).
    """

    dataset_class: ClassVar[type[Dataset[Any]] | None] = ManifestDataset
    dataset_name: ClassVar[str] = "manifest"

    def __init__(self, root: str, *, include: str | None = None, exclude: str | None = None, **kwargs: Any) -> None:
        self.include, self.exclude = include, exclude
        super().__init__(root, **kwargs)

    def dataset_kwargs(self) -> dict[str, Any]:
        """``include`` and ``exclude`` (as the patch module's)."""
        return ManifestPatchDataModule.dataset_kwargs(self)  # type: ignore[arg-type]


class SyntheticCostPatchDataModule(BenchmarkCostPatchDataModule):
    """GDN training data of procedural pairs, with the scene options of the synthetic patch module.

    Args:
        matching: the matching-cost source (checkpoint or pretrained name).
        **kwargs: the scene options (``num_pairs``, ``height``, ``width``, ``max_disp``, ``scene_seed``,
            ``noise_std``, ``photometric``) and the :class:`BenchmarkCostPatchDataModule` arguments (no ``root``).
    """

    dataset_class: ClassVar[type[Dataset[Any]] | None] = SyntheticStereoDataset
    dataset_name: ClassVar[str] = "synthetic"

    def __init__(self, matching: str | MatchingNetwork, num_pairs: int = 16, height: int = 96, width: int = 160,
                 max_disp: int = 32, scene_seed: int = 0, *, noise_std: float = 0.01, photometric: float = 0.05,
                 **kwargs: Any) -> None:
        self.num_pairs, self.height, self.width, self.scene_max_disp = num_pairs, height, width, max_disp
        self.scene_seed, self.noise_std, self.photometric = scene_seed, noise_std, photometric
        super().__init__(None, matching, **kwargs)  # type: ignore[arg-type]

    def dataset_kwargs(self) -> dict[str, Any]:
        """The scene options (as the patch module's)."""
        return SyntheticPatchDataModule.dataset_kwargs(self)  # type: ignore[arg-type]


#: Cost-patch data modules by dataset name (the names of ``stereo-lightning build-cost-patches --dataset``).
COST_PATCH_MODULES: dict[str, type[BenchmarkCostPatchDataModule]] = {
    "kitti2012": Kitti2012CostPatchDataModule,
    "kitti2015": Kitti2015CostPatchDataModule,
    "middeval3": MiddEval3CostPatchDataModule,
    "middlebury2014": Middlebury2014CostPatchDataModule,
    "middlebury_legacy": MiddleburyLegacyCostPatchDataModule,
    "eth3d": ETH3DCostPatchDataModule,
    "manifest": ManifestCostPatchDataModule,
    "synthetic": SyntheticCostPatchDataModule,
}
