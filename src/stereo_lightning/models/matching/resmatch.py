r"""λ-ResMatch matching-cost networks (Shaked & Wolf, CVPR 2017, §3), defaults of the authors' implementation.

Description tower: ``num_stacks`` × [scaling conv 3×3 (unpadded; padded by 1 at test time) + ReLU → outer
λ-residual block of ``inner_blocks`` inner λ-blocks]. With ``num_stacks = 5`` the training receptive field is
11×11 whatever the number of residual blocks (their convolutions keep the size).

Heads (``head``):

* ``"fast"``: L2-normalised dot product (ResMatch-fast: 5 stacks of one inner block, trained with the hinge loss);
* ``"accurate"``: decision MLP on ``concat(u_L, u_R)`` (4 hidden FC layers; Middlebury 3), BCE loss;
* ``"hybrid"``: both; the dot head normalises, the decision head (5 hidden FC layers, as in the authors'
  implementation) gives the test-time cost. Trained with ``0.8·BCE + 0.2·hinge`` (§3.3).

Every shortcut is selectable (``inner_shortcut``/``outer_shortcut``: ``lambda`` | ``identity`` (A) | ``conv``
(B/C) | ``conv_lambda`` (D) | ``none``), so the paper's Table 3 ablation is a configuration change. Paper vs
implementation: the paper puts a ReLU after every inner block (``relu_after_block=True``), the authors'
implementation does not (default).
"""

from __future__ import annotations

from typing import Literal

from torch import Tensor, nn

from stereo_lightning.checks import check_choice, check_positive_int
from stereo_lightning.errors import InputError
from stereo_lightning.models.layers import (
    SHORTCUT_TYPES,
    DecisionMLP,
    OuterResidualBlock,
    Shortcut,
    ShortcutType,
    conv2d,
    torch7_init_,
)
from stereo_lightning.models.matching.base import NETWORK_KINDS, MatchingNetwork

__all__ = ["LambdaResMatch", "ResMatchAccurate", "ResMatchFast", "ResMatchHybrid"]

_DEFAULT_FC_LAYERS = {"accurate": 4, "hybrid": 5}


class ResMatchStack(nn.Module):
    """One stage of the tower: scaling conv 3×3 + ReLU, then an :class:`OuterResidualBlock`."""

    def __init__(self, in_channels: int, channels: int, block: OuterResidualBlock) -> None:
        """Create the stage.

        Args:
            in_channels: input channels of the scaling convolution.
            channels: output channels (= the block's channels).
            block: the outer residual block.
        """
        super().__init__()
        self.scale_conv = nn.Conv2d(in_channels, channels, 3)
        self.block = block

    def forward(self, x: Tensor, same_padding: bool = False) -> Tensor:
        """Apply the stage; the scaling convolution is padded only when ``same_padding``."""
        x = conv2d(self.scale_conv, x, padding=1 if same_padding else 0, channels_last=same_padding, relu=True)
        return self.block(x)


class LambdaResMatch(MatchingNetwork):
    """λ-ResMatch: multilevel constant-highway (λ) residual description network with a fast, accurate or hybrid head.

    Example:
        >>> net = LambdaResMatch()  # the hybrid network of the paper
        >>> net.patch_size, len(net.lambda_values()), len(net.decision.layers)
        (11, 15, 6)
    """

    def __init__(
        self,
        in_channels: int = 1,
        head: Literal["fast", "accurate", "hybrid"] = "hybrid",
        num_stacks: int = 5,
        inner_blocks: int = 2,
        num_features: int = 112,
        inner_shortcut: ShortcutType = "lambda",
        outer_shortcut: ShortcutType = "lambda",
        relu_after_block: bool = False,
        fc_layers: int | None = None,
        fc_units: int = 384,
        normalize_fast: bool = True,
    ) -> None:
        """Create the network.

        Args:
            in_channels: image channels (resmatch uses RGB, 3; MC-CNN gray, 1).
            head: ``"fast"`` | ``"accurate"`` | ``"hybrid"``.
            num_stacks: scaling-conv + outer-block stages (5 → 11×11 patches).
            inner_blocks: inner λ-blocks per outer block (fast 1, accurate/hybrid 2); with 1 there is no outer
                shortcut, as in the authors' implementation.
            num_features: feature maps of the description network (112 in the authors' implementation).
            inner_shortcut: shortcut of the inner blocks (λ-ResMatch: ``"lambda"``).
            outer_shortcut: shortcut of the outer blocks (λ-ResMatch: ``"lambda"``).
            relu_after_block: ReLU after each inner block (paper) — except the very last one, so the descriptor
                is not forced non-negative; the authors' implementation has none (default ``False``).
            fc_layers: hidden layers of the decision network; ``None`` → 4 (accurate; set 3 for Middlebury) or
                5 (hybrid, as in the authors' implementation). Must be ``None`` for ``head="fast"``.
            fc_units: units per hidden FC layer (384 in the authors' implementation).
            normalize_fast: L2-normalise the descriptors before the dot product of the similarity head.

        Raises:
            InputError: on an unknown head/shortcut, non-positive sizes, or ``fc_layers`` with a fast head.
        """
        name = type(self).__name__
        check_choice(head, NETWORK_KINDS, "head", name)
        if head == "fast" and fc_layers is not None:
            raise InputError(f"{name}: fc_layers must be None for head='fast' (there is no decision network)")
        super().__init__(in_channels, 2 * num_stacks + 1, num_features, head, normalize_fast)
        self.num_stacks = check_positive_int(num_stacks, "num_stacks", name, minimum=1)
        self.inner_blocks = check_positive_int(inner_blocks, "inner_blocks", name, minimum=1)
        self.inner_shortcut = check_choice(inner_shortcut, SHORTCUT_TYPES, "inner_shortcut", name)
        self.outer_shortcut = check_choice(outer_shortcut, SHORTCUT_TYPES, "outer_shortcut", name)
        self.relu_after_block = relu_after_block
        stacks = []
        for s in range(num_stacks):
            flags = [relu_after_block] * inner_blocks
            if s == num_stacks - 1:
                flags[-1] = False
            block = OuterResidualBlock(num_features, inner_blocks, inner_shortcut, outer_shortcut, flags)
            stacks.append(ResMatchStack(in_channels if s == 0 else num_features, num_features, block))
        self.stacks = nn.ModuleList(stacks)
        if head != "fast":
            hidden_layers = _DEFAULT_FC_LAYERS[head] if fc_layers is None else fc_layers
            self.decision = DecisionMLP(num_features, fc_units, hidden_layers)
        torch7_init_(self)

    @property
    def full_receptive_field(self) -> int:
        """Receptive field with every convolution padded: scaling convs plus two convs per inner block."""
        return 1 + 2 * self.num_stacks * (1 + 2 * self.inner_blocks)

    def _describe(self, x: Tensor, same_padding: bool) -> Tensor:
        for stack in self.stacks:
            x = stack(x, same_padding)
        return x

    def _blocks(self) -> list[OuterResidualBlock]:
        blocks = []
        for stack in self.stacks:
            assert isinstance(stack, ResMatchStack)
            blocks.append(stack.block)
        return blocks

    def lambda_values(self) -> dict[str, float]:
        """Every λ by name: ``stack{i}.inner{k}`` (inner shortcut of block k) and ``stack{i}.outer`` (0-based)."""
        values: dict[str, float] = {}
        for i, block in enumerate(self._blocks()):
            for k, inner in enumerate(block.blocks()):
                values.update(_gate_values(inner.shortcut, f"stack{i}.inner{k}"))
            values.update(_gate_values(block.shortcut, f"stack{i}.outer"))
        return values

    def outer_lambda_products(self) -> dict[str, float]:
        """Per outer block ``stack{i}``: ``λ0 + λ1·λ2`` (appendix of the paper), the input's skip weight.

        Empty when the blocks have no outer shortcut (one inner block, or ``outer_shortcut="none"``); blocks
        with convolution shortcuts (no scalar weight) are left out.
        """
        products: dict[str, float] = {}
        for i, block in enumerate(self._blocks()):
            value = block.unrolled_skip_weight()
            if value is not None:
                products[f"stack{i}"] = value
        return products


def _gate_values(shortcut: Shortcut | None, name: str) -> dict[str, float]:
    """``{name: λ}`` for a shortcut with a learnable gate (``lambda``, ``conv_lambda``), else ``{}``."""
    if shortcut is None or shortcut.scale is None:
        return {}
    return {name: float(shortcut.scale.weight.detach())}


class ResMatchFast(LambdaResMatch):
    """ResMatch-fast as the authors build it: 5 stacks of [scaling conv → one inner λ-block], normalised dot product."""

    def __init__(
        self,
        in_channels: int = 1,
        num_stacks: int = 5,
        inner_blocks: int = 1,
        num_features: int = 112,
        inner_shortcut: ShortcutType = "lambda",
        outer_shortcut: ShortcutType = "lambda",
        relu_after_block: bool = False,
        normalize_fast: bool = True,
    ) -> None:
        """Create the network (arguments as :class:`LambdaResMatch`, ``head="fast"``)."""
        super().__init__(in_channels, "fast", num_stacks, inner_blocks, num_features, inner_shortcut, outer_shortcut,
                         relu_after_block, normalize_fast=normalize_fast)


class ResMatchAccurate(LambdaResMatch):
    """ResMatch-accurate: 5 stacks with outer blocks of two inner λ-blocks, decision MLP (4 hidden FC)."""

    def __init__(
        self,
        in_channels: int = 1,
        num_stacks: int = 5,
        inner_blocks: int = 2,
        num_features: int = 112,
        inner_shortcut: ShortcutType = "lambda",
        outer_shortcut: ShortcutType = "lambda",
        relu_after_block: bool = False,
        fc_layers: int = 4,
        fc_units: int = 384,
    ) -> None:
        """Create the network (arguments as :class:`LambdaResMatch`, ``head="accurate"``; Middlebury: fc_layers 3)."""
        super().__init__(in_channels, "accurate", num_stacks, inner_blocks, num_features, inner_shortcut,
                         outer_shortcut, relu_after_block, fc_layers, fc_units)


class ResMatchHybrid(LambdaResMatch):
    """λ-ResMatch hybrid (the paper's network): accurate tower, normalised dot head + decision head (5 hidden FC)."""

    def __init__(
        self,
        in_channels: int = 1,
        num_stacks: int = 5,
        inner_blocks: int = 2,
        num_features: int = 112,
        inner_shortcut: ShortcutType = "lambda",
        outer_shortcut: ShortcutType = "lambda",
        relu_after_block: bool = False,
        fc_layers: int = 5,
        fc_units: int = 384,
        normalize_fast: bool = True,
    ) -> None:
        """Create the network (arguments as :class:`LambdaResMatch`, ``head="hybrid"``)."""
        super().__init__(in_channels, "hybrid", num_stacks, inner_blocks, num_features, inner_shortcut,
                         outer_shortcut, relu_after_block, fc_layers, fc_units, normalize_fast)
