"""KITTI 2012 and KITTI 2015 stereo benchmarks (uint16 PNG ground truth, ``value / 256``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor

from stereo_lightning.data.datasets.base import SceneRecord, SplitOptions, StereoDataset, Unpack, gt_fields
from stereo_lightning.errors import InputError
from stereo_lightning.io import read_gray8, read_kitti_disparity

__all__ = ["Kitti2012Dataset", "Kitti2015Dataset"]

#: Disparity search range of the reference code for both KITTI benchmarks.
KITTI_MAX_DISP = 228
#: Validation images of the reference split (40 of 194 / 200).
KITTI_NUM_VAL = 40


class _KittiDataset(StereoDataset):
    """Shared scanning/reading for the two KITTI benchmarks."""

    _color_dirs: tuple[str, str] = ("", "")
    _gray_dirs: tuple[str, str] | None = None
    _noc_dir = ""
    _occ_dir = ""
    _marker_dirs: tuple[str, ...] = ()

    def __init__(
        self,
        root: str | Path,
        *,
        subset: Literal["training", "testing"] = "training",
        num_val: int | None = KITTI_NUM_VAL,
        max_disp: int = KITTI_MAX_DISP,
        ground_truth: Literal["all", "noc"] = "all",
        **kwargs: Unpack[SplitOptions],
    ) -> None:
        if subset not in ("training", "testing"):
            raise InputError(f"{type(self).__name__}: subset must be 'training' or 'testing', got {subset!r}")
        if ground_truth not in ("all", "noc"):
            raise InputError(f"{type(self).__name__}: ground_truth must be 'all' or 'noc', got {ground_truth!r}")
        self.ground_truth = ground_truth
        if max_disp <= 0:
            raise InputError(f"{type(self).__name__}: max_disp must be positive, got {max_disp}")
        self.subset = subset
        self.max_disp = int(max_disp)
        self._kitti_num_val = num_val
        super().__init__(root, num_val=None, **kwargs)

    def _default_num_val(self) -> int | None:
        return self._kitti_num_val

    def _options(self) -> dict[str, Any]:
        return {
            **super()._options(),
            "subset": self.subset,
            "max_disp": self.max_disp,
            "num_val": self._kitti_num_val,
            "ground_truth": self.ground_truth,
        }

    def _image_dirs(self, base: Path) -> tuple[str, str]:
        return self._color_dirs

    def _subset_dir(self) -> Path:
        assert self.root is not None
        if (self.root / self.subset).is_dir():
            return self.root / self.subset
        if any((self.root / d).is_dir() for d in self._marker_dirs):
            return self.root  # root already points at training/ (or testing/)
        raise self._layout_error(f"neither {self.root / self.subset} nor image folders {self._marker_dirs} found")

    def _scan(self) -> list[SceneRecord]:
        base = self._subset_dir()
        left_name, right_name = self._image_dirs(base)
        records = []
        for stem, left, right in self._scan_pairs(base / left_name, base / right_name, "*_10.png"):
            frame = stem[: -len("_10")]
            files: dict[str, Path] = {"left": left, "right": right}
            for role, folder in (("disp_occ", self._occ_dir), ("disp_noc", self._noc_dir), ("obj_map", "obj_map")):
                p = base / folder / left.name
                if p.is_file():
                    files[role] = p
            if self.subset == "training" and "disp_occ" not in files and "disp_noc" not in files:
                raise self._layout_error(
                    f"training frame {frame} has no ground truth ({base / self._occ_dir / left.name} "
                    f"or {base / self._noc_dir / left.name})"
                )
            records.append(SceneRecord(id=frame, files=files, max_disp=self.max_disp))
        return records

    def _read_disparity(self, record: SceneRecord) -> dict[str, Tensor]:
        files = record.files
        if "disp_occ" not in files and "disp_noc" not in files:
            return {}
        if self.ground_truth == "noc" and "disp_noc" not in files:
            raise InputError(
                f"{type(self).__name__}: ground_truth='noc' but frame {record.id} has no {self._noc_dir} file"
            )
        if "disp_occ" in files and self.ground_truth == "all":
            disp, valid = read_kitti_disparity(files["disp_occ"])
        else:
            disp, valid = read_kitti_disparity(files["disp_noc"])
        nonocc = None
        if "disp_noc" in files:
            noc_disp, nonocc = read_kitti_disparity(files["disp_noc"])
            if noc_disp.shape != disp.shape:
                raise InputError(
                    f"{files['disp_noc']}: shape {noc_disp.shape} differs from {files.get('disp_occ')} {disp.shape}"
                )
        out = gt_fields(disp, valid, nonocc)
        if "obj_map" in files:
            obj = read_gray8(files["obj_map"])
            if obj.shape != disp.shape:
                raise InputError(f"{files['obj_map']}: shape {obj.shape} differs from the disparity {disp.shape}")
            out["obj_map"] = torch.from_numpy(obj > 0)
        return out


class Kitti2012Dataset(_KittiDataset):
    """KITTI stereo 2012 (194 training / 195 testing pairs).

    ``disp`` is the ALL ground truth (``disp_occ``) when present, else ``disp_noc``; ``valid`` is
    where it is non-zero and ``nonocc`` where ``disp_noc`` is non-zero. ``max_disp`` is 228.
    ``root`` may point at the folder holding ``training/`` or at ``training/`` (or ``testing/``)
    itself. The default split keeps exactly ``num_val=40`` validation images, as the reference.

    Args:
        root: dataset root (see the layout).
        split: see :class:`StereoDataset`.
        ids: frame ids such as ``"000070"``; override ``split``.
        channels: 3 reads ``colored_0/1``; 1 reads the native gray ``image_0/1`` when present,
            otherwise converts the colour images (BT.601).
        val_fraction: used only when ``num_val`` is None.
        split_seed: seed of the split permutation.
        gray_source: always read ``image_0/1`` (the gray views), also for ``channels=3`` (the gray
            channel is repeated); for trees that hold only the gray images.
        subset: ``"training"`` or ``"testing"`` (no ground truth).
        num_val: validation images of the split (40 as in the reference; None uses ``val_fraction``).
        max_disp: exclusive disparity bound reported in the samples.
        ground_truth: ``"all"`` (``disp`` from ``disp_occ``) or ``"noc"`` (``disp``, ``valid`` and
            ``nonocc`` all from ``disp_noc``, the values the reference code trains and validates on;
            the two files can disagree slightly on non-occluded pixels, by up to 0.4 px on 0.2 % of
            them in frame 000070).
        transform: optional sample transform.

    Layout::

        root/
          training/
            colored_0/000000_10.png ...   left RGB  (image_0/ holds the gray left view)
            colored_1/000000_10.png ...   right RGB (image_1/ gray right)
            disp_occ/000000_10.png ...    uint16 ALL ground truth (value/256, 0 = none)
            disp_noc/000000_10.png ...    uint16 non-occluded ground truth
          testing/
            colored_0/ colored_1/ (image_0/ image_1/)
    """

    name = "kitti2012"
    bottom_crop = 350
    augmentation_preset = "kitti"
    pipeline_preset = "kitti2012_fast"


    _color_dirs = ("colored_0", "colored_1")
    _gray_dirs = ("image_0", "image_1")
    _noc_dir = "disp_noc"
    _occ_dir = "disp_occ"
    _marker_dirs = ("colored_0", "image_0")

    def __init__(
        self,
        root: str | Path,
        *,
        gray_source: bool = False,
        subset: Literal["training", "testing"] = "training",
        num_val: int | None = KITTI_NUM_VAL,
        max_disp: int = KITTI_MAX_DISP,
        ground_truth: Literal["all", "noc"] = "all",
        **kwargs: Unpack[SplitOptions],
    ) -> None:
        self.gray_source = bool(gray_source)
        super().__init__(root, subset=subset, num_val=num_val, max_disp=max_disp, ground_truth=ground_truth, **kwargs)

    def _options(self) -> dict[str, Any]:
        return {**super()._options(), "gray_source": self.gray_source}

    def _image_dirs(self, base: Path) -> tuple[str, str]:
        gray = self._gray_dirs
        assert gray is not None
        has_gray = all((base / d).is_dir() for d in gray)
        has_color = all((base / d).is_dir() for d in self._color_dirs)
        if self.gray_source:
            if not has_gray:
                raise self._layout_error(f"gray_source=True but {base / gray[0]} / {base / gray[1]} are missing")
            return gray
        if self.channels == 1 and has_gray:
            return gray
        if not has_color:
            if has_gray:
                raise self._layout_error(
                    f"channels=3 needs {base / self._color_dirs[0]}; only the gray views exist "
                    "(use channels=1 or gray_source=True)"
                )
            raise self._layout_error(f"missing image folders {self._color_dirs} in {base}")
        return self._color_dirs


class Kitti2015Dataset(_KittiDataset):
    """KITTI stereo 2015 (200 training / 200 testing pairs).

    ``disp`` is ``disp_occ_0`` (ALL) when present, else ``disp_noc_0``; ``nonocc`` is where
    ``disp_noc_0`` is non-zero; when ``obj_map/`` exists the extra key ``obj_map`` (``(H, W)``
    bool, True on foreground objects) is added. ``max_disp`` is 228. ``channels=1`` converts the
    colour views (BT.601, the reference's ``rgb2y``). ``root`` may point at the folder holding
    ``training/`` or at ``training/`` itself; the default split keeps 40 validation images.

    Args:
        root: dataset root (see the layout).
        split: see :class:`StereoDataset`.
        ids: frame ids such as ``"000000"``; override ``split``.
        channels: 3 (RGB) or 1 (gray).
        val_fraction: used only when ``num_val`` is None.
        split_seed: seed of the split permutation.
        subset: ``"training"`` or ``"testing"`` (no ground truth).
        num_val: validation images of the split (40 as in the reference; None uses ``val_fraction``).
        max_disp: exclusive disparity bound reported in the samples.
        ground_truth: ``"all"`` (``disp`` from ``disp_occ_0``) or ``"noc"`` (everything from ``disp_noc_0``).
        transform: optional sample transform.

    Layout::

        root/
          training/
            image_2/000000_10.png ...     left RGB
            image_3/000000_10.png ...     right RGB
            disp_occ_0/000000_10.png ...  uint16 ALL ground truth (value/256, 0 = none)
            disp_noc_0/000000_10.png ...  uint16 non-occluded ground truth
            obj_map/000000_10.png ...     optional, 8-bit, > 0 on foreground objects
          testing/
            image_2/ image_3/
    """

    name = "kitti2015"
    bottom_crop = 350
    augmentation_preset = "kitti"
    pipeline_preset = "kitti2015_fast"


    _color_dirs = ("image_2", "image_3")
    _noc_dir = "disp_noc_0"
    _occ_dir = "disp_occ_0"
    _marker_dirs = ("image_2",)
