"""Python API: disparity, confidence, left-right classes, depth and points of a rectified pair in three lines.

>>> import stereo_lightning                                                          # doctest: +SKIP
>>> matcher = stereo_lightning.StereoMatcher.from_pretrained("mccnn_fast_mb")        # doctest: +SKIP
>>> result = matcher(left, right, max_disp=128)                                      # doctest: +SKIP
>>> result.disparity.shape, result.confidence.dtype, result.timings["total"]         # doctest: +SKIP
((375, 450), dtype('float32'), 1.93)

:class:`StereoMatcher` runs the objects of ``stereo-lightning predict``: a
:class:`~stereo_lightning.tasks.PipelineTask` built from the same configuration (the default of ``predict``
without ``--config``, a predict config file, or a checkpoint), the images prepared as the pair data module prepares
a file (:func:`~stereo_lightning.io.images.unit_image`, the module's channels, bottom crop and downscaling), and the
task's own ``predict_step``; so a pair gives the disparity ``predict`` writes, bit for bit. A pair over the memory
budget is refused before anything large is allocated, with the estimate and the budget in the message.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset, default_collate

from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.io.calib import Calibration, read_calibration
from stereo_lightning.io.depth import depth_from_disparity, points_from_disparity, write_ply
from stereo_lightning.io.images import unit_image

__all__ = ["StereoMatcher", "StereoResult"]

_FN = "StereoMatcher"
#: ``confidence_measure`` of :class:`StereoMatcher`: the selector's (a GDN's) or a classic measure's.
CONFIDENCE_MEASURES = ("auto", "gdn", "pkrn", "lrd", "msm", "cur", "nem")


@dataclass
class StereoResult:
    """What :class:`StereoMatcher` gives for one pair, at the size of the images.

    Attributes:
        disparity: ``(H, W)`` float32 left disparity in pixels, ``inf`` where there is none (as ``<id>.pfm``).
        confidence: ``(H, W)`` float32, higher = surer (the GDN's sigmoid, else the classic measure named by
            :attr:`confidence_measure`); ``None`` when the matcher is asked for none.
        valid: ``(H, W)`` int8 classes of the left-right check: 0 correct, 1 mismatch, 2 occlusion, -1 not
            predicted; ``None`` when the pipeline runs no check.
        timings: seconds per stage (``prepare``, ``cost_volume``, ``sgm``, ..., ``total``).
        max_disp: the exclusive disparity bound the pair ran with (at the size of the images).
        confidence_measure: ``"selector"``, the classic measure's name, or ``None``.
        calibration: the pair's calibration, when given (used by :meth:`depth` and :meth:`points`).
        image: the left image as float32 ``(H, W, C)`` in ``[0, 1]`` (the colours of :meth:`points`).
    """

    disparity: np.ndarray
    confidence: np.ndarray | None
    valid: np.ndarray | None
    timings: dict[str, float]
    max_disp: int
    confidence_measure: str | None = None
    calibration: Calibration | None = None
    image: np.ndarray | None = field(default=None, repr=False)

    def _calibration(self, calib: Calibration | str | Path | None) -> Calibration:
        chosen = _as_calibration(calib) if calib is not None else self.calibration
        if chosen is None:
            raise InputError(f"{_FN}: depth and points need a calibration: pass calib= (a Calibration or a "
                             "calib.txt / KITTI calib file) to the matcher call or to this method")
        return chosen

    def depth(self, calib: Calibration | str | Path | None = None) -> np.ndarray:
        """Depth in metres, ``baseline * focal / (d + doffs)``; ``inf`` where there is none.

        Example:
            >>> result = StereoResult(np.array([[30.0, np.inf]], np.float32), None, None, {}, 64)
            >>> result.depth(Calibration(focal=935.0, baseline=0.16, doffs=50.0))
            array([[1.87,  inf]], dtype=float32)

        Args:
            calib: the calibration (default: the one given to the matcher).
        """
        return depth_from_disparity(self.disparity, self._calibration(calib))

    def points(self, calib: Calibration | str | Path | None = None,
               max_depth: float | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """The ``(N, 3)`` float32 points in metres (left camera frame) and their ``(N, 3)`` uint8 colours.

        See :func:`~stereo_lightning.io.depth.points_from_disparity`; the colours come from the left image.
        """
        return points_from_disparity(self.disparity, self._calibration(calib), self.image, max_depth=max_depth)

    def save_ply(self, path: str | Path, calib: Calibration | str | Path | None = None,
                 max_depth: float | None = None) -> Path:
        """Write the coloured point cloud as a binary PLY (needs ``plyfile``)."""
        points, colors = self.points(calib, max_depth)
        return write_ply(path, points, colors)

    def semi_dense(self, density: float) -> np.ndarray:
        """The disparity at the most confident ``density`` share of the pixels, ``inf`` elsewhere.

        Example:
            >>> result = StereoResult(np.array([[1.0, 2.0, 3.0, 4.0]], np.float32),
            ...                       np.array([[0.1, 0.9, 0.5, 0.7]], np.float32), None, {}, 8)
            >>> result.semi_dense(0.5)
            array([[inf,  2., inf,  4.]], dtype=float32)
        """
        from stereo_lightning.metrics.prediction import most_confident

        if self.confidence is None:
            raise InputError(f"{_FN}: a semi-dense map needs a confidence; build the matcher with a confidence "
                             "measure (confidence_measure='auto')")
        keep = most_confident(torch.from_numpy(self.confidence), density,
                              torch.from_numpy(np.isfinite(self.disparity))).numpy()
        return np.where(keep, self.disparity, np.float32(np.inf)).astype(np.float32)


class _OnePair(Dataset[dict[str, Any]]):
    """One in-memory pair as an image-pair dataset item (``id``, ``left``, ``right``, ``max_disp``)."""

    def __init__(self, item: dict[str, Any]) -> None:
        self.item = item

    @property
    def ids(self) -> list[str]:
        return [str(self.item["id"])]

    def __len__(self) -> int:
        return 1

    def __getitem__(self, index: int) -> dict[str, Any]:
        return dict(self.item)


def _as_calibration(calib: Calibration | str | Path) -> Calibration:
    if isinstance(calib, Calibration):
        return calib
    if isinstance(calib, (str, Path)):
        return read_calibration(calib)
    raise InputError(f"{_FN}: calib must be a Calibration or the path of a calibration file, got "
                     f"{type(calib).__name__}")


def _pixels(image: Any, name: str) -> np.ndarray:
    """A user image as ``(H, W, C)`` float32 in ``[0, 1]`` (numpy channels last; tensors channels first or last)."""
    what = f"{_FN}: {name}"
    if isinstance(image, Tensor):
        array = image.detach().cpu()
        if array.dim() == 4:
            if array.shape[0] != 1:
                raise InputError(f"{what}: a (B, C, H, W) tensor must hold one image, got {tuple(array.shape)}")
            array = array[0]
        if array.dim() == 3 and array.shape[0] in (1, 3) and array.shape[-1] not in (1, 3):
            array = array.permute(1, 2, 0)
        pixels = array.numpy()
    elif isinstance(image, np.ndarray):
        pixels = image
    else:
        raise InputError(f"{what}: expected a numpy array or a torch tensor, got {type(image).__name__}")
    if pixels.ndim not in (2, 3) or min(pixels.shape[:2], default=0) == 0:
        raise InputError(f"{what}: expected an (H, W) or (H, W, C) image, got shape {tuple(pixels.shape)}")
    return unit_image(pixels, what)


def _instantiate_model(model: Mapping[str, Any]) -> Any:
    """The task of a config's ``model`` section, built as ``stereo-lightning`` builds it (jsonargparse)."""
    from jsonargparse import ArgumentParser
    from lightning.pytorch import LightningModule

    parser = ArgumentParser(exit_on_error=False)
    parser.add_subclass_arguments(LightningModule, "model", required=True)
    config = parser.parse_object({"model": dict(model)})
    return parser.instantiate_classes(config).model


class StereoMatcher:
    """A matching network and its post-processing, called on rectified pairs from Python.

    Build one with :meth:`from_pretrained`, :meth:`from_checkpoint` or :meth:`from_config`; call it on a pair::

        >>> import numpy as np
        >>> from stereo_lightning.postprocess import StereoPipeline
        >>> from stereo_lightning.tasks import PipelineTask
        >>> from stereo_lightning.models import MCCNNFast
        >>> _ = torch.manual_seed(0)
        >>> task = PipelineTask(network=MCCNNFast(in_channels=1, num_layers=2, num_features=8),
        ...                     pipeline=StereoPipeline.preset("kitti2015_fast"))
        >>> matcher = StereoMatcher(task)
        >>> left = np.random.default_rng(0).integers(0, 256, (24, 40, 3), dtype=np.uint8)
        >>> result = matcher(left, np.roll(left, -3, axis=1), max_disp=8)
        >>> result.disparity.shape, result.disparity.dtype, result.valid.dtype
        ((24, 40), dtype('float32'), dtype('int8'))

    Inputs: numpy arrays ``(H, W)`` or ``(H, W, C)`` (RGB), torch tensors ``(C, H, W)``, ``(1, C, H, W)``,
    ``(H, W)`` or ``(H, W, C)``, with ``C`` 1 or 3; uint8, uint16 or float in ``[0, 1]``; on any device (they
    are prepared on the CPU, as a file is, and the network runs on :attr:`device`).

    Args:
        task: a :class:`~stereo_lightning.tasks.PipelineTask`.
        device: where the network runs (``"cpu"``, ``"cuda"``, ``"cuda:1"``; default: the task's).
        channels: image channels of the prepared pair (the data module's ``channels``: 3, or 1 for gray).
        crop_bottom: keep only the bottom rows (the data module's ``crop_bottom``; KITTI configs: 350).
        downscale: 1, or 2 to run at half resolution (the data module's ``downscale``).
        confidence_measure: ``"auto"`` (the selector's, a GDN's, else PKRN), ``"gdn"`` (the selector's only; none
            with winner-takes-all), or a classic measure (``"pkrn"``, ``"lrd"``, ``"msm"``, ``"cur"``, ``"nem"``),
            as ``predict --confidence_measure``; ``None``: no confidence beyond the selector's.
    """

    def __init__(self, task: Any, device: str | torch.device | None = None, *, channels: int = 3,
                 crop_bottom: int | None = None, downscale: int = 1, confidence_measure: str | None = "auto") -> None:
        from stereo_lightning.tasks.pipeline import PipelineTask

        if not isinstance(task, PipelineTask):
            raise InputError(f"{_FN}: expected a PipelineTask (a matching network and its post-processing), got "
                             f"{type(task).__name__}")
        if channels not in (1, 3):
            raise InputError(f"{_FN}: channels must be 1 or 3, got {channels!r}")
        if downscale not in (1, 2):
            raise InputError(f"{_FN}: downscale must be 1 or 2, got {downscale!r}")
        if crop_bottom is not None and not (isinstance(crop_bottom, int) and crop_bottom > 0):
            raise InputError(f"{_FN}: crop_bottom must be a positive integer or None, got {crop_bottom!r}")
        if confidence_measure is not None and confidence_measure not in CONFIDENCE_MEASURES:
            raise InputError(f"{_FN}: confidence_measure must be one of {list(CONFIDENCE_MEASURES)} or None, got "
                             f"{confidence_measure!r}")
        self.task = task.eval()
        if device is not None:
            try:
                self.task.to(torch.device(device))
            except (RuntimeError, AssertionError) as err:
                raise InputError(f"{_FN}: device {str(device)!r} is not usable here ({err})") from None
        self.channels = int(channels)
        self.crop_bottom = crop_bottom
        self.downscale = int(downscale)
        self.confidence_measure = confidence_measure
        self.task.confidence_measure = None if confidence_measure in (None, "gdn") else confidence_measure

    # ------------------------------------------------------------------------------------------------ building
    @classmethod
    def from_pretrained(cls, name: str = "sl_fast_mb", device: str | torch.device | None = None,
                        **options: Any) -> StereoMatcher:
        """Pretrained weights with the Middlebury post-processing: ``predict``'s default without a config.

        ``"sl_fast_mb"`` (the default: the CNES fast weights fine-tuned on real pairs, shipped in the package) is
        exactly ``stereo-lightning predict`` without ``--config``
        (:func:`~stereo_lightning.lightning_cli.predict_default_config`); ``"mccnn_fast_mb"`` the same on the CNES
        fast weights and ``"mccnn_acrt_mb"`` on the accurate network with the ``middlebury_accurate`` preset. The
        two CNES names need the ``mccnn`` package (``pip install --no-deps mccnn==1.4.1``).

        Args:
            name: ``"sl_fast_mb"``, ``"mccnn_fast_mb"`` or ``"mccnn_acrt_mb"``.
            device: where the network runs.
            **options: :class:`StereoMatcher` options (``confidence_measure``, ...).
        """
        from stereo_lightning.lightning_cli import predict_default_config
        from stereo_lightning.models.loading import PRETRAINED_NAMES
        from stereo_lightning.postprocess.presets import preset_parameters

        if name not in PRETRAINED_NAMES:
            raise InputError(f"{_FN}.from_pretrained: unknown name {name!r}; expected one of {list(PRETRAINED_NAMES)}")
        config = predict_default_config()
        model = config["model"]
        model["init_args"]["pretrained"] = name
        if name == "mccnn_acrt_mb":
            model["init_args"]["pipeline"]["init_args"] = preset_parameters("middlebury_accurate", "ours")
        return cls._from_sections(model, config["data"], device, options)

    @classmethod
    def from_config(cls, path: str | Path, device: str | torch.device | None = None,
                    **options: Any) -> StereoMatcher:
        """The task and data preparation of a predict config (e.g. ``configs/mb_mccnn_fast.yaml``).

        The ``model`` section is built as the command line builds it; the ``data`` section gives the channels,
        ``crop_bottom`` and ``downscale`` of the prepared pair (its source is not used).
        """
        import yaml  # type: ignore[import-untyped]

        file = Path(path)
        if not file.is_file():
            raise MissingFileError(f"{_FN}.from_config: config {file} not found")
        try:
            config = yaml.safe_load(file.read_text(encoding="utf-8"))
        except yaml.YAMLError as err:
            raise InputError(f"{_FN}.from_config: {file} is not valid YAML ({err})") from None
        if not isinstance(config, dict) or not isinstance(config.get("model"), dict):
            raise InputError(f"{_FN}.from_config: {file} has no model section (a predict config has model: "
                             "{class_path: stereo_lightning.tasks.PipelineTask, init_args: ...})")
        return cls._from_sections(config["model"], config.get("data") or {}, device, options)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device | None = None, *,
                        pipeline: Any = None, gdn_checkpoint: str | Path | None = None, network: Any = None,
                        **options: Any) -> StereoMatcher:
        """A trained ``MatchingCostTask`` checkpoint with a post-processing.

        Args:
            path: the ``.ckpt`` file (its network and weights, as ``--model.checkpoint``).
            device: where the network runs.
            pipeline: a :class:`~stereo_lightning.postprocess.StereoPipeline`, a preset name
                (``"middlebury_fast"``, ``"kitti2015_fast"``, ...), or ``None`` for the Middlebury fast preset of
                ``predict``.
            gdn_checkpoint: a ``GDNTask`` checkpoint whose network selects the disparities (and gives confidences).
            network: the architecture, for a checkpoint that does not record it (a ``stereo-lightning fit``
                checkpoint does); its weights are replaced by the checkpoint's.
            **options: :class:`StereoMatcher` options.
        """
        from stereo_lightning.postprocess import StereoPipeline
        from stereo_lightning.tasks.pipeline import PipelineTask

        file = Path(path)
        if not file.is_file():
            raise MissingFileError(f"{_FN}.from_checkpoint: checkpoint {file} not found")
        chosen = pipeline if pipeline is not None else "middlebury_fast"
        if isinstance(chosen, str):
            chosen = StereoPipeline.preset(chosen)
        task = PipelineTask(network=network, checkpoint=str(file), pipeline=chosen,
                            gdn_checkpoint=None if gdn_checkpoint is None else str(gdn_checkpoint))
        return cls(task, device, **options)

    @classmethod
    def _from_sections(cls, model: Mapping[str, Any], data: Mapping[str, Any], device: str | torch.device | None,
                       options: dict[str, Any]) -> StereoMatcher:
        data_args = dict(data.get("init_args") or {}) if isinstance(data, Mapping) else {}
        prepared: dict[str, Any] = {"channels": int(data_args.get("channels") or 3),
                                    "crop_bottom": data_args.get("crop_bottom"),
                                    "downscale": int(data_args.get("downscale") or 1)}
        prepared.update(options)
        return cls(_instantiate_model(model), device, **prepared)

    @property
    def device(self) -> torch.device:
        """Where the network runs."""
        return next(self.task.network.parameters()).device

    # ------------------------------------------------------------------------------------------------ running
    def prepare(self, left: Any, right: Any, max_disp: int, pair_id: str = "pair") -> dict[str, Any]:
        """The one-pair batch ``predict`` would give the task for these images (public for tests and tools).

        Raises:
            InputError: a bad image (type, shape, sample type, range), views of different sizes, a bad ``max_disp``.
        """
        from stereo_lightning.data.datamodules.pairs import _PreparedPairs
        from stereo_lightning.data.datasets.base import image_to_tensor

        if isinstance(max_disp, bool) or not isinstance(max_disp, (int, np.integer)) or int(max_disp) < 1:
            raise InputError(f"{_FN}: max_disp must be a positive integer (the exclusive disparity bound), got "
                             f"{max_disp!r}")
        views = [image_to_tensor(_pixels(image, name), self.channels, what=f"{_FN}: {name}")
                 for image, name in ((left, "left"), (right, "right"))]
        if views[0].shape != views[1].shape:
            raise InputError(f"{_FN}: left is {tuple(views[0].shape[1:])} but right is {tuple(views[1].shape[1:])} "
                             "(H, W); a rectified pair needs equal sizes")
        item = {"id": pair_id, "left": views[0], "right": views[1], "max_disp": int(max_disp)}
        sample = _PreparedPairs(_OnePair(item), None, self.crop_bottom, self.downscale)[0]
        return dict(default_collate([sample]))

    def __call__(self, left: Any, right: Any, max_disp: int, *,
                 calib: Calibration | str | Path | None = None) -> StereoResult:
        """Disparity, confidence and left-right classes of one rectified pair.

        Args:
            left: the left image (see the class docstring for the accepted forms).
            right: the right image, the same size.
            max_disp: exclusive disparity bound at the size of the images.
            calib: the pair's calibration (a :class:`~stereo_lightning.io.calib.Calibration` or a calibration
                file), kept for :meth:`StereoResult.depth` / :meth:`StereoResult.points`.

        Raises:
            InputError: bad images or ``max_disp``; a pair too small for the network's patch; a pair over the
                memory budget (:class:`~stereo_lightning.postprocess.memory.MemoryBudgetError`, with the
                estimate); ``max_disp`` beyond a Global Disparity Network's range.
        """
        start = time.perf_counter()
        calibration = None if calib is None else _as_calibration(calib)
        batch = self.prepare(left, right, max_disp)
        prepared = time.perf_counter() - start
        device = self.device
        moved = {k: v.to(device) if isinstance(v, Tensor) else v for k, v in batch.items()}
        with torch.inference_mode():
            out = self.task.predict_step(moved, 0)
        if self.confidence_measure == "gdn" and out["confidence"] is None:
            raise InputError(f"{_FN}(confidence_measure='gdn'): the selector gives no confidence (only a Global "
                             "Disparity Network does); choose a classic measure (pkrn, lrd, ...) or 'auto'")
        disp = out["disp"].numpy().reshape(out["disp"].shape[-2:])
        holes = ~np.isfinite(disp) | (disp < 0)
        conf = out["confidence"]
        labels = out.get("labels")
        timings = {"prepare": prepared, **{k: float(v) for k, v in out["timings"].items()}}
        timings["total"] = time.perf_counter() - start
        return StereoResult(
            disparity=np.where(holes, np.float32(np.inf), disp).astype(np.float32),
            confidence=None if conf is None else conf.numpy().reshape(disp.shape).astype(np.float32),
            valid=None if labels is None else labels.numpy().astype(np.int8),
            timings=timings,
            max_disp=int(out["max_disp"]),
            confidence_measure=out.get("confidence_measure"),
            calibration=calibration,
            image=_pixels(left, "left"),
        )

    def __repr__(self) -> str:
        network = type(self.task.network).__name__
        return (f"StereoMatcher({network} on {self.device}, channels={self.channels}, crop_bottom={self.crop_bottom}, "
                f"downscale={self.downscale}, confidence_measure={self.confidence_measure!r})")
