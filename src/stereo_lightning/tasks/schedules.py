"""Learning-rate schedules that follow the training budget: ``max_steps``, ``max_time`` or ``max_epochs``.

A schedule by epochs (``MultiStepLR(milestones=[11])``) never reaches its milestone when ``max_time`` stops the run
first, and the kept weights are those of the noisy high learning rate. :class:`BudgetSchedule` instead reads the
progress of the run, a number in ``[0, 1]``, once per optimizer step:

* ``max_steps`` (the trainer's, or the schedule's own): ``global step / max_steps``;
* ``max_time`` (the trainer's :class:`~lightning.pytorch.callbacks.Timer`): elapsed training time / ``max_time``,
  validation included (what the timer counts);
* ``max_epochs``: ``global step / (max_epochs × batches per epoch)``;

the largest of those the run has (the budget that ends it first), and sets ``lr = base_lr × factor(progress)``:
``cosine`` (``final + (1 - final) × (1 + cos(π p)) / 2``, from 1 to ``final_factor``) or ``step`` (1, then
``final_factor`` from ``step_at``, 75 % by default). ``warmup`` ramps linearly from 0 over the first fraction.

Any task derived from :class:`~stereo_lightning.tasks.base.StereoTask` takes it as its ``lr_scheduler``; the task
steps it every optimizer step and binds it to its trainer (:meth:`BudgetSchedule.bind`)::

    lr_scheduler:
      class_path: stereo_lightning.tasks.schedules.BudgetSchedule
      init_args: {kind: cosine, final_factor: 0.01}
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, Literal

from lightning.pytorch import Trainer
from lightning.pytorch.callbacks import Timer
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LRScheduler
from typing_extensions import override

from stereo_lightning.errors import InputError

__all__ = ["BudgetSchedule", "ScheduleKind", "trainer_progress"]

ScheduleKind = Literal["cosine", "step"]


def trainer_progress(trainer: Trainer, max_steps: int | None = None) -> float | None:
    """Progress of ``trainer``'s run in ``[0, 1]`` by its tightest budget (``None``: the run has no budget).

    Args:
        trainer: the running trainer.
        max_steps: a step budget of its own (else the trainer's ``max_steps`` when set).
    """
    fractions: list[float] = []
    step = int(trainer.global_step)
    steps = max_steps if max_steps is not None else (trainer.max_steps if trainer.max_steps and trainer.max_steps > 0
                                                     else None)
    if steps:
        fractions.append(step / steps)
    for callback in trainer.callbacks:  # type: ignore[attr-defined]  # a list of callbacks
        if isinstance(callback, Timer):
            elapsed = callback.time_elapsed("train")
            remaining = callback.time_remaining("train")
            if remaining is not None and elapsed + remaining > 0:
                fractions.append(elapsed / (elapsed + remaining))
    epochs = trainer.max_epochs
    batches = trainer.num_training_batches
    if epochs is not None and epochs > 0 and isinstance(batches, (int, float)) and math.isfinite(batches) \
            and batches > 0:
        accumulate = max(1, int(getattr(trainer, "accumulate_grad_batches", 1)))
        fractions.append(step / max(1.0, epochs * batches / accumulate))
    return min(1.0, max(fractions)) if fractions else None


class BudgetSchedule(LRScheduler):
    """Cosine or step decay over the run's budget (see the module docstring), stepped every optimizer step.

    Args:
        optimizer: the optimizer.
        kind: ``"cosine"`` (default) or ``"step"``.
        final_factor: the learning-rate factor at the end (cosine) or after the step.
        step_at: progress of the step (``kind="step"``).
        warmup: fraction of the budget over which the factor ramps linearly from 0 (default 0: none).
        max_steps: a step budget of the schedule's own (default: the trainer's budgets).
        max_time: a time budget in seconds of the schedule's own, counted from the first step (default: the
            trainer's ``max_time``).

    Raises:
        InputError: bad options.
    """

    #: The task steps it every optimizer step (``"interval": "step"``).
    interval = "step"

    def __init__(self, optimizer: Optimizer, kind: ScheduleKind = "cosine", final_factor: float = 0.01,
                 step_at: float = 0.75, warmup: float = 0.0, max_steps: int | None = None,
                 max_time: float | None = None) -> None:
        if kind not in ("cosine", "step"):
            raise InputError(f"BudgetSchedule: kind must be 'cosine' or 'step', got {kind!r}")
        for name, value in (("final_factor", final_factor), ("step_at", step_at), ("warmup", warmup)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise InputError(f"BudgetSchedule: {name} must be a number in [0, 1], got {value!r}")
        if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
            raise InputError(f"BudgetSchedule: max_steps must be None or a positive int, got {max_steps!r}")
        if max_time is not None and (isinstance(max_time, bool) or not isinstance(max_time, (int, float))
                                     or not max_time > 0):
            raise InputError(f"BudgetSchedule: max_time must be None or a positive number of seconds, got "
                             f"{max_time!r}")
        self.kind: ScheduleKind = kind
        self.final_factor, self.step_at, self.warmup = float(final_factor), float(step_at), float(warmup)
        self.max_steps, self.max_time = max_steps, None if max_time is None else float(max_time)
        self.progress = 0.0
        self._progress_fn: Callable[[], float | None] | None = None
        self._started: float | None = None
        super().__init__(optimizer)

    def bind(self, trainer: Trainer) -> None:
        """Read the progress from ``trainer`` from now on (its budgets and the schedule's own)."""
        self._progress_fn = lambda: trainer_progress(trainer, self.max_steps)

    def factor(self, progress: float) -> float:
        """The learning-rate factor at ``progress`` in ``[0, 1]``."""
        p = min(1.0, max(0.0, progress))
        ramp = min(1.0, p / self.warmup) if self.warmup > 0 else 1.0
        if self.kind == "step":
            return ramp * (self.final_factor if p >= self.step_at else 1.0)
        return ramp * (self.final_factor + (1.0 - self.final_factor) * 0.5 * (1.0 + math.cos(math.pi * p)))

    def _current_progress(self) -> float:
        fractions: list[float] = []
        bound = self._progress_fn() if self._progress_fn is not None else None
        if bound is not None:
            fractions.append(bound)
        elif self.max_steps is not None:
            fractions.append(self.last_epoch / self.max_steps)
        if self.max_time is not None:
            now = time.monotonic()
            if self._started is None:
                self._started = now
            fractions.append((now - self._started) / self.max_time)
        return min(1.0, max(fractions)) if fractions else 0.0

    @override
    def get_lr(self) -> list[float]:  # type: ignore[override]  # torch's stubs differ between versions
        """``base_lr × factor(progress)`` for every parameter group."""
        self.progress = self._current_progress()
        scale = self.factor(self.progress)
        return [float(base) * scale for base in self.base_lrs]

    @override
    def state_dict(self) -> dict[str, Any]:
        """The scheduler state without the bound trainer."""
        return {k: v for k, v in self.__dict__.items() if k not in ("optimizer", "_progress_fn")}

    @override
    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the binding to the trainer is kept)."""
        self.__dict__.update({k: v for k, v in state_dict.items() if k != "_progress_fn"})
