"""Stopping a command cleanly on SIGINT / SIGTERM.

The first SIGINT (Ctrl+C) or SIGTERM (``kill``, ``timeout``, a batch scheduler) is recorded, not acted on at once:
the command finishes its current unit of work (a training step, a batch, a pair, an image), then stops, keeps only
complete outputs, prints one line saying what was kept and how to go on, and exits with status ``128 + signal``
(130 for SIGINT, 143 for SIGTERM). A second signal stops at once (the outputs are written atomically, so even then
only complete files exist).

This module is the signal handling only:

* :func:`exit_on_stop` runs a command under :class:`StopSignals` (the handlers) and turns a stop into the line and
  the exit status; :func:`stereo_lightning.cli.main` calls it.
* :func:`check_stop` is called by the tools' loops at each unit boundary; it raises :class:`StopRequested` once a
  signal arrived, after recording what was kept.

The Lightning side, :class:`~stereo_lightning.callbacks.StopOnSignal`, lives with the other callbacks
(:mod:`stereo_lightning.callbacks.stop_on_signal`): it raises :class:`StopRequested` at the end of a batch of the
``fit`` / ``validate`` / ``test`` / ``predict`` runs and, when fitting, saves a resumable checkpoint.

Under SLURM with auto-requeue (:class:`lightning.fabric.plugins.environments.SLURMEnvironment`), SIGTERM and the
requeue signal stay Lightning's: see :func:`release_sigterm_under_slurm`.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Sequence
from types import FrameType
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from lightning.pytorch import Trainer


__all__ = [
    "STOP_SIGNALS",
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
