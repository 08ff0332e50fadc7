"""``last.ckpt`` at the latest training step, whatever the monitored metric does."""

from __future__ import annotations

from pathlib import Path

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import ModelCheckpoint
from typing_extensions import override

__all__ = ["LastCheckpoint"]


class LastCheckpoint(ModelCheckpoint):
    """Keep ``last.ckpt`` at the latest step of a ``fit``: after every validation, every epoch and when training ends.

    Lightning's ``ModelCheckpoint(monitor=..., save_last=True)`` writes ``last.ckpt`` only when it saves a
    checkpoint, i.e. when the monitored value improves: after the best validation the last file stops moving and
    ``--ckpt_path last.ckpt`` silently goes back to that step. This callback monitors nothing and keeps no top-k
    files; it rewrites ``last.ckpt`` (in the same folder as the other checkpoints, ``<log dir>/checkpoints``) at the
    end of every validation during ``fit``, at the end of every training epoch, every ``every_n_train_steps``
    steps when given, and when training ends (``max_steps``, ``max_epochs``, ``max_time``, early stopping), so the
    file always holds the final weights. Put it next to a ``ModelCheckpoint(monitor=val/bad, ...)`` without
    ``save_last`` that keeps the best-on-validation files. A stop by SIGINT / SIGTERM writes the same file
    (:class:`~stereo_lightning.callbacks.StopOnSignal`).

    Args:
        dirpath: the folder (default: as ``ModelCheckpoint``, ``<log dir>/checkpoints``).
        every_n_train_steps: also rewrite it every that many training steps (``None``: only at the points above).
        save_weights_only: as ``ModelCheckpoint`` (the default keeps the optimizer state, for resuming).
        enable_version_counter: as ``ModelCheckpoint``: a folder that already holds another run's ``last.ckpt``
            gets ``last-v1.ckpt``.
    """

    def __init__(
        self,
        dirpath: str | Path | None = None,
        every_n_train_steps: int | None = None,
        save_weights_only: bool = False,
        enable_version_counter: bool = True,
    ) -> None:
        super().__init__(dirpath=dirpath, save_last=True, save_top_k=0, save_weights_only=save_weights_only,
                         every_n_train_steps=every_n_train_steps, enable_version_counter=enable_version_counter)

    def save_latest(self, trainer: Trainer) -> None:
        """Rewrite ``last.ckpt`` unless it already holds this step (or the trainer is not fitting)."""
        if not self._should_skip_saving_checkpoint(trainer):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

    @override
    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """After every validation of ``fit`` (not the sanity check)."""
        self.save_latest(trainer)

    @override
    def on_train_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """At the end of every training epoch."""
        self.save_latest(trainer)

    @override
    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """When training ends, however it ends without an exception (steps, epochs, time, early stopping)."""
        self.save_latest(trainer)
