"""The per-benchmark data modules of the configs: a dataset class and its typed options, nothing else.

Each class passes its :class:`~stereo_lightning.data.datasets.StereoDataset` to a generic module
(:class:`~stereo_lightning.data.datamodules.patch.PatchDataModule`,
:class:`~stereo_lightning.data.datamodules.cost_patches.CostPatchDataModule`) and types the dataset's own options,
so LightningCLI checks them as ``--data.<name>`` and ``--print_config`` shows them; the benchmark's defaults (KITTI's
bottom crop, the augmentation and pipeline presets) are class attributes of the dataset. A config selects one by
its ``class_path``::

    data:
      class_path: stereo_lightning.data.MiddEval3PatchDataModule
      init_args:
        root: data/MiddEval3
        resolution: H
        augmentation: {neg_high: 18.0}     # the other fields keep the Middlebury preset

Benchmarks without a module here are read by the generic modules with ``dataset: <name>``
(``StereoPairDataModule(dataset="kitti2015", root=..., subset="testing")`` for whole pairs).
:class:`MiddleburyPatchDataModule` is the λ-ResMatch Middlebury recipe over several years.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Literal, cast

from torch.utils.data import Dataset

from stereo_lightning.data.augmentation import PatchAugmentation
from stereo_lightning.data.datamodules.cost_patches import CostPatchDataModule
from stereo_lightning.data.datamodules.patch import EmptyPairs, PatchDataModule
from stereo_lightning.data.datasets import (
    Kitti2012Dataset,
    Kitti2015Dataset,
    ManifestDataset,
    MiddEval3Dataset,
    Middlebury2014Dataset,
    MiddleburyLegacyDataset,
    SyntheticStereoDataset,
)
from stereo_lightning.data.datasets.base import dataset_length
from stereo_lightning.data.datasets.kitti import KITTI_NUM_VAL
from stereo_lightning.errors import InputError, MissingFileError

__all__ = [
    "MIDDLEBURY_YEARS",
    "Kitti2012PatchDataModule",
    "Kitti2015CostPatchDataModule",
    "Kitti2015PatchDataModule",
    "ManifestCostPatchDataModule",
    "ManifestPatchDataModule",
    "MiddEval3PatchDataModule",
    "MiddleburyPatchDataModule",
    "SyntheticCostPatchDataModule",
    "SyntheticPatchDataModule",
]

#: Default of the Middlebury-style ``augmentation`` arguments (never modified: configs build new instances), so
#: that a config changing one field keeps the others of the preset.
MIDDLEBURY_AUGMENTATION = PatchAugmentation.middlebury()

Year = Literal[2001, 2003, 2005, 2006]
#: The Middlebury years with ground truth that :class:`MiddleburyPatchDataModule` reads.
MIDDLEBURY_YEARS: tuple[int, ...] = (2001, 2003, 2005, 2006, 2014)
GroundTruth = Literal["all", "noc"]
Resolution = Literal["Q", "H", "F"]


# ----------------------------------------------------------------------------------------------- patch training
class Kitti2012PatchDataModule(PatchDataModule):
    """Patch training on KITTI 2012 (:class:`~stereo_lightning.data.datasets.Kitti2012Dataset`; bottom 350 rows).

    Args:
        root: the folder holding ``training/``.
        gray_source: read the gray ``image_0/1`` views also for ``channels=3``.
        ground_truth: ``all`` (``disp_occ``) or ``noc`` (``disp_noc``) as ``disp``.
        num_val: validation frames of the seeded split (40 as the reference; ``None``: ``val_fraction``).
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """

    def __init__(self, root: str, *, gray_source: bool = False, ground_truth: GroundTruth = "all",
                 num_val: int | None = KITTI_NUM_VAL, **kwargs: Any) -> None:
        options = {"gray_source": bool(gray_source), "ground_truth": ground_truth, "num_val": num_val}
        super().__init__(Kitti2012Dataset, root, dataset_options=options, **kwargs)


class Kitti2015PatchDataModule(PatchDataModule):
    """Patch training on KITTI 2015 (:class:`~stereo_lightning.data.datasets.Kitti2015Dataset`; bottom 350 rows).

    Args:
        root: the folder holding ``training/``.
        ground_truth: ``all`` (``disp_occ_0``) or ``noc`` (``disp_noc_0``) as ``disp``.
        num_val: validation frames of the seeded split (40 as the reference; ``None``: ``val_fraction``).
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """

    def __init__(self, root: str, *, ground_truth: GroundTruth = "all", num_val: int | None = KITTI_NUM_VAL,
                 **kwargs: Any) -> None:
        options = {"ground_truth": ground_truth, "num_val": num_val}
        super().__init__(Kitti2015Dataset, root, dataset_options=options, **kwargs)


class MiddEval3PatchDataModule(PatchDataModule):
    """Patch training on MiddEval3 (:class:`~stereo_lightning.data.datasets.MiddEval3Dataset`; Middlebury preset).

    Args:
        root: the ``MiddEval3`` folder (holding ``trainingH/``).
        resolution: ``Q``, ``H`` (the reference code's) or ``F``.
        augmentation: the Middlebury preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """

    def __init__(self, root: str, *, resolution: Resolution = "H",
                 augmentation: PatchAugmentation = MIDDLEBURY_AUGMENTATION, **kwargs: Any) -> None:
        super().__init__(MiddEval3Dataset, root, dataset_options={"resolution": resolution},
                         augmentation=augmentation, **kwargs)


class ManifestPatchDataModule(PatchDataModule):
    """Patch training on the pairs of a ``scenes.json`` manifest (:class:`~stereo_lightning.data.ManifestDataset`).

    A manifest mixes families; the Middlebury preset (smaller offsets) is the safer default for it.

    Args:
        root: the manifest file.
        include: regex on scene id / family to keep.
        exclude: regex on scene id / family to drop.
        augmentation: the Middlebury preset by default.
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments.
    """

    def __init__(self, root: str, *, include: str | None = None, exclude: str | None = None,
                 augmentation: PatchAugmentation = MIDDLEBURY_AUGMENTATION, **kwargs: Any) -> None:
        super().__init__(ManifestDataset, root, dataset_options={"include": include, "exclude": exclude},
                         augmentation=augmentation, **kwargs)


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
        **kwargs: the :class:`~stereo_lightning.data.datamodules.patch.PatchDataModule` arguments (no ``root``).
    """

    def __init__(self, num_pairs: int = 16, height: int = 96, width: int = 160, max_disp: int = 32,
                 scene_seed: int = 0, *, noise_std: float = 0.01, photometric: float = 0.05, **kwargs: Any) -> None:
        super().__init__(SyntheticStereoDataset, None, dataset_options=_scene(num_pairs, height, width, max_disp,
                                                                             scene_seed, noise_std, photometric),
                         **kwargs)


def _scene(num_pairs: int, height: int, width: int, max_disp: int, seed: int, noise_std: float,
           photometric: float) -> dict[str, Any]:
    """The :class:`~stereo_lightning.data.datasets.SyntheticStereoDataset` options of the synthetic modules."""
    return {"num_pairs": num_pairs, "height": height, "width": width, "max_disp": max_disp, "seed": seed,
            "noise_std": noise_std, "photometric": photometric}


class MiddleburyPatchDataModule(PatchDataModule):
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

    def __init__(
        self,
        root: str,
        *,
        years: list[int] | None = None,
        calibration: Literal["imperfect", "perfect"] = "imperfect",
        lightings: bool = True,
        val_scenes: int = 10,
        val_variant_scene: int | None = 5,
        augmentation: PatchAugmentation = MIDDLEBURY_AUGMENTATION,
        **kwargs: Any,
    ) -> None:
        chosen = list(MIDDLEBURY_YEARS) if years is None else [int(y) for y in years]
        bad = [y for y in chosen if y not in MIDDLEBURY_YEARS]
        if bad or not chosen or len(set(chosen)) != len(chosen):
            raise InputError(f"MiddleburyPatchDataModule: years must be distinct values of {list(MIDDLEBURY_YEARS)}, "
                             f"got {years}")
        for name in ("train_ids", "val_ids"):
            if kwargs.get(name) is not None:
                raise InputError(f"MiddleburyPatchDataModule: the split is fixed (2014 scenes 1-val_scenes validate); "
                                 f"{name} is not an option here (use val_scenes / val_variant_scene)")
        if int(val_scenes) < 0:
            raise InputError(f"MiddleburyPatchDataModule: val_scenes must be >= 0, got {val_scenes}")
        if val_variant_scene is not None and not 1 <= int(val_variant_scene) <= int(val_scenes):
            raise InputError(f"MiddleburyPatchDataModule: val_variant_scene must be in 1..val_scenes ({val_scenes}) "
                             f"or null, got {val_variant_scene}")
        self.years, self.calibration, self.lightings = chosen, calibration, bool(lightings)
        self.val_scenes = int(val_scenes)
        self.val_variant_scene = None if val_variant_scene is None else int(val_variant_scene)
        super().__init__(Middlebury2014Dataset, root, dataset_options={}, augmentation=augmentation, **kwargs)
        self.dataset_name = "middlebury"

    def year_root(self, year: int) -> Path:
        """The folder of one year's scenes (``<root>/<year>``).

        Raises:
            MissingFileError: the folder does not exist (the message names it and the ``years`` option).
        """
        assert self.root is not None
        folder = Path(self.root) / str(year)
        if not folder.is_dir():
            raise MissingFileError(f"MiddleburyPatchDataModule: {folder} not found (the {year} scenes); "
                                    f"leave {year} out of --data.years if you do not have it")
        return folder

    def _common(self) -> dict[str, Any]:
        return {"channels": 1 if self.channels == 1 else 3, "val_fraction": self.val_fraction,
                "split_seed": self.split_seed}

    def _mb2014(self, variant: str, ids: list[str] | None = None) -> Middlebury2014Dataset:
        return Middlebury2014Dataset(self.year_root(2014), split="all", ids=ids, variant=variant,
                                     calibration=self.calibration, **self._common())

    def scene_split(self) -> tuple[list[str], list[str]]:
        """The 2014 ``(training, validation)`` scene names (validation: the first ``val_scenes`` in sorted order)."""
        if 2014 not in self.years:
            return [], []
        scenes = sorted(str(i) for i in self._mb2014("default").ids)
        if self.val_scenes > len(scenes) or (self.val_variant_scene or 0) > len(scenes):
            raise InputError(f"MiddleburyPatchDataModule: val_scenes={self.val_scenes} (val_variant_scene="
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
            self._splits = (train if train is not None else EmptyPairs(), val if val is not None else EmptyPairs())
        return self._splits

    def train_datasets(self) -> list[Dataset[Any]]:
        """The 2014 training scenes, then every scene of the other years, then the extra manifests."""
        if self._train_sets is None:
            train, _ = self.split_datasets()
            main = [train] if dataset_length(train) else []
            legacy: list[Dataset[Any]] = [
                MiddleburyLegacyDataset(self.year_root(year), cast(Year, year), split="all", **self._common())
                for year in self.years if year != 2014
            ]
            val_ids = set(self.val_ids) if dataset_length(self.split_datasets()[1]) else set()
            sets = [*main, *legacy, *self._extra_datasets(val_ids)]
            if not sets:
                raise InputError(f"MiddleburyPatchDataModule: no training scene under {self.root} (years "
                                 f"{self.years}, val_scenes {self.val_scenes})")
            self._train_sets = sets
        return self._train_sets

    def train_crops(self) -> list[int | None]:
        """No bottom crop on Middlebury."""
        return [None] * len(self.train_datasets())


# ------------------------------------------------------------------------------------------------- cost patches
class Kitti2015CostPatchDataModule(CostPatchDataModule):
    """GDN training data of KITTI 2015 (``configs/gdn.yaml``): bottom 350 rows, the KITTI 2015 fast preset.

    Dataset options as :class:`Kitti2015PatchDataModule`; ``**kwargs``: the
    :class:`~stereo_lightning.data.CostPatchDataModule` arguments.
    """

    def __init__(self, root: str, matching: str | None = None, *, ground_truth: GroundTruth = "all",
                 num_val: int | None = KITTI_NUM_VAL, **kwargs: Any) -> None:
        options = {"ground_truth": ground_truth, "num_val": num_val}
        super().__init__(Kitti2015Dataset, root, matching, dataset_options=options, **kwargs)


class ManifestCostPatchDataModule(CostPatchDataModule):
    """GDN training data of the pairs of a ``scenes.json`` manifest (the Middlebury fast preset by default).

    Args:
        root: the manifest file.
        matching: the matching-cost source (checkpoint or pretrained name).
        include: regex on scene id / family to keep.
        exclude: regex on scene id / family to drop.
        **kwargs: the :class:`~stereo_lightning.data.CostPatchDataModule` arguments (``train_ids`` / ``val_ids``
            for a fixed split).
    """

    def __init__(self, root: str, matching: str | None = None, *, include: str | None = None,
                 exclude: str | None = None, **kwargs: Any) -> None:
        super().__init__(ManifestDataset, root, matching, dataset_options={"include": include, "exclude": exclude},
                         **kwargs)


class SyntheticCostPatchDataModule(CostPatchDataModule):
    """GDN training data of procedural pairs, with the scene options of :class:`SyntheticPatchDataModule`.

    ``**kwargs``: the :class:`~stereo_lightning.data.CostPatchDataModule` arguments (no ``root``).
    """

    def __init__(self, matching: str | None = None, num_pairs: int = 16, height: int = 96, width: int = 160,
                 max_disp: int = 32, scene_seed: int = 0, *, noise_std: float = 0.01, photometric: float = 0.05,
                 **kwargs: Any) -> None:
        super().__init__(SyntheticStereoDataset, None, matching, dataset_options=_scene(
            num_pairs, height, width, max_disp, scene_seed, noise_std, photometric), **kwargs)
