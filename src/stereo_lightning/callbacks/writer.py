"""Writing predicted disparity maps: PFM, colour PNG, KITTI PNG16 and benchmark submission layouts."""

from __future__ import annotations

import os
import re
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import BasePredictionWriter
from lightning.pytorch.utilities import rank_zero_warn
from torch import Tensor

from stereo_lightning.io import write_image, write_kitti_disparity, write_pfm
from stereo_lightning.viz import colorize_disparity

__all__ = ["DisparityWriter", "commit_files"]

Layout = Literal["plain", "kitti2012", "kitti2015", "middlebury"]
_LAYOUTS = ("plain", "kitti2012", "kitti2015", "middlebury")
_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def commit_files(files: Sequence[tuple[Path, Callable[[Path], Any]]]) -> list[Path]:
    """Write several files all-or-nothing (as far as the file system allows).

    Every writer first writes a hidden temporary file next to its target; only when all of them succeeded are the
    temporary files renamed over the targets with :func:`os.replace`. On any failure the temporary files are
    removed and the previous targets are left untouched.

    Args:
        files: ``(target, write)`` pairs; ``write(path)`` writes the content to ``path`` (a temporary name with the
            target's suffix, so format-by-suffix writers work).

    Returns:
        The targets written.
    """
    staged: list[tuple[Path, Path]] = []
    current: Path | None = None
    try:
        for target, write in files:
            target.parent.mkdir(parents=True, exist_ok=True)
            current = target.parent / f".{target.stem}.{uuid.uuid4().hex[:12]}.partial{target.suffix}"
            write(current)
            if not current.is_file():
                raise RuntimeError(f"DisparityWriter: writing {target} produced no file")
            staged.append((current, target))
            current = None
        mode = 0o666 & ~_umask()
        for tmp, _ in staged:
            os.chmod(tmp, mode)  # temporary files are private (0600); outputs get the usual permissions
        for tmp, target in staged:
            os.replace(tmp, target)
    except BaseException:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        if current is not None:
            current.unlink(missing_ok=True)
        raise
    return [target for _, target in staged]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _save_npy(array: np.ndarray) -> Callable[[Path], Any]:
    def write(path: Path) -> None:
        with open(path, "wb") as fh:
            np.save(fh, array)
            fh.flush()
            os.fsync(fh.fileno())

    return write


def _save_text(text: str) -> Callable[[Path], Any]:
    def write(path: Path) -> None:
        path.write_text(text, encoding="utf-8")

    return write


class DisparityWriter(BasePredictionWriter):
    """Write every predicted pair as it comes (``write_interval="batch"``).

    ``layout="plain"`` writes into ``output_dir``::

        <id>.pfm            left disparity, float32, standard little-endian PFM (rows bottom-up), inf = none
        <id>.png            colourised disparity (``colormap``, 0 .. max_disp), black = none
        <id>_disp16.png     KITTI uint16 PNG (value = floor(256 d), 0 = none)          if kitti_png
        <id>_conf.pfm       confidence, when the selector gives one                      if confidence
        <id>_cost.npy       left post-SGM cost volume (D, h, w) float16                  if cost_volume

    Submission layouts (the other files, when enabled, go to ``output_dir/extra/``)::

        kitti2012 / kitti2015:  disp_0/<frame>_10.png          KITTI uint16 PNG
        middlebury:             <Scene>/disp0<method_name>.pfm + <Scene>/time<method_name>.txt   (MiddEval3)

    All files of a pair are written to temporary names and renamed over the targets only once all of them were
    written (:func:`commit_files`), so a failure never leaves a partial file or a half-updated pair.

    Args:
        output_dir: destination folder.
        layout: ``plain``, ``kitti2012``, ``kitti2015`` or ``middlebury``.
        pfm: write ``<id>.pfm`` (plain layout / extras).
        color: write the colourised ``<id>.png``.
        kitti_png: write ``<id>_disp16.png`` (plain layout / extras).
        confidence: write ``<id>_conf.pfm`` when the prediction has a confidence (the selector's, e.g. the Global
            Disparity Network's sigmoid output, in ``[0, 1]``); a warning says so once when it has none
            (winner-takes-all).
        cost_volume: write ``<id>_cost.npy`` (asks the task for its left post-SGM volume; large).
        method_name: MiddEval3 method name (``disp0<name>.pfm``, ``time<name>.txt``), letters and digits.
        colormap: OpenCV colormap name of the colour image.
    """

    def __init__(
        self,
        output_dir: str,
        layout: Layout = "plain",
        pfm: bool = True,
        color: bool = True,
        kitti_png: bool = False,
        confidence: bool = False,
        cost_volume: bool = False,
        method_name: str = "StereoLightning",
        colormap: str = "jet",
    ) -> None:
        super().__init__(write_interval="batch")
        if layout not in _LAYOUTS:
            raise ValueError(f"DisparityWriter: layout must be one of {_LAYOUTS}, got {layout!r}")
        if not re.fullmatch(r"[A-Za-z0-9_]+", method_name):
            raise ValueError(f"DisparityWriter: method_name must hold letters, digits or '_' only, got {method_name!r}")
        self.output_dir = Path(output_dir)
        self.layout = layout
        self.pfm = bool(pfm)
        self.color = bool(color)
        self.kitti_png = bool(kitti_png)
        self.confidence = bool(confidence)
        self.cost_volume = bool(cost_volume)
        self.method_name = method_name
        self.colormap = colormap
        #: Paths written so far (all pairs of this run).
        self.written: list[Path] = []
        self._warned_no_confidence = False

    def on_predict_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Ask the task for cost volumes when they are to be saved."""
        if self.cost_volume:
            if not hasattr(pl_module, "return_cost_volume"):
                raise TypeError(f"DisparityWriter(cost_volume=True): {type(pl_module).__name__} cannot return cost "
                                "volumes (use PipelineTask)")
            # nn.Module.__setattr__ is annotated for tensors and modules only; this is a plain flag.
            pl_module.return_cost_volume = True  # type: ignore[assignment]

    def files_for(self, prediction: dict[str, Any]) -> list[tuple[Path, Callable[[Path], Any]]]:
        """The ``(target, writer)`` list of one prediction (see the class docstring)."""
        pair_id = str(prediction["id"])
        if not _SAFE.match(pair_id) or ".." in pair_id:
            raise ValueError(f"DisparityWriter: pair id {pair_id!r} is not a safe file name")
        disp = _map(prediction["disp"], "disp", pair_id)
        holes = ~np.isfinite(disp) | (disp < 0)
        pfm_disp = np.where(holes, np.float32(np.inf), disp).astype(np.float32)
        max_disp = float(prediction.get("max_disp") or (np.nanmax(disp) if (~holes).any() else 1.0))
        root = self.output_dir
        extra = root if self.layout == "plain" else root / "extra"
        files: list[tuple[Path, Callable[[Path], Any]]] = []
        if self.layout in ("kitti2012", "kitti2015"):
            frame = pair_id if pair_id.endswith("_10") else f"{pair_id}_10"
            files.append((root / "disp_0" / f"{frame}.png",
                          lambda p: write_kitti_disparity(p, np.where(holes, 0.0, disp), ~holes)))
        elif self.layout == "middlebury":
            seconds = float(prediction.get("seconds", 0.0))
            files.append((root / pair_id / f"disp0{self.method_name}.pfm", lambda p: write_pfm(p, pfm_disp)))
            files.append((root / pair_id / f"time{self.method_name}.txt", _save_text(f"{seconds:.2f}\n")))
        if self.pfm and self.layout != "middlebury":
            files.append((extra / f"{pair_id}.pfm", lambda p: write_pfm(p, pfm_disp)))
        if self.color:
            picture = colorize_disparity(disp, max_disp=max_disp, colormap=self.colormap)
            files.append((extra / f"{pair_id}.png", lambda p: write_image(p, picture)))
        if self.kitti_png and self.layout not in ("kitti2012", "kitti2015"):
            files.append((extra / f"{pair_id}_disp16.png",
                          lambda p: write_kitti_disparity(p, np.where(holes, 0.0, disp), ~holes)))
        conf = prediction.get("confidence")
        if self.confidence and conf is None and not self._warned_no_confidence:
            self._warned_no_confidence = True
            rank_zero_warn(f"DisparityWriter(confidence=True): pair {pair_id!r} has no confidence map (the selector "
                           "gives none, e.g. winner-takes-all); no <id>_conf.pfm is written")
        if self.confidence and conf is not None:
            conf_map = np.nan_to_num(_map(conf, "confidence", pair_id), nan=0.0).astype(np.float32)
            files.append((extra / f"{pair_id}_conf.pfm", lambda p: write_pfm(p, conf_map)))
        volume = prediction.get("cost_volume")
        if self.cost_volume:
            if volume is None:
                raise ValueError(f"DisparityWriter: prediction of pair {pair_id!r} has no cost_volume")
            array = (volume.numpy() if isinstance(volume, Tensor) else np.asarray(volume)).astype(np.float16)
            files.append((extra / f"{pair_id}_cost.npy", _save_npy(array)))
        return files

    def write_prediction(self, prediction: dict[str, Any]) -> list[Path]:
        """Write the files of one prediction (all or nothing); returns their paths."""
        written = commit_files(self.files_for(prediction))
        self.written.extend(written)
        return written

    def write_on_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        prediction: Any,
        batch_indices: Sequence[int] | None,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int,
    ) -> None:
        """Write the pair(s) of a batch, then drop their cost volumes so the predict loop does not keep them."""
        items = prediction if isinstance(prediction, (list, tuple)) else [prediction]
        for item in items:
            if not isinstance(item, dict) or "disp" not in item or "id" not in item:
                raise TypeError("DisparityWriter: predictions must be dicts with 'id' and 'disp' (PipelineTask)")
            self.write_prediction(item)
            item.pop("cost_volume", None)


def _map(value: Any, name: str, pair_id: str) -> np.ndarray:
    array = value.detach().float().cpu().numpy() if isinstance(value, Tensor) else np.asarray(value, np.float32)
    array = np.squeeze(array)
    if array.ndim != 2:
        raise ValueError(f"DisparityWriter: {name} of pair {pair_id!r} must be (H, W) or (1, H, W), got "
                         f"{np.shape(value)}")
    return array.astype(np.float32)
