"""Stopping a command cleanly on SIGINT / SIGTERM.

The first SIGINT (Ctrl+C) or SIGTERM (``kill``, ``timeout``, a batch scheduler) is recorded, not acted on at once:
the command finishes its current unit of work (a training step, a batch, a pair, an image), then stops, keeps only
complete outputs, prints one line saying what was kept and how to go on, and exits with status ``128 + signal``
(130 for SIGINT, 143 for SIGTERM). A second signal stops at once (the outputs are written atomically, so even then
only complete files exist).

Three pieces:

* :func:`exit_on_stop` runs a command under :class:`StopSignals` (the handlers) and turns a stop into the line and
  the exit status; :func:`stereo_lightning.cli.main` calls it.
* :func:`check_stop` is called by the tools' loops at each unit boundary; it raises :class:`StopRequested` once a
  signal arrived, after recording what was kept.
* :class:`StopOnSignal` is the Lightning callback of the ``fit`` / ``validate`` / ``test`` / ``predict`` runs: it
  raises :class:`StopRequested` at the end of a batch and, when fitting, saves a resumable checkpoint with
  :meth:`lightning.pytorch.Trainer.save_checkpoint` (``fit --ckpt_path <it>`` resumes from its global step).

Under SLURM with auto-requeue (:class:`lightning.fabric.plugins.environments.SLURMEnvironment`), SIGTERM and the
requeue signal stay Lightning's: see :func:`release_sigterm_under_slurm`.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, TypeVar

from lightning.pytorch import Callback, LightningModule, Trainer

__all__ = [
    "STOP_SIGNALS",
    "StopOnSignal",
    "StopRequested",
    "StopSignals",
    "active",
    "check_stop",
    "exit_on_stop",
    "release_sigterm_under_slurm",
    "stop_message",
]

STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)
_T = TypeVar("_T")
_ACTIVE: StopSignals | None = None


class StopRequested(BaseException):
    """Raised at a unit boundary after a stop signal arrived.

    A :class:`BaseException`, as :class:`KeyboardInterrupt`: the ``except Exception`` clauses of the code it passes
    through do not swallow it.

    Args:
        signum: the signal number.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


class StopSignals:
    """Context manager recording the first SIGINT / SIGTERM instead of dying or raising mid-computation.

    Only the main thread can set signal handlers; elsewhere the context does nothing (and :attr:`signum` stays
    ``None``). A signal that is ignored (``SIG_IGN``, as SIGINT in a shell's background job) stays ignored. On exit
    the previous handlers are restored.

    Args:
        signals: the signals to catch.

    Attributes:
        signum: the first signal received, ``None`` until then.
        detail: what was done and kept, and how to go on (set by the code that stopped; see :func:`stop_message`).
    """

    def __init__(self, signals: Sequence[int] = STOP_SIGNALS) -> None:
        self.signals = tuple(int(s) for s in signals)
        self.signum: int | None = None
        self.detail: str | None = None
        self._previous: dict[int, Any] = {}
        self._outer: StopSignals | None = None

    def __enter__(self) -> StopSignals:
        """Install the handlers and make this the :func:`active` context."""
        global _ACTIVE
        if threading.current_thread() is threading.main_thread():
            for signum in self.signals:
                if signal.getsignal(signum) is signal.SIG_IGN:  # e.g. SIGINT of a shell's background job: stays so
                    continue
                self._previous[signum] = signal.signal(signum, self._handle)
        self._outer, _ACTIVE = _ACTIVE, self
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Restore the previous handlers."""
        global _ACTIVE
        self.release()
        _ACTIVE = self._outer

    def release(self, signals: Sequence[int] | None = None) -> None:
        """Give ``signals`` (default: all) back to their previous handlers; they are no longer recorded here."""
        for signum in list(self._previous) if signals is None else [int(s) for s in signals]:
            if signum in self._previous and threading.current_thread() is threading.main_thread():
                signal.signal(signum, self._previous.pop(signum))

    def handles(self, signum: int) -> bool:
        """Whether ``signum`` is currently recorded by this context."""
        return int(signum) in self._previous

    @property
    def requested(self) -> bool:
        """Whether a stop signal arrived."""
        return self.signum is not None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:  # the second signal: stop at once, as without these handlers
            self.release()
            signal.raise_signal(signum)
            return
        self.signum = int(signum)


def active() -> StopSignals | None:
    """The :class:`StopSignals` context in force, if any."""
    return _ACTIVE


def check_stop(detail: str) -> None:
    """A unit boundary: raise :class:`StopRequested` if a stop signal arrived.

    Args:
        detail: what was done and kept and how to go on, for the final line, e.g.
            ``"after 3 of 8 pairs; the 6 files written to out are complete; rerun the same command"``.

    Raises:
        StopRequested: when a SIGINT / SIGTERM was recorded.
    """
    stop = _ACTIVE
    if stop is not None and stop.signum is not None:
        if stop.detail is None:
            stop.detail = detail
        raise StopRequested(stop.signum)


def stop_message(signum: int, detail: str | None) -> str:
    """The one line printed when a command stops on ``signum``."""
    name = signal.Signals(signum).name
    return f"stereo-lightning: stopped by {name} {detail or 'before finishing; the files written so far are complete'}"


def exit_on_stop(run: Callable[[], _T]) -> _T:
    """Run a command under :class:`StopSignals`; a stop prints one line and exits with status ``128 + signal``.

    Nested calls (a tool running ``main(["fit", ...])``) run ``run`` directly: the outermost call prints the line.

    Args:
        run: the command.

    Returns:
        What ``run`` returned, when no stop signal arrived.

    Raises:
        SystemExit: ``128 + signal`` after a SIGINT / SIGTERM, also when it arrived during the last unit of work
            and the command finished anyway (the caller asked it to stop).
    """
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    if _ACTIVE is not None:
        return run()
    with StopSignals() as stop:
        try:
            result = run()
        except (StopRequested, SIGTERMException):
            if stop.signum is None:  # Lightning's own SIGTERM handling (SLURM auto-requeue): leave it alone
                raise
            _stopped(stop)
        if stop.signum is not None:
            stop.detail = stop.detail or "after the command had finished its work; its outputs are complete"
            _stopped(stop)
        return result


def _stopped(stop: StopSignals) -> None:
    assert stop.signum is not None
    print(stop_message(stop.signum, stop.detail), file=sys.stderr, flush=True)
    raise SystemExit(128 + stop.signum)


def release_sigterm_under_slurm(trainer: Trainer) -> bool:
    """Leave SIGTERM to Lightning when the trainer runs under SLURM with auto-requeue.

    There Lightning saves an HPC checkpoint and requeues the job on the requeue signal (SIGUSR1), and handles the
    SIGTERM that follows; a later run of the requeued job resumes from that checkpoint. The requeue signal is never
    touched here; SIGTERM is given back to its previous handler so that Lightning installs only its own. SIGINT stays
    recorded.

    Returns:
        Whether SIGTERM was released.
    """
    from lightning.fabric.plugins.environments.slurm import SLURMEnvironment

    environment = getattr(getattr(trainer, "_accelerator_connector", None), "cluster_environment", None)
    stop = _ACTIVE
    if isinstance(environment, SLURMEnvironment) and environment.auto_requeue and stop is not None:
        stop.release([signal.SIGTERM])
        return True
    return False


class StopOnSignal(Callback):
    """Stop a Lightning run at the end of the batch during which a SIGINT / SIGTERM arrived.

    It raises :class:`StopRequested` from ``on_{train,validation,test,predict}_batch_end`` (append it after the
    callbacks that must see the last batch, e.g. :class:`~stereo_lightning.callbacks.DisparityWriter`). With
    several processes the training step to stop after is agreed on by all ranks; evaluation and prediction batches
    (whose number may differ between ranks) are checked per process, each of which receives the signal from the
    launcher or the scheduler. When
    fitting, it then saves a checkpoint with :meth:`~lightning.pytorch.Trainer.save_checkpoint`, as
    :class:`~lightning.pytorch.callbacks.ModelCheckpoint` does at a step boundary: ``last.ckpt`` in the first
    ModelCheckpoint's folder (``<default_root_dir>/checkpoints`` without one), written atomically;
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
        stop = _ACTIVE
        requested = stop is not None and stop.signum is not None
        if collective and trainer.world_size > 1:
            requested = bool(trainer.strategy.reduce_boolean_decision(requested, all=False))
        if requested:
            raise StopRequested(stop.signum if stop is not None and stop.signum is not None else signal.SIGTERM)

    def on_train_batch_end(self, trainer: Trainer, pl_module: LightningModule, *args: Any, **kwargs: Any) -> None:
        """Stop after this training step; with several processes all stop at the same step (as Lightning does)."""
        self._check(trainer, collective=True)  # every rank runs the same number of training steps

    def on_validation_batch_end(self, trainer: Trainer, pl_module: LightningModule, *args: Any,
                                **kwargs: Any) -> None:
        """Stop after this validation batch."""
        self._done += 1
        self._check(trainer)

    def on_test_batch_end(self, trainer: Trainer, pl_module: LightningModule, *args: Any, **kwargs: Any) -> None:
        """Stop after this test batch."""
        self._done += 1
        self._check(trainer)

    def on_predict_batch_end(self, trainer: Trainer, pl_module: LightningModule, *args: Any,
                             **kwargs: Any) -> None:
        """Stop after this prediction batch (the writers of this batch ran before)."""
        self._done += 1
        self._check(trainer)

    # ------------------------------------------------------------------------------------------------- the stop
    def on_exception(self, trainer: Trainer, pl_module: LightningModule, exception: BaseException) -> None:
        """On a stop: save the fit checkpoint and record what was kept for the final line."""
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        stop = _ACTIVE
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

        callback = trainer.checkpoint_callback
        if isinstance(callback, ModelCheckpoint) and callback.dirpath is not None:
            path = Path(callback.format_checkpoint_name({}, filename=callback.CHECKPOINT_NAME_LAST))
            if callback.save_last:
                callback.last_model_path = str(path)
            return path
        return Path(trainer.default_root_dir) / "checkpoints" / "last.ckpt"

    def _predict_detail(self, trainer: Trainer) -> str:
        from stereo_lightning.callbacks.writer import DisparityWriter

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
