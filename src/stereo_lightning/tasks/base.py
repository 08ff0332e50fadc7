"""Shared base of the project's LightningModules: hyper-parameters, per-stage metrics, masks, rows and images.

A task derived from :class:`StereoTask`

* calls :meth:`StereoTask.save_plain_hyperparameters` in its ``__init__``: the arguments that are plain data are
  saved (under ``stereo-lightning fit`` the injected network / loss are plain ``class_path`` dicts too, so
  ``load_from_checkpoint(path)`` rebuilds them; objects passed by hand are left out and passed again on load);
* declares its metrics once with :meth:`StereoTask.configure_metrics`; they are cloned per stage (``val/``,
  ``test/``) and per mask (``_all``, ``_noc``) with :meth:`torchmetrics.MetricCollection.clone`;
* scores on the masks named :data:`MASKS` (``all``: every ground-truth pixel, the batch's ``valid``; ``noc``:
  the non-occluded ones, the batch's ``nonocc``); the old spellings ``valid`` / ``nonocc`` are accepted;
* hands pictures to :class:`~stereo_lightning.callbacks.LogDisparityImages` through
  :meth:`StereoTask.keep_image_example` (tasks draw nothing themselves);
* may append one dict per scored pair to :attr:`StereoTask.pair_rows` (reset at every epoch start);
* trains, when it does, with its injected factories :attr:`StereoTask.optimizer_factory` and
  :attr:`StereoTask.scheduler_factory` (:meth:`StereoTask.configure_optimizers`: the scheduler steps once per
  epoch, or once per optimizer step when it says ``interval = "step"``, as
  :class:`~stereo_lightning.tasks.schedules.BudgetSchedule`, which is also bound to the trainer to follow its
  ``max_steps`` / ``max_time``); :meth:`StereoTask.optimizer_parameters` says which parameters, in which groups.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Literal, cast

from lightning.pytorch import LightningModule
from lightning.pytorch.cli import LRSchedulerCallable, OptimizerCallable
from torch import Tensor, nn
from torchmetrics import Metric, MetricCollection
from typing_extensions import override

from stereo_lightning.argtypes import plain_hyperparameters
from stereo_lightning.checks import check_choice, check_positive_int
from stereo_lightning.metrics import BadPixelRate, D1Error, Density

__all__ = ["MASKS", "MASK_ALIASES", "MaskName", "StereoTask", "batch_mask", "pair_id", "resolve_mask"]

MaskName = Literal["all", "noc"]
#: Mask names of every score: ``all`` (every ground-truth pixel) and ``noc`` (non-occluded pixels).
MASKS: tuple[MaskName, MaskName] = ("all", "noc")
#: Old spellings of the masks, accepted everywhere a mask is named.
MASK_ALIASES: dict[str, MaskName] = {"valid": "all", "nonocc": "noc"}
_BATCH_KEYS: dict[str, str] = {"all": "valid", "noc": "nonocc"}
#: Stages whose metrics :meth:`StereoTask.configure_metrics` builds.
SCORED_STAGES: tuple[str, ...] = ("val", "test")
_RATES = (BadPixelRate, D1Error, Density)


def resolve_mask(name: str, fn: str) -> MaskName:
    """``"all"`` / ``"noc"`` (or the old ``"valid"`` / ``"nonocc"``) -> the mask name.

    Raises:
        ValueError: any other name.
    """
    check_choice(name, (*MASKS, *MASK_ALIASES), "mask", fn)
    return MASK_ALIASES[name] if name in MASK_ALIASES else cast(MaskName, name)


def batch_mask(batch: Mapping[str, Any], mask: MaskName, prefix: str = "") -> Tensor:
    """The batch's tensor of ``mask``: ``valid`` for ``all``, ``nonocc`` for ``noc`` (``prefix``: e.g. ``full_``)."""
    return batch[f"{prefix}{_BATCH_KEYS[mask]}"]


def pair_id(batch: Mapping[str, Any]) -> str:
    """Id of the first pair of a batch (``"pair"`` when the batch has none)."""
    ids = batch.get("id", "pair")
    return str(ids[0]) if isinstance(ids, (list, tuple)) else str(ids)


def _is_plain(value: Any) -> bool:
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    if isinstance(value, (list, tuple)):
        return all(_is_plain(v) for v in value)
    if isinstance(value, Mapping):
        return all(isinstance(k, str) and _is_plain(v) for k, v in value.items())
    return False


class StereoTask(LightningModule):
    """Base of the tasks: see the module docstring.

    Args:
        num_logged_images: pairs per validation / test epoch (the first ones, a fixed set) kept for
            :class:`~stereo_lightning.callbacks.LogDisparityImages`.
    """

    #: The optimizer factory of a task that trains (its ``optimizer`` argument); ``None``: the task does not train.
    optimizer_factory: OptimizerCallable | None = None
    #: The learning-rate scheduler factory (its ``lr_scheduler`` argument), stepped once per epoch.
    scheduler_factory: LRSchedulerCallable | None = None

    def __init__(self, num_logged_images: int = 0) -> None:
        super().__init__()
        self.num_logged_images = check_positive_int(num_logged_images, "num_logged_images", type(self).__name__)
        #: Pictures of the current epoch for the image callback: dicts with ``id``, ``disp`` ``(1, H, W)``,
        #: ``target`` ``(1, H, W)``, ``mask`` ``(H, W)``, ``max_disp`` and optionally ``left`` ``(C, H, W)``.
        self.image_examples: list[dict[str, Any]] = []
        #: Per-pair rows of the current validation / test epoch.
        self.pair_rows: list[dict[str, Any]] = []
        self.metrics = nn.ModuleDict()

    @property
    def patch_size(self) -> int:
        """The side of the patches the task's network trains on: its ``network.patch_size``.

        A matching network's receptive field (9 for a 4-layer MC-CNN, 11 for 5 scaling layers), the GDN's 9×9
        window. ``stereo-lightning`` links it to the data module's ``patch_size`` argument
        (:meth:`~stereo_lightning.lightning_cli.StereoLightningCLI.add_arguments_to_parser`).

        Raises:
            AttributeError: the task has no network with a patch size, so that ``hasattr(task, "patch_size")`` is
                false and the link is skipped.
        """
        size = getattr(getattr(self, "network", None), "patch_size", None)
        if size is None:
            raise AttributeError(f"{type(self).__name__}: no network with a patch_size")
        return int(size)

    # ------------------------------------------------------------------ hyper-parameters
    def save_plain_hyperparameters(self, ignore: Sequence[str] = ()) -> None:
        """Save the caller's ``__init__`` arguments that are plain data (numbers, strings, lists, dicts).

        Under ``stereo-lightning fit`` / ``test`` the injected objects arrive as their ``class_path`` configuration,
        which is plain data and is kept (so ``load_from_checkpoint`` rebuilds them without arguments); objects
        passed from Python are left out (a checkpoint stays loadable with ``weights_only=True``) and must be passed
        again to ``load_from_checkpoint``.

        Args:
            ignore: more argument names to leave out.
        """
        current = inspect.currentframe()
        frame = current.f_back if current is not None else None
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*is an instance of `nn.Module`.*")
            self.save_hyperparameters(ignore=list(ignore), frame=frame, logger=False)
        objects = [k for k, v in self.hparams.items() if not _is_plain(v)]
        # Saved again without the objects, so that the initial hyper-parameters (logged, checkpointed) hold none.
        self.remove_ignored_hparams(objects)
        self.save_hyperparameters(ignore=[*ignore, *objects], frame=frame)
        plain_hyperparameters(self)  # command-line numbers are int / float subclasses

    # ------------------------------------------------------------------ metrics
    def configure_metrics(self, metrics: Mapping[str, Metric], masks: Sequence[MaskName | None] = (None,),
                          stages: Sequence[str] = SCORED_STAGES) -> None:
        """Build the metric collections: one template, cloned per stage and mask.

        Logged names are ``<stage>/<name>`` (one mask, ``None``) or ``<stage>/<name>_<mask>``.

        Args:
            metrics: name -> metric (the template; its updates take ``pred``, ``target``, ``valid``).
            masks: the masks scored (``None``: a single unnamed mask).
            stages: the stages scored.
        """
        template = MetricCollection(dict(metrics), compute_groups=False)
        self.metrics = nn.ModuleDict({
            self._metrics_key(stage, mask): template.clone(prefix=f"{stage}/",
                                                           postfix=None if mask is None else f"_{mask}")
            for stage in stages for mask in masks
        })

    @staticmethod
    def _metrics_key(stage: str, mask: str | None) -> str:
        return stage if mask is None else f"{stage}_{mask}"

    def stage_metrics(self, stage: str, mask: MaskName | None = None) -> MetricCollection:
        """The metric collection of ``stage`` (``"val"`` or ``"test"``) and ``mask``."""
        return self.metrics[self._metrics_key(stage, mask)]  # type: ignore[return-value]

    def update_metrics(self, stage: str, pred: Tensor, target: Tensor, valid: Tensor,
                       mask: MaskName | None = None) -> None:
        """Update the collection of ``stage`` / ``mask`` with one batch."""
        self.stage_metrics(stage, mask).update(pred=pred, target=target, valid=valid)

    def log_stage_metrics(self, stage: str, prog_bar: Sequence[str] = ()) -> dict[str, float]:
        """Compute, log (rates in percent, EPE in pixels) and reset every collection of ``stage``.

        Args:
            stage: ``"val"`` or ``"test"``.
            prog_bar: logged names also shown on the progress bar.

        Returns:
            The logged values.
        """
        logged: dict[str, float] = {}
        for key, collection in self.metrics.items():
            if key != stage and not key.startswith(f"{stage}_"):
                continue
            assert isinstance(collection, MetricCollection)
            values = collection.compute()
            for (name, value), metric in zip(values.items(), collection.values(), strict=True):
                scaled = 100.0 * value if isinstance(metric, _RATES) else value
                self.log(name, scaled, prog_bar=name in prog_bar, sync_dist=True)
                logged[name] = float(scaled)
            collection.reset()
        return logged

    # ------------------------------------------------------------------ images and rows
    def keep_image_example(self, example: dict[str, Any]) -> None:
        """Keep one picture for :class:`~stereo_lightning.callbacks.LogDisparityImages` (the first pairs only).

        Args:
            example: ``id``, ``disp`` ``(1, H, W)``, ``target`` ``(1, H, W)``, ``mask`` ``(H, W)``, ``max_disp``
                and optionally ``left`` ``(C, H, W)`` (tensors are moved to the CPU here).
        """
        if len(self.image_examples) >= self.num_logged_images:
            return
        self.image_examples.append({k: v.detach().float().cpu() if isinstance(v, Tensor) and v.is_floating_point()
                                    else v.detach().cpu() if isinstance(v, Tensor) else v
                                    for k, v in example.items()})

    def _start_epoch(self) -> None:
        self.image_examples = []
        self.pair_rows = []

    @override
    def on_validation_epoch_start(self) -> None:
        """Forget the previous epoch's pictures and rows."""
        self._start_epoch()

    @override
    def on_test_epoch_start(self) -> None:
        """Forget the previous epoch's pictures and rows."""
        self._start_epoch()

    # ------------------------------------------------------------------ optimisation
    def optimizer_parameters(self) -> Any:
        """What the optimizer updates: every parameter (a task may return parameter groups instead)."""
        return self.parameters()

    @override
    def configure_optimizers(self) -> Any:
        """The injected optimizer over :meth:`optimizer_parameters` and its scheduler (none: no training).

        The scheduler steps per epoch, or per optimizer step when it has ``interval = "step"``; one with a ``bind``
        method (:class:`~stereo_lightning.tasks.schedules.BudgetSchedule`) is bound to the trainer first.
        """
        if self.optimizer_factory is None:
            return None
        optimizer = self.optimizer_factory(self.optimizer_parameters())
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer)
        bind = getattr(scheduler, "bind", None)
        if callable(bind) and self._trainer is not None:  # a budget schedule reads the trainer's progress
            bind(self.trainer)
        interval = getattr(scheduler, "interval", "epoch")
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": interval}}
