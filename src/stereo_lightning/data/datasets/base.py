"""The :class:`StereoDataset` contract shared by every benchmark reader.

A dataset scans its root once, at construction, into a sorted list of :class:`SceneRecord` (one
per stereo pair), selects a split, and reads the files of one record per ``__getitem__``. Items
are :class:`~stereo_lightning.types.StereoSample` dicts. Subclasses document their on-disk tree
in a ``Layout::`` block of the class docstring (it is printed when the root is missing or
malformed), implement :meth:`StereoDataset._scan` and, when they have ground truth,
:meth:`StereoDataset._read_disparity`.
"""

from __future__ import annotations

import importlib
import inspect
import logging
import os
import sys
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence, Sized
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal, TypedDict, cast

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from stereo_lightning.data.occlusion import cross_check_visibility
from stereo_lightning.data.splits import select_split
from stereo_lightning.data.transforms import to_channels
from stereo_lightning.data.validation import check_image_pair, check_sample_shapes
from stereo_lightning.errors import InputError, MissingFileError, UnknownKeyError
from stereo_lightning.files import json_sha256
from stereo_lightning.io import read_disparity, read_gray8, read_image
from stereo_lightning.types import StereoSample

if sys.version_info >= (3, 11):
    from typing import Unpack
else:  # pragma: no cover - Python 3.10
    from typing_extensions import Unpack

log = logging.getLogger(__name__)
_INFERRED_MAX_DISP: set[tuple[str, str, str]] = set()  # (dataset class, root, scene id) already reported

__all__ = [
    "DatasetLayoutError",
    "DatasetOptions",
    "SceneRecord",
    "SplitOptions",
    "StereoDataset",
    "Unpack",
    "dataset_class",
    "dataset_length",
    "dataset_names",
    "gt_fields",
    "image_to_tensor",
    "make_dataset",
    "read_nonocc_mask",
    "read_pfm_ground_truth",
]

Transform = Callable[[StereoSample], StereoSample]


class SplitOptions(TypedDict, total=False):
    """Keyword arguments every dataset forwards to :class:`StereoDataset` (see its ``Args``), but ``num_val``."""

    split: Literal["all", "train", "val"]
    ids: Sequence[str] | None
    channels: Literal[1, 3]
    val_fraction: float
    split_seed: int
    transform: Transform | None


class DatasetOptions(SplitOptions, total=False):
    """:class:`SplitOptions` and ``num_val``: what a dataset without its own ``num_val`` default forwards."""

    num_val: int | None


class DatasetLayoutError(InputError):
    """A dataset root exists but does not hold the expected tree (the message shows the layout)."""


@dataclass(frozen=True)
class SceneRecord:
    """One stereo pair found by a scan.

    Attributes:
        id: unique, file-system safe sample id.
        files: role -> path of every file the sample reads (``left``, ``right``, ``disp``, ...).
        group: the scene the record belongs to; a split never separates the records of one group
            (e.g. the lighting variants of one Middlebury 2014 scene). Defaults to ``id``.
        max_disp: exclusive disparity bound when known at scan time.
        meta: anything else the reader needs (scales, options).
    """

    id: str
    files: Mapping[str, Path]
    group: str = ""
    max_disp: int | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.group:
            object.__setattr__(self, "group", self.id)


def image_to_tensor(image: np.ndarray, channels: int, what: str = "image") -> Tensor:
    """``(H, W, C)`` float array in ``[0, 1]`` -> ``(channels, H, W)`` float32 tensor.

    RGB becomes gray with ITU-R BT.601 weights (:func:`~stereo_lightning.data.transforms.to_gray`);
    gray becomes RGB by repeating the channel.
    """
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[2] not in (1, 3):
        raise InputError(f"{what}: expected (H,W,1) or (H,W,3) pixels, got shape {image.shape}")
    t = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32)).permute(2, 0, 1).contiguous()
    return to_channels(t, channels)


def read_nonocc_mask(path: Path, shape: tuple[int, ...]) -> np.ndarray:
    """Middlebury-style mask file -> bool non-occluded (255 = non-occluded, 128 = occluded, 0 = no GT).

    Args:
        path: 8-bit mask image (MiddEval3 / ETH3D ``mask0nocc.png``, Middlebury ``nonocc.png``).
        shape: the disparity's ``(H, W)``; the mask must have it.
    """
    mask = read_gray8(path)
    if mask.shape != tuple(shape):
        raise InputError(f"{path}: mask shape {mask.shape} differs from the disparity shape {tuple(shape)}")
    return mask == 255


def gt_fields(
    disp: np.ndarray,
    valid: np.ndarray,
    nonocc: np.ndarray | None = None,
    disp_right: np.ndarray | None = None,
    valid_right: np.ndarray | None = None,
) -> dict[str, Tensor]:
    """Ground-truth arrays -> the ``disp``/``valid``/``nonocc``/``disp_right`` sample entries.

    ``disp`` is zeroed where ``valid`` is False and ``nonocc`` is restricted to ``valid``. Without an occlusion
    mask, ``nonocc`` comes from the ground-truth cross-check
    (:func:`~stereo_lightning.data.occlusion.cross_check_visibility`) when ``disp_right`` and ``valid_right`` are
    both given, and equals ``valid`` otherwise.
    """
    if nonocc is None and disp_right is not None and valid_right is not None:
        nonocc = cross_check_visibility(disp, valid, disp_right, valid_right)
    valid_t = torch.from_numpy(np.ascontiguousarray(valid, dtype=bool))
    disp_t = torch.from_numpy(np.ascontiguousarray(disp, dtype=np.float32)).where(valid_t, torch.tensor(0.0))
    out: dict[str, Tensor] = {"disp": disp_t.unsqueeze(0), "valid": valid_t}
    if nonocc is None:
        out["nonocc"] = valid_t.clone()
    else:
        out["nonocc"] = torch.from_numpy(np.ascontiguousarray(nonocc, dtype=bool)) & valid_t
    if disp_right is not None:
        out["disp_right"] = torch.from_numpy(np.ascontiguousarray(disp_right, dtype=np.float32)).unsqueeze(0)
    return out


def read_pfm_ground_truth(files: Mapping[str, Path]) -> dict[str, Tensor]:
    """The ground truth of a MiddEval3 / ETH3D style scene (:func:`gt_fields`); ``{}`` without ``files["disp"]``.

    ``disp`` (and the optional ``disp_right``) are PFM files with ``inf`` where there is no ground truth; the
    optional ``mask`` is read with :func:`read_nonocc_mask`; without it, a right ground truth gives ``nonocc`` by the
    cross-check (:func:`gt_fields`).
    """
    if "disp" not in files:
        return {}
    disp, valid = read_disparity(files["disp"], "pfm", invalid="inf")
    nonocc = read_nonocc_mask(files["mask"], disp.shape) if "mask" in files else None
    disp_right = valid_right = None
    if "disp_right" in files:
        disp_right, valid_right = read_disparity(files["disp_right"], "pfm", invalid="inf")
        if disp_right.shape != disp.shape:
            raise InputError(f"{files['disp_right']}: shape {disp_right.shape} differs from {disp.shape}")
    return gt_fields(disp, valid, nonocc, disp_right, valid_right)


class StereoDataset(Dataset[StereoSample], ABC):
    """Base class of the stereo datasets (torchvision's stereo dataset contract as the model).

    Args:
        root: dataset root (see the subclass's layout).
        split: ``"all"``, or the ``"train"`` / ``"val"`` part of the seeded split of
            :mod:`stereo_lightning.data.splits` (over scene groups).
        ids: explicit ids (sample ids or scene groups) to keep, in this order; overrides ``split``.
        channels: 3 for RGB, 1 for gray (BT.601 luma, or a native gray file where the benchmark has one).
        val_fraction: validation fraction of the split (``round(val_fraction * n)`` scenes).
        split_seed: seed of the split permutation.
        num_val: exact number of validation scenes (overrides ``val_fraction``).
        transform: optional callable applied to every sample (ignored by :meth:`fingerprint`).

    Layout::

        (defined by each subclass)
    """

    #: Whether ``root`` must be an existing path (False for generated data).
    requires_root: ClassVar[bool] = True
    #: Short name: the ``--dataset`` choice of the tools (:func:`dataset_class`) and the patch files' name.
    name: ClassVar[str] = ""
    #: Bottom rows kept for patch training and cost patches when the data module says nothing (KITTI: 350, the
    #: reference preprocessing; ``None``: whole images).
    bottom_crop: ClassVar[int | None] = None
    #: The :class:`~stereo_lightning.data.augmentation.PatchAugmentation` preset of the benchmark (``kitti`` or
    #: ``middlebury``: the smaller offsets, also the safer choice for mixed data).
    augmentation_preset: ClassVar[Literal["kitti", "middlebury"]] = "middlebury"
    #: The :meth:`~stereo_lightning.postprocess.pipeline.StereoPipeline.preset` whose CBCA + SGM make the
    #: benchmark's GDN cost patches by default.
    pipeline_preset: ClassVar[str] = "middlebury_fast"

    def __init__(
        self,
        root: str | Path | None,
        split: Literal["all", "train", "val"] = "all",
        ids: Sequence[str] | None = None,
        channels: Literal[1, 3] = 3,
        val_fraction: float = 0.2,
        split_seed: int = 42,
        *,
        num_val: int | None = None,
        transform: Transform | None = None,
    ) -> None:
        name = type(self).__name__
        if split not in ("all", "train", "val"):
            raise InputError(f"{name}: split must be 'all', 'train' or 'val', got {split!r}")
        if channels not in (1, 3):
            raise InputError(f"{name}: channels must be 1 or 3, got {channels!r}")
        if not 0.0 <= float(val_fraction) < 1.0:
            raise InputError(f"{name}: val_fraction must be in [0, 1), got {val_fraction}")
        if num_val is not None and int(num_val) < 0:
            raise InputError(f"{name}: num_val must be non-negative, got {num_val}")
        if isinstance(ids, str):
            raise TypeError(f"{name}: ids must be a sequence of id strings, not a single string {ids!r}")
        self.split = split
        self.channels = int(channels)
        self.val_fraction = float(val_fraction)
        self.split_seed = int(split_seed)
        self.num_val = None if num_val is None else int(num_val)
        self.requested_ids = None if ids is None else [str(i) for i in ids]
        self.transform = transform
        self.reads_ground_truth = True
        self.images_max_disp: int | None = None
        self.root: Path | None = self._resolve_root(root)
        records = self._scan()
        if not records:
            raise self._layout_error(f"no stereo pairs found under {self.root}")
        seen: set[str] = set()
        for rec in records:
            if rec.id in seen:
                raise self._layout_error(f"duplicate sample id {rec.id!r} under {self.root}")
            seen.add(rec.id)
        self._all_records: list[SceneRecord] = list(records)
        self._records: list[SceneRecord] = self._select(self._all_records)

    # ---------------------------------------------------------------------------------- public
    @property
    def ids(self) -> list[str]:
        """Sample ids of this dataset (after split / id selection), in item order."""
        return [r.id for r in self._records]

    @property
    def records(self) -> list[SceneRecord]:
        """The scanned records of this dataset, in item order."""
        return list(self._records)

    def __len__(self) -> int:
        return len(self._records)

    def __getitem__(self, index: int) -> StereoSample:
        n = len(self._records)
        if not -n <= index < n:
            raise IndexError(f"{type(self).__name__}: index {index} out of range for {n} samples")
        record = self._records[index]
        sample = self._load(record)
        self._check_sample(sample, record)
        if self.transform is not None:
            sample = self.transform(sample)
        return sample

    def fingerprint(self) -> str:
        """Stable hash of the selected files (relative path, size, mtime) and constructor options.

        Used to decide whether a file built from this dataset (e.g. an HDF5 patch file) is stale.
        """
        entries = []
        for rec in self._records:
            for role, path in sorted(rec.files.items()):
                try:
                    st = os.stat(path)
                    stat: list[int] | None = [st.st_size, st.st_mtime_ns]
                except FileNotFoundError:
                    stat = None
                entries.append([rec.id, role, self._relative(path), stat])
        for path in self._extra_files():
            st = os.stat(path)
            entries.append(["", "", self._relative(path), [st.st_size, st.st_mtime_ns]])
        payload = {"class": type(self).__name__, "options": self._options(), "files": entries}
        return json_sha256(payload, default=str)

    @classmethod
    def layout(cls) -> str:
        """The expected on-disk tree, taken from the ``Layout::`` block of the class docstring."""
        doc = inspect.getdoc(cls) or ""
        lines = doc.splitlines()
        for i, line in enumerate(lines):
            if line.strip().lower().endswith("layout::"):
                indent = len(line) - len(line.lstrip())
                block: list[str] = []
                for nxt in lines[i + 1:]:
                    if nxt.strip() and len(nxt) - len(nxt.lstrip()) <= indent:
                        break
                    block.append(nxt)
                text = inspect.cleandoc("\n".join(block))
                return text.strip("\n")
        return "(see the class documentation)"

    def __repr__(self) -> str:
        return f"{type(self).__name__}(root={self.root}, split={self.split!r}, n={len(self)})"

    def images_only(self, max_disp: int | None = None) -> None:
        """Serve the images and ``max_disp`` without the ground truth (``predict``), or again with it.

        The ground-truth files of a sample are then not read, unless the bound of a sample is known only from them
        (no ``max_disp`` given here, in the record, a ``calib.txt`` or the manifest).

        Args:
            max_disp: the bound of every sample (the data module's ``max_disp``), or ``None``.
        """
        self.reads_ground_truth = False
        self.images_max_disp = None if max_disp is None else int(max_disp)

    def with_ground_truth(self) -> None:
        """Serve the ground truth again (the default; undoes :meth:`images_only`)."""
        self.reads_ground_truth = True
        self.images_max_disp = None

    def needs_ground_truth_for_max_disp(self, record: SceneRecord) -> bool:
        """Whether :meth:`images_only` samples still read the ground truth of ``record`` (for its ``max_disp``)."""
        return not self.reads_ground_truth and self.images_max_disp is None and record.max_disp is None

    # ----------------------------------------------------------------------- subclass interface
    @abstractmethod
    def _scan(self) -> list[SceneRecord]:
        """Find every stereo pair under ``self.root``; records in a fixed (sorted) order."""

    def _read_disparity(self, record: SceneRecord) -> dict[str, Tensor]:
        """Ground-truth entries of a sample (see :func:`gt_fields`); ``{}`` when there is none."""
        return {}

    def _max_disp(self, record: SceneRecord, gt: Mapping[str, Tensor]) -> int:
        """Exclusive disparity bound of a sample: the record's, else :meth:`_max_disp_from_ground_truth` (logged)."""
        if record.max_disp is not None:
            return int(record.max_disp)
        if "disp" in gt and bool(gt["valid"].any()):
            inferred = self._max_disp_from_ground_truth(gt["disp"])
            key = (type(self).__name__, str(self.root), record.id)
            if key not in _INFERRED_MAX_DISP:  # once per scene and process: it sets the search range, so say so
                _INFERRED_MAX_DISP.add(key)
                log.info("%s: scene %r has no max_disp; using %d from its ground truth", type(self).__name__,
                         record.id, inferred)
            return inferred
        raise InputError(f"{type(self).__name__}: no max_disp known for sample {record.id!r} and no ground truth; "
                         "pass max_disp")

    def _max_disp_from_ground_truth(self, disp: Tensor) -> int:
        """The bound a scene without a recorded one gets: ``floor(max GT) + 1``."""
        return int(torch.floor(disp.max()).item()) + 1

    def _options(self) -> dict[str, Any]:
        """Constructor options that change the samples (hashed by :meth:`fingerprint`)."""
        return {
            "split": self.split,
            "ids": self.requested_ids,
            "channels": self.channels,
            "val_fraction": self.val_fraction,
            "split_seed": self.split_seed,
            "num_val": self.num_val,
        }

    def _extra_files(self) -> list[Path]:
        """Files besides the samples' own that the samples depend on (hashed by :meth:`fingerprint`)."""
        return []

    def _default_num_val(self) -> int | None:
        """Validation count used when the caller gives none (None: use ``val_fraction``)."""
        return None

    # --------------------------------------------------------------------------------- helpers
    def _resolve_root(self, root: str | Path | None) -> Path | None:
        if root is None:
            if self.requires_root:
                raise TypeError(f"{type(self).__name__}: root is required")
            return None
        path = Path(root).expanduser()
        if not path.exists():
            raise MissingFileError(
                f"{type(self).__name__}: root {path} does not exist. Expected layout:\n{self.layout()}"
            )
        return path

    def _layout_error(self, message: str) -> DatasetLayoutError:
        return DatasetLayoutError(
            f"{type(self).__name__}: {message} (root {self.root}). Expected layout:\n{self.layout()}"
        )

    def _relative(self, path: Path) -> str:
        base = self.root if self.root is None or self.root.is_dir() else self.root.parent
        if base is not None:
            try:
                return Path(path).relative_to(base).as_posix()
            except ValueError:
                pass
        return Path(path).as_posix()

    def _select(self, records: list[SceneRecord]) -> list[SceneRecord]:
        name = type(self).__name__
        if self.requested_ids is not None:
            by_id = {r.id: r for r in records}
            groups: dict[str, list[SceneRecord]] = {}
            for r in records:
                groups.setdefault(r.group, []).append(r)
            chosen: list[SceneRecord] = []
            unknown = []
            for key in self.requested_ids:
                if key in by_id:
                    chosen.append(by_id[key])
                elif key in groups:
                    chosen.extend(groups[key])
                else:
                    unknown.append(key)
            if unknown:
                known = [r.id for r in records]
                shown = ", ".join(known[:20]) + (", ..." if len(known) > 20 else "")
                raise UnknownKeyError(f"{name}: unknown id(s) {unknown} under {self.root}; available: {shown}")
            if len({r.id for r in chosen}) != len(chosen):
                raise InputError(f"{name}: ids select some samples more than once: {self.requested_ids}")
            return chosen
        if self.split == "all":
            return list(records)
        keys = list(dict.fromkeys(r.group for r in records))
        num_val = self.num_val if self.num_val is not None else self._default_num_val()
        if num_val is not None and num_val >= len(keys):
            fallback = min(len(keys), int(np.floor(self.val_fraction * len(keys) + 0.5)))
            warnings.warn(
                f"{name}: num_val={num_val} but only {len(keys)} scenes under {self.root}; "
                f"using val_fraction={self.val_fraction} ({fallback} validation scenes) instead",
                stacklevel=3,
            )
            num_val = None
        selected = set(select_split(keys, self.split, self.val_fraction, self.split_seed, num_val))
        return [r for r in records if r.group in selected]

    def _scan_pairs(self, left_dir: Path, right_dir: Path, pattern: str) -> list[tuple[str, Path, Path]]:
        """Match ``left_dir/pattern`` with ``right_dir/pattern`` by file name.

        Returns:
            ``(stem, left, right)`` sorted by name.

        Raises:
            DatasetLayoutError: a folder is missing or the two folders do not hold the same names.
        """
        for d in (left_dir, right_dir):
            if not d.is_dir():
                raise self._layout_error(f"missing folder {d}")
        left = {p.name: p for p in left_dir.glob(pattern) if p.is_file()}
        right = {p.name: p for p in right_dir.glob(pattern) if p.is_file()}
        if set(left) != set(right):
            only_l = sorted(set(left) - set(right))[:5]
            only_r = sorted(set(right) - set(left))[:5]
            raise self._layout_error(
                f"left/right count mismatch: {len(left)} files '{pattern}' in {left_dir}, {len(right)} in "
                f"{right_dir} (only left: {only_l}, only right: {only_r})"
            )
        return [(Path(n).stem, left[n], right[n]) for n in sorted(left)]

    def _read_view(self, path: Path) -> Tensor:
        return image_to_tensor(read_image(path), self.channels, what=str(path))

    def _read_pair(self, record: SceneRecord) -> tuple[Tensor, Tensor]:
        """Left and right images of a record as ``(C, H, W)`` tensors."""
        return self._read_view(record.files["left"]), self._read_view(record.files["right"])

    def _load(self, record: SceneRecord) -> StereoSample:
        left, right = self._read_pair(record)
        sample: dict[str, Any] = {"id": record.id, "left": left, "right": right}
        if self.reads_ground_truth:
            gt = self._read_disparity(record)
            sample.update(gt)
            sample["max_disp"] = self._max_disp(record, gt)
        elif self.images_max_disp is not None:
            sample["max_disp"] = self.images_max_disp
        elif record.max_disp is not None:
            sample["max_disp"] = int(record.max_disp)
        else:  # the ground truth is the only source of the bound: read it for that, keep it out of the sample
            sample["max_disp"] = self._max_disp(record, self._read_disparity(record))
        return cast(StereoSample, sample)

    def _check_sample(self, sample: Mapping[str, Any], record: SceneRecord) -> None:
        where = f"{type(self).__name__} sample {record.id!r}"
        detail = f" ({record.files.get('left')}, {record.files.get('right')})"
        check_image_pair(sample["left"], sample["right"], where, self.channels, detail)
        check_sample_shapes(sample, where)


def dataset_length(dataset: Dataset[Any]) -> int:
    """``len(dataset)`` of a map-style dataset (:class:`~torch.utils.data.Dataset` itself declares no length)."""
    if not isinstance(dataset, Sized):
        raise TypeError(f"{type(dataset).__name__} is not a map-style dataset with a length")
    return len(dataset)


def _named_classes() -> dict[str, type[StereoDataset]]:
    """Every imported :class:`StereoDataset` subclass with a :attr:`~StereoDataset.name`, by name."""
    found: dict[str, type[StereoDataset]] = {}
    pending: list[type[StereoDataset]] = list(StereoDataset.__subclasses__())
    while pending:
        cls = pending.pop(0)
        pending[:0] = cls.__subclasses__()
        if cls.name and cls.name not in found:
            found[cls.name] = cls
    return found


def dataset_names() -> list[str]:
    """The names of the dataset classes (:attr:`StereoDataset.name`), the ``--dataset`` choices of the tools."""
    import stereo_lightning.data.datasets  # noqa: F401  (every benchmark class is defined there)

    return list(_named_classes())


def dataset_class(name: str) -> type[StereoDataset]:
    """The dataset class of a name (``"kitti2015"``, case-insensitive) or import path (``"package.module.Class"``).

    Raises:
        InputError: an unknown name, or an import path that is not a :class:`StereoDataset` subclass.
    """
    names = dataset_names()
    cls = _named_classes().get(name.lower())
    if cls is not None:
        return cls
    if "." not in name:
        raise InputError(f"dataset: unknown name {name!r}; expected one of {names} or 'module.ClassName'")
    module_name, _, class_name = name.replace(":", ".").rpartition(".")
    try:
        found = getattr(importlib.import_module(module_name), class_name, None)
    except ImportError as err:
        raise InputError(f"dataset {name!r}: cannot import {module_name} ({err})") from err
    if not (isinstance(found, type) and issubclass(found, StereoDataset)):
        raise InputError(f"dataset {name!r}: expected one of {names} or the import path of a StereoDataset "
                         f"subclass, got {found!r}")
    return found


def make_dataset(name: str | type[StereoDataset], root: str | Path | None = None, **options: Any) -> StereoDataset:
    """Instantiate a dataset by name, import path or class; ``None`` options are dropped (the class defaults apply).

    Raises:
        InputError: an unknown name, or no ``root`` for a dataset that reads files.
    """
    cls = dataset_class(name) if isinstance(name, str) else name
    if cls.requires_root and root is None:
        raise InputError(f"dataset {cls.name or cls.__name__!r}: root is required (the dataset folder or manifest "
                         "file)")
    return cls(root, **{key: value for key, value in options.items() if value is not None})
