"""Stereo pairs for ``test`` / ``predict``: one pair, a folder, a manifest or a stereo dataset.

:class:`StereoPairDataModule` takes exactly one source:

* ``left`` + ``right``: the paths of one pair;
* ``folder``: pairs found in a folder (:func:`scan_pair_folder`, layouts below);
* ``manifest``: a ``scenes.json`` file (:class:`~stereo_lightning.data.datasets.ManifestDataset`), with ``include``
  / ``exclude`` regexes;
* ``dataset`` + ``root`` (+ ``split``, ``subset``): a :class:`~stereo_lightning.data.datasets.StereoDataset`
  class or its name (``kitti2015``, ``middeval3``, ...), e.g. ``StereoPairDataModule(dataset="kitti2015",
  root=..., subset="testing")``; or a dataset instance with all its options (``dataset: {class_path:
  stereo_lightning.data.Kitti2015Dataset, init_args: {root: ..., ground_truth: noc}}`` in a config).

Folder layouts, tried in this order::

    folder/left/<name>.png  + folder/right/<name>.png     same file names in both subfolders
    folder/<name>_left.png  + folder/<name>_right.png     any image extension
    folder/im0.png + folder/im1.png [+ calib.txt]         one Middlebury-style scene (id = folder name)
    folder/<scene>/im0.png + folder/<scene>/im1.png [+ folder/<scene>/calib.txt]   one scene per subfolder

A ``calib.txt`` next to ``im0``/``im1`` gives ``max_disp`` (its ``ndisp``); otherwise ``max_disp`` must be passed.
Folder and single-pair sources carry no ground truth (``predict`` only).

Items are :class:`~stereo_lightning.types.StereoSample` dicts with ``channels`` image channels (the task converts
them to what its network expects), plus ``orig_size`` (``(2,)`` int64, the image size on disk), ``crop_top`` (rows
removed at the top by ``crop_bottom``) and ``downscale`` (1 or 2). With ``downscale=2`` the images are halved
(2×2 area average), ``max_disp`` becomes ``ceil(D / 2)`` and the ground truth is halved the way the Middlebury
preprocessing does (:class:`~stereo_lightning.data.transforms.HalfResolution`: disparities / 2, then the
second-smallest valid value of each 2×2 block; non-occluded where all four full-size pixels are); the full-resolution
ground truth stays in ``full_disp`` / ``full_valid`` / ``full_nonocc`` so a task can score the upsampled result at
full resolution. Batches hold one pair (images differ in size).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch
from lightning.pytorch import LightningDataModule
from torch.utils.data import DataLoader, Dataset
from typing_extensions import override

from stereo_lightning.argtypes import NonNegativeInt, PositiveInt
from stereo_lightning.checks import check_choice, check_optional_int, check_positive_int
from stereo_lightning.data.datamodules.patch import DatasetChoice, resolve_dataset
from stereo_lightning.data.datasets import ManifestDataset
from stereo_lightning.data.datasets.base import StereoDataset, dataset_length, image_to_tensor
from stereo_lightning.data.transforms import BottomCrop, HalfResolution
from stereo_lightning.data.validation import validate_dataset
from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.io import read_image, read_middlebury_calib

__all__ = [
    "PAIR_SOURCES",
    "ImagePairDataset",
    "PairRecord",
    "StereoPairDataModule",
    "downscale_sample",
    "options_replaced_by",
    "scan_pair_folder",
]

#: The sources of :class:`StereoPairDataModule`: the options that name each (first) and those that go with it.
PAIR_SOURCES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "left/right": (("left", "right"), ()),
    "folder": (("folder",), ()),
    "manifest": (("manifest",), ("include", "exclude")),
    "dataset": (("dataset",), ("root", "subset")),
}

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".pbm", ".bmp", ".tif", ".tiff", ".webp")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def _safe_id(name: str) -> str:
    """A file-system safe id: runs of other characters become ``_``."""
    sid = _UNSAFE.sub("_", name).strip("._") or "pair"
    return sid


@dataclass(frozen=True)
class PairRecord:
    """One stereo pair given by its image files.

    Attributes:
        id: file-system safe name.
        left: left image path.
        right: right image path.
        max_disp: exclusive disparity bound when known (``calib.txt``), else ``None``.
    """

    id: str
    left: Path
    right: Path
    max_disp: int | None = None


def options_replaced_by(given: Iterable[str]) -> list[str]:
    """The source options a command line replaces: those of every source but the one it names.

    A command line that names one source (``--data.left`` / ``--data.right``, ``--data.folder``,
    ``--data.manifest`` or ``--data.dataset``) replaces the source of the config: the options of the other sources
    are dropped (but those given on the command line too). Naming none or several sources replaces nothing.

    Args:
        given: the data options given on the command line.

    Returns:
        The options to set to ``None`` in the config's data arguments.
    """
    given = set(given)
    named = [name for name, (keys, _) in PAIR_SOURCES.items() if given & set(keys)]
    if len(named) != 1:
        return []
    return [key for name, (keys, extra) in PAIR_SOURCES.items() if name != named[0] for key in (*keys, *extra)
            if key not in given]


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _find_view(folder: Path, stem: str) -> Path | None:
    matches = [p for p in _images(folder) if p.stem == stem]
    if len(matches) > 1:
        raise InputError(f"scan_pair_folder: {folder} holds several '{stem}' images: {[p.name for p in matches]}")
    return matches[0] if matches else None


def _calib_max_disp(folder: Path) -> int | None:
    calib = folder / "calib.txt"
    if not calib.is_file():
        return None
    return int(read_middlebury_calib(calib)["ndisp"])


def _scene(folder: Path) -> PairRecord | None:
    im0, im1 = _find_view(folder, "im0"), _find_view(folder, "im1")
    if im0 is None and im1 is None:
        return None
    if im0 is None or im1 is None:
        present = im0 or im1
        raise InputError(f"scan_pair_folder: {present} has no partner ({'im1' if im1 is None else 'im0'}.* missing "
                         f"in {folder})")
    return PairRecord(_safe_id(folder.resolve().name), im0, im1, _calib_max_disp(folder))


def scan_pair_folder(folder: str | Path) -> list[PairRecord]:
    """Find the stereo pairs of a folder (layouts in the module docstring).

    Args:
        folder: the folder.

    Returns:
        The pairs, sorted by id.

    Raises:
        FileNotFoundError: the folder does not exist.
        ValueError: an image without its partner, or no pairs in any of the layouts (the message names the folder).
    """
    root = Path(folder).expanduser()
    if not root.is_dir():
        raise MissingFileError(f"scan_pair_folder: folder {root} does not exist or is not a directory")
    left_dir, right_dir = root / "left", root / "right"
    if left_dir.is_dir() or right_dir.is_dir():
        if not (left_dir.is_dir() and right_dir.is_dir()):
            raise InputError(f"scan_pair_folder: {root} has only one of the left/ and right/ subfolders")
        left = {p.name: p for p in _images(left_dir)}
        right = {p.name: p for p in _images(right_dir)}
        if set(left) != set(right):
            only_l, only_r = sorted(set(left) - set(right))[:5], sorted(set(right) - set(left))[:5]
            raise InputError(f"scan_pair_folder: {left_dir} and {right_dir} do not hold the same image names "
                             f"(only left: {only_l}, only right: {only_r})")
        if not left:
            raise InputError(f"scan_pair_folder: {left_dir} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        return _unique([PairRecord(_safe_id(Path(n).stem), left[n], right[n]) for n in sorted(left)], root)
    tagged = [p for p in _images(root) if p.stem.endswith("_left")]
    if tagged:
        records = []
        for path in tagged:
            stem = path.stem[: -len("_left")]
            partner = _find_view(root, f"{stem}_right")
            if partner is None:
                raise InputError(f"scan_pair_folder: {path} has no partner {stem}_right.* in {root}")
            records.append(PairRecord(_safe_id(stem), path, partner))
        orphans = [p.name for p in _images(root) if p.stem.endswith("_right")
                   and _find_view(root, p.stem[: -len("_right")] + "_left") is None]
        if orphans:
            raise InputError(f"scan_pair_folder: {root}: right image(s) without a left partner: {orphans[:5]}")
        return _unique(sorted(records, key=lambda r: r.id), root)
    single = _scene(root)
    if single is not None:
        return [single]
    scenes = [rec for sub in sorted(p for p in root.iterdir() if p.is_dir()) if (rec := _scene(sub)) is not None]
    if scenes:
        return _unique(scenes, root)
    raise InputError(
        f"scan_pair_folder: no stereo pairs found in {root}; expected left/ + right/ subfolders, "
        "<name>_left.* + <name>_right.* files, im0.* + im1.* files, or scene subfolders holding im0.* + im1.*"
    )


def _unique(records: list[PairRecord], root: Path) -> list[PairRecord]:
    seen: dict[str, PairRecord] = {}
    for rec in records:
        if rec.id in seen:
            raise InputError(f"scan_pair_folder: {root}: {seen[rec.id].left} and {rec.left} map to the same id "
                             f"{rec.id!r}")
        seen[rec.id] = rec
    return records


class ImagePairDataset(Dataset[dict[str, Any]]):
    """Stereo pairs given by image paths, without ground truth.

    Args:
        records: the pairs.
        channels: 3 (RGB) or 1 (BT.601 gray).
        max_disp: exclusive disparity bound for the pairs whose record has none.

    Raises:
        ValueError: when a pair has no known ``max_disp`` (named in the message).
    """

    def __init__(self, records: Sequence[PairRecord], channels: Literal[1, 3] = 3, max_disp: int | None = None) -> None:
        if not records:
            raise InputError("ImagePairDataset: no pairs given")
        for rec in records:
            if rec.max_disp is None and max_disp is None:
                raise InputError(
                    f"ImagePairDataset: max_disp of pair {rec.id!r} ({rec.left}) is unknown (no calib.txt); pass "
                    "max_disp (e.g. --data.max_disp 128)"
                )
        self.records = list(records)
        self.channels = int(channels)
        self.max_disp = max_disp

    @property
    def ids(self) -> list[str]:
        """Pair ids, in item order."""
        return [r.id for r in self.records]

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, index: int) -> dict[str, Any]:
        rec = self.records[index]
        views = []
        for path in (rec.left, rec.right):
            if not path.is_file():
                raise MissingFileError(f"ImagePairDataset: pair {rec.id!r}: image {path} not found")
            views.append(image_to_tensor(read_image(path), self.channels, what=str(path)))
        left, right = views
        if left.shape != right.shape:
            raise InputError(
                f"ImagePairDataset: pair {rec.id!r}: left {rec.left} is {tuple(left.shape[1:])} but right "
                f"{rec.right} is {tuple(right.shape[1:])} (H, W); a rectified pair needs equal sizes"
            )
        max_disp = rec.max_disp if rec.max_disp is not None else self.max_disp
        assert max_disp is not None
        return {"id": rec.id, "left": left, "right": right, "max_disp": int(max_disp)}


def downscale_sample(sample: Mapping[str, Any]) -> dict[str, Any]:
    """Halve a sample (images, ``max_disp``, ground truth), keeping the full-resolution ground truth.

    Args:
        sample: a :class:`~stereo_lightning.types.StereoSample`.

    Returns:
        A new dict (:class:`~stereo_lightning.data.transforms.HalfResolution`): half-size ``left``/``right``,
        ``max_disp = ceil(D / 2)``, half-size ``disp``/``valid``/``nonocc`` and ``full_disp``/``full_valid``/
        ``full_nonocc`` when the sample has ground truth.
    """
    return HalfResolution(keep_full=True)(sample)


class _PreparedPairs(Dataset[dict[str, Any]]):
    """Applies ``max_disp`` override, bottom crop and downscaling to a dataset's samples."""

    def __init__(self, base: Dataset[Any], max_disp: int | None, crop_bottom: int | None, downscale: int) -> None:
        self.base = base
        self.max_disp = max_disp
        self.crop_bottom = crop_bottom
        self.downscale = downscale

    @property
    def ids(self) -> list[str]:
        ids = getattr(self.base, "ids", None)
        if ids is not None:
            return list(ids)
        return [str(self.base[i]["id"]) for i in range(len(self))]

    def __len__(self) -> int:
        return dataset_length(self.base)

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = dict(self.base[index])
        sample.pop("disp_right", None)
        height, width = (int(s) for s in sample["left"].shape[-2:])
        sample["orig_size"] = torch.tensor([height, width], dtype=torch.int64)
        sample["crop_top"] = 0
        sample["downscale"] = self.downscale
        if self.max_disp is not None:
            sample["max_disp"] = int(self.max_disp)
        if self.crop_bottom is not None:
            crop = BottomCrop(self.crop_bottom)
            sample = crop(sample)
            sample["crop_top"] = crop.top(height)
        if self.downscale == 2:
            sample = downscale_sample(sample)
        return sample


class StereoPairDataModule(LightningDataModule):
    """Stereo pairs for ``test``, ``validate`` and ``predict``: one prepared pair per batch (module docstring).

    On the command line, a source given there replaces the config's: ``--data.left L.png --data.right R.png``
    with a config that sets ``manifest`` runs that one pair (the config's ``manifest`` / ``include`` /
    ``exclude`` are dropped; :func:`options_replaced_by`).

    Args:
        left: left image of a single pair (with ``right``); on the command line it replaces the config's source.
        right: right image of a single pair.
        folder: a folder of pairs (:func:`scan_pair_folder`); on the command line it replaces the config's source.
        manifest: a ``scenes.json`` manifest; on the command line it replaces the config's source.
        include: regex on scene id / family (manifest only).
        exclude: regex on scene id / family (manifest only).
        dataset: a :class:`~stereo_lightning.data.datasets.StereoDataset` class, or its name (``kitti2015``,
            ``middeval3``, ...) or import path, read from ``root``; or a dataset instance, used as it is (its own
            split and options); on the command line it replaces the config's source.
        root: the dataset root (with a dataset class or name).
        subset: the dataset's ``subset`` (KITTI: ``training`` / ``testing``, MiddEval3: ``training`` / ``test``).
        split: ``all``, or the ``train`` or ``val`` part of a dataset's seeded split.
        ids: explicit sample ids (manifest and datasets; override ``split``).
        max_disp: exclusive disparity bound overriding every pair's (required for pairs without a ``calib.txt``).
        channels: image channels of the samples (3 RGB or 1 gray); the task converts to its network's.
        crop_bottom: keep only the bottom rows of every image (KITTI: 350, as the reference code); the task pastes
            the prediction back into a full-size map.
        downscale: 1, or 2 to run at half resolution (Middlebury full-size data; module docstring).
        num_workers: data loader workers.

    Raises:
        InputError: when not exactly one source is given, on an incomplete one, or on a bad option.
    """

    def __init__(
        self,
        left: str | None = None,
        right: str | None = None,
        folder: str | None = None,
        manifest: str | None = None,
        include: str | None = None,
        exclude: str | None = None,
        dataset: DatasetChoice | StereoDataset | None = None,
        root: str | None = None,
        subset: str | None = None,
        split: Literal["all", "train", "val"] = "all",
        ids: list[str] | None = None,
        max_disp: PositiveInt | None = None,
        channels: Literal[1, 3] = 3,
        crop_bottom: PositiveInt | None = None,
        downscale: Literal[1, 2] = 1,
        num_workers: NonNegativeInt = 0,
    ) -> None:
        super().__init__()
        name = type(self).__name__
        sources = {
            "left/right": left is not None or right is not None,
            "folder": folder is not None,
            "manifest": manifest is not None,
            "dataset": dataset is not None,
        }
        chosen = [source for source, given in sources.items() if given]
        if len(chosen) != 1:
            raise InputError(f"{name}: give exactly one source among left+right, folder, manifest, dataset+root; "
                             f"got {chosen or 'none'}")
        if sources["left/right"] and (left is None or right is None):
            raise InputError(f"{name}: left and right go together (left={left!r}, right={right!r})")
        if (include is not None or exclude is not None) and manifest is None:
            raise InputError(f"{name}: include/exclude filter a manifest; pass manifest=...")
        if subset is not None and (dataset is None or isinstance(dataset, StereoDataset)):
            raise InputError(f"{name}: subset is an option of a dataset class or name; pass dataset=...")
        check_optional_int(max_disp, "max_disp", name, 1)
        check_choice(channels, (1, 3), "channels", name)
        check_choice(downscale, (1, 2), "downscale", name)
        check_positive_int(num_workers, "num_workers", name)
        check_optional_int(crop_bottom, "crop_bottom", name, 1)
        self.source = chosen[0]
        self.left, self.right, self.folder, self.manifest = left, right, folder, manifest
        self.include, self.exclude = include, exclude
        self.dataset_instance = dataset if isinstance(dataset, StereoDataset) else None
        self.dataset_class = None if dataset is None else (
            type(dataset) if isinstance(dataset, StereoDataset) else resolve_dataset(dataset))
        self.root, self.subset = root, subset
        self.split, self.ids = split, ids
        self.max_disp = None if max_disp is None else int(max_disp)
        self.channels: Literal[1, 3] = channels
        self.crop_bottom = None if crop_bottom is None else int(crop_bottom)
        self.downscale = int(downscale)
        self.num_workers = int(num_workers)
        self._pairs: _PreparedPairs | None = None
        self._checked: bool | None = None  # the ``ground_truth`` of the last successful check (None: none yet)

    def describe_source(self) -> str:
        """``left=... right=...``, ``folder=...``, ``manifest=...`` or ``dataset=... root=...``, for messages."""
        if self.source == "left/right":
            return f"left={self.left} right={self.right}"
        if self.source == "dataset":
            assert self.dataset_class is not None
            return f"dataset={self.dataset_class.name or self.dataset_class.__name__} root={self.root}"
        return f"{self.source}={getattr(self, self.source)}"

    def build_dataset(self) -> Dataset[Any]:
        """The dataset of the chosen source, before cropping / downscaling."""
        if self.source == "left/right":
            assert self.left is not None and self.right is not None
            paths = [Path(self.left).expanduser(), Path(self.right).expanduser()]
            record = PairRecord(_safe_id(paths[0].stem), paths[0], paths[1])
            return ImagePairDataset([record], self.channels, self.max_disp)
        if self.source == "folder":
            assert self.folder is not None
            return ImagePairDataset(scan_pair_folder(self.folder), self.channels, self.max_disp)
        if self.source == "manifest":
            path = Path(str(self.manifest)).expanduser()
            if not path.is_file():
                raise MissingFileError(f"{type(self).__name__}: manifest {path} not found")
            return ManifestDataset(path, include=self.include, exclude=self.exclude, ids=self.ids,
                                   channels=self.channels)
        assert self.dataset_class is not None
        if self.dataset_instance is not None:
            return self.dataset_instance
        options: dict[str, Any] = {"subset": self.subset} if self.subset is not None else {}
        if self.dataset_class.requires_root and self.root is None:
            raise InputError(f"{type(self).__name__}: dataset {self.dataset_class.name!r} needs root (its folder)")
        return self.dataset_class(self.root, split=self.split, ids=self.ids, channels=self.channels, **options)

    @property
    def pairs(self) -> _PreparedPairs:
        """The prepared pairs (built on first access)."""
        if self._pairs is None:
            self._pairs = _PreparedPairs(self.build_dataset(), self.max_disp, self.crop_bottom, self.downscale)
        return self._pairs

    @override
    def setup(self, stage: str | None = None) -> None:
        """Scan the source and check the files of every pair (:meth:`validate`), before any network runs.

        ``predict`` reads no ground truth (the samples hold the images and ``max_disp``); ``test`` and ``validate``
        (and ``stage=None``) check and read it.
        """
        if stage == "fit":
            raise InputError(f"{type(self).__name__} serves test/validate/predict only; use a training data module")
        ground_truth = stage != "predict"
        if self._checked != ground_truth:  # the CLI checks before it builds the trainer, which calls setup again
            self.validate(ground_truth=ground_truth)
            self._checked = ground_truth

    def validate(self, ground_truth: bool = True) -> None:
        """Check the files of every pair at once: existence, readable headers, left / right (and ground-truth) sizes.

        Args:
            ground_truth: check and serve the ground truth; ``False`` (``predict``) neither reads nor checks it, but
                for the scenes whose ``max_disp`` is known only from it.

        Raises:
            InputError: one error listing each bad scene with its file and what is wrong
                (:func:`~stereo_lightning.data.validation.validate_dataset`).
        """
        base = self.pairs.base
        if isinstance(base, StereoDataset):
            if ground_truth:
                base.with_ground_truth()
            else:
                base.images_only(self.max_disp)
        validate_dataset(base, ground_truth=ground_truth, where=f"{type(self).__name__} ({self.describe_source()})")

    def _loader(self) -> DataLoader[Any]:
        return DataLoader(self.pairs, batch_size=1, shuffle=False, num_workers=self.num_workers,
                          persistent_workers=False)

    @override
    def predict_dataloader(self) -> DataLoader[Any]:
        """One pair per batch."""
        return self._loader()

    @override
    def test_dataloader(self) -> DataLoader[Any]:
        """One pair per batch (needs ground truth)."""
        return self._loader()

    @override
    def val_dataloader(self) -> DataLoader[Any]:
        """One pair per batch (needs ground truth)."""
        return self._loader()
