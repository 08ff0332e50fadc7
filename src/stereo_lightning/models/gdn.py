r"""The Global Disparity Network (GDN) with a reflective confidence head (Shaked & Wolf, CVPR 2017, §4).

The network reads a window of the post-aggregation (CBCA + SGM + CBCA) cost volume after the transform
:math:`x = 1 - \tanh(C)` and scores every disparity of its centre pixel::

    x (D, 9, 9) -> conv3x3 D->D, ReLU -> conv3x3 D->2D, ReLU -> conv3x3 2D->2D, ReLU -> conv3x3 2D->D, ReLU
                -> FC1 (1x1, D->D), ReLU -> FC2, ReLU -> FC3 (no ReLU by default)  = scores y (D)
    log_prob   = log_softmax(y)                                   (disparity = argmax)
    confidence = sigmoid(FC5(ReLU(FC4(y))))     FC4: D->D, FC5: D->1 (fed the raw scores; gradient reaches the trunk)

**Two modes, one set of weights.** In training (:meth:`GlobalDisparityNetwork.forward`) the four 3×3 convolutions
are unpadded, so a 9×9 patch shrinks to 1×1. At test time (:meth:`GlobalDisparityNetwork.forward_dense`,
:meth:`GlobalDisparityNetwork.select`) the network runs fully convolutionally over a whole ``(B, D, H, W)``
volume, every 3×3 convolution zero-padded by one and the FC layers applied per pixel, as the reference code does
(``border="pad"``). Near the image border that differs from the training patches, which are cut from the volume
with zeros outside the image: ``border="extend"`` instead extends the *input* by zeros and keeps the intermediate
features outside the image, which reproduces the patch-mode output at every pixel.

**Tiling.** The dense mode processes bands of ``tile_rows`` output rows; each band reads 4 extra input rows above
and below (the receptive field of the four stacked 3×3 convolutions) and shrinks by one row per convolution, so the
result equals the untiled run (to float rounding) while the activation memory is bounded by the band. The default
band height fits :data:`DEFAULT_MEMORY_BUDGET`.

**Precision.** ``precision="auto"`` computes the convolutions and FC layers in bfloat16 where the device runs it
natively (:func:`native_bf16`: CPUs with AVX512-BF16 or AMX through oneDNN, CUDA GPUs with bf16 tensor cores), in
float32 elsewhere; parameters stay float32 (gradients flow through the casts), log-softmax and sigmoid run in
float32, and every output is float32. ``precision="fp32"`` forces float32.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from stereo_lightning.errors import InputError
from stereo_lightning.models.gdn_input import (
    OUT_OF_RANGE_COST,
    InputWriter,
    Precision,
    cost_to_gdn_input,
    native_bf16,
    pad_disparity_planes,
    write_gdn_input,
)
from stereo_lightning.models.layers import _fused_conv_relu, conv2d, torch7_init_

__all__ = [
    "DEFAULT_MEMORY_BUDGET",
    "OUT_OF_RANGE_COST",
    "BorderMode",
    "GlobalDisparityNetwork",
    "InputWriter",
    "Precision",
    "cost_to_gdn_input",
    "native_bf16",
    "pad_disparity_planes",
    "write_gdn_input",
]

BorderMode = Literal["pad", "extend"]
"""Dense-mode border handling: ``pad`` zero-pads every 3×3 convolution (reference test network); ``extend``
extends the input by zeros, which reproduces the training patches (zero outside the image) at every pixel."""

#: Activation memory (bytes) that the automatic band height of the dense mode aims at.
DEFAULT_MEMORY_BUDGET = 512 * 2**20

_CONV_CHANNELS = ((1, 1), (1, 2), (2, 2), (2, 1))  # (in, out) multiples of D of the four 3x3 convolutions
_HALO = len(_CONV_CHANNELS)  # one row / column of context per 3x3 convolution


def fill_band(band: Tensor, x: Tensor, r0: int, r1: int, halo: int, input_writer: InputWriter | None) -> Tensor:
    """Write the rows ``r0 - halo ... r1 + halo`` of the volume ``x`` into the zeroed ``band`` and return it.

    ``band`` is ``(B, D, r1 - r0 + 2 halo, W + 2 halo)`` (columns ``-halo ... W + halo``): the network input inside
    the image, zero outside. ``input_writer`` (if given) writes the input from the raw volume rows, else they are
    copied.
    """
    height, width = x.shape[-2:]
    a, b = max(0, r0 - halo), min(height, r1 + halo)
    inside = band[:, :, halo - (r0 - a): halo - (r0 - a) + (b - a), halo: halo + width]
    if input_writer is None:
        inside.copy_(x[:, :, a:b])
    else:
        input_writer(x[:, :, a:b], inside)
    return band


def _check_positive(value: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"GlobalDisparityNetwork: {name} must be a positive int, got {value!r}")
    return value


def _zero_outside(t: Tensor, top: int, bottom: int, side: int) -> Tensor:
    """Zero ``top`` / ``bottom`` rows and ``side`` columns on both sides (positions outside the image)."""
    if top <= 0 and bottom <= 0 and side <= 0:
        return t
    if torch.is_grad_enabled():
        t = t.clone()  # the ReLU that produced ``t`` keeps it for its backward pass
    if top > 0:
        t[:, :, :top].zero_()
    if bottom > 0:
        t[:, :, t.shape[2] - bottom:].zero_()
    if side > 0:
        t[:, :, :, :side].zero_()
        t[:, :, :, t.shape[3] - side:].zero_()
    return t


_Layer = tuple[Tensor, "Tensor | None", bool]  # (4-D weight, bias, ReLU after)


def _apply_layer(x: Tensor, layer: _Layer, channels_last: bool) -> Tensor:
    """One prepared unpadded convolution (weights already in ``x``'s dtype and layout), ReLU'd if asked."""
    weight, bias, relu = layer
    if relu and channels_last and x.device.type == "cpu" and not torch.is_grad_enabled():
        y = _fused_conv_relu(x, weight, bias, 0)  # the ReLU as a oneDNN post-op
        if y is not None and y.is_contiguous(memory_format=torch.channels_last):
            return y
    y = F.conv2d(x, weight, bias)
    if channels_last and not y.is_contiguous(memory_format=torch.channels_last):
        y = y.contiguous(memory_format=torch.channels_last)
    return F.relu(y, inplace=not torch.is_grad_enabled()) if relu else y


def _pixel_linear(x: Tensor, layer: _Layer) -> Tensor:
    """A prepared 1×1 layer as a GEMM on the ``(pixels, C)`` view of ``x`` -> ``(pixels, C_out)``.

    Faster than a 1×1 convolution for the unfused FC3 and for FC5 (one output channel) on CPU.
    """
    weight, bias, relu = layer
    rows = x.permute(0, 2, 3, 1).reshape(-1, x.shape[1])  # a view when x is channels-last
    matrix = weight.reshape(weight.shape[0], -1)
    y = torch.mm(rows, matrix.t()) if bias is None else torch.addmm(bias, rows, matrix.t())
    return y.relu_() if relu else y


class GlobalDisparityNetwork(nn.Module):
    r"""The GDN "reflective" network (Shaked & Wolf, CVPR 2017, §4.1 and Fig. 4, as in the authors' implementation).

    Layers (``D = num_disp``): four 3×3 convolutions D→D→2D→2D→D, each followed by a ReLU and **without bias**;
    FC1-FC3, 1×1 convolutions D→D (ReLU after FC1 and FC2; after FC3 only with ``relu_after_fc3``); the
    log-softmax head over the FC3 scores and the confidence head FC4 (D→D, linear) + ReLU + FC5 (D→1, linear) +
    sigmoid on the raw FC3 scores. Parameter count: :math:`85D^2 + 2D + 1` (:math:`+3D` with ``fc_bias``).

    Initialisation (the authors' implementation): every convolution weight, the 3×3 ones and the 1×1 FC1-FC3, is
    drawn from :math:`\mathcal N(0, \sqrt{2 / (k^2 n_{out})})` (``k = 1`` for FC1-FC3, which the reference builds as
    1×1 ``SpatialConvolution`` and therefore initialises and strips of their biases like every convolution); FC4
    and FC5 are linear layers: Torch-7 default weights :math:`U(\pm 1/\sqrt{\text{fan\_in}})` and zero biases.

    Args:
        num_disp: ``D``, the number of disparities scored (input channels; 228 for KITTI).
        relu_after_fc3: apply a ReLU to the FC3 scores. Code default ``False``; the paper's figure has a ReLU
            after every layer; the authors' code has none.
        fc_bias: give FC1-FC3 biases (initialised at 0). Code default ``False`` (cuDNN ≥ v4 builds drop every
            convolution bias, 1×1 included); ``True`` is the pre-v4 behaviour.
        precision: ``"auto"`` (bfloat16 where :func:`native_bf16`, else float32), ``"bf16"`` or ``"fp32"``.
        channels_last: run the dense mode in the channels-last layout (``None``: on CPU, where the oneDNN
            convolutions are several times faster in it, and on CUDA, the tensor-core layout of cuDNN; the CUDA
            choice is not measured here). The 9×9 training patches always run channels-first (measured ~10 %
            faster on an AMX CPU).
        tile_rows: output rows per band of the dense mode (``None``: sized to ``memory_budget``).
        memory_budget: activation bytes the automatic band height aims at.
        residual_scale: ``None`` (default): the paper's network. A positive number ``s``: the residual-to-WTA
            start (our addition): the scores are ``scale * x(centre pixel, d) + FC3(...)`` with a learnable
            ``scale`` initialised to ``s`` and FC3 zero-initialised, so the untrained network *is*
            winner-takes-all (the input is ``1 - tanh(C)``: the largest input is the lowest cost) and training
            moves from there. The residual is added in float32 from the float32 input, so the start reproduces
            WTA exactly (ties: the first maximum, as WTA).

    Attributes:
        patch_size: 9, the training window (receptive field).
        num_disp: ``D``.
    """

    patch_size: int = 2 * _HALO + 1

    def __init__(
        self,
        num_disp: int,
        *,
        relu_after_fc3: bool = False,
        fc_bias: bool = False,
        precision: Precision = "auto",
        channels_last: bool | None = None,
        tile_rows: int | None = None,
        memory_budget: int = DEFAULT_MEMORY_BUDGET,
        residual_scale: float | None = None,
    ) -> None:
        super().__init__()
        self.num_disp = _check_positive(num_disp, "num_disp")
        if precision not in ("auto", "bf16", "fp32"):
            raise InputError(f"GlobalDisparityNetwork: precision must be 'auto', 'bf16' or 'fp32', got {precision!r}")
        self.precision: Precision = precision
        self.relu_after_fc3 = bool(relu_after_fc3)
        self.channels_last = channels_last
        self.tile_rows = None if tile_rows is None else _check_positive(tile_rows, "tile_rows")
        self.memory_budget = _check_positive(memory_budget, "memory_budget")
        d = self.num_disp
        self.convs: nn.ModuleList = nn.ModuleList(nn.Conv2d(a * d, b * d, 3, bias=False) for a, b in _CONV_CHANNELS)
        self.fc: nn.ModuleList = nn.ModuleList(nn.Conv2d(d, d, 1, bias=fc_bias) for _ in range(3))
        self.conf_hidden = nn.Linear(d, d)  # FC4
        self.conf_out = nn.Linear(d, 1)  # FC5
        self.residual_scale: nn.Parameter | None = None
        if residual_scale is not None:
            if isinstance(residual_scale, bool) or not isinstance(residual_scale, (int, float)) or \
                    not math.isfinite(residual_scale) or residual_scale <= 0:
                raise InputError(f"GlobalDisparityNetwork: residual_scale must be None or a positive number, got "
                                 f"{residual_scale!r}")
            self.residual_init = float(residual_scale)
            self.residual_scale = nn.Parameter(torch.tensor(self.residual_init))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Re-initialise every parameter as described in the class docstring."""
        with torch.no_grad():
            for conv in (*self._layers(self.convs), *self._layers(self.fc)):
                k = conv.kernel_size[0] * conv.kernel_size[1]
                conv.weight.normal_(0.0, math.sqrt(2.0 / (k * conv.out_channels)))
                if conv.bias is not None:
                    conv.bias.zero_()
            for lin in (self.conf_hidden, self.conf_out):
                torch7_init_(lin)
                lin.bias.zero_()
            if self.residual_scale is not None:  # the residual start: the untrained network is WTA
                self.residual_scale.fill_(self.residual_init)
                self._layers(self.fc)[2].weight.zero_()

    def extra_repr(self) -> str:
        """Show the options."""
        residual = "" if self.residual_scale is None else f", residual_scale={float(self.residual_scale.detach()):.4g}"
        return (f"num_disp={self.num_disp}, relu_after_fc3={self.relu_after_fc3}, precision={self.precision!r}, "
                f"tile_rows={self.tile_rows}{residual}")

    # ------------------------------------------------------------------ helpers
    def compute_dtype(self, device: torch.device | str) -> torch.dtype:
        """The dtype of the convolutions and FC layers on ``device`` under :attr:`precision`."""
        if self.precision == "bf16" or (self.precision == "auto" and native_bf16(device)):
            return torch.bfloat16
        return torch.float32

    def flops_per_sample(self) -> int:
        """Multiply-add FLOPs (2 per MAC) of one 9×9 training patch, forward only."""
        d, total, size = self.num_disp, 0, self.patch_size
        for a, b in _CONV_CHANNELS:
            size -= 2
            total += 2 * 9 * a * d * b * d * size * size
        return total + self._head_flops()

    def flops_per_pixel(self) -> int:
        """Multiply-add FLOPs (2 per MAC) per output pixel of the dense (fully convolutional) forward."""
        d = self.num_disp
        return sum(2 * 9 * a * d * b * d for a, b in _CONV_CHANNELS) + self._head_flops()

    def _head_flops(self) -> int:
        d = self.num_disp
        return 2 * (3 * d * d + d * d + d)

    def _layers(self, group: nn.ModuleList) -> list[nn.Conv2d]:
        return [m for m in group if isinstance(m, nn.Conv2d)]

    def _prepared(self, dtype: torch.dtype, channels_last: bool) -> tuple[list[_Layer], list[_Layer], list[_Layer]]:
        """Every layer as a 4-D weight in ``dtype`` (and layout), cast once per dense call: trunk, FC1-3, FC4-5."""
        fmt = torch.channels_last if channels_last else torch.contiguous_format

        def prep(weight: Tensor, bias: Tensor | None, relu: bool) -> _Layer:
            w = weight.detach().to(dtype)
            w = (w if w.dim() == 4 else w[:, :, None, None]).contiguous(memory_format=fmt)
            return w, (bias.detach().to(dtype) if bias is not None else None), relu

        trunk = [prep(c.weight, None, True) for c in self._layers(self.convs)]
        fcs = [prep(f.weight, f.bias, i < 2 or self.relu_after_fc3) for i, f in enumerate(self._layers(self.fc))]
        head = [prep(self.conf_hidden.weight, self.conf_hidden.bias, True),
                prep(self.conf_out.weight, self.conf_out.bias, False)]
        return trunk, fcs, head

    def _scores(self, h: Tensor, channels_last: bool) -> Tensor:
        """FC1-FC3 as 1×1 convolutions on ``(B, D, h, w)`` trunk features -> scores, same layout and dtype."""
        for i, fc in enumerate(self._layers(self.fc)):
            h = conv2d(fc, h, 0, channels_last=channels_last, relu=i < 2 or self.relu_after_fc3)
        return h

    def _confidence_logit(self, scores: Tensor) -> Tensor:
        """FC4 + ReLU + FC5 on ``(N, D)`` scores -> float32 ``(N,)`` logits."""
        dtype = scores.dtype
        hidden = F.relu(F.linear(scores, self.conf_hidden.weight.to(dtype), self.conf_hidden.bias.to(dtype)))
        return F.linear(hidden, self.conf_out.weight.to(dtype), self.conf_out.bias.to(dtype)).squeeze(-1).float()

    def _check_input(self, x: Tensor, fn: str) -> None:
        if not isinstance(x, Tensor):
            raise TypeError(f"GlobalDisparityNetwork.{fn}: x must be a torch.Tensor, got {type(x).__name__}")
        if x.dim() != 4 or x.shape[1] != self.num_disp:
            raise ValueError(f"GlobalDisparityNetwork.{fn}: x must be (B, num_disp={self.num_disp}, H, W), "
                             f"got shape {tuple(x.shape)}")
        if not x.is_floating_point():
            raise TypeError(f"GlobalDisparityNetwork.{fn}: x must be a floating point tensor, got {x.dtype}")
        if min(x.shape) == 0:
            raise ValueError(f"GlobalDisparityNetwork.{fn}: x must not be empty, got shape {tuple(x.shape)}")

    # ------------------------------------------------------------------ training (patch and tile) modes
    def _valid_scores(self, x: Tensor) -> Tensor:
        """Unpadded trunk + FC1-FC3 (+ the float32 residual) on ``(B, D, h + 8, w + 8)`` -> float32 ``(B, D, h, w)``."""
        h = x.to(self.compute_dtype(x.device))
        for conv in self._layers(self.convs):
            h = conv2d(conv, h, 0, relu=True)
        scores = self._scores(h, False).float()
        if self.residual_scale is not None:
            centre = x[:, :, _HALO:x.shape[2] - _HALO, _HALO:x.shape[3] - _HALO].float()
            scores = scores + self.residual_scale * centre
        return scores

    def _heads(self, scores: Tensor) -> dict[str, Tensor]:
        """The output dict of float32 ``(N, D)`` scores: log-probabilities and the confidence head."""
        logit = self._confidence_logit(scores.to(self.compute_dtype(scores.device)))
        return {"log_prob": F.log_softmax(scores, dim=1), "scores": scores,
                "confidence": torch.sigmoid(logit), "confidence_logit": logit}

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        """Score the centre pixel of each 9×9 patch (unpadded convolutions, 9×9 -> 1×1).

        Args:
            x: ``(B, D, 9, 9)`` patches of ``1 - tanh(C)``, zero outside the image.

        Returns:
            float32 tensors: ``"log_prob"`` ``(B, D)`` (log-softmax of the scores), ``"scores"`` ``(B, D)`` (FC3),
            ``"confidence"`` ``(B,)`` (the sigmoid probability) and ``"confidence_logit"`` ``(B,)`` (its logit,
            for a numerically stable BCE).
        """
        self._check_input(x, "forward")
        if x.shape[-2:] != (self.patch_size, self.patch_size):
            raise ValueError(f"GlobalDisparityNetwork.forward: x must be (B, D, {self.patch_size}, "
                             f"{self.patch_size}) patches, got shape {tuple(x.shape)}; use forward_tiles for tiles "
                             "and forward_dense for volumes")
        return self._heads(self._valid_scores(x).flatten(1))

    def forward_tiles(self, x: Tensor, pixels: Tensor | None = None) -> dict[str, Tensor]:
        """Dense training forward: score every output pixel of tiles read with a 4-pixel margin (valid convolutions).

        A valid convolution of a ``(h + 8) × (w + 8)`` tile computes, at each of its ``h × w`` output pixels, exactly
        what :meth:`forward` computes on the 9×9 patch around it (the same weights, the same zeros outside the
        image), at about 1/15 of the FLOPs per pixel of the patch mode for a 64×64 tile (the 9×9 windows of
        neighbouring pixels share their intermediate features).

        Args:
            x: ``(B, D, h + 8, w + 8)`` tiles of ``1 - tanh(C)``, zero outside the image.
            pixels: optional bool ``(B, h, w)``: the output pixels to return (e.g. those with ground truth); the
                confidence head runs on those only. ``None``: every pixel.

        Returns:
            The dict of :meth:`forward` over the selected pixels in ``(tile, row, col)`` order: ``"log_prob"`` and
            ``"scores"`` ``(N, D)``, ``"confidence"`` and ``"confidence_logit"`` ``(N,)``.
        """
        self._check_input(x, "forward_tiles")
        if x.shape[2] <= 2 * _HALO or x.shape[3] <= 2 * _HALO:
            raise ValueError(f"GlobalDisparityNetwork.forward_tiles: tiles must be larger than {2 * _HALO} pixels "
                             f"(a {2 * _HALO}-pixel margin around the output), got shape {tuple(x.shape)}")
        scores = self._valid_scores(x).permute(0, 2, 3, 1)  # (B, h, w, D)
        if pixels is None:
            flat = scores.reshape(-1, self.num_disp)
        else:
            if tuple(pixels.shape) != tuple(scores.shape[:3]) or pixels.dtype != torch.bool:
                raise ValueError(f"GlobalDisparityNetwork.forward_tiles: pixels must be a bool "
                                 f"{tuple(scores.shape[:3])} mask, got {pixels.dtype} {tuple(pixels.shape)}")
            flat = scores[pixels]
        return self._heads(flat)

    # ------------------------------------------------------------------ dense (fully convolutional) mode
    def band_rows(self, tile_rows: int | None, batch: int, width: int, dtype: torch.dtype) -> int:
        """Rows per band of the dense mode: ``tile_rows``, else the network's, else :meth:`auto_tile_rows`."""
        rows = tile_rows if tile_rows is not None else self.tile_rows
        rows = rows if rows is not None else self.auto_tile_rows(batch, width, dtype)
        if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:
            raise InputError(f"{type(self).__name__}: tile_rows must be a positive int, got {rows!r}")
        return rows

    def auto_tile_rows(self, batch: int, width: int, dtype: torch.dtype) -> int:
        """Band height whose activations fit :attr:`memory_budget`.

        Per output row and batch element a band holds at most the input, two 2D-channel activations and the
        float32 head tensors (scores, log-probabilities and their temporaries, ~3 × D floats per pixel).
        """
        item = torch.empty((), dtype=dtype).element_size()
        d, w = self.num_disp, width + 2 * _HALO
        per_row = batch * w * d * (5 * item + 3 * 4)
        return max(1, self.memory_budget // per_row - 2 * _HALO)

    def _dense_bands(
        self,
        x: Tensor,
        consume: Callable[[int, int, Tensor, Tensor], None],
        *,
        tile_rows: int | None,
        border: BorderMode,
        input_writer: InputWriter | None,
        fn: str,
    ) -> None:
        """Run the dense network band by band, calling ``consume(r0, r1, scores, logit)`` per band.

        ``scores`` is ``(B * (r1 - r0) * W, D)`` in the compute dtype (pixels in row-major order) and ``logit``
        float32 ``(B * (r1 - r0) * W,)``.
        """
        if border not in ("pad", "extend"):
            raise InputError(f"GlobalDisparityNetwork.{fn}: border must be 'pad' or 'extend', got {border!r}")
        if input_writer is None:
            self._check_input(x, fn)
        elif x.dim() != 4 or min(x.shape) == 0:
            raise ValueError(f"GlobalDisparityNetwork.{fn}: the volume must be a non-empty (B, D, H, W) tensor, "
                             f"got shape {tuple(x.shape)}")
        batch, _, height, width = x.shape
        device = x.device
        dtype = self.compute_dtype(device)
        cl = self.channels_last if self.channels_last is not None else device.type in ("cpu", "cuda")
        rows = self.band_rows(tile_rows, batch, width, dtype)
        halo, d = _HALO, self.num_disp
        trunk, fcs, head = self._prepared(dtype, cl)
        for r0 in range(0, height, rows):
            r1 = min(height, r0 + rows)
            # Written straight into a channels-last buffer in the compute dtype (one pass over the band).
            buf = torch.zeros(batch, r1 - r0 + 2 * halo, width + 2 * halo, d, dtype=dtype, device=device)
            band = fill_band(buf.permute(0, 3, 1, 2), x, r0, r1, halo, input_writer)
            if not cl:
                band = band.contiguous()
            for i, layer in enumerate(trunk):
                band = _apply_layer(band, layer, cl)
                margin = halo - 1 - i  # rows r0 - margin ... r1 + margin, columns -margin ... W + margin
                if border == "pad":
                    # The reference network zero-pads every convolution: features outside the image are zero.
                    band = _zero_outside(band, margin - r0, r1 + margin - height, margin)
            for layer in fcs[:2]:
                band = _apply_layer(band, layer, cl)
            scores = _pixel_linear(band, fcs[2])  # FC3 as a GEMM on the (pixels, D) view
            if self.residual_scale is not None:
                scale = float(self.residual_scale.detach())
                scores = scores.float().add_(self._residual(x, r0, r1, input_writer), alpha=scale)
            hidden = _apply_layer(scores.to(dtype).view(batch, r1 - r0, width, d).permute(0, 3, 1, 2), head[0], cl)
            logit = _pixel_linear(hidden, head[1])  # FC5, a matrix-vector product
            consume(r0, r1, scores, logit.reshape(-1).float())

    def _residual(self, x: Tensor, r0: int, r1: int, input_writer: InputWriter | None) -> Tensor:
        """The float32 network input of rows ``r0:r1`` as ``(pixels, D)`` (row-major), for the residual start."""
        if input_writer is None:
            rows = x[:, :, r0:r1].float()
        else:
            rows = torch.empty((x.shape[0], self.num_disp, r1 - r0, x.shape[3]), device=x.device)
            input_writer(x[:, :, r0:r1], rows)
        return rows.permute(0, 2, 3, 1).reshape(-1, self.num_disp)

    def forward_dense(
        self,
        x: Tensor,
        *,
        tile_rows: int | None = None,
        border: BorderMode = "pad",
        input_writer: InputWriter | None = None,
    ) -> dict[str, Tensor]:
        """Run the network fully convolutionally on a whole volume (test mode; the FC layers act per pixel).

        Args:
            x: ``(B, D, H, W)`` volume of ``1 - tanh(C)`` (or any volume that ``input_writer`` turns into one).
            tile_rows: output rows per band (default :attr:`tile_rows`, else :meth:`auto_tile_rows`); the result
                does not depend on it.
            border: ``"pad"`` (every convolution zero-padded by one, the reference) or ``"extend"`` (zeros outside
                the image in the input only: the training patches' view of the border); see :data:`BorderMode`.
            input_writer: ``writer(rows_of_x, out)`` writes the network input of a band of rows of ``x`` into
                ``out``, a ``(B, num_disp, rows, W)`` strided view of the band buffer (default ``out.copy_``), e.g.
                :func:`write_gdn_input` to feed raw costs without materialising the transformed volume.

        Returns:
            float32 tensors: ``"log_prob"`` ``(B, D, H, W)``, ``"confidence"`` ``(B, 1, H, W)`` and
            ``"confidence_logit"`` ``(B, 1, H, W)``.
        """
        batch, _, height, width = x.shape if x.dim() == 4 else (0, 0, 0, 0)
        log_prob = torch.empty(batch, self.num_disp, height, width, device=x.device)
        logits = torch.empty(batch, 1, height, width, device=x.device)

        def consume(r0: int, r1: int, scores: Tensor, logit: Tensor) -> None:
            shape = (batch, r1 - r0, width)
            log_prob[:, :, r0:r1] = F.log_softmax(scores.float(), dim=-1).view(*shape, -1).permute(0, 3, 1, 2)
            logits[:, 0, r0:r1] = logit.view(shape)

        self._dense_bands(x, consume, tile_rows=tile_rows, border=border, input_writer=input_writer,
                          fn="forward_dense")
        return {"log_prob": log_prob, "confidence": torch.sigmoid(logits), "confidence_logit": logits}

    def select(
        self,
        x: Tensor,
        *,
        tile_rows: int | None = None,
        border: BorderMode = "pad",
        input_writer: InputWriter | None = None,
        max_disp: int | None = None,
    ) -> dict[str, Tensor]:
        """Dense forward reduced per pixel, without storing the ``(B, D, H, W)`` log-probabilities.

        Args:
            x: as :meth:`forward_dense`.
            tile_rows: as :meth:`forward_dense`.
            border: as :meth:`forward_dense`.
            input_writer: as :meth:`forward_dense`.
            max_disp: only disparities ``< max_disp`` compete in the argmax (``None``: all ``num_disp``), e.g. the
                planes a padded volume really has; the softmax still runs over all ``num_disp`` scores.

        Returns:
            float32 ``(B, 1, H, W)`` tensors: ``"disp"`` (argmax of the log-probabilities, the first one on ties),
            ``"confidence"`` (the sigmoid output), ``"confidence_logit"`` and ``"prob"`` (the softmax probability
            of the selected disparity, the PROB confidence measure).
        """
        if max_disp is not None and (isinstance(max_disp, bool) or not isinstance(max_disp, int)
                                     or not 1 <= max_disp <= self.num_disp):
            raise InputError(f"GlobalDisparityNetwork.select: max_disp must be an int in [1, num_disp="
                             f"{self.num_disp}], got {max_disp!r}")
        limit = self.num_disp if max_disp is None else max_disp
        batch, _, height, width = x.shape if x.dim() == 4 else (0, 0, 0, 0)
        out = {k: torch.empty(batch, 1, height, width, device=x.device)
               for k in ("disp", "confidence_logit", "prob")}

        def consume(r0: int, r1: int, scores: Tensor, logit: Tensor) -> None:
            shape = (batch, r1 - r0, width)
            if limit < self.num_disp:
                best, index = scores[:, :limit].max(dim=-1)  # the first maximum on ties
                top = scores.amax(dim=-1)
            else:
                best, index = scores.max(dim=-1)
                top = best
            # p(disp) = exp(s_disp - top) / sum_d exp(s_d - top), in the compute dtype (the sum accumulates in
            # float32 either way; in bfloat16 the result is rounded to 0.4 %, enough for a confidence ranking)
            denominator = torch.sub(scores, top[:, None]).exp_().sum(dim=-1).float()
            out["disp"][:, 0, r0:r1] = index.view(shape).to(torch.float32)
            out["prob"][:, 0, r0:r1] = (torch.exp((best - top).float()) / denominator).view(shape)
            out["confidence_logit"][:, 0, r0:r1] = logit.view(shape)

        self._dense_bands(x, consume, tile_rows=tile_rows, border=border, input_writer=input_writer,
                          fn="select")
        out["confidence"] = torch.sigmoid(out["confidence_logit"])
        return out
