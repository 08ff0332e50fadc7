"""Sample and scene-file validation of the data package (the argument checks are :mod:`stereo_lightning.checks`).

Every function raises with a message that starts with ``where`` (the sample or the data source it checks), says
what was expected and shows what was given. :func:`validate_dataset` checks the files of every scene before the first is
read, and lists every bad scene in one error.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from stereo_lightning.errors import InputError, MissingFileError

__all__ = [
    "check_image_pair",
    "check_mask",
    "check_sample_shapes",
    "is_image_role",
    "scene_problems",
    "validate_dataset",
    "validate_scenes",
]


def check_image_pair(left: Tensor, right: Tensor, where: str, channels: int | None = None, detail: str = "") -> None:
    """``left`` is a ``(C, H, W)`` image (with ``channels`` channels when given) and ``right`` has its shape.

    Args:
        left: left image.
        right: right image.
        where: what the message names (a dataset sample, an argument).
        channels: required channel count, or ``None`` for 1 or 3.
        detail: appended to the size-mismatch message (e.g. the two file names).
    """
    allowed = (1, 3) if channels is None else (channels,)
    if not isinstance(left, Tensor) or left.dim() != 3 or left.shape[0] not in allowed:
        shape = tuple(left.shape) if isinstance(left, Tensor) else type(left).__name__
        want = f"({channels},H,W)" if channels is not None else "(C, H, W) with C in (1, 3)"
        raise InputError(f"{where}: left must be {want}, got {shape}")
    if not isinstance(right, Tensor) or right.shape != left.shape:
        shape = tuple(right.shape) if isinstance(right, Tensor) else type(right).__name__
        raise InputError(f"{where}: left {tuple(left.shape)} and right {shape} image sizes differ{detail}")


def check_mask(mask: Tensor, hw: tuple[int, int], where: str, key: str) -> None:
    """``mask`` is an ``hw`` bool tensor."""
    if tuple(mask.shape) != tuple(hw) or mask.dtype != torch.bool:
        raise InputError(
            f"{where}: {key} must be a ({hw[0]},{hw[1]}) bool mask, got {mask.dtype} {tuple(mask.shape)}"
        )


def check_sample_shapes(sample: Mapping[str, Any], where: str, keys: Sequence[str] = ("disp", "disp_right")) -> None:
    """Ground-truth entries of a sample match its image size: ``(1, H, W)`` disparities, ``(H, W)`` bool masks.

    Args:
        sample: a :class:`~stereo_lightning.types.StereoSample`.
        where: what the message names.
        keys: the disparity keys to check (masks are ``valid`` and ``nonocc``).
    """
    hw = tuple(sample["left"].shape[1:])
    for key in keys:
        if key in sample and tuple(sample[key].shape) != (1, *hw):
            raise InputError(f"{where}: {key} must be (1,{hw[0]},{hw[1]}), got {tuple(sample[key].shape)}")
    for key in ("valid", "nonocc"):
        if key in sample:
            check_mask(sample[key], hw, where, key)
    if int(sample["max_disp"]) <= 0:
        raise InputError(f"{where}: max_disp must be positive, got {sample['max_disp']}")


# ------------------------------------------------------------------------------------------ files of the scenes
#: Roles of a record's files that are neither images nor ground truth (read when the dataset is scanned).
_OTHER_ROLES = ("calib",)


def is_image_role(role: str) -> bool:
    """Whether a record's file role is an input view (``left``, ``right``, ``<variant>:left``, ...)."""
    return role in ("left", "right") or role.endswith((":left", ":right"))


def _reason(error: Exception, path: Path) -> str:
    text = str(error)
    for prefix in (f"{path}: ", f"{path.resolve()}: "):
        if text.startswith(prefix):
            return text[len(prefix):]
    return text


def scene_problems(scene: str, files: Mapping[str, Path], ground_truth: bool = True) -> list[str]:
    """What is wrong with the files of one scene, without decoding the images where the format allows.

    Every file must exist and have a readable header (:func:`~stereo_lightning.io.image_size`); the views must have
    the size of ``left``, and so must the ground truth (checked only with ``ground_truth``).

    Args:
        scene: the scene id, for the messages.
        files: role -> path (``left``, ``right``, ``disp``, ``mask``, ...).
        ground_truth: also check the ground-truth files (the roles that are neither views nor ``calib``).

    Returns:
        One line per problem, ``scene 'id': <role> <path>: <reason>``; empty when the scene is fine.
    """
    from stereo_lightning.io import image_size

    problems: list[str] = []
    sizes: dict[str, tuple[int, int]] = {}
    for role, path in files.items():
        path = Path(path)
        image = is_image_role(role)
        if not image and (role in _OTHER_ROLES or not ground_truth):
            if role in _OTHER_ROLES and not path.is_file():
                problems.append(f"scene {scene!r}: {role} {path}: not found")
            continue
        if not path.is_file():
            problems.append(f"scene {scene!r}: {role} {path}: " + ("not a file" if path.exists() else "not found"))
            continue
        try:
            sizes[role] = image_size(path)
        except (ValueError, OSError) as err:
            problems.append(f"scene {scene!r}: {role} {path}: {_reason(err, path)}")
    reference = sizes.get("left")
    if reference is not None:
        for role, size in sizes.items():
            if role != "left" and size != reference:
                what = "a rectified pair needs equal sizes" if is_image_role(role) else "the ground truth must match"
                problems.append(f"scene {scene!r}: {role} {files[role]} is {size[0]}x{size[1]} but left "
                                f"{files['left']} is {reference[0]}x{reference[1]} (H x W); {what}")
    return problems


def validate_scenes(scenes: Iterable[tuple[str, Mapping[str, Path], bool]], where: str, limit: int = 10) -> None:
    """Check the files of every scene (:func:`scene_problems`) and raise one error listing the bad ones.

    Args:
        scenes: ``(scene id, files, check the ground truth)`` per scene.
        where: what the message names first (the data module and its source).
        limit: at most this many problems are listed, then their count.

    Raises:
        MissingFileError: when every problem is a missing file.
        InputError: otherwise, listing each problem (``scene 'id': <role> <path>: <reason>``).
    """
    problems: list[str] = []
    bad: set[str] = set()
    total = 0
    for scene, files, ground_truth in scenes:
        total += 1
        found = scene_problems(scene, files, ground_truth)
        if found:
            bad.add(scene)
            problems.extend(found)
    if not problems:
        return
    shown = problems[:limit]
    more = f"\n  ... and {len(problems) - limit} more" if len(problems) > limit else ""
    scenes_word = "scene has" if len(bad) == 1 else "scenes have"
    message = (f"{where}: {len(bad)} of {total} {scenes_word} bad input files (nothing was run):\n  "
               + "\n  ".join(shown) + more)
    missing = all(line.endswith(": not found") for line in problems)
    raise (MissingFileError if missing else InputError)(message)


def validate_dataset(dataset: Any, *, ground_truth: bool, where: str | None = None, limit: int = 10) -> None:
    """Check the files of every scene of a dataset before any is read (:func:`validate_scenes`).

    Args:
        dataset: a :class:`~stereo_lightning.data.datasets.StereoDataset` (its records' files; the ground truth
            also of the scenes whose ``max_disp`` comes from it when the dataset serves images only) or an
            :class:`~stereo_lightning.data.datamodules.pairs.ImagePairDataset` (``left`` / ``right``); other
            datasets (generated ones) are not checked.
        ground_truth: check the ground-truth files too (``test`` / ``validate``; not ``predict``).
        where: what the message names first (default: the dataset).
        limit: at most this many problems are listed.

    Raises:
        InputError: listing each bad scene with the file and what is wrong (:class:`MissingFileError` when all
            are missing files).
    """
    records = getattr(dataset, "records", None)
    if records is None:
        return
    for_max_disp = getattr(dataset, "needs_ground_truth_for_max_disp", None)
    scenes = []
    for record in records:
        files = getattr(record, "files", None)
        if files is None:
            files = {"left": record.left, "right": record.right}
        needs_gt = ground_truth or (for_max_disp is not None and for_max_disp(record))
        scenes.append((str(record.id), files, needs_gt))
    validate_scenes(scenes, where or repr(dataset), limit)
