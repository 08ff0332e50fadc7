"""Writing predictions: disparity maps and what comes with them.

Disparity (PFM, colour PNG, KITTI PNG16), depth and point clouds, confidence, left-right classes, semi-dense maps,
and the benchmark submission layouts.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import BasePredictionWriter
from lightning.pytorch.utilities import rank_zero_info, rank_zero_warn
from torch import Tensor
from torch.utils.data import DataLoader, Dataset, Subset

from stereo_lightning.callbacks.pair_outputs import (
    LABEL_COLORS,
    confidence_files,
    depth_files,
    labels_picture,
    prediction_map,
)
from stereo_lightning.callbacks.run_record import (
    SCENE_SELECTION_KEYS,
    RunPlan,
    RunRecord,
    plain_value,
    plan_run,
    weights_fingerprint,
)
from stereo_lightning.errors import InputError, NotAFolderError
from stereo_lightning.files import atomic_paths, reported_write_errors
from stereo_lightning.io import write_image, write_kitti_disparity, write_pfm
from stereo_lightning.io.calib import Calibration, find_calibration, kitti_cameras, read_calibration
from stereo_lightning.viz import annotated_disparity

__all__ = ["CONFIDENCE_MEASURES", "LABEL_COLORS", "OUTPUT_FORMATS", "PREDICT_OUTPUT_OPTIONS", "DisparityWriter",
           "commit_files", "labels_picture", "parse_output_format", "plan_predict_run"]

#: The files ``output_format`` can ask for (see :class:`DisparityWriter`).
OUTPUT_FORMATS = ("pfm", "png", "png16", "depth", "ply")
#: ``confidence_measure`` values: the selector's (``gdn``), a classic measure, or ``auto``.
CONFIDENCE_MEASURES = ("auto", "gdn", "pkrn", "lrd", "msm", "cur", "nem")
#: The writer options that ``stereo-lightning predict`` takes on its command line (``--output_format ...``).
PREDICT_OUTPUT_OPTIONS = ("output_format", "write_confidence", "confidence_measure", "density", "calib", "focal",
                          "baseline", "doffs")


def parse_output_format(value: str | Sequence[str] | None) -> tuple[str, ...] | None:
    """``"pfm,png16,depth"`` (or a list) as a tuple of :data:`OUTPUT_FORMATS`; ``None`` stays ``None``.

    Example:
        >>> parse_output_format("pfm, ply")
        ('pfm', 'ply')
    """
    if value is None:
        return None
    items = value.split(",") if isinstance(value, str) else [str(v) for v in value]
    formats = tuple(dict.fromkeys(item.strip().lower() for item in items if item.strip()))
    unknown = [f for f in formats if f not in OUTPUT_FORMATS]
    if unknown or not formats:
        raise InputError(f"--output_format: expected a comma-separated list of {', '.join(OUTPUT_FORMATS)}, got "
                         f"{value!r}")
    return formats


Layout = Literal["plain", "kitti2012", "kitti2015", "middlebury"]
_LAYOUTS = ("plain", "kitti2012", "kitti2015", "middlebury")
_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def commit_files(files: Sequence[tuple[Path, Callable[[Path], Any]]]) -> list[Path]:
    """Write several files all-or-nothing (as far as the file system allows).

    Every writer first writes a hidden temporary file next to its target; only when all of them succeeded are the
    temporary files renamed over the targets with :func:`os.replace` (:func:`~stereo_lightning.files.atomic_paths`).
    On any failure the temporary files are removed and the previous targets are left untouched.

    Args:
        files: ``(target, write)`` pairs; ``write(path)`` writes the content to ``path`` (a temporary name with the
            target's suffix, so format-by-suffix writers work).

    Returns:
        The targets written.
    """
    targets = [target for target, _ in files]
    with atomic_paths(targets, durable=False, hidden=True) as temporaries:
        for tmp, (target, write) in zip(temporaries, files, strict=True):
            with reported_write_errors(target, what="DisparityWriter"):
                write(tmp)
            if not tmp.is_file():
                raise RuntimeError(f"DisparityWriter: writing {target} produced no file")
    return targets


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
        <id>.png            colourised disparity (``colormap``, 0 .. max_disp), black = none; the map keeps the
                            image's pixel coordinates, the pair id and a colour bar of the range are below it
        <id>_disp16.png     KITTI uint16 PNG (value = floor(256 d), 0 = none)          if kitti_png
        <id>_conf.pfm       confidence, when the selector gives one                      if confidence
        <id>_cost.npy       left post-SGM cost volume (D, h, w) float16                  if cost_volume
        <id>_depth.pfm      depth in metres, float32, inf = none                         output_format depth
        <id>_depth.png      depth, uint16 PNG in millimetres, 0 = none                   output_format depth
        <id>.ply            coloured point cloud (binary PLY, metres)                    output_format ply
        <id>_conf.pfm       confidence (confidence_measure), float32, higher = surer     if write_confidence
        <id>_conf.png       the same stretched to 8-bit gray                             if write_confidence
        <id>_lr.png         left-right classes in colour with a legend                   if write_confidence
        <id>_lr8.png        the classes as uint8 codes: 0 correct, 1 mismatch,           if write_confidence
                            2 occlusion, 255 not predicted
        <id>_semi.pfm       the disparity at the most confident ``density`` of the       if density
                            pixels, inf elsewhere
        <id>_semi_disp16.png  the same as KITTI uint16 PNG, 0 elsewhere                  if density

    ``output_format`` (``"pfm,png16,depth,ply"``: several at once) replaces ``pfm`` / ``color`` / ``kitti_png``:
    ``pfm`` -> ``<id>.pfm``, ``png`` -> the colour ``<id>.png``, ``png16`` -> ``<id>_disp16.png``, ``depth`` and
    ``ply`` as above. Depth and points need the pair's calibration: ``calib`` (one file for every pair), else the
    file the dataset ships next to the left image (:func:`~stereo_lightning.io.calib.find_calibration`:
    Middlebury / ETH3D ``calib.txt``, KITTI ``calib`` / ``calib_cam_to_cam``), with ``focal`` / ``baseline`` /
    ``doffs`` given by hand replacing the file's values (or standing alone). A pair without a calibration is
    refused before the first pair runs.

    Submission layouts (the other files, when enabled, go to ``output_dir/extra/``)::

        kitti2012 / kitti2015:  disp_0/<frame>_10.png          KITTI uint16 PNG
        middlebury:             <Scene>/disp0<method_name>.pfm + <Scene>/time<method_name>.txt   (MiddEval3)

    All files of a pair are written to temporary names and renamed over the targets only once all of them were
    written (:func:`commit_files`), so a failure never leaves a partial file or a half-updated pair.

    Next to the files, ``output_dir/run.json`` records the run (:mod:`stereo_lightning.callbacks.run_record`): the
    configuration, the weights' hashes, and the files of every complete pair; it is rewritten atomically after each
    pair. A folder that holds predictions of another run (or predictions without a record) is refused before the
    first pair unless ``overwrite`` (the old prediction files are then deleted) or, for the same run, ``resume``
    (the pairs already complete are skipped). ``stereo-lightning predict`` checks the folder before it builds the
    network and hands the result to the writer (:attr:`plan`).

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
        overwrite: replace the predictions of another run in ``output_dir`` (they are deleted when the run starts).
        resume: skip the pairs already complete in ``output_dir`` from a run of the same configuration and weights.
        output_format: comma-separated :data:`OUTPUT_FORMATS` (replaces ``pfm``, ``color``, ``kitti_png``).
        write_confidence: write the confidence map and the left-right classes of every pair.
        confidence_measure: ``auto`` (the selector's, a GDN's, else PKRN), ``gdn`` (the selector's; refused
            without one), or a classic measure read from the left post-SGM volume: ``pkrn``, ``lrd``, ``msm``,
            ``cur``, ``nem`` (:mod:`~stereo_lightning.metrics.prediction`).
        density: also write the semi-dense map that keeps this share of the pixels, the most confident.
        calib: a calibration file used for every pair (Middlebury / ETH3D ``calib.txt`` or KITTI's).
        focal: focal length in pixels (replaces the calibration file's).
        baseline: baseline in metres (replaces the calibration file's).
        doffs: the principal points' x-difference in pixels (Middlebury; default the file's, else 0).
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
        overwrite: bool = False,
        resume: bool = False,
        output_format: str | list[str] | None = None,
        write_confidence: bool = False,
        confidence_measure: str = "auto",
        density: float | None = None,
        calib: str | None = None,
        focal: float | None = None,
        baseline: float | None = None,
        doffs: float | None = None,
    ) -> None:
        super().__init__(write_interval="batch")
        if overwrite and resume:
            raise InputError("DisparityWriter: overwrite and resume exclude each other")
        if layout not in _LAYOUTS:
            raise InputError(f"DisparityWriter: layout must be one of {_LAYOUTS}, got {layout!r}")
        if not re.fullmatch(r"[A-Za-z0-9_]+", method_name):
            raise InputError(f"DisparityWriter: method_name must hold letters, digits or '_' only, got {method_name!r}")
        self.output_dir = Path(output_dir)
        self.layout = layout
        self.pfm = bool(pfm)
        self.color = bool(color)
        self.kitti_png = bool(kitti_png)
        self.confidence = bool(confidence)
        self.cost_volume = bool(cost_volume)
        self.method_name = method_name
        self.colormap = colormap
        self.overwrite = bool(overwrite)
        self.resume = bool(resume)
        #: Paths written so far (all pairs of this run).
        self.written: list[Path] = []
        #: What this run does with ``output_dir`` (:func:`~stereo_lightning.callbacks.run_record.plan_run`); set by
        #: the command line before any work, else made in :meth:`setup` from the task's class, hyperparameters and
        #: weights.
        self.plan: RunPlan | None = None
        #: The run record being written (rank 0).
        self.record: RunRecord | None = None
        self._scenes: dict[str, list[Path]] = {}
        self._warned_no_confidence = False
        self._warned_no_labels = False
        self.depth = self.ply = False
        self.formats: tuple[str, ...] | None = None
        self.write_confidence = False
        self.confidence_measure = "auto"
        self.density: float | None = None
        self.calib: str | None = None
        self.focal: float | None = None
        self.baseline: float | None = None
        self.doffs: float | None = None
        self.apply_options({"output_format": output_format, "write_confidence": write_confidence,
                            "confidence_measure": confidence_measure, "density": density, "calib": calib,
                            "focal": focal, "baseline": baseline, "doffs": doffs})
        #: The calibration and left image file of every pair (:meth:`setup`, when depth or points are written).
        self.calibrations: dict[str, Calibration] = {}
        self.left_files: dict[str, Path] = {}

    def apply_options(self, options: Mapping[str, Any]) -> None:
        """Set the output options of :data:`PREDICT_OUTPUT_OPTIONS` (``None`` values are left as they are)."""
        options = {k: v for k, v in options.items() if v is not None}
        unknown = sorted(set(options) - set(PREDICT_OUTPUT_OPTIONS))
        if unknown:
            raise InputError(f"DisparityWriter: unknown output option(s) {unknown}")
        if "output_format" in options:
            formats = parse_output_format(options["output_format"])
            assert formats is not None
            self.formats = formats
            self.pfm, self.color, self.kitti_png = "pfm" in formats, "png" in formats, "png16" in formats
            self.depth, self.ply = "depth" in formats, "ply" in formats
        if "write_confidence" in options:
            self.write_confidence = bool(options["write_confidence"])
        if "confidence_measure" in options:
            measure = str(options["confidence_measure"]).lower()
            if measure not in CONFIDENCE_MEASURES:
                raise InputError(f"--confidence_measure: expected one of {', '.join(CONFIDENCE_MEASURES)}, got "
                                 f"{options['confidence_measure']!r}")
            self.confidence_measure = measure
        if "density" in options:
            density = float(options["density"])
            if not 0.0 < density <= 1.0:
                raise InputError(f"--density: the share of pixels to keep must be in (0, 1], got {density}")
            self.density = density
        if "calib" in options:
            self.calib = str(options["calib"])
        for name in ("focal", "baseline", "doffs"):
            if name in options:
                value = float(options[name])
                if name != "doffs" and not value > 0:
                    raise InputError(f"--{name}: must be positive, got {options[name]!r}")
                setattr(self, name, value)

    @property
    def needs_calibration(self) -> bool:
        """Whether the files of a pair include depth or points."""
        return self.depth or self.ply

    @property
    def needs_confidence(self) -> bool:
        """Whether the files of a pair include a confidence map or a semi-dense map."""
        return self.write_confidence or self.density is not None

    def pair_calibration(self, pair_id: str, left: Path | None) -> Calibration:
        """The calibration of one pair: ``calib``, else the dataset's file next to ``left``, with the given values.

        Raises:
            InputError: none is found and ``focal`` / ``baseline`` are not both given (names the pair).
        """
        path = Path(self.calib) if self.calib is not None else (find_calibration(left) if left is not None else None)
        if path is not None:
            return read_calibration(path, kitti_cameras(left) if left is not None else (2, 3)).with_overrides(
                self.focal, self.baseline, self.doffs)
        if self.focal is None or self.baseline is None:
            where = f" (no calib.txt or KITTI calib file next to {left})" if left is not None else ""
            raise InputError(f"DisparityWriter: pair {pair_id!r} has no calibration{where}: depth and point clouds "
                             "need --calib <file> or --focal <pixels> --baseline <metres> [--doffs <pixels>]")
        return Calibration(self.focal, self.baseline, self.doffs or 0.0, source="--focal/--baseline")

    def file_options(self) -> dict[str, Any]:
        """The options that decide which files a pair gets (part of the run's fingerprint)."""
        options: dict[str, Any] = {
            "layout": self.layout, "pfm": self.pfm, "color": self.color, "kitti_png": self.kitti_png,
            "confidence": self.confidence, "cost_volume": self.cost_volume, "method_name": self.method_name,
            "colormap": self.colormap}
        extra: dict[str, Any] = {"depth": self.depth, "ply": self.ply, "write_confidence": self.write_confidence,
                 "confidence_measure": self.confidence_measure if self.needs_confidence else None,
                 "density": self.density, "calib": self.calib, "focal": self.focal, "baseline": self.baseline,
                 "doffs": self.doffs}
        options.update({k: v for k, v in extra.items() if v not in (None, False)})  # default runs: as before
        return options

    def begin_run(self, method: dict[str, Any], config: dict[str, Any] | None = None,
                  command: str = "predict") -> RunPlan:
        """Plan the run (unless :attr:`plan` is set) and start its record; for use without a trainer (tools).

        Args:
            method: what decides the predictions (model, weights, data options); the file options are added.
            config: the configuration to record.
            command: the command named in the refusals (``sgbm``).

        Returns:
            The plan (its ``skip`` lists the scenes to leave out when resuming).
        """
        if self.plan is None:
            self.plan = plan_run(self.output_dir, {**method, "writer": self.file_options()}, config=config,
                                 overwrite=self.overwrite, resume=self.resume, what=command)
        self.record = self.plan.begin()
        return self.plan

    def end_run(self) -> None:
        """Mark the record finished."""
        if self.record is not None:
            self.record.finish()
        if self.plan is not None:
            self.plan.release()

    def teardown(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        """Release the output folder's lock, also after an error."""
        if stage == "predict" and self.plan is not None:
            self.plan.release()

    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        """Check ``output_dir`` before the first pair; when resuming, leave the complete pairs out of the data."""
        if stage != "predict":
            return
        if self.plan is None:
            from stereo_lightning.data.cost_patches import network_fingerprint

            model = {"class_path": f"{type(pl_module).__module__}.{type(pl_module).__qualname__}",
                     "hparams": dict(pl_module.hparams)}
            method = {"model": model, "weights": {"state_dict": network_fingerprint(pl_module)},
                      "precision": str(trainer.precision), "writer": self.file_options()}
            self.plan = plan_run(self.output_dir, method, overwrite=self.overwrite, resume=self.resume)
        skip = self.plan.skip
        datamodule = getattr(trainer, "datamodule", None)
        self.resolve_pairs(getattr(datamodule, "pairs", None))
        if skip and datamodule is not None:
            original = datamodule.predict_dataloader

            def predict_dataloader() -> Any:
                return _without_scenes(original(), skip, self.output_dir)

            datamodule.predict_dataloader = predict_dataloader

    def resolve_pairs(self, pairs: Any) -> None:
        """Find the left image and, when depth or points are written, the calibration of every pair, before any runs.

        Args:
            pairs: a pair data module's ``pairs`` (``None`` or a source without file records: only ``--calib`` /
                ``--focal`` / ``--baseline`` can calibrate its pairs, checked pair by pair).

        Raises:
            InputError: a pair without a calibration (:meth:`pair_calibration`), before anything is written.
        """
        base = getattr(pairs, "base", pairs)  # a pair data module's prepared pairs wrap the dataset
        records = getattr(base, "records", None) or []
        self.left_files = {}
        for record in records:  # the records of a StereoDataset (files) or an ImagePairDataset (left)
            files = getattr(record, "files", None)
            left = files.get("left") if isinstance(files, Mapping) else getattr(record, "left", None)
            if left is not None:
                self.left_files[str(record.id)] = Path(left)
        if self.needs_calibration:
            self.calibrations = {pair: self.pair_calibration(pair, left) for pair, left in self.left_files.items()}

    def on_predict_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Start the run record (deleting a replaced run's files); ask the task for cost volumes if needed."""
        if self.plan is not None and trainer.is_global_zero:
            self.record = self.plan.begin()
        trainer.strategy.barrier("disparity_writer_begin")  # no rank writes before the old files are gone
        if self.cost_volume:
            if not hasattr(pl_module, "return_cost_volume"):
                raise TypeError(f"DisparityWriter(cost_volume=True): {type(pl_module).__name__} cannot return cost "
                                "volumes (use PipelineTask)")
            # nn.Module.__setattr__ is annotated for tensors and modules only; this is a plain flag.
            pl_module.return_cost_volume = True  # type: ignore[assignment]
        if self.needs_confidence:
            if not hasattr(pl_module, "confidence_measure"):
                raise TypeError(f"DisparityWriter(write_confidence / density): {type(pl_module).__name__} gives no "
                                "confidence maps (use PipelineTask)")
            measure = None if self.confidence_measure == "gdn" else self.confidence_measure
            pl_module.confidence_measure = measure  # type: ignore[assignment]

    def files_for(self, prediction: dict[str, Any],
                  image: np.ndarray | None = None) -> list[tuple[Path, Callable[[Path], Any]]]:
        """The ``(target, writer)`` list of one prediction (see the class docstring).

        Args:
            prediction: a :meth:`~stereo_lightning.tasks.PipelineTask.predict_step` dict.
            image: the left image ``(H, W, C)`` in ``[0, 1]`` that colours the point cloud (default: read from the
                pair's file; gray points where neither is at hand).
        """
        pair_id = str(prediction["id"])
        if not _SAFE.match(pair_id) or ".." in pair_id:
            raise InputError(f"DisparityWriter: pair id {pair_id!r} is not a safe file name")
        disp = prediction_map(prediction["disp"], "disp", pair_id)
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
            picture = annotated_disparity(disp, max_disp=max_disp, colormap=self.colormap, title=pair_id)
            files.append((extra / f"{pair_id}.png", lambda p: write_image(p, picture)))
        if self.kitti_png and self.layout not in ("kitti2012", "kitti2015"):
            files.append((extra / f"{pair_id}_disp16.png",
                          lambda p: write_kitti_disparity(p, np.where(holes, 0.0, disp), ~holes)))
        conf = prediction.get("confidence")
        if self.confidence and conf is None and not self._warned_no_confidence:
            self._warned_no_confidence = True
            rank_zero_warn(f"DisparityWriter(confidence=True): pair {pair_id!r} has no confidence map (the selector "
                           "gives none, e.g. winner-takes-all); no <id>_conf.pfm is written")
        if self.confidence and conf is not None and not self.write_confidence:
            conf_map = np.nan_to_num(prediction_map(conf, "confidence", pair_id), nan=0.0).astype(np.float32)
            files.append((extra / f"{pair_id}_conf.pfm", lambda p: write_pfm(p, conf_map)))
        files.extend(confidence_files(self, prediction, disp, holes, extra / pair_id))
        if self.needs_calibration:
            files.extend(depth_files(self, pair_id, disp, extra / pair_id, image))
        volume = prediction.get("cost_volume")
        if self.cost_volume:
            if volume is None:
                raise ValueError(f"DisparityWriter: prediction of pair {pair_id!r} has no cost_volume")
            array = (volume.numpy() if isinstance(volume, Tensor) else np.asarray(volume)).astype(np.float16)
            files.append((extra / f"{pair_id}_cost.npy", _save_npy(array)))
        return files

    def write_prediction(self, prediction: dict[str, Any], image: np.ndarray | None = None) -> list[Path]:
        """Write the files of one prediction (all or nothing), then record them; returns their paths."""
        written = commit_files(self.files_for(prediction, image))
        self.written.extend(written)
        self._scenes[str(prediction["id"])] = written
        if self.record is not None:
            self.record.add(str(prediction["id"]), written)
        return written

    def on_predict_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Collect the pairs of every rank into the record and mark it finished."""
        scenes: list[dict[str, list[Path]]] = [self._scenes]
        if trainer.world_size > 1:
            import torch.distributed as dist

            if dist.is_available() and dist.is_initialized():
                gathered: list[Any] = [None] * trainer.world_size
                dist.all_gather_object(gathered, self._scenes)
                scenes = [g for g in gathered if g]
        if self.record is not None:
            for part in scenes:
                for scene_id, files in part.items():
                    self.record.scenes[scene_id] = sorted(str(Path(f).relative_to(self.output_dir)) for f in files)
            self.record.finish()
        if self.plan is not None:
            self.plan.release()
        self.plan, self._scenes = None, {}  # a later predict call plans again (the folder then holds this run)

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


def _without_scenes(loader: DataLoader[Any], skip: set[str], folder: Path) -> DataLoader[Any]:
    """``loader`` without the items whose id is in ``skip`` (ids from ``dataset.ids`` or, failing that, the items)."""
    dataset: Dataset[Any] = loader.dataset
    ids = getattr(dataset, "ids", None)
    if ids is None:
        ids = [dataset[i]["id"] for i in range(len(dataset))]  # type: ignore[arg-type]
    keep = [i for i, scene in enumerate(ids) if str(scene) not in skip]
    rank_zero_info(f"DisparityWriter: resuming in {folder}: {len(ids) - len(keep)} of {len(ids)} pairs are complete, "
                   f"{len(keep)} to run")
    return DataLoader(Subset(dataset, keep), batch_size=loader.batch_size, num_workers=loader.num_workers,
                      collate_fn=loader.collate_fn, pin_memory=loader.pin_memory)


def _writer_options(init_args: Mapping[str, Any], given: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The file options of a configured writer with the command line's output options (``given``) applied.

    The output options left at their defaults are not part of the result, so the fingerprint of a run that writes
    only disparities is what it was before they existed.
    """
    import inspect

    defaults = {name: p.default for name, p in inspect.signature(DisparityWriter.__init__).parameters.items()
                if p.default is not inspect.Parameter.empty and name not in ("overwrite", "resume")}
    options = dict(defaults)
    options.update({k: v for k, v in init_args.items() if k in options})
    options.update({k: v for k, v in (given or {}).items() if k in options and v is not None})
    return {k: v for k, v in options.items() if k not in PREDICT_OUTPUT_OPTIONS or v != defaults[k]}


def plan_predict_run(config: Any) -> RunPlan | None:
    """The :class:`RunPlan` of a ``predict`` configuration (the CLI's, before any class is instantiated).

    The output folder is ``output_dir``, else the ``output_dir`` of a configured ``DisparityWriter``; the method is
    the model configuration, the data configuration without :data:`SCENE_SELECTION_KEYS`, the weights' hashes
    (:func:`weights_fingerprint`), the trainer's precision and the writer's file options.

    Args:
        config: the ``predict`` namespace (or a dict of it).

    Returns:
        The plan, ``None`` when nothing is written.

    Raises:
        NotAFolderError: the output folder is a file (a :class:`NotADirectoryError`).
        OutputDirError: see :func:`plan_run`.
    """
    cfg: dict[str, Any] = plain_value(config.as_dict() if hasattr(config, "as_dict") else dict(config))
    trainer = cfg.get("trainer") or {}
    callbacks = trainer.get("callbacks") or []
    callbacks = [callbacks] if isinstance(callbacks, Mapping) else list(callbacks)
    writer: dict[str, Any] | None = next(
        (dict(cb.get("init_args") or {}) for cb in callbacks
         if isinstance(cb, Mapping) and str(cb.get("class_path", "")).endswith("DisparityWriter")), None)
    folder = cfg.get("output_dir") or (writer or {}).get("output_dir")
    if not folder:
        return None
    if Path(folder).exists() and not Path(folder).is_dir():
        raise NotAFolderError(f"--output_dir {folder} is a file, not a folder")
    data = dict(cfg.get("data") or {})
    if isinstance(data.get("init_args"), Mapping):
        data["init_args"] = {k: v for k, v in data["init_args"].items() if k not in SCENE_SELECTION_KEYS}
    method = {"model": cfg.get("model"), "data": data, "weights": weights_fingerprint(cfg.get("model"),
                                                                                     cfg.get("ckpt_path")),
              "precision": str(trainer.get("precision")),
              "writer": _writer_options(writer or {}, {k: cfg.get(k) for k in PREDICT_OUTPUT_OPTIONS})}
    overwrite = bool(cfg.get("overwrite") or (writer or {}).get("overwrite"))
    resume = bool(cfg.get("resume") or (writer or {}).get("resume"))
    return plan_run(folder, method, config=cfg, overwrite=overwrite, resume=resume)
