"""The outputs of a predicted pair beyond its disparity: confidence, left-right classes, semi-dense maps and depth.

:class:`~stereo_lightning.callbacks.writer.DisparityWriter` adds these ``(target, writer)`` pairs to the files of a
pair (its docstring lists the files); the pictures of the confidence and of the classes are drawn here.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from lightning.pytorch.utilities import rank_zero_warn
from torch import Tensor

from stereo_lightning.errors import InputError
from stereo_lightning.io import read_image, write_image, write_kitti_disparity, write_pfm
from stereo_lightning.io.depth import depth_from_disparity, points_from_disparity, write_depth_png16, write_ply

if TYPE_CHECKING:
    from stereo_lightning.callbacks.writer import DisparityWriter

__all__ = ["LABEL_COLORS", "confidence_files", "depth_files", "labels_picture", "prediction_map"]

#: RGB colour and name of each left-right class in ``<id>_lr.png`` (0 correct, 1 mismatch, 2 occlusion).
LABEL_COLORS: dict[int, tuple[tuple[int, int, int], str]] = {0: ((40, 170, 60), "correct"),
                                                             1: ((240, 170, 0), "mismatch"),
                                                             2: ((200, 30, 30), "occlusion")}
_NO_LABEL = 255


def labels_picture(labels: np.ndarray) -> np.ndarray:
    """The left-right classes as an RGB picture with a colour legend below (black: not predicted)."""
    import cv2

    codes = np.asarray(labels)
    height, width = codes.shape
    picture = np.zeros((height, width, 3), np.uint8)
    for code, (color, _) in LABEL_COLORS.items():
        picture[codes == code] = color
    scale = max(0.3, min(1.0, width / 420))
    row = max(14, round(26 * scale))
    legend = np.full((row, width, 3), 255, np.uint8)
    x = 4
    for color, name in LABEL_COLORS.values():
        cv2.rectangle(legend, (x, 3), (x + row - 7, row - 4), color, thickness=-1)
        x += row - 3
        cv2.putText(legend, name, (x, row - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, (0, 0, 0), 1, cv2.LINE_AA)
        x += round(cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, 1)[0][0]) + 10
    return np.concatenate([picture, legend], axis=0)


def _confidence_picture(conf: np.ndarray) -> np.ndarray:
    """A confidence map as 8-bit gray: its finite range stretched to 0 .. 255 (the PFM keeps the values)."""
    finite = np.isfinite(conf)
    if not finite.any():
        return np.zeros(conf.shape, np.uint8)
    lo, hi = float(conf[finite].min()), float(conf[finite].max())
    unit = (np.where(finite, conf, lo) - lo) / (hi - lo if hi > lo else 1.0)
    return np.rint(np.clip(unit, 0.0, 1.0) * 255.0).astype(np.uint8)


def prediction_map(value: Any, name: str, pair_id: str) -> np.ndarray:
    """A prediction field as an ``(H, W)`` float32 array (a tensor is copied to the host)."""
    array = value.detach().float().cpu().numpy() if isinstance(value, Tensor) else np.asarray(value, np.float32)
    array = np.squeeze(array)
    if array.ndim != 2:
        raise ValueError(f"DisparityWriter: {name} of pair {pair_id!r} must be (H, W) or (1, H, W), got "
                         f"{np.shape(value)}")
    return array.astype(np.float32)


def confidence_files(writer: DisparityWriter, prediction: dict[str, Any], disp: np.ndarray, holes: np.ndarray,
                     stem: Path) -> list[tuple[Path, Callable[[Path], Any]]]:
    """``<id>_conf.*``, ``<id>_lr*.png`` and the semi-dense maps that ``writer``'s options ask for.

    The files are listed in :class:`~stereo_lightning.callbacks.writer.DisparityWriter`.
    """
    if not writer.needs_confidence:
        return []
    from stereo_lightning.metrics.prediction import most_confident

    pair_id = stem.name
    conf = prediction.get("confidence")
    if conf is None:
        raise InputError(f"DisparityWriter(confidence_measure={writer.confidence_measure!r}): pair {pair_id!r} has "
                         "no confidence: the selector gives none (only a Global Disparity Network does, "
                         "--model.gdn_checkpoint); choose a classic measure (pkrn, lrd, ...) or auto")
    conf_map = prediction_map(conf, "confidence", pair_id)
    conf_map = np.where(holes, np.nan, conf_map).astype(np.float32)
    files: list[tuple[Path, Callable[[Path], Any]]] = []
    if writer.write_confidence:
        stored = np.nan_to_num(conf_map, nan=-np.inf, posinf=np.finfo(np.float32).max).astype(np.float32)
        files.append((stem.with_name(f"{pair_id}_conf.pfm"), lambda p: write_pfm(p, stored)))
        gray = _confidence_picture(np.where(holes, np.nan, conf_map))
        files.append((stem.with_name(f"{pair_id}_conf.png"), lambda p: write_image(p, gray)))
        labels = prediction.get("labels")
        if labels is None and not writer._warned_no_labels:
            writer._warned_no_labels = True
            rank_zero_warn(f"DisparityWriter(write_confidence=True): pair {pair_id!r} has no left-right classes "
                           "(the pipeline runs no left-right check); no <id>_lr.png is written")
        if labels is not None:
            codes = np.squeeze(labels.numpy() if isinstance(labels, Tensor) else np.asarray(labels))
            codes8 = np.where(codes < 0, _NO_LABEL, codes).astype(np.uint8)
            files.append((stem.with_name(f"{pair_id}_lr.png"), lambda p: write_image(p, labels_picture(codes8))))
            files.append((stem.with_name(f"{pair_id}_lr8.png"), lambda p: write_image(p, codes8)))
    if writer.density is not None:
        import torch

        keep = most_confident(torch.from_numpy(conf_map), writer.density, torch.from_numpy(~holes)).numpy()
        semi = np.where(keep, disp, np.float32(np.inf)).astype(np.float32)
        files.append((stem.with_name(f"{pair_id}_semi.pfm"), lambda p: write_pfm(p, semi)))
        files.append((stem.with_name(f"{pair_id}_semi_disp16.png"),
                      lambda p: write_kitti_disparity(p, np.where(keep, disp, 0.0), keep)))
    return files


def depth_files(writer: DisparityWriter, pair_id: str, disp: np.ndarray, stem: Path,
                image: np.ndarray | None) -> list[tuple[Path, Callable[[Path], Any]]]:
    """``<id>_depth.pfm`` / ``<id>_depth.png`` and ``<id>.ply`` that ``writer``'s options ask for.

    The files are listed in :class:`~stereo_lightning.callbacks.writer.DisparityWriter`.
    """
    left = writer.left_files.get(pair_id)
    calib = writer.calibrations.get(pair_id) or writer.pair_calibration(pair_id, left)
    files: list[tuple[Path, Callable[[Path], Any]]] = []
    if writer.depth:
        depth = depth_from_disparity(disp, calib)
        files.append((stem.with_name(f"{pair_id}_depth.pfm"), lambda p: write_pfm(p, depth)))
        files.append((stem.with_name(f"{pair_id}_depth.png"), lambda p: write_depth_png16(p, depth)))
    if writer.ply:
        if image is None and left is not None:
            image = read_image(left)
        if image is not None and image.shape[:2] != disp.shape:
            image = None
        points, rgb = points_from_disparity(disp, calib, image)
        files.append((stem.with_name(f"{pair_id}.ply"), lambda p: write_ply(p, points, rgb)))
    return files
