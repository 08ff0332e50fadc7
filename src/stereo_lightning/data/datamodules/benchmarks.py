"""One data module per benchmark: its dataset class and defaults as class attributes, its options typed.

A config selects the dataset by the data module's ``class_path``, and ``--print_config`` shows every effective
value (bottom crop, augmentation fields, dataset options)::

    data:
      class_path: stereo_lightning.data.MiddEval3PatchDataModule
      init_args:
        root: data/MiddEval3
        resolution: H
        augmentation: {neg_high: 18.0}     # the other fields keep the Middlebury preset

``<Benchmark>PatchDataModule`` classes train on patch pairs (:class:`~stereo_lightning.data.datamodules.patch.
PatchDataModule`); ``<Benchmark>PairDataModule`` classes serve whole pairs for ``test`` / ``predict``
(:class:`~stereo_lightning.data.pairs.DatasetPairDataModule`). Options shared by every benchmark are the base
classes' arguments (``--data.root``, ``--data.channels``, ...).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, ClassVar, Literal

from torch.utils.data import Dataset

from stereo_lightning.data import datasets
from stereo_lightning.data.augmentation import PatchAugmentation
from stereo_lightning.data.datamodules.patch import AugmentationPreset, PatchDataModule
from stereo_lightning.data.datasets.kitti import KITTI_NUM_VAL
from stereo_lightning.data.pairs import DatasetPairDataModule

__all__ = [
    "MIDDLEBURY_YEARS",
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
    "MiddleburyPatchDataModule",
    "SyntheticPatchDataModule",
]

#: Defaults of the ``augmentation`` arguments (never modified: configs build new instances).
KITTI_AUGMENTATION = PatchAugmentation.kitti()
MIDDLEBURY_AUGMENTATION = PatchAugmentation.middlebury()

Year = Literal[2001, 2003, 2005, 2006]
#: The Middlebury years with ground truth that :class:`MiddleburyPatchDataModule` reads.
MIDDLEBURY_YEARS: tuple[int, ...] = (2001, 2003, 2005, 2006, 2014)


# -------------------------------------------------------------------------------- dataset options (shared)
class _KittiOptions:
    """KITTI options shared by the patch and pair modules."""

    def __init__(
        self,
        root: str,
        *,
        ground_truth: Literal["all", "noc"] = "all",
        num_val: int | None = KITTI_NUM_VAL,
        **kwargs: Any,
    ) -> None:
        self.ground_truth, self.num_val = ground_truth, num_val
        super().__init__(root, **kwargs)  # type: ignore[call-arg]

    def dataset_kwargs(self) -> dict[str, Any]:
        """``ground_truth`` and ``num_val`` (plus the next class's options)."""
        return {**super().dataset_kwargs(), "ground_truth": self.ground_truth,  # type: ignore[misc]
                "num_val": self.num_val}


class _Kitti2012Options(_KittiOptions):
    dataset_class: ClassVar[type[Dataset[Any]] | None] = datasets.Kitti2012Dataset
    dataset_name: ClassVar[str] = "kitti2012"

    def __init__(self, root: str, *, gray_source: bool = False, **kwargs: Any) -> None:
        self.gray_source = bool(gray_source)
        super().__init__(root, **kwargs)

    def dataset_kwargs(self) -> dict[str, Any]:
        """The KITTI options and ``gray_source``."""
        return {**super().dataset_kwargs(), "gray_source": self.gray_source}


class _Kitti2015Options(_KittiOptions):
    dataset_class: ClassVar[type[Dataset[Any]] | None] = datasets.Kitti2015Dataset
    dataset_name: ClassVar[str] = "kitti2015"


class _MiddEval3Options:
    dataset_class: ClassVar[type[Dataset[Any]] | None] = datasets.MiddEval3Dataset
    dataset_name: ClassVar[str] = "middeval3"

    def __init__(self, root: str, *, resolution: Literal["Q", "H", "F"] = "H", **kwargs: Any) -> None:
        self.resolution = resolution
        super().__init__(root, **kwargs)  # type: ignore[call-arg]

    def dataset_kwargs(self) -> dict[str, Any]:
        """``resolution`` (plus the next class's options)."""
        return {**super().dataset_kwargs(), "resolution": self.resolution}  # type: ignore[misc]


class _Middlebury2014Options:
    dataset_class: ClassVar[type[Dataset[Any]] | None] = datasets.Middlebury2014Dataset
    dataset_name: ClassVar[str] = "middlebury2014"

    def __init__(
        self,
        root: str,
        *,
        calibration: Literal["imperfect", "perfect"] = "imperfect",
        half_size: bool = True,
        variant: str = "default",
        **kwargs: Any,
    ) -> None:
        self.calibration, self.half_size, self.variant = calibration, bool(half_size), variant
        super().__init__(root, **kwargs)  # type: ignore[call-arg]

    def dataset_kwargs(self) -> dict[str, Any]:
        """``calibration``, ``half_size`` and ``variant``."""
        return {**super().dataset_kwargs(), "calibration": self.calibration,  # type: ignore[misc]
                "half_size": self.half_size, "variant": self.variant}


class _MiddleburyLegacyOptions:
    dataset_class: ClassVar[type[Dataset[Any]] | None] = datasets.MiddleburyLegacyDataset
    dataset_name: ClassVar[str] = "middlebury_legacy"

    def __init__(
        self, root: str, *, year: Year, disp_scale: float | None = None, lr_check: bool = True, **kwargs: Any
    ) -> None:
        self.year, self.disp_scale, self.lr_check = int(year), disp_scale, bool(lr_check)
        super().__init__(root, **kwargs)  # type: ignore[call-arg]

    def dataset_kwargs(self) -> dict[str, Any]:
        """``year``, ``disp_scale`` and ``lr_check``."""
        return {**super().dataset_kwargs(), "year": self.year,  # type: ignore[misc]
                "disp_scale": self.disp_scale, "lr_check": self.lr_check}


class _ETH3DOptions:
    dataset_class: ClassVar[type[Dataset[Any]] | None] = datasets.ETH3DDataset
    dataset_name: ClassVar[str] = "eth3d"


# ----------------------------------------------------------------------------------------------- patch training
class _KittiPatchDataModule(PatchDataModule):
    """KITTI patch defaults: bottom 350 rows, KITTI augmentation."""

    augmentation_preset: ClassVar[AugmentationPreset] = "kitti"
    bottom_crop: ClassVar[int | None] = 350

    def __init__(
        self,
        root: str,
        *,
        crop_bottom: int | None = 350,
        augmentation: PatchAugmentation = KITTI_AUGMENTATION,
        **kwargs: Any,
    ) -> None:
        super().__init__(root, crop_bottom=crop_bottom, augmentation=augmentation, **kwargs)


class _MiddleburyPatchDataModule(PatchDataModule):
    """Middlebury patch defaults: whole images, Middlebury augmentation (``neg_high`` 6; MC-CNN accurate: 18)."""

    augmentation_preset: ClassVar[AugmentationPreset] = "middlebury"

    def __init__(self, root: str, *, augmentation: PatchAugmentation = MIDDLEBURY_AUGMENTATION, **kwargs: Any) -> None:
        super().__init__(root, augmentation=augmentation, **kwargs)


class Kitti2012PatchDataModule(_Kitti2012Options, _KittiPatchDataModule):
    """Patch training on KITTI 2012 (:class:`~stereo_lightning.data.datasets.Kitti2012Dataset`).

    Args:
        root: the folder holding ``training/``.
        gray_source: read the gray ``image_0/1`` views also for ``channels=3``.
        ground_truth: ``all`` (``disp_occ``) or ``noc`` (``disp_noc``) as ``disp``.
        num_val: validation frames of the seeded split (40 as the reference; ``None``: ``val_fraction``).
        crop_bottom: bottom rows kept (350, the reference preprocessing; 0: whole images).
        augmentation: the KITTI preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """


class Kitti2015PatchDataModule(_Kitti2015Options, _KittiPatchDataModule):
    """Patch training on KITTI 2015 (:class:`~stereo_lightning.data.datasets.Kitti2015Dataset`).

    Args:
        root: the folder holding ``training/``.
        ground_truth: ``all`` (``disp_occ_0``) or ``noc`` (``disp_noc_0``) as ``disp``.
        num_val: validation frames of the seeded split (40 as the reference; ``None``: ``val_fraction``).
        crop_bottom: bottom rows kept (350, the reference preprocessing; 0: whole images).
        augmentation: the KITTI preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """


class MiddEval3PatchDataModule(_MiddEval3Options, _MiddleburyPatchDataModule):
    """Patch training on MiddEval3 (:class:`~stereo_lightning.data.datasets.MiddEval3Dataset`).

    Args:
        root: the ``MiddEval3`` folder (holding ``trainingH/``).
        resolution: ``Q``, ``H`` (the reference code's) or ``F``.
        augmentation: the Middlebury preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """


class Middlebury2014PatchDataModule(_Middlebury2014Options, _MiddleburyPatchDataModule):
    """Patch training on the Middlebury 2014 scenes (:class:`~stereo_lightning.data.datasets.Middlebury2014Dataset`).

    Args:
        root: the folder holding the ``<Scene>-<calibration>`` folders.
        calibration: ``imperfect`` (the reference's) or ``perfect``.
        half_size: the reference's half-resolution preprocessing.
        variant: right image / lighting variant (``lightings`` samples other exposures and lightings, with
            ``augmentation.d_exp`` / ``d_light``).
        augmentation: the Middlebury preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """


class MiddleburyLegacyPatchDataModule(_MiddleburyLegacyOptions, _MiddleburyPatchDataModule):
    """Patch training on Middlebury 2001-2006 scenes (:class:`~stereo_lightning.data.datasets.MiddleburyLegacyDataset`).

    Args:
        root: the folder holding one year's scene folders.
        year: 2001, 2003, 2005 or 2006.
        disp_scale: ground-truth divisor for every scene (``None``: the per-year rule).
        lr_check: derive ``nonocc`` from a left-right check when there is no mask file.
        augmentation: the Middlebury preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """


class ETH3DPatchDataModule(_ETH3DOptions, _MiddleburyPatchDataModule):
    """Patch training on ETH3D two-view (:class:`~stereo_lightning.data.datasets.ETH3DDataset`).

    ETH3D is not part of the paper; its small disparities are closest to Middlebury, whose preset it uses.

    Args:
        root: the ETH3D folder.
        augmentation: the Middlebury preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """


class ManifestPatchDataModule(_MiddleburyPatchDataModule):
    """Patch training on the pairs of a ``scenes.json`` manifest (:class:`~stereo_lightning.data.ManifestDataset`).

    A manifest mixes families; the Middlebury preset (smaller offsets) is the safer default for it.

    Args:
        root: the manifest file.
        include: regex on scene id / family to keep.
        exclude: regex on scene id / family to drop.
        **kwargs: ``augmentation`` and the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """

    dataset_class: ClassVar[type[Dataset[Any]] | None] = datasets.ManifestDataset
    dataset_name: ClassVar[str] = "manifest"

    def __init__(self, root: str, *, include: str | None = None, exclude: str | None = None, **kwargs: Any) -> None:
        self.include, self.exclude = include, exclude
        super().__init__(root, **kwargs)

    def dataset_kwargs(self) -> dict[str, Any]:
        """``include`` and ``exclude``."""
        return {"include": self.include, "exclude": self.exclude}


class MiddleburyPatchDataModule(_MiddleburyPatchDataModule):
    """Patch training on every Middlebury scene with ground truth, 2001-2014 (Shaked & Wolf 2017, §6.1).

    The λ-ResMatch / MC-CNN recipe: the 2014 scenes (imperfect calibration, half size, every ambient lighting and
    exposure, so that the ``d_exp`` / ``d_light`` augmentation of the right view has other images to draw from)
    and the 2001, 2003, 2005 and 2006 scenes train; validation is the first ``val_scenes`` 2014 scenes in sorted
    order with the right image ``im1``, plus scene ``val_variant_scene`` (1-based) again with ``im1E`` (other
    exposure) and ``im1L`` (other lighting). The validation scenes are not trained on. MiddEval3 is left out: its
    training pairs are 2014 / 2005 / 2006 scenes already here (``MiddEval3PatchDataModule`` trains on it alone).

    Args:
        root: the folder holding one sub-folder per year (``years``).
        years: which years to read (a subset of 2001, 2003, 2005, 2006, 2014).
        calibration: the 2014 rectification, ``imperfect`` (the reference's) or ``perfect``.
        lightings: train on the 2014 ambient lightings and exposures (``False``: ``im0`` / ``im1`` only).
        val_scenes: how many 2014 scenes (the first ones, sorted) validate.
        val_variant_scene: the 1-based validation scene also validated with ``im1E`` and ``im1L`` (``None``: none).
        augmentation: the Middlebury preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments (the split is
            fixed by ``val_scenes``: no ``train_ids`` / ``val_ids``).

    Layout::

        root/
          2014/<Scene>-imperfect/           im0.png im1.png im1E.png im1L.png disp0.pfm disp1.pfm calib.txt ambient/
          2001/<scene>/                     as MiddleburyLegacyDataset, year 2001 (sawtooth, tsukuba, ...)
          2003/<scene>/                     conesH, teddyH, ...
          2005/<Scene>/                     half size: view1.png view5.png disp1.png disp5.png
          2006/<Scene>/                     half size
    """

    dataset_class: ClassVar[type[Dataset[Any]] | None] = None
    dataset_name: ClassVar[str] = "middlebury"

    def __init__(
        self,
        root: str,
        *,
        years: list[int] | None = None,
        calibration: Literal["imperfect", "perfect"] = "imperfect",
        lightings: bool = True,
        val_scenes: int = 10,
        val_variant_scene: int | None = 5,
        **kwargs: Any,
    ) -> None:
        chosen = list(MIDDLEBURY_YEARS) if years is None else [int(y) for y in years]
        bad = [y for y in chosen if y not in MIDDLEBURY_YEARS]
        if bad or not chosen or len(set(chosen)) != len(chosen):
            raise ValueError(f"MiddleburyPatchDataModule: years must be distinct values of {list(MIDDLEBURY_YEARS)}, "
                             f"got {years}")
        for name in ("train_ids", "val_ids"):
            if kwargs.get(name) is not None:
                raise ValueError(f"MiddleburyPatchDataModule: the split is fixed (2014 scenes 1-val_scenes validate); "
                                 f"{name} is not an option here (use val_scenes / val_variant_scene)")
        if int(val_scenes) < 0:
            raise ValueError(f"MiddleburyPatchDataModule: val_scenes must be >= 0, got {val_scenes}")
        if val_variant_scene is not None and not 1 <= int(val_variant_scene) <= int(val_scenes):
            raise ValueError(f"MiddleburyPatchDataModule: val_variant_scene must be in 1..val_scenes ({val_scenes}) "
                             f"or null, got {val_variant_scene}")
        self.years, self.calibration, self.lightings = chosen, calibration, bool(lightings)
        self.val_scenes = int(val_scenes)
        self.val_variant_scene = None if val_variant_scene is None else int(val_variant_scene)
        super().__init__(root, **kwargs)

    def year_root(self, year: int) -> Path:
        """The folder of one year's scenes (``<root>/<year>``).

        Raises:
            FileNotFoundError: the folder does not exist (the message names it and the ``years`` option).
        """
        assert self.root is not None
        folder = Path(self.root) / str(year)
        if not folder.is_dir():
            raise FileNotFoundError(f"MiddleburyPatchDataModule: {folder} not found (the {year} scenes); "
                                    f"leave {year} out of --data.years if you do not have it")
        return folder

    def _common(self) -> dict[str, Any]:
        return {"channels": self.channels, "val_fraction": self.val_fraction, "split_seed": self.split_seed}

    def _mb2014(self, variant: str, ids: list[str] | None = None) -> Dataset[Any]:
        return datasets.Middlebury2014Dataset(self.year_root(2014), split="all", ids=ids, variant=variant,
                                              calibration=self.calibration, **self._common())

    def scene_split(self) -> tuple[list[str], list[str]]:
        """The 2014 ``(training, validation)`` scene names (validation: the first ``val_scenes`` in sorted order)."""
        if 2014 not in self.years:
            return [], []
        scenes = sorted(str(i) for i in self._mb2014("default").ids)  # type: ignore[attr-defined]
        if self.val_scenes > len(scenes) or (self.val_variant_scene or 0) > len(scenes):
            raise ValueError(f"MiddleburyPatchDataModule: val_scenes={self.val_scenes} (val_variant_scene="
                             f"{self.val_variant_scene}) but {self.year_root(2014)} holds {len(scenes)} scenes")
        return scenes[self.val_scenes:], scenes[: self.val_scenes]

    def split_datasets(self) -> tuple[Dataset[Any], Dataset[Any]]:
        """The 2014 training scenes and the validation pairs (created once)."""
        if self._splits is None:
            train_scenes, val_scenes = self.scene_split()
            val_ids = list(val_scenes)
            if val_scenes and self.val_variant_scene is not None:
                scene = val_scenes[self.val_variant_scene - 1]
                val_ids += [f"{scene}_E", f"{scene}_L"]
            train = self._mb2014("lightings" if self.lightings else "default", train_scenes) if train_scenes else None
            val = self._mb2014("all", val_ids) if val_ids else None
            if val is None:
                warnings.warn("MiddleburyPatchDataModule: no 2014 validation scene (val_scenes 0 or no 2014): no "
                              "validation pairs", stacklevel=2)
            self._splits = (train if train is not None else _EmptyPairs(), val if val is not None else _EmptyPairs())
        return self._splits

    def train_datasets(self) -> list[Dataset[Any]]:
        """The 2014 training scenes, then every scene of the other years, then the extra manifests."""
        if self._train_sets is None:
            train, _ = self.split_datasets()
            main = [train] if len(train) else []  # type: ignore[arg-type]
            legacy: list[Dataset[Any]] = [
                datasets.MiddleburyLegacyDataset(self.year_root(year), year, split="all",  # type: ignore[arg-type]
                                                 **self._common())
                for year in self.years if year != 2014
            ]
            val_ids = set(self.val_ids) if len(self.split_datasets()[1]) else set()  # type: ignore[arg-type]
            sets = [*main, *legacy, *self._extra_datasets(val_ids)]
            if not sets:
                raise ValueError(f"MiddleburyPatchDataModule: no training scene under {self.root} (years "
                                 f"{self.years}, val_scenes {self.val_scenes})")
            self._train_sets = sets
        return self._train_sets

    def train_crops(self) -> list[int | None]:
        """No bottom crop on Middlebury."""
        return [None] * len(self.train_datasets())


class _EmptyPairs(Dataset[Any]):
    """No pair (a split side without scenes)."""

    ids: ClassVar[list[str]] = []

    def __len__(self) -> int:
        return 0

    def __getitem__(self, index: int) -> Any:
        raise IndexError(index)


class SyntheticPatchDataModule(PatchDataModule):
    """Patch training on procedural pairs (:class:`~stereo_lightning.data.datasets.SyntheticStereoDataset`).

    Args:
        num_pairs: number of pairs.
        height: image height.
        width: image width.
        max_disp: exclusive disparity bound of the pairs (and so of validation).
        scene_seed: seed of the generated scenes (``seed`` seeds the sampling).
        noise_std: Gaussian noise of both views.
        photometric: largest relative gain change of the right view.
        augmentation: the KITTI preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments (no ``root``).
    """

    dataset_class: ClassVar[type[Dataset[Any]] | None] = datasets.SyntheticStereoDataset
    dataset_name: ClassVar[str] = "synthetic"
    augmentation_preset: ClassVar[AugmentationPreset] = "kitti"

    def __init__(
        self,
        num_pairs: int = 16,
        height: int = 96,
        width: int = 160,
        max_disp: int = 32,
        scene_seed: int = 0,
        *,
        noise_std: float = 0.01,
        photometric: float = 0.05,
        augmentation: PatchAugmentation = KITTI_AUGMENTATION,
        **kwargs: Any,
    ) -> None:
        self.num_pairs, self.height, self.width, self.scene_max_disp = num_pairs, height, width, max_disp
        self.scene_seed, self.noise_std, self.photometric = scene_seed, noise_std, photometric
        super().__init__(None, augmentation=augmentation, **kwargs)

    def dataset_kwargs(self) -> dict[str, Any]:
        """The scene options."""
        return {"num_pairs": self.num_pairs, "height": self.height, "width": self.width,
                "max_disp": self.scene_max_disp, "seed": self.scene_seed, "noise_std": self.noise_std,
                "photometric": self.photometric}


# ---------------------------------------------------------------------------------------------- whole pairs
class _KittiPairDataModule(DatasetPairDataModule):
    """KITTI pairs: ``subset`` picks ``training`` or ``testing`` (no ground truth, for submissions)."""

    def __init__(self, root: str, *, subset: Literal["training", "testing"] = "training", **kwargs: Any) -> None:
        self.subset = subset
        super().__init__(root, **kwargs)

    def dataset_kwargs(self) -> dict[str, Any]:
        """``subset``."""
        return {"subset": self.subset}


class Kitti2012PairDataModule(_Kitti2012Options, _KittiPairDataModule):
    """KITTI 2012 pairs for ``test`` / ``predict``.

    Args:
        root: the folder holding ``training/`` / ``testing/``.
        gray_source: read the gray ``image_0/1`` views also for ``channels=3``.
        ground_truth: ``all`` or ``noc`` as ``disp``.
        num_val: validation frames of the seeded split.
        subset: ``training`` or ``testing``.
        **kwargs: the :class:`~stereo_lightning.data.pairs.DatasetPairDataModule` arguments.
    """


class Kitti2015PairDataModule(_Kitti2015Options, _KittiPairDataModule):
    """KITTI 2015 pairs for ``test`` / ``predict``.

    Args:
        root: the folder holding ``training/`` / ``testing/``.
        ground_truth: ``all`` or ``noc`` as ``disp``.
        num_val: validation frames of the seeded split.
        subset: ``training`` or ``testing``.
        **kwargs: the :class:`~stereo_lightning.data.pairs.DatasetPairDataModule` arguments.
    """


class MiddEval3PairDataModule(_MiddEval3Options, DatasetPairDataModule):
    """MiddEval3 pairs for ``test`` / ``predict``.

    Args:
        root: the ``MiddEval3`` folder.
        resolution: ``Q``, ``H`` or ``F``.
        subset: ``training`` (ground truth) or ``test``.
        **kwargs: the :class:`~stereo_lightning.data.pairs.DatasetPairDataModule` arguments.
    """

    def __init__(self, root: str, *, subset: Literal["training", "test"] = "training", **kwargs: Any) -> None:
        self.subset = subset
        super().__init__(root, **kwargs)

    def dataset_kwargs(self) -> dict[str, Any]:
        """``resolution`` and ``subset``."""
        return {**super().dataset_kwargs(), "subset": self.subset}


class Middlebury2014PairDataModule(_Middlebury2014Options, DatasetPairDataModule):
    """Middlebury 2014 pairs for ``test`` / ``predict``.

    Args:
        root: the folder holding the ``<Scene>-<calibration>`` folders.
        calibration: ``imperfect`` or ``perfect``.
        half_size: the reference's half-resolution preprocessing.
        variant: right image / lighting variant.
        **kwargs: the :class:`~stereo_lightning.data.pairs.DatasetPairDataModule` arguments.
    """


class MiddleburyLegacyPairDataModule(_MiddleburyLegacyOptions, DatasetPairDataModule):
    """Middlebury 2001-2006 pairs for ``test`` / ``predict``.

    Args:
        root: the folder holding one year's scene folders.
        year: 2001, 2003, 2005 or 2006.
        disp_scale: ground-truth divisor (``None``: the per-year rule).
        lr_check: derive ``nonocc`` from a left-right check when there is no mask file.
        **kwargs: the :class:`~stereo_lightning.data.pairs.DatasetPairDataModule` arguments.
    """


class ETH3DPairDataModule(_ETH3DOptions, DatasetPairDataModule):
    """ETH3D two-view pairs for ``test`` / ``predict``.

    Args:
        root: the ETH3D folder.
        **kwargs: the :class:`~stereo_lightning.data.pairs.DatasetPairDataModule` arguments.
    """
