"""A training progress bar whose total is what will run: the time budget, or the steps the run will take."""

from __future__ import annotations

from typing import Any

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import Timer, TQDMProgressBar
from typing_extensions import override

__all__ = ["BudgetProgressBar"]


class BudgetProgressBar(TQDMProgressBar):
    """Lightning's tqdm bars, with a training bar over what the ``fit`` will really run.

    Lightning's training bar counts the batches of the epoch (``156/6049``), whatever stops the run first, so a run
    stopped by ``max_time`` after a few minutes shows a bar a few per cent along with an hour "remaining". Here:

    * with a time budget (``--trainer.max_time``): one bar over the budget for the whole ``fit``, in seconds of
      training time (as Lightning's :class:`~lightning.pytorch.callbacks.Timer` counts them, validation included;
      a resumed run starts where the budget was), with the epoch and the global step in front of the metrics:
      ``Epoch 0:  46%|████▌     | 124/270 s, step=156, train/loss=0.41``;
    * otherwise a bar per epoch over the batches it will run: the epoch's batches (``limit_train_batches``), or
      fewer when ``max_steps`` ends the run inside it.

    Validation, test and prediction bars are Lightning's. The Lightning verbs use this bar in place of Lightning's
    default one (:class:`~stereo_lightning.lightning_cli.StereoLightningCLI`); ``--trainer.enable_progress_bar
    false`` turns it off as usual.
    """

    TIME_FORMAT = "{l_bar}{bar}| {n_fmt}/{total_fmt} s{postfix}"

    def __init__(self, refresh_rate: int = 1, process_position: int = 0, leave: bool = False) -> None:
        super().__init__(refresh_rate=refresh_rate, process_position=process_position, leave=leave)
        #: the total of the training bar: seconds of the budget, or batches of the current epoch.
        self.train_total: int | None = None
        self._budget: float | None = None

    @staticmethod
    def time_budget(trainer: Trainer) -> tuple[float, float] | None:
        """``(budget, elapsed)`` in seconds of the fit's ``max_time`` (its Timer callback), or ``None``."""
        for callback in getattr(trainer, "callbacks", []):
            if isinstance(callback, Timer):
                remaining = callback.time_remaining()
                if remaining is not None:
                    elapsed = callback.time_elapsed()
                    return remaining + elapsed, elapsed
        return None

    def epoch_batches(self, trainer: Trainer) -> int | float:
        """The training batches this epoch will run: the epoch's, or fewer where ``max_steps`` ends the run."""
        batches: int | float = trainer.num_training_batches
        if trainer.max_steps is not None and trainer.max_steps > 0:
            remaining = (trainer.max_steps - trainer.global_step) * trainer.accumulate_grad_batches
            batches = min(batches, max(remaining, 0))
        return batches

    @override
    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Open the training bar; with a time budget, over the budget."""
        super().on_train_start(trainer, pl_module)
        budget = self.time_budget(trainer)
        self._budget = None if budget is None else budget[0]
        if budget is not None:
            self.train_total = round(budget[0])
            bar = self.train_progress_bar
            bar.bar_format = self.TIME_FORMAT
            bar.reset(total=self.train_total)
            bar.n = min(int(budget[1]), self.train_total)

    @override
    def on_train_epoch_start(self, trainer: Trainer, *args: Any) -> None:
        """Per epoch: the batches it will run; with a time budget, the same bar goes on with a new epoch number."""
        if self._budget is None:
            super().on_train_epoch_start(trainer, *args)
            total = self.epoch_batches(trainer)
            self.train_total = None if total == float("inf") else int(total)
            self.train_progress_bar.total = self.train_total
            return
        self.train_progress_bar.set_description(f"Epoch {trainer.current_epoch}")

    @override
    def on_train_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """As Lightning's, with the step in front of the metrics over a time budget."""
        super().on_train_epoch_end(trainer, pl_module)
        if self._budget is not None and not self.train_progress_bar.disable:
            self.train_progress_bar.set_postfix({"step": trainer.global_step, **self.get_metrics(trainer, pl_module)})

    @override
    def on_train_batch_end(self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        """Move the bar: batches of the epoch, or seconds of the budget."""
        if self._budget is None:
            super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)
            return
        budget = self.time_budget(trainer)
        bar = self.train_progress_bar
        if budget is None or not self.is_enabled or bar.disable:
            return
        seconds = min(int(budget[1]), bar.total)
        if seconds != bar.n or (batch_idx + 1) % self.refresh_rate == 0:
            bar.n = seconds
            bar.set_postfix({"step": trainer.global_step, **self.get_metrics(trainer, pl_module)})
