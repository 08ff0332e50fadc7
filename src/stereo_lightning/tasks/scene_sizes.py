"""The size and disparity range of every pair of a data source, from the image headers, before the first pair runs.

The pair data modules check the files of every scene when they are set up (existence, readable headers, equal
view sizes); what a method accepts is the method's rule. :func:`scene_sizes` gives each pair's left image, its size
on disk, the size the method runs at (after ``crop_bottom`` / ``downscale``) and its ``max_disp`` where it is known
without reading the ground truth; :func:`check_scenes` raises one line naming the first pair a method refuses.
:class:`~stereo_lightning.tasks.PipelineTask` (``test`` / ``validate`` / ``predict``) and the ``sgbm`` tool call
them before anything is computed or written.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stereo_lightning.errors import InputError
from stereo_lightning.io import image_size

__all__ = ["SceneSize", "check_scenes", "scene_max_disp", "scene_sizes"]


@dataclass(frozen=True)
class SceneSize:
    """One pair as a method sees it.

    Attributes:
        index: the pair's item index in the data source.
        id: the pair's id.
        left: its left image file.
        size: ``(H, W)`` of that file.
        run_size: ``(H, W)`` the method runs at (after ``crop_bottom`` and ``downscale``).
        downscale: 1, or 2 for half resolution.
        max_disp: the exclusive disparity bound at run resolution; ``None`` where only the ground truth gives it.
    """

    index: int
    id: str
    left: Path
    size: tuple[int, int]
    run_size: tuple[int, int]
    downscale: int = 1
    max_disp: int | None = None

    def describe(self) -> str:
        """``"<left> (pair '<id>') is HxW (H x W)"``, with the run size where it differs."""
        text = f"{self.left} (pair {self.id!r}) is {self.size[0]}x{self.size[1]} (H x W"
        if self.run_size != self.size:
            text += f"; {self.run_size[0]}x{self.run_size[1]} as run"
        return text + ")"


def scene_sizes(pairs: Any) -> list[SceneSize] | None:
    """The :class:`SceneSize` of every pair of a pair data module's ``pairs`` (or of a dataset with records).

    The sizes come from the image headers (:func:`~stereo_lightning.io.image_size`); nothing is decoded.

    Args:
        pairs: ``PairDataModule.pairs`` (a dataset with ``base``, ``max_disp``, ``crop_bottom``, ``downscale``), or
            a dataset with ``records`` (:class:`~stereo_lightning.data.datasets.StereoDataset`,
            :class:`~stereo_lightning.data.ImagePairDataset`).

    Returns:
        One entry per pair in item order; ``None`` for a source without file records (generated data).
    """
    base = getattr(pairs, "base", pairs)
    records = getattr(base, "records", None)
    if records is None:
        return None
    prepared = base is not pairs
    override = getattr(pairs, "max_disp", None) if prepared else None
    crop = getattr(pairs, "crop_bottom", None) if prepared else None
    downscale = int(getattr(pairs, "downscale", 1) or 1) if prepared else 1
    images_only = getattr(base, "images_max_disp", None) if not getattr(base, "reads_ground_truth", True) else None
    out = []
    for index, record in enumerate(records):
        files = getattr(record, "files", None)
        fallback = None if files is not None else getattr(base, "max_disp", None)  # ImagePairDataset's bound
        left = Path(files["left"] if files is not None else record.left)
        height, width = image_size(left)
        run = (min(height, int(crop)) if crop else height, width)
        if downscale == 2:
            run = (run[0] // 2, run[1] // 2)
        max_disp = next((int(v) for v in (override, images_only, getattr(record, "max_disp", None), fallback)
                         if v is not None), None)
        if max_disp is not None and downscale == 2:
            max_disp = math.ceil(max_disp / 2)
        out.append(SceneSize(index, str(record.id), left, (height, width), run, downscale, max_disp))
    return out


def scene_max_disp(pairs: Any, scene: SceneSize) -> int:
    """The pair's ``max_disp`` at run resolution: :attr:`SceneSize.max_disp`, else read from its sample."""
    if scene.max_disp is not None:
        return scene.max_disp
    return int(pairs[scene.index]["max_disp"])


def check_scenes(scenes: Sequence[SceneSize], problem: Callable[[SceneSize], str | None], owner: str) -> None:
    """Raise one line for the first pair ``problem`` refuses (with the count of the others), before any work.

    Args:
        scenes: the pairs (:func:`scene_sizes`).
        problem: what is wrong with a pair, naming it (e.g. from :meth:`SceneSize.describe`), or ``None``.
        owner: the method named first in the message.

    Raises:
        InputError: ``"<owner>: <problem> (and 2 more pairs); nothing was run"``.
    """
    refused = [(scene, text) for scene in scenes if (text := problem(scene)) is not None]
    if not refused:
        return
    text = refused[0][1]
    more = f" (and {len(refused) - 1} more {'pair' if len(refused) == 2 else 'pairs'})" if len(refused) > 1 else ""
    raise InputError(f"{owner}: {text}{more}; nothing was run")
