"""Checkpoint selection that includes the start: a trained selector is kept only when it beats winner-takes-all.

A Global Disparity Network with the residual-to-WTA start (``residual_scale``) *is* winner-takes-all before its
first step. :class:`StartCheckpoint` saves that network as ``start.ckpt`` (with the confidence refinement switched
off, so that GDN + CR is winner-takes-all too) and, when training ends, writes ``selected.ckpt``: the best
checkpoint on validation (the ``ModelCheckpoint`` monitoring ``monitor``) when its score beats the validation
score of winner-takes-all (``baseline``, logged by :class:`~stereo_lightning.tasks.GDNTask` as ``val/wta_bad``)
by more than ``min_gain`` points, else ``start.ckpt``. The start is the WTA-equal candidate of the selection, so
on the validation pairs the selected network is never worse than winner-takes-all; on other pairs it is the
network validation preferred (the validation pairs should not be the pairs reported).

Whether a network starts as winner-takes-all is checked, not assumed (:func:`starts_as_wta`: its selection of a
seeded random volume is the argmax of that volume); a network that does not (the paper's initialisation) gets no
``start.ckpt`` and ``selected.ckpt`` is the best checkpoint. :attr:`StartCheckpoint.selected` and the printed line
say which was kept and why.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.utilities import rank_zero_info
from typing_extensions import override

from stereo_lightning.callbacks.last_checkpoint import LastCheckpoint
from stereo_lightning.errors import InputError
from stereo_lightning.files import atomic_path
from stereo_lightning.postprocess.refinement_calibration import REFINEMENT_KEY

__all__ = ["SELECTED_NAME", "START_NAME", "StartCheckpoint", "starts_as_wta"]

#: File name of the start checkpoint (the checkpoint folder of the run).
START_NAME = "start.ckpt"
#: File name of the selected checkpoint.
SELECTED_NAME = "selected.ckpt"


def starts_as_wta(network: torch.nn.Module, size: int = 12, seed: int = 0) -> bool:
    """Whether ``network.select`` of a seeded random ``(1, D, size, size)`` volume in ``(0, 1)`` is its argmax."""
    num_disp = int(getattr(network, "num_disp", 0))
    if num_disp < 1 or not hasattr(network, "select"):
        return False
    param = next(network.parameters())
    generator = torch.Generator().manual_seed(seed)
    volume = torch.rand((1, num_disp, size, size), generator=generator).clamp_(1e-3, 1 - 1e-3).to(param.device)
    was_training = network.training
    network.eval()
    try:
        with torch.inference_mode():
            disp = network.select(volume, max_disp=num_disp)["disp"]  # type: ignore[operator]
    finally:
        network.train(was_training)
    return bool(torch.equal(disp[:, 0].round().long(), volume.argmax(dim=1)))


class StartCheckpoint(Callback):
    """Save the WTA-equal start and select between it and the best checkpoint (see the module docstring).

    Args:
        monitor: the validation metric of the best checkpoint (lower is better).
        baseline: the validation metric of winner-takes-all, logged by the task.
        min_gain: the best checkpoint is kept only when ``baseline - best > min_gain`` (points).

    Attributes:
        start_path: ``start.ckpt`` once written (``None``: the network does not start as WTA).
        selected: ``{"path", "kind" ("best" | "start"), "score", "baseline"}`` after training.
    """

    def __init__(self, monitor: str = "val/bad", baseline: str = "val/wta_bad", min_gain: float = 0.0) -> None:
        super().__init__()
        if not math.isfinite(float(min_gain)) or float(min_gain) < 0:
            raise InputError(f"StartCheckpoint: min_gain must be a finite number >= 0, got {min_gain!r}")
        self.monitor, self.baseline, self.min_gain = str(monitor), str(baseline), float(min_gain)
        self.start_path: Path | None = None
        self.selected: dict[str, Any] | None = None

    def _best_callback(self, trainer: Trainer) -> ModelCheckpoint | None:
        for cb in trainer.checkpoint_callbacks:
            if isinstance(cb, ModelCheckpoint) and not isinstance(cb, LastCheckpoint) and cb.monitor == self.monitor:
                return cb
        return None

    def _folder(self, trainer: Trainer) -> Path:
        callbacks = [cb for cb in trainer.checkpoint_callbacks if isinstance(cb, ModelCheckpoint)]
        if not callbacks or callbacks[0].dirpath is None:
            raise InputError("StartCheckpoint: the run has no ModelCheckpoint folder; add a ModelCheckpoint callback")
        return Path(callbacks[0].dirpath)

    @override
    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Write ``start.ckpt`` (refinement off) when the network starts as winner-takes-all at step 0."""
        network = getattr(pl_module, "network", None)
        if trainer.global_step != 0 or not isinstance(network, torch.nn.Module) or not starts_as_wta(network):
            rank_zero_info("StartCheckpoint: the network does not start as winner-takes-all; no start.ckpt")
            return
        path = self._folder(trainer) / START_NAME
        trainer.save_checkpoint(path)  # every rank calls it; rank 0 writes
        if trainer.is_global_zero:
            checkpoint = torch.load(path, map_location="cpu", weights_only=False)
            # the paper's thresholds, switched off: the start's GDN + CR is its GDN, i.e. winner-takes-all
            checkpoint[REFINEMENT_KEY] = {"tau_confidence": 0.7, "tau_margin": 0.1, "enabled": False,
                                          "reason": "the winner-takes-all start (no training)"}
            with atomic_path(path) as tmp:
                torch.save(checkpoint, tmp)
        self.start_path = path

    @override
    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Write ``selected.ckpt``: the best checkpoint if it beats winner-takes-all on validation, else the start."""
        best_cb = self._best_callback(trainer)
        best_path = best_cb.best_model_path if best_cb is not None else ""
        score = best_cb.best_model_score if best_cb is not None else None
        best = float(score) if score is not None else math.nan
        value = trainer.callback_metrics.get(self.baseline)
        baseline = float(value) if value is not None else math.nan
        beats = bool(best_path) and math.isfinite(best) and math.isfinite(baseline) and baseline - best > self.min_gain
        if beats or self.start_path is None:
            kind, chosen = "best", best_path
        else:
            kind, chosen = "start", str(self.start_path)
        if not chosen:
            rank_zero_info("StartCheckpoint: no checkpoint to select (no validation ran and no start.ckpt)")
            return
        target = Path(chosen).parent / SELECTED_NAME
        if trainer.is_global_zero:
            with atomic_path(target) as tmp:
                shutil.copyfile(chosen, tmp)
        self.selected = {"path": str(target), "kind": kind, "source": chosen, "score": best, "baseline": baseline}
        rank_zero_info(f"StartCheckpoint: selected {kind} ({Path(chosen).name}): the best trained checkpoint's "
                       f"validation {self.monitor} {best:.3f} vs winner-takes-all {baseline:.3f} "
                       f"(min_gain {self.min_gain:g}) -> {target}")
