r"""Disparity selection by the Global Disparity Network (Shaked & Wolf, CVPR 2017, §4-5).

:class:`GDNSelector` replaces winner-takes-all in :class:`~stereo_lightning.postprocess.pipeline.StereoPipeline`:
it feeds the post-aggregation volume (after CBCA + SGM + CBCA) as :math:`1 - \tanh(C)` to a trained
:class:`~stereo_lightning.models.gdn.GlobalDisparityNetwork`, fully convolutionally and band by band
(:meth:`~stereo_lightning.models.gdn.GlobalDisparityNetwork.select`), and returns disparity = argmax of the
log-probabilities and confidence = the network's sigmoid output. The pipeline calls it once per view, so both
views go through the network. Sub-pixel enhancement stays on the post-SGM volume (the pipeline's job).

A volume with fewer disparity planes than the network's ``num_disp`` is extended with planes of the out-of-range
cost ``pad_cost`` (default :data:`~stereo_lightning.models.gdn.OUT_OF_RANGE_COST`, an infinitely bad match: network
input 0, as in the cost-patch files the network trains on); the transform and the padding
happen per band, so no transformed copy of the whole volume is made. A volume with more planes is an error for
the paper's network; an :class:`~stereo_lightning.models.gdn3d.EquivariantGDN` scores any ``D`` (its volumes are
not padded).

**Calibrated refinement.** A selector loaded from a checkpoint that holds a calibrated confidence refinement
(:data:`~stereo_lightning.postprocess.refinement_calibration.REFINEMENT_KEY`, written by
:class:`~stereo_lightning.callbacks.RefinementCalibration`) exposes it as :attr:`GDNSelector.refinement`
(``{"tau_confidence", "tau_margin", "enabled", "firing_rate", "precision", ...}``); the pipeline's
``confidence_refinement="auto"`` applies it. Older checkpoints give ``None``.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from stereo_lightning.checks import check_cost_volume
from stereo_lightning.errors import InputError
from stereo_lightning.models.gdn import (
    OUT_OF_RANGE_COST,
    BorderMode,
    GlobalDisparityNetwork,
    Precision,
    write_gdn_input,
)
from stereo_lightning.models.gdn3d import EquivariantGDN
from stereo_lightning.postprocess.disparity import DisparitySelector
from stereo_lightning.postprocess.refinement_calibration import REFINEMENT_KEY, check_refinement

__all__ = ["GDNSelector", "read_refinement"]


def read_refinement(path: str | Path, map_location: str = "cpu") -> dict[str, Any] | None:
    """The calibrated confidence refinement a GDN checkpoint holds, ``None`` when it holds none.

    Args:
        path: the ``.ckpt`` file.
        map_location: where the checkpoint's tensors are loaded.

    Raises:
        InputError: an entry without ``tau_confidence`` / ``tau_margin`` / ``enabled`` (naming the file).
    """
    from stereo_lightning.models.loading import read_torch_file

    content = read_torch_file(Path(path), "GDNSelector", map_location, expected="a GDNTask checkpoint")
    value = content.get(REFINEMENT_KEY) if isinstance(content, dict) else None
    return check_refinement(value, f"GDNSelector: {path}")


class GDNSelector(DisparitySelector):
    """Disparity = argmax of the GDN's log-probabilities, confidence = its sigmoid output.

    Args:
        network: a trained :class:`~stereo_lightning.models.gdn.GlobalDisparityNetwork` (put in eval mode here).
        pad_cost: cost of the planes added to a volume with fewer than ``network.num_disp`` disparities.
        tile_rows: output rows per band (``None``: the network's setting, else sized to its memory budget).
        border: ``"pad"`` (reference: every convolution zero-padded) or ``"extend"`` (zeros outside the image in
            the input only, as the training patches are cut); see :data:`~stereo_lightning.models.gdn.BorderMode`.
        restrict_to_volume: take the argmax over the volume's own planes only, so that ``disp < D_volume`` even
            where the network would favour a padded plane (``False``: over all ``num_disp``).
        refinement: a calibrated confidence refinement (``tau_confidence``, ``tau_margin``, ``enabled``, ...), as
            :meth:`from_checkpoint` reads it; ``None``: none.

    Attributes:
        refinement: the calibrated refinement or ``None`` (read by the pipeline's ``confidence_refinement``).
        last_prob: after each call, the ``(B, 1, H, W)`` softmax probability of the selected disparity
            (the PROB confidence measure), or ``None`` before the first call.
    """

    def __init__(
        self,
        network: GlobalDisparityNetwork,
        *,
        pad_cost: float = OUT_OF_RANGE_COST,
        tile_rows: int | None = None,
        border: BorderMode = "pad",
        restrict_to_volume: bool = True,
        refinement: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(network, GlobalDisparityNetwork):
            raise TypeError(f"GDNSelector: network must be a GlobalDisparityNetwork, got {type(network).__name__}")
        if border not in ("pad", "extend"):
            raise InputError(f"GDNSelector: border must be 'pad' or 'extend', got {border!r}")
        if tile_rows is not None and (isinstance(tile_rows, bool) or not isinstance(tile_rows, int) or tile_rows < 1):
            raise InputError(f"GDNSelector: tile_rows must be a positive int or None, got {tile_rows!r}")
        self.network = network.eval()
        self.pad_cost = float(pad_cost)
        self.tile_rows = tile_rows
        self.border: BorderMode = border
        self.restrict_to_volume = bool(restrict_to_volume)
        self.last_prob: Tensor | None = None
        self.refinement = check_refinement(refinement, "GDNSelector: refinement")

    @classmethod
    def from_network(cls, network: GlobalDisparityNetwork, **options: Any) -> GDNSelector:
        """A selector around an existing (trained) network; ``options`` are the constructor's keyword arguments."""
        return cls(network, **options)

    @classmethod
    def from_checkpoint(cls, path: str | Path, map_location: str = "cpu", *, precision: Precision | None = "auto",
                        **options: Any) -> GDNSelector:
        """A selector around the network of a GDNTask checkpoint (:func:`~stereo_lightning.models.loading.load_gdn`).

        Any GDN class the checkpoint records (``GlobalDisparityNetwork``, ``EquivariantGDN``) is rebuilt; the
        checkpoint's calibrated refinement, if any, becomes :attr:`refinement` (unless ``refinement`` is given).

        Args:
            path: the ``.ckpt`` file.
            map_location: where the weights are loaded.
            precision: the network's compute precision (``"auto"``: bfloat16 where the device runs it natively,
                float32 elsewhere; ``None`` keeps the checkpoint's).
            **options: the constructor's keyword arguments.

        Raises:
            FileNotFoundError: no such file.
            ValueError: a truncated file or a checkpoint without a Global Disparity Network (naming the file).
        """
        from stereo_lightning.models.loading import load_gdn

        network = load_gdn(path, map_location, precision=precision, owner="GDNSelector")
        options.setdefault("refinement", read_refinement(path, map_location))
        return cls(network, **options)

    @property
    def num_disp(self) -> int:
        """The number of disparities the network scores."""
        return self.network.num_disp

    def train(self, mode: bool = True) -> GDNSelector:
        """Keep the network in eval mode (the selector is an inference step)."""
        super().train(mode)
        self.network.eval()
        return self

    def forward_all(self, cost: Tensor) -> dict[str, Tensor]:
        """Every per-pixel output of the network on a post-aggregation volume.

        Args:
            cost: ``(B, D_volume, H, W)`` post-CBCA/SGM cost volume, lower is better, ``D_volume <= num_disp``.

        Returns:
            float32 ``(B, 1, H, W)`` tensors on ``cost``'s device: ``"disp"`` (argmax, in ``[0, D_volume)`` with
            ``restrict_to_volume``, else ``[0, num_disp)``),
            ``"confidence"`` (sigmoid), ``"confidence_logit"`` and ``"prob"`` (softmax probability of ``disp``).

        Raises:
            ValueError: if ``cost`` is not ``(B, D, H, W)`` or has more planes than ``num_disp``.
        """
        check_cost_volume(cost, "GDNSelector")
        if cost.shape[1] > self.num_disp and not isinstance(self.network, EquivariantGDN):
            raise InputError(
                f"GDNSelector: the cost volume has {cost.shape[1]} disparity planes but the network scores "
                f"num_disp={self.num_disp}: use a network trained for at least {cost.shape[1]} disparities "
                f"(or a smaller max_disp)"
            )
        param = next(self.network.parameters())
        writer = functools.partial(write_gdn_input, pad_cost=self.pad_cost, name="GDNSelector cost")
        with torch.inference_mode():
            out = self.network.select(cost.to(param.device), tile_rows=self.tile_rows, border=self.border,
                                      input_writer=writer,
                                      max_disp=cost.shape[1] if self.restrict_to_volume else None)
        out = {k: v.to(cost.device) for k, v in out.items()}
        self.last_prob = out["prob"]
        return out

    def forward(self, cost: Tensor) -> tuple[Tensor, Tensor | None]:
        """Return ``(disp, confidence)``, both ``(B, 1, H, W)`` float32 (see :meth:`forward_all`)."""
        out = self.forward_all(cost)
        return out["disp"], out["confidence"]
