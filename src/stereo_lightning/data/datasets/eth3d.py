"""ETH3D low-res two-view stereo benchmark."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from stereo_lightning.data.datasets.base import (
    DatasetOptions,
    SceneRecord,
    StereoDataset,
    Unpack,
    read_pfm_ground_truth,
)
from stereo_lightning.errors import InputError
from stereo_lightning.io import read_middlebury_calib

__all__ = ["ETH3DDataset"]


class ETH3DDataset(StereoDataset):
    """ETH3D two-view stereo (27 training scenes with ground truth; gray images stored as RGB PNG).

    The official ``two_view_training`` (images, calib) and ``two_view_training_gt`` (disparity,
    masks) archives are unpacked into the same scene folders, or ``root`` holds both archive
    folders side by side. The left ground truth is ``disp0GT.pfm`` (or ``disp0.pfm``), ``inf`` =
    none; ``nonocc`` is ``mask0nocc.png == 255`` (``valid`` without the mask). ``max_disp`` is the
    calib ``ndisp`` when present, else ``ceil(max GT) + 1``; ``max_disp`` overrides both. Scenes
    without ground truth (the test set) give samples without GT keys.

    Args:
        root: dataset root (see the layout).
        split, ids, channels, val_fraction, split_seed, num_val, transform: see :class:`StereoDataset`.
        max_disp: exclusive disparity bound for every scene (None: calib ``ndisp`` / from the GT).

    Layout::

        root/
          delivery_area_1l/
            im0.png im1.png        left / right
            calib.txt              optional ndisp
            disp0GT.pfm            left GT, inf = none (or disp0.pfm)
            mask0nocc.png          255 = non-occluded (optional)
          ...
        or root/two_view_training/<scene>/{im0,im1,calib} + root/two_view_training_gt/<scene>/{disp0GT,mask0nocc}
    """

    name = "eth3d"


    def __init__(
        self,
        root: str | Path,
        *,
        max_disp: int | None = None,
        **kwargs: Unpack[DatasetOptions],
    ) -> None:
        if max_disp is not None and max_disp <= 0:
            raise InputError(f"ETH3DDataset: max_disp must be positive, got {max_disp}")
        self.max_disp_override = None if max_disp is None else int(max_disp)
        super().__init__(root, **kwargs)

    def _options(self) -> dict[str, Any]:
        return {**super()._options(), "max_disp": self.max_disp_override}

    def _scan(self) -> list[SceneRecord]:
        assert self.root is not None
        image_base, gt_base = self.root, self.root
        if (self.root / "two_view_training").is_dir():
            image_base = self.root / "two_view_training"
            gt_base = self.root / "two_view_training_gt"
        if not image_base.is_dir():
            raise self._layout_error(f"{image_base} is not a folder")
        scenes = sorted(p for p in image_base.iterdir() if p.is_dir() and (p / "im0.png").is_file())
        records = []
        for scene in scenes:
            files: dict[str, Path] = {"left": scene / "im0.png", "right": scene / "im1.png"}
            if not files["right"].is_file():
                raise self._layout_error(f"scene {scene.name}: missing {files['right']}")
            gt_dir = gt_base / scene.name
            for role, folder, names in (
                ("calib", scene, ("calib.txt",)),
                ("disp", gt_dir, ("disp0GT.pfm", "disp0.pfm")),
                ("mask", gt_dir, ("mask0nocc.png",)),
            ):
                for name in names:
                    if (folder / name).is_file():
                        files[role] = folder / name
                        break
            max_disp = self.max_disp_override
            if max_disp is None and "calib" in files:
                ndisp = read_middlebury_calib(files["calib"], required=()).get("ndisp")
                max_disp = None if ndisp is None else int(ndisp)
            records.append(SceneRecord(id=scene.name, files=files, max_disp=max_disp))
        return records

    def _read_disparity(self, record: SceneRecord) -> dict[str, Tensor]:
        return read_pfm_ground_truth(record.files)

    def _max_disp_from_ground_truth(self, disp: Tensor) -> int:
        """``ceil(max GT) + 1`` (ETH3D's disparities are real-valued)."""
        return math.ceil(float(torch.max(disp))) + 1
