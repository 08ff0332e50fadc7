"""The Lightning side of a clean stop on SIGINT / SIGTERM (the signal handling is :mod:`stereo_lightning.signals`)."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

from lightning.pytorch import Callback, LightningModule, Trainer
from typing_extensions import override

from stereo_lightning.callbacks.writer import DisparityWriter
from stereo_lightning.signals import StopRequested, active

__all__ = ["StopOnSignal"]


class StopOnSignal(Callback):
    """Stop a Lightning run at the end of the batch during which a SIGINT / SIGTERM arrived.

    It raises :class:`~stereo_lightning.signals.StopRequested` from ``on_{train,validation,test,predict}_batch_end``
    (append it after the callbacks that must see the last batch, e.g.
    :class:`~stereo_lightning.callbacks.DisparityWriter`). With several processes the training step to stop after
    is agreed on by all ranks; evaluation and prediction batches (whose number may differ between ranks) are
    checked per process, each of which receives the signal from the launcher or the scheduler. When fitting, it
    then saves a checkpoint with :meth:`~lightning.pytorch.Trainer.save_checkpoint`, as
    :class:`~lightning.pytorch.callbacks.ModelCheckpoint` does at a step boundary: ``last.ckpt`` in the folder of
    the checkpoint callback that keeps it (:class:`~stereo_lightning.callbacks.LastCheckpoint`, else the first
    ModelCheckpoint) (``<default_root_dir>/checkpoints`` without one), written atomically;
    ``fit ... --ckpt_path <it>`` resumes from its global step. Lightning's own SIGTERM stop
    (:class:`~lightning.pytorch.utilities.exceptions.SIGTERMException`) is handled alike.

    Args:
        unit: what one batch is, in the final line (``pair``, ``image``, ``batch``).
        kept: for ``predict`` / ``validate`` / ``test``: what was kept (default for ``predict``: the files of the
            :class:`~stereo_lightning.callbacks.DisparityWriter` callbacks, counted).
        resume: for ``predict`` / ``validate`` / ``test``: how to go on (default: rerun the same command).
    """

    def __init__(self, unit: str = "batch", kept: str | None = None, resume: str | None = None) -> None:
        self.unit = unit
        self.kept = kept
        self.resume = resume
        self._done = 0
        #: the checkpoint saved on the stop (fitting only).
        self.checkpoint_path: Path | None = None

    # -------------------------------------------------------------------------------------------- unit boundaries
    def _check(self, trainer: Trainer, collective: bool = False) -> None:
        stop = active()
        requested = stop is not None and stop.signum is not None
        if collective and trainer.world_size > 1:
            requested = bool(trainer.strategy.reduce_boolean_decision(requested, all=False))
        if requested:
            raise StopRequested(stop.signum if stop is not None and stop.signum is not None else signal.SIGTERM)

    @override
    def on_train_batch_end(self, trainer: Trainer, pl_module: LightningModule, *args: Any, **kwargs: Any) -> None:
        """Stop after this training step; with several processes all stop at the same step (as Lightning does)."""
        self._check(trainer, collective=True)  # every rank runs the same number of training steps

    @override
    def on_validation_batch_end(self, trainer: Trainer, pl_module: LightningModule, *args: Any,
                                **kwargs: Any) -> None:
        """Stop after this validation batch."""
        self._done += 1
        self._check(trainer)

    @override
    def on_test_batch_end(self, trainer: Trainer, pl_module: LightningModule, *args: Any, **kwargs: Any) -> None:
        """Stop after this test batch."""
        self._done += 1
        self._check(trainer)

    @override
    def on_predict_batch_end(self, trainer: Trainer, pl_module: LightningModule, *args: Any,
                             **kwargs: Any) -> None:
        """Stop after this prediction batch (the writers of this batch ran before)."""
        self._done += 1
        self._check(trainer)

    # ------------------------------------------------------------------------------------------------- the stop
    @override
    def on_exception(self, trainer: Trainer, pl_module: LightningModule, exception: BaseException) -> None:
        """On a stop: save the fit checkpoint and record what was kept for the final line."""
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        stop = active()
        if stop is None or stop.signum is None or not isinstance(exception, (StopRequested, SIGTERMException)):
            return
        if stop.detail is not None:  # a unit inside the run (a patch build in prepare_data) said it already
            return
        fn = trainer.state.fn.value if trainer.state.fn is not None else ""
        if fn == "fit":
            stop.detail = self._save(trainer)
        elif fn == "predict":
            stop.detail = self._predict_detail(trainer)
        else:
            total = _total(trainer.num_test_batches if fn == "test" else trainer.num_val_batches)
            stop.detail = (f"after {self._done}{total} {_plural(self.unit)} of {fn}; "
                           f"{self.kept or 'no results were written'}; "
                           f"{self.resume or 'rerun the same command to ' + fn + ' again'}")

    def _save(self, trainer: Trainer) -> str:
        step = trainer.global_step
        if step == 0:
            return "before the first training step; nothing to keep; rerun the same command"
        path = self._checkpoint_file(trainer)
        trainer.save_checkpoint(path)  # atomic (fsspec transaction): a complete file or none
        self.checkpoint_path = path
        return (f"after {step} training steps (epoch {trainer.current_epoch}); checkpoint saved to {path}; "
                f"resume with --ckpt_path {path}")

    @staticmethod
    def _checkpoint_file(trainer: Trainer) -> Path:
        from lightning.pytorch.callbacks import ModelCheckpoint

        callbacks = [cb for cb in trainer.checkpoint_callbacks
                     if isinstance(cb, ModelCheckpoint) and cb.dirpath is not None]
        keeper = next((cb for cb in callbacks if cb.save_last), callbacks[0] if callbacks else None)
        if keeper is not None:  # the one that keeps last.ckpt (a LastCheckpoint), else the first
            path = Path(keeper.format_checkpoint_name({}, filename=keeper.CHECKPOINT_NAME_LAST))
            if keeper.save_last:
                keeper.last_model_path = str(path)
            return path
        return Path(trainer.default_root_dir) / "checkpoints" / "last.ckpt"

    def _predict_detail(self, trainer: Trainer) -> str:
        total = _total(trainer.num_predict_batches)
        done = f"after {self._done}{total} {_plural(self.unit)}"
        kept = self.kept
        if kept is None:
            writers = [cb for cb in trainer.callbacks if isinstance(cb, DisparityWriter)]  # type: ignore[attr-defined]
            files = sum(len(w.written) for w in writers)
            where = ", ".join(sorted({str(w.output_dir) for w in writers})) or "no folder"
            kept = f"the {files} files written to {where} are complete" if files else "no file was written"
        return f"{done}; {kept}; {self.resume or 'rerun the same command with --resume to predict the other pairs'}"


def _total(counts: Any) -> str:
    try:
        total = sum(int(c) for c in counts)
    except (TypeError, ValueError, OverflowError):
        return ""
    return f" of {total}"


def _plural(unit: str) -> str:
    return f"{unit}es" if unit.endswith(("ch", "s")) else f"{unit}s"
