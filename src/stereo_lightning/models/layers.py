"""Building blocks of the matching-cost networks.

* :func:`torch7_init_`: the Torch-7 default initialisation used by every matching-cost network.
* :func:`he_init_`: He et al. (2015) initialisation, an option for training from scratch on short budgets.
* :func:`l2_normalize`: per-pixel descriptor normalisation ``x / sqrt(sum(x^2) + eps)``.
* :class:`LambdaScale`: a learnable scalar gate ``lambda * x`` (the "constant highway" of λ-ResMatch).
* :class:`InnerResidualBlock` / :class:`OuterResidualBlock`: the two levels of λ-residual blocks.
* :class:`DecisionMLP`: the fully connected decision network of the accurate architectures.

Convolutions are applied through :func:`conv2d`, which casts the weights to the input dtype, so the same
modules run in float32 for training and in bfloat16 for fast full-image inference without copying the
network.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from typing import Literal, cast, get_args

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from stereo_lightning.errors import InputError

ShortcutType = Literal["lambda", "identity", "conv", "conv_lambda", "none"]
"""Shortcut of a residual block: ``lambda`` = λ·x (λ-ResMatch), ``identity`` = x (type A), ``conv`` = 1×1
convolution (types B/C), ``conv_lambda`` = λ·conv1×1(x) (type D), ``none`` = no shortcut (plain block)."""

SHORTCUT_TYPES: tuple[str, ...] = get_args(ShortcutType)


def _weight_layers(module: nn.Module) -> Iterator[nn.Conv2d | nn.Linear]:
    """The ``nn.Conv2d`` and ``nn.Linear`` layers among the modules of ``module`` (itself included)."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            yield m


def torch7_init_(module: nn.Module) -> nn.Module:
    """Initialise every convolution and linear layer of ``module`` as Torch-7 does by default.

    Weights and biases are drawn from ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` with
    ``fan_in = in_channels * kh * kw`` (convolutions) or ``in_features`` (linear layers). This is the
    initialisation of the MC-CNN and λ-ResMatch matching-cost networks (Torch's ``nn.SpatialConvolution`` and
    ``nn.Linear`` defaults). λ gates are not touched (they start at 1).

    Args:
        module: any module; its ``nn.Conv2d`` and ``nn.Linear`` submodules are re-initialised in place.

    Returns:
        ``module`` itself.
    """
    for m in _weight_layers(module):
        fan_in = m.weight[0].numel()
        bound = 1.0 / math.sqrt(fan_in)
        with torch.no_grad():
            m.weight.uniform_(-bound, bound)
            if m.bias is not None:
                m.bias.uniform_(-bound, bound)
    return module


def he_init_(module: nn.Module) -> nn.Module:
    """Initialise every convolution and linear layer of ``module`` as He et al. (ICCV 2015) for ReLU networks.

    Weights from ``U(-sqrt(6 / fan_in), sqrt(6 / fan_in))`` (variance ``2 / fan_in``, which keeps the activation
    scale through ReLU layers), biases zero. The Torch-7 default (:func:`torch7_init_`) has a third of the
    variance of a linear layer's input and shrinks the signal at every layer of a plain stack: MC-CNN accurate
    then starts with first-layer gradients around 1e-4 and, under SGD, stays on the BCE plateau (loss ln 2) for the
    600 steps tried. Meant for plain stacks: in a residual tower every shortcut sum adds the branch's variance.
    λ gates are not touched (they start at 1). Argument and result as :func:`torch7_init_`.
    """
    for m in _weight_layers(module):
        nn.init.kaiming_uniform_(m.weight, nonlinearity="relu")
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    return module


def l2_normalize(x: Tensor, dim: int = 1, eps: float = 1e-5) -> Tensor:
    """Normalise descriptors to (almost) unit length: ``x / sqrt(sum(x^2, dim) + eps)``.

    The ``eps`` inside the square root follows MC-CNN's ``Normalize2`` module, so a zero descriptor maps
    to zero instead of NaN.

    Args:
        x: descriptors, e.g. ``(B, F)`` or ``(B, F, H, W)``.
        dim: the feature dimension.
        eps: added to the squared norm.

    Returns:
        A tensor of the same shape and dtype; the reduction runs in at least float32.
    """
    acc = x.float() if x.dtype in (torch.float16, torch.bfloat16) else x
    inv = torch.rsqrt(acc.pow(2).sum(dim=dim, keepdim=True) + eps)
    return (acc * inv).to(x.dtype)


_fused_relu_failed: set[torch.dtype] = set()
"""Dtypes for which the oneDNN fused convolution + ReLU failed once (e.g. bfloat16 on a CPU without it)."""


def _fused_conv_relu(x: Tensor, weight: Tensor, bias: Tensor | None, padding: int) -> Tensor | None:
    """Run a oneDNN convolution with the ReLU as a post-op (one pass less over the output); ``None`` if unavailable.

    A failure turns the fused path off for that dtype only, so a bfloat16 failure keeps the float32 one.
    """
    op = getattr(torch.ops.mkldnn, "_convolution_pointwise", None) if x.dtype not in _fused_relu_failed else None
    if op is None:
        return None
    try:
        return op(x, weight, bias, [padding, padding], [1, 1], [1, 1], 1, "relu", [], "")
    except (RuntimeError, TypeError):  # an older / newer signature, or a build without oneDNN for this dtype
        _fused_relu_failed.add(x.dtype)
        return None


def conv2d(conv: nn.Conv2d, x: Tensor, padding: int, channels_last: bool = False, relu: bool = False) -> Tensor:
    """Apply ``conv`` with an explicit zero ``padding``, casting its parameters to ``x.dtype``.

    The training networks use unpadded 3×3 convolutions on patches, the full-image networks pad every
    convolution by one ("same" output size); both share the same weights through this helper.

    Args:
        conv: the convolution whose parameters are used (its own ``padding`` is ignored).
        x: ``(B, C, H, W)`` input.
        padding: zero padding on each side.
        channels_last: run in and return the channels-last layout. Later convolutions keep it, which is ~1.5x
            (float32) to ~3x (bfloat16) faster on CPU for full images.
        relu: apply a ReLU to the result; for channels-last inference on the CPU it runs inside the oneDNN
            convolution (the same values, ~4 % faster on the full-image towers).
    """
    weight = conv.weight.to(x.dtype)
    bias = conv.bias.to(x.dtype) if conv.bias is not None else None
    if channels_last and torch._C._get_tracing_state() is not None:  # torch.jit.is_tracing(), typed
        channels_last = False  # a traced graph (ONNX, TorchScript) would freeze the strides below at one size
    if channels_last:
        if x.shape[1] == 1 and x.is_contiguous():
            # A 1-channel tensor is NCHW and NHWC at once; unambiguous NHWC strides make the backend pick the
            # channels-last kernel (and output) instead of converting a large output afterwards.
            x = x.as_strided(x.shape, (x.stride(0), 1, x.stride(2), 1))
        else:
            x = x.contiguous(memory_format=torch.channels_last)
        weight = weight.contiguous(memory_format=torch.channels_last)
        plain = conv.groups == 1 and tuple(conv.stride) == (1, 1) and tuple(conv.dilation) == (1, 1)
        if relu and plain and x.device.type == "cpu" and not torch.is_grad_enabled():
            y = _fused_conv_relu(x, weight, bias, padding)
            if y is not None and y.is_contiguous(memory_format=torch.channels_last):
                return y
    y = F.conv2d(x, weight, bias, stride=1, padding=padding)
    if channels_last and not y.is_contiguous(memory_format=torch.channels_last):
        y = y.contiguous(memory_format=torch.channels_last)
    return F.relu(y, inplace=True) if relu else y


class LambdaScale(nn.Module):
    """Multiply the input by one learnable scalar λ (Torch ``nn.Mul``), initialised to ``init``."""

    def __init__(self, init: float = 1.0) -> None:
        """Create the gate.

        Args:
            init: initial value of λ (1 emulates an identity shortcut).
        """
        super().__init__()
        self.weight = nn.Parameter(torch.full((), float(init)))

    def forward(self, x: Tensor) -> Tensor:
        """Return ``λ * x``."""
        return x * self.weight.to(x.dtype)

    def extra_repr(self) -> str:
        """Show the current λ."""
        return f"lambda={self.weight.item():.4g}"


class Shortcut(nn.Module):
    """The skip connection of a residual block, one of :data:`ShortcutType`."""

    def __init__(self, kind: ShortcutType, channels: int) -> None:
        """Create the shortcut.

        Args:
            kind: ``lambda`` | ``identity`` | ``conv`` | ``conv_lambda`` (``none`` is represented by the
                absence of a :class:`Shortcut`).
            channels: number of input (= output) channels.

        Raises:
            ValueError: on an unknown ``kind`` or ``kind="none"``.
        """
        super().__init__()
        if kind not in SHORTCUT_TYPES or kind == "none":
            raise InputError(f"Shortcut: kind must be one of {SHORTCUT_TYPES[:-1]}, got {kind!r}")
        self.kind = kind
        self.conv = nn.Conv2d(channels, channels, 1) if kind in ("conv", "conv_lambda") else None
        self.scale = LambdaScale() if kind in ("lambda", "conv_lambda") else None

    def forward(self, x: Tensor) -> Tensor:
        """Return the shortcut branch for ``x`` of shape ``(B, C, H, W)``."""
        if self.conv is not None:
            x = conv2d(self.conv, x, padding=0)
        if self.scale is not None:
            x = self.scale(x)
        return x

    @property
    def scalar_gate(self) -> float | None:
        """The scalar weight of the shortcut (λ, or 1 for identity); ``None`` for convolution shortcuts."""
        if self.kind == "identity":
            return 1.0
        if self.kind == "lambda":
            assert self.scale is not None
            return float(self.scale.weight.detach())
        return None

    def extra_repr(self) -> str:
        """Show the shortcut type."""
        return f"kind={self.kind!r}"


def make_shortcut(kind: ShortcutType, channels: int) -> Shortcut | None:
    """Build a :class:`Shortcut`, or ``None`` for ``kind="none"``.

    Raises:
        ValueError: on an unknown ``kind`` (the message lists the accepted values).
    """
    if kind not in SHORTCUT_TYPES:
        raise InputError(f"shortcut type must be one of {SHORTCUT_TYPES}, got {kind!r}")
    return None if kind == "none" else Shortcut(kind, channels)


class InnerResidualBlock(nn.Module):
    """Inner λ-residual block: ``y = f(x) + shortcut(x)``, ``f = conv3×3 → ReLU → conv3×3`` (both padded by 1).

    Both convolutions keep the spatial size, so the block does not change the receptive field of a
    patch-trained network. The authors' implementation has no ReLU after the sum; the paper (Shaked & Wolf,
    CVPR 2017, §3) has one (``relu_after=True``).
    """

    def __init__(self, channels: int, shortcut: ShortcutType = "lambda", relu_after: bool = False) -> None:
        """Create the block.

        Args:
            channels: input = output channels.
            shortcut: see :data:`ShortcutType`.
            relu_after: apply a ReLU after the sum.
        """
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3)
        self.conv2 = nn.Conv2d(channels, channels, 3)
        self.shortcut = make_shortcut(shortcut, channels)
        self.relu_after = relu_after

    def forward(self, x: Tensor) -> Tensor:
        """Return the block output, same shape as ``x`` ``(B, C, H, W)``."""
        y = conv2d(self.conv2, F.relu(conv2d(self.conv1, x, padding=1), inplace=True), padding=1)
        if self.shortcut is not None:
            y = y + self.shortcut(x)
        return F.relu(y, inplace=True) if self.relu_after else y


class OuterResidualBlock(nn.Module):
    """Outer λ-residual block: ``y = inner_n(...inner_1(x)) + shortcut_0(x)``.

    As in the authors' implementation, the outer shortcut only exists when there is more than one inner block.
    """

    def __init__(
        self,
        channels: int,
        inner_blocks: int = 2,
        inner_shortcut: ShortcutType = "lambda",
        outer_shortcut: ShortcutType = "lambda",
        relu_after: bool | list[bool] = False,
    ) -> None:
        """Create the block.

        Args:
            channels: input = output channels.
            inner_blocks: number of inner blocks (≥ 1).
            inner_shortcut: shortcut of every inner block.
            outer_shortcut: shortcut around all inner blocks (ignored when ``inner_blocks == 1``).
            relu_after: ReLU after each inner block; one flag for all, or one per inner block.

        Raises:
            ValueError: if ``inner_blocks < 1`` or ``relu_after`` has the wrong length.
        """
        super().__init__()
        if inner_blocks < 1:
            raise InputError(f"OuterResidualBlock: inner_blocks must be >= 1, got {inner_blocks}")
        flags = [relu_after] * inner_blocks if isinstance(relu_after, bool) else list(relu_after)
        if len(flags) != inner_blocks:
            raise InputError(f"OuterResidualBlock: relu_after needs {inner_blocks} flags, got {len(flags)}")
        self.inner = nn.ModuleList(InnerResidualBlock(channels, inner_shortcut, flag) for flag in flags)
        self.shortcut = make_shortcut(outer_shortcut, channels) if inner_blocks > 1 else None

    def forward(self, x: Tensor) -> Tensor:
        """Return the block output, same shape as ``x`` ``(B, C, H, W)``."""
        y = x
        for block in self.blocks():
            y = block(y)
        if self.shortcut is not None:
            y = y + self.shortcut(x)
        return y

    def blocks(self) -> list[InnerResidualBlock]:
        """The inner blocks, in order."""
        blocks = list(self.inner)
        assert all(isinstance(b, InnerResidualBlock) for b in blocks)
        return cast(list[InnerResidualBlock], blocks)

    def unrolled_skip_weight(self) -> float | None:
        """Weight of ``x`` in the unrolled block, ``λ0 + Π_k λk`` (paper eq. 3 and appendix).

        For two inner blocks this is ``λ0 + λ1·λ2``: the share of the input that skips the whole block.
        Identity shortcuts count as 1, missing inner shortcuts as 0. Returns ``None`` when the block has no
        outer shortcut or a shortcut is a convolution (no scalar weight).
        """
        if self.shortcut is None:
            return None
        outer = self.shortcut.scalar_gate
        if outer is None:
            return None
        product = 1.0
        for block in self.blocks():
            gate = 0.0 if block.shortcut is None else block.shortcut.scalar_gate
            if gate is None:
                return None
            product *= gate
        return outer + product


class DecisionMLP(nn.Module):
    """Decision network: ``concat(u_L, u_R) → num_hidden × [Linear + ReLU] → Linear(1)``.

    Outputs the pre-sigmoid logit; ``sigmoid(logit)`` is the matching *cost* (positive pair → 0). At test time
    :func:`stereo_lightning.models.decision_volume.decision_cost_volume` uses :attr:`layers` directly, as
    matrix products over (pairs, channels) rows, and splits the first layer into its left and right halves.
    """

    def __init__(self, num_features: int, hidden: int = 384, num_hidden: int = 4) -> None:
        """Create the network.

        Args:
            num_features: descriptor size ``F`` of one view (the input has ``2F`` values).
            hidden: units per hidden layer.
            num_hidden: number of hidden ``Linear + ReLU`` layers (≥ 1).

        Raises:
            ValueError: if a size is not positive.
        """
        super().__init__()
        if num_features < 1 or hidden < 1 or num_hidden < 1:
            raise InputError(
                f"DecisionMLP: num_features, hidden and num_hidden must be >= 1, got {num_features}, {hidden}, "
                f"{num_hidden}"
            )
        self.num_features = num_features
        sizes = [2 * num_features] + [hidden] * num_hidden
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.layers.append(nn.Linear(hidden, 1))

    def forward(self, desc_left: Tensor, desc_right: Tensor) -> Tensor:
        """Score descriptor pairs.

        Args:
            desc_left: ``(B, F)`` left descriptors.
            desc_right: ``(B, F)`` right descriptors.

        Returns:
            ``(B,)`` logits.
        """
        x = torch.cat([desc_left, desc_right], dim=1)
        for layer in self.hidden_layers():
            x = F.relu(F.linear(x, layer.weight.to(x.dtype), layer.bias.to(x.dtype)))
        last = self.layers[-1]
        assert isinstance(last, nn.Linear)
        return F.linear(x, last.weight.to(x.dtype), last.bias.to(x.dtype)).squeeze(1)

    def hidden_layers(self) -> Iterator[nn.Linear]:
        """Iterate over the hidden ``Linear`` layers (each followed by a ReLU)."""
        for layer in list(self.layers)[:-1]:
            assert isinstance(layer, nn.Linear)
            yield layer
