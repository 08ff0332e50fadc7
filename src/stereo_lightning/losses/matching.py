r"""Losses of the matching-cost networks, on the outputs of a positive and a negative patch pair.

Every loss takes ``(out_pos, out_neg)``: the dicts returned by
:meth:`stereo_lightning.models.MatchingNetwork.forward` for the positive and the negative pair of the same
left patches, and returns ``{"loss": scalar, <term>: scalar, ...}`` so every term can be logged.

* :class:`HingeLoss` (MC-CNN-fast, ResMatch-fast): ``mean(max(0, m + s_neg - s_pos))`` on ``"similarity"``.
* :class:`BCELoss` (accurate): binary cross entropy on ``"logit"``, target 0 for the positive pair (the
  network outputs a *cost*) and 1 for the negative pair, averaged over all ``2B`` outputs.
* :class:`HybridLoss` (λ-ResMatch hybrid): ``alpha·BCE + (1 - alpha)·hinge`` (paper §3.3: alpha 0.8, m 0.2).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from stereo_lightning.errors import InputError

__all__ = ["BCELoss", "HingeLoss", "HybridLoss", "bce_cost_loss", "hinge_loss"]


def hinge_loss(sim_pos: Tensor, sim_neg: Tensor, margin: float = 0.2, squared: bool = False) -> Tensor:
    """Margin ranking loss ``mean(max(0, margin + sim_neg - sim_pos)^k)``, ``k = 2`` if ``squared`` else 1.

    Args:
        sim_pos: ``(B,)`` similarities of the positive pairs.
        sim_neg: ``(B,)`` similarities of the negative pairs (same left patches).
        margin: the margin ``m``.
        squared: square each term (MC-CNN's ``pow`` option).

    Returns:
        Scalar loss.

    Raises:
        ValueError: if the shapes differ.
    """
    if sim_pos.shape != sim_neg.shape:
        raise ValueError(f"hinge_loss: sim_pos {tuple(sim_pos.shape)} and sim_neg {tuple(sim_neg.shape)} differ")
    terms = F.relu(margin + sim_neg - sim_pos)
    return (terms.square() if squared else terms).mean()


def bce_cost_loss(logit_pos: Tensor, logit_neg: Tensor) -> Tensor:
    """Binary cross entropy of cost logits: positive pairs → 0, negative pairs → 1, mean over all ``2B``.

    Equals ``-(log(1 - v_pos) + log(v_neg)) / 2`` averaged over pairs, ``v = sigmoid(logit)``, computed in the
    stable log-sigmoid form.

    Args:
        logit_pos: ``(B,)`` decision logits of the positive pairs.
        logit_neg: ``(B,)`` decision logits of the negative pairs.

    Returns:
        Scalar loss.

    Raises:
        ValueError: if the shapes differ.
    """
    if logit_pos.shape != logit_neg.shape:
        raise ValueError(
            f"bce_cost_loss: logit_pos {tuple(logit_pos.shape)} and logit_neg {tuple(logit_neg.shape)} differ"
        )
    logits = torch.cat([logit_pos.flatten(), logit_neg.flatten()])
    targets = torch.cat([torch.zeros_like(logit_pos.flatten()), torch.ones_like(logit_neg.flatten())])
    return F.binary_cross_entropy_with_logits(logits, targets)


def _get(out: dict[str, Tensor], key: str, which: str, loss: str) -> Tensor:
    if not isinstance(out, dict):
        raise TypeError(f"{loss}: {which} must be the dict returned by the matching network, got {type(out).__name__}")
    if key not in out:
        head = "similarity (dot-product)" if key == "similarity" else "decision"
        raise ValueError(
            f"{loss} needs the {key!r} output of a network with a {head} head, but {which} has keys {sorted(out)}"
        )
    return out[key]


class HingeLoss(nn.Module):
    """Hinge loss on ``"similarity"`` (MC-CNN ``Margin2``): ``mean(max(0, margin + s_neg - s_pos))``."""

    def __init__(self, margin: float = 0.2, squared: bool = False) -> None:
        """Create the loss.

        Args:
            margin: the margin ``m`` (0.2).
            squared: square each term.
        """
        super().__init__()
        self.margin = margin
        self.squared = squared

    def forward(self, out_pos: dict[str, Tensor], out_neg: dict[str, Tensor]) -> dict[str, Tensor]:
        """Return ``{"loss", "hinge"}`` (equal)."""
        s_pos = _get(out_pos, "similarity", "out_pos", "HingeLoss")
        s_neg = _get(out_neg, "similarity", "out_neg", "HingeLoss")
        hinge = hinge_loss(s_pos, s_neg, self.margin, self.squared)
        return {"loss": hinge, "hinge": hinge}

    def extra_repr(self) -> str:
        """Show the hyperparameters."""
        return f"margin={self.margin}, squared={self.squared}"


class BCELoss(nn.Module):
    """Binary cross entropy on the ``"logit"`` cost: positive pair → 0, negative pair → 1."""

    def forward(self, out_pos: dict[str, Tensor], out_neg: dict[str, Tensor]) -> dict[str, Tensor]:
        """Return ``{"loss", "bce"}`` (equal)."""
        bce = bce_cost_loss(_get(out_pos, "logit", "out_pos", "BCELoss"), _get(out_neg, "logit", "out_neg", "BCELoss"))
        return {"loss": bce, "bce": bce}


class HybridLoss(nn.Module):
    """λ-ResMatch hybrid loss ``alpha·BCE(logit) + (1 - alpha)·hinge(similarity)``."""

    def __init__(self, alpha: float = 0.8, margin: float = 0.2, squared: bool = False) -> None:
        """Create the loss.

        Args:
            alpha: weight of the cross-entropy term (0.8), in ``[0, 1]``.
            margin: hinge margin (0.2).
            squared: square each hinge term.

        Raises:
            ValueError: if ``alpha`` is outside ``[0, 1]``.
        """
        super().__init__()
        if not 0.0 <= alpha <= 1.0:
            raise InputError(f"HybridLoss: alpha must be in [0, 1], got {alpha}")
        self.alpha = alpha
        self.margin = margin
        self.squared = squared

    def forward(self, out_pos: dict[str, Tensor], out_neg: dict[str, Tensor]) -> dict[str, Tensor]:
        """Return ``{"loss", "bce", "hinge"}``."""
        bce = bce_cost_loss(
            _get(out_pos, "logit", "out_pos", "HybridLoss"), _get(out_neg, "logit", "out_neg", "HybridLoss")
        )
        hinge = hinge_loss(
            _get(out_pos, "similarity", "out_pos", "HybridLoss"),
            _get(out_neg, "similarity", "out_neg", "HybridLoss"),
            self.margin,
            self.squared,
        )
        return {"loss": self.alpha * bce + (1.0 - self.alpha) * hinge, "bce": bce, "hinge": hinge}

    def extra_repr(self) -> str:
        """Show the hyperparameters."""
        return f"alpha={self.alpha}, margin={self.margin}, squared={self.squared}"
