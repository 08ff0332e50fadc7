"""Calibrate the confidence refinement (τ2 / τ3) of a GDN on the validation volumes and store it in its checkpoints.

After every validation of ``fit`` :class:`RefinementCalibration` runs the task's network over both views of each
validation volume, sweeps τ2 × τ3 of the left-right check's confidence clause with
:func:`~stereo_lightning.postprocess.refinement_calibration.calibrate_refinement`, prints the kept setting with
the rule's firing rate and precision, and writes the result into every checkpoint saved after it (Lightning runs
checkpoint callbacks after the others) under
:data:`~stereo_lightning.postprocess.refinement_calibration.REFINEMENT_KEY`, where
:meth:`~stereo_lightning.postprocess.gdn.GDNSelector.from_checkpoint` finds it.

**The right view.** A validation batch carries the right view's volume under ``right_key`` (network input
``1 - tanh(C)``); with ``right_mirrored`` it is mirrored (flipped along x, roles swapped: a left-referenced volume
of the flipped pair), so the network runs on it as on a left volume and its outputs are flipped back. A batch
without it is either skipped or, with ``right_from_left``, given the left volume re-indexed to the right view,
:math:`C_R(x, d) = C_L(x + d, d)` (impossible where ``x + d`` leaves the image). That re-indexing is exact for a
raw matching cost but only an approximation after SGM, which aggregates each view along its own paths: the
calibration is then a proxy of the one on the pipeline's right volumes.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Literal

import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.utilities import rank_zero_info
from torch import Tensor
from typing_extensions import override

from stereo_lightning.errors import InputError
from stereo_lightning.postprocess.refinement_calibration import (
    DEFAULT_TAU_CONFIDENCE_GRID,
    DEFAULT_TAU_MARGIN_GRID,
    REFINEMENT_KEY,
    RefinementView,
    calibrate_refinement,
    format_refinement,
)

__all__ = ["RefinementCalibration", "right_volume_from_left"]

_MASK_KEYS = {"all": "valid", "noc": "nonocc"}


def right_volume_from_left(left: Tensor, mirrored: bool = True) -> Tensor:
    """The left volume re-indexed to the right view, ``R(x, d) = L(x + d, d)`` (0 = impossible outside the image).

    Args:
        left: ``(B, D, H, W)`` network input of the left view.
        mirrored: flip the result along x (a left-referenced volume of the flipped pair).

    Returns:
        A new ``(B, D, H, W)`` tensor.
    """
    batch, planes, height, width = left.shape
    cols = torch.arange(width, device=left.device)
    src = cols[None, :] + torch.arange(planes, device=left.device)[:, None]  # (D, W): x + d
    inside = src < width
    index = src.clamp(max=width - 1).view(1, planes, 1, width).expand(batch, planes, height, width)
    right = torch.where(inside.view(1, planes, 1, width), left.gather(3, index), left.new_zeros(()))
    return right.flip(-1) if mirrored else right


class RefinementCalibration(Callback):
    """Sweep τ2 / τ3 on the validation volumes after every validation; store the best in the checkpoints.

    Args:
        tau_confidence: τ2 values (default 0.5, 0.55, ..., 0.95).
        tau_margin: τ3 values (default 0.05 ... 0.6).
        threshold: error threshold in pixels of the score and of the rule's precision.
        mask: ``"all"`` (every pixel with ground truth, the batch's ``valid``) or ``"noc"`` (``nonocc``).
        right_key: the batch key of the right view's volume.
        right_mirrored: that volume is mirrored (see the module docstring).
        right_from_left: without ``right_key`` in a batch, re-index the left volume (an approximation after SGM);
            ``False``: such batches are skipped.
        trust_proxy: keep the clause enabled when the calibration read such a re-indexed proxy of the right view.
            ``False`` (default): it is stored with ``enabled: False`` and the reason. Calibrated on the proxy of
            Midd1/Midd2, the clause gained 0.27-0.42 pt there and cost +3.3 to +5.2 pt bad-2 ALL through the
            pipeline on the 11 reported scenes, whose real right volumes it had not seen (docs/gdn.md).
        min_gain: the refinement is enabled only when it lowers the validation error by more than this (points).
        min_precision: ... and when at least this fraction of the pixels it rescues is right
            (:func:`~stereo_lightning.postprocess.refinement_calibration.calibrate_refinement`).
        max_pairs: calibrate on at most this many validation pairs (``None``: all).

    Attributes:
        result: the last calibration (``calibrate_refinement``'s dict) or ``None``.
    """

    def __init__(
        self,
        tau_confidence: Sequence[float] = DEFAULT_TAU_CONFIDENCE_GRID,
        tau_margin: Sequence[float] = DEFAULT_TAU_MARGIN_GRID,
        threshold: float = 2.0,
        mask: Literal["all", "noc"] = "all",
        right_key: str = "cost_right",
        right_mirrored: bool = True,
        right_from_left: bool = False,
        min_gain: float = 0.0,
        max_pairs: int | None = None,
        min_precision: float = 0.5,
        trust_proxy: bool = False,
    ) -> None:
        super().__init__()
        if mask not in _MASK_KEYS:
            raise InputError(f"RefinementCalibration: mask must be 'all' or 'noc', got {mask!r}")
        if threshold <= 0:
            raise InputError(f"RefinementCalibration: threshold must be > 0, got {threshold}")
        if max_pairs is not None and (isinstance(max_pairs, bool) or not isinstance(max_pairs, int) or max_pairs < 1):
            raise InputError(f"RefinementCalibration: max_pairs must be a positive int or None, got {max_pairs!r}")
        self.tau_confidence = tuple(float(t) for t in tau_confidence)
        self.tau_margin = tuple(float(t) for t in tau_margin)
        self.threshold = float(threshold)
        self.mask = mask
        self.right_key = str(right_key)
        self.right_mirrored = bool(right_mirrored)
        self.right_from_left = bool(right_from_left)
        self.min_gain = float(min_gain)
        if not 0.0 <= float(min_precision) <= 1.0:
            raise InputError(f"RefinementCalibration: min_precision must be in [0, 1], got {min_precision}")
        self.min_precision = float(min_precision)
        self.max_pairs = max_pairs
        self.trust_proxy = bool(trust_proxy)
        self.used_proxy = False  # set by views(): some right view was the left-volume proxy
        self.result: dict[str, Any] | None = None

    def views(self, network: torch.nn.Module, batches: Iterable[Mapping[str, Any]]) -> list[RefinementView]:
        """Both views' GDN selections of each validation batch (those without a right view skipped)."""
        views: list[RefinementView] = []
        self.used_proxy = False
        param = next(network.parameters())
        for batch in batches:
            if self.max_pairs is not None and len(views) >= self.max_pairs:
                break
            left = batch["cost"].to(param.device)
            right = batch.get(self.right_key)
            mirrored = self.right_mirrored
            if right is None:
                if not self.right_from_left:
                    continue
                right, mirrored = right_volume_from_left(left, mirrored=True), True
                self.used_proxy = True
            right = right.to(param.device)
            max_disp = int(torch.as_tensor(batch["max_disp"]).reshape(-1)[0])
            with torch.inference_mode():
                out_l = network.select(left, max_disp=max_disp)  # type: ignore[operator]
                out_r = network.select(right, max_disp=max_disp)  # type: ignore[operator]
            disp_r, conf_r = out_r["disp"], out_r["confidence"]
            if mirrored:
                disp_r, conf_r = disp_r.flip(-1), conf_r.flip(-1)
            target = batch["disp"].to(param.device).float()
            mask = batch.get(_MASK_KEYS[self.mask])
            if mask is not None:
                mask = mask.to(param.device).bool().reshape(target.shape)
            views.append(RefinementView(out_l["disp"].float().cpu(), disp_r.float().cpu(),
                                        out_l["confidence"].float().cpu(), conf_r.float().cpu(), target.cpu(),
                                        None if mask is None else mask.cpu(), max_disp))
        return views

    def calibrate(self, network: torch.nn.Module, batches: Iterable[Mapping[str, Any]]) -> dict[str, Any] | None:
        """Calibrate on ``batches``; ``None`` (and a message) when none has a right view and pixels to score."""
        was_training = network.training
        network.eval()
        try:
            views = self.views(network, batches)
        finally:
            network.train(was_training)
        if not views or not any(bool(v.evaluated().any()) for v in views):
            rank_zero_info(f"RefinementCalibration: no validation volume with a right view ('{self.right_key}') and "
                           "ground truth: the confidence refinement is not calibrated")
            return None
        result = calibrate_refinement(views, tau_confidence=self.tau_confidence, tau_margin=self.tau_margin,
                                      threshold=self.threshold, min_gain=self.min_gain,
                                      min_precision=self.min_precision)
        result["mask"] = self.mask
        if self.used_proxy and not self.trust_proxy and result.get("enabled"):
            result["enabled"] = False
            result["reason"] = ("calibrated on the left-volume proxy of the right view (right_from_left), which does "
                                "not carry to real right volumes; trust_proxy=True keeps it")
        return result

    @override
    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Calibrate after each validation of ``fit`` (not the sanity check) and print the result."""
        if trainer.sanity_checking or trainer.state.fn != "fit":
            return
        network = getattr(pl_module, "network", None)
        if not isinstance(network, torch.nn.Module) or not hasattr(network, "select"):
            raise InputError(f"RefinementCalibration: the task {type(pl_module).__name__} has no GDN 'network'")
        loaders = trainer.val_dataloaders
        loaders = loaders if isinstance(loaders, (list, tuple)) else [loaders]
        batches = (batch for loader in loaders if loader is not None for batch in loader)
        result = self.calibrate(network, batches)
        if result is not None:
            self.result = result
            rank_zero_info(f"RefinementCalibration (step {trainer.global_step}): {format_refinement(result)}")

    @override
    def on_save_checkpoint(self, trainer: Trainer, pl_module: LightningModule, checkpoint: dict[str, Any]) -> None:
        """Store the last calibration under ``REFINEMENT_KEY``."""
        if self.result is not None:
            checkpoint[REFINEMENT_KEY] = dict(self.result)

    @override
    def state_dict(self) -> dict[str, Any]:
        """The last calibration (resumed runs keep it)."""
        return {"result": self.result}

    @override
    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`."""
        self.result = state_dict.get("result")
