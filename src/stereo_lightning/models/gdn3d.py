r"""A disparity-equivariant Global Disparity Network: 3-D convolutions over (d, y, x) of the cost window.

The paper's GDN (:class:`~stereo_lightning.models.gdn.GlobalDisparityNetwork`) treats the ``D`` planes of its
9×9×D window as ``D`` input channels: every disparity has weights of its own, the network is tied to one ``D`` and
a disparity that is rare in the training data (e.g. ``d < 16`` on Middlebury at half size) trains its own weights
on few samples. :class:`EquivariantGDN` shares the weights along ``d`` instead::

    x (1, D, 9, 9) -> [input shift]
       -> conv3d k=(kd, 3, 3) 1->c1, ReLU -> ... -> conv3d c3->c4, ReLU     (valid in y, x: 9 -> 7 -> 5 -> 3 -> 1;
                                                                            zero-padded along d)
       -> per disparity: 1x1x1 c4->h, ReLU -> 1x1x1 h->1                    = scores y (D)   [+ residual base]
    log_prob   = log_softmax(y)
    confidence = sigmoid(MLP(max_d f, mean_d f, max p, entropy, top-2 margin))        (f: the c4 trunk features)

Shifting the window along ``d`` shifts the scores by the same amount, wherever a score's receptive field along
``d`` (``4 (kd // 2)`` planes each way) stays inside the volume (near the ends the zero padding of every layer
differs from planes of input 0), so every disparity trains the same weights and one network scores a volume of
any ``D``. ``num_disp`` is only the ``D`` of the training data, checked by the training task.

**Options.**

* ``input_shift``: replace the per-pixel cost ``C`` by ``C - min_d C`` before the transform, i.e. the input
  :math:`x = 1 - \tanh(C)` by :math:`x' = 1 - \tanh(C - C_{\min})`. After SGM the costs are large and ``1 - tanh``
  saturates: ~8 of 128 planes stay above 0.01; the shift puts the best plane of every pixel at input 1. Computed
  from ``x`` itself (``tanh`` subtraction identity, stable for small ``x``):
  :math:`x' = x (2 - m) / (x + m - x m)` with :math:`m = \max_d x`; a pixel with ``m = 0`` (outside the image)
  stays 0.
* ``residual_scale`` (the paper network's option name): scores ``= base_scale · log(x(centre, d)) + net(window)``
  with ``base_scale`` learnt from ``residual_scale`` and the last score layer zero-initialised, so the untrained
  network is winner-takes-all (``log x`` is decreasing in ``C``: ``log(1 - tanh C) ≈ log 2 - 2C``
  for large ``C``, ``≈ -C`` near 0; the paper network's residual adds ``x`` itself, which saturates after SGM) and
  training moves from there.

**Modes.** :meth:`EquivariantGDN.forward` scores the centre of ``(B, D, 9, 9)`` patches;
:meth:`EquivariantGDN.forward_valid` scores every pixel of a tile whose 4-pixel border only gives context
(``(B, D, h, w) -> (B, D, h - 8, w - 8)``, exactly the per-window forwards); :meth:`EquivariantGDN.forward_dense`
and :meth:`EquivariantGDN.select` run over a whole ``(B, D, H, W)`` volume in bands of rows, with the two border
modes of the paper's network (``"extend"``: zeros outside the image in the input only, the training patches' view;
``"pad"``: every convolution zero-padded, as the reference test network).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from stereo_lightning.errors import InputError
from stereo_lightning.models.gdn import (
    DEFAULT_MEMORY_BUDGET,
    BorderMode,
    GlobalDisparityNetwork,
    InputWriter,
    Precision,
    fill_band,
)

__all__ = ["EquivariantGDN", "shift_gdn_input"]

_SPATIAL_LAYERS = 4  # four valid 3x3 layers: 9 -> 7 -> 5 -> 3 -> 1
_HALO = _SPATIAL_LAYERS
_CONFIDENCE_STATS = 3  # max probability, entropy, top-2 score margin
#: Smallest network input the residual base takes the log of (``log`` of 0, a padded plane, would be ``-inf``).
_LOG_FLOOR = 1e-30


def shift_gdn_input(x: Tensor) -> Tensor:
    r"""The input of ``C - min_d C`` from the input of ``C``: :math:`1 - \tanh(C - C_{\min})` from :math:`1 - \tanh C`.

    With :math:`m = \max_d x` (the best plane) the ``tanh`` subtraction identity gives
    :math:`x' = x (2 - m) / (x + m - x m)`, exact and stable for small ``x``; pixels with ``m = 0`` (no plane:
    outside the image or every plane padded) stay 0.

    Args:
        x: ``(B, D, ...)`` network input ``1 - tanh(C)`` in ``[0, 1]``.

    Returns:
        A new tensor of ``x``'s shape and dtype; its per-pixel maximum is 1 wherever ``m > 0``.
    """
    xf = x.float()
    m = xf.amax(dim=1, keepdim=True)
    den = xf + m - xf * m
    out = torch.where(den > 0, xf * (2.0 - m) / den.clamp(min=torch.finfo(torch.float32).tiny), torch.zeros_like(xf))
    return out.to(x.dtype)


def _positive(value: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"EquivariantGDN: {name} must be a positive int, got {value!r}")
    return value


def _zero_outside_5d(t: Tensor, top: int, bottom: int, side: int) -> Tensor:
    """Zero ``top`` / ``bottom`` rows and ``side`` columns at both ends of a ``(B, C, D, h, w)`` tensor."""
    if top <= 0 and bottom <= 0 and side <= 0:
        return t
    t = t.clone()
    if top > 0:
        t[..., :top, :] = 0
    if bottom > 0:
        t[..., t.shape[-2] - bottom:, :] = 0
    if side > 0:
        t[..., :side] = 0
        t[..., t.shape[-1] - side:] = 0
    return t


def _cast(bias: Tensor | None, dtype: torch.dtype) -> Tensor | None:
    return None if bias is None else bias.to(dtype)


def _outside_zeroer(r0: int, r1: int, height: int) -> Callable[[int, Tensor], Tensor]:
    """After trunk layer ``i`` of the band of output rows ``r0 ... r1``: zero the features outside the image."""

    def zero(i: int, h: Tensor) -> Tensor:
        margin = _HALO - 1 - i  # the band now holds rows r0 - margin ... r1 + margin, columns -margin ... W + margin
        return _zero_outside_5d(h, margin - r0, r1 + margin - height, margin)

    return zero


class EquivariantGDN(GlobalDisparityNetwork):
    """Disparity-equivariant GDN: weights shared along ``d`` (module docstring).

    A :class:`~stereo_lightning.models.gdn.GlobalDisparityNetwork` by interface (the training task and the
    pipeline's :class:`~stereo_lightning.postprocess.gdn.GDNSelector` take either): :meth:`forward`,
    :meth:`forward_valid`, :meth:`forward_dense`, :meth:`select`, ``num_disp``, ``patch_size``, ``precision``.
    None of the paper network's layers are built.

    Args:
        num_disp: ``D`` of the training data (the task checks it against the data); any ``D`` is scored.
        channels: output channels of the four spatial 3-D convolutions (default 8 each).
        disparity_kernel: kernel size ``kd`` along ``d`` (odd; padded by ``kd // 2``).
        score_hidden: hidden units of the per-disparity score layer.
        confidence_hidden: hidden units of the confidence MLP.
        input_shift: feed ``1 - tanh(C - min_d C)`` (see :func:`shift_gdn_input`).
        residual_scale: ``None`` (default): no residual. A positive ``s``: scores ``= base_scale · log x(centre) +
            net`` with ``base_scale`` learnt from ``s``, the last score layer zero-initialised (the untrained network
            is winner-takes-all).
        precision: ``"auto"`` (bfloat16 where the device runs it natively), ``"bf16"`` or ``"fp32"``.
        tile_rows: output rows per band of the dense mode (``None``: sized to ``memory_budget``).
        memory_budget: activation bytes the automatic band height aims at.
    """

    def __init__(
        self,
        num_disp: int,
        *,
        channels: Sequence[int] = (8, 8, 8, 8),
        disparity_kernel: int = 3,
        score_hidden: int = 16,
        confidence_hidden: int = 32,
        input_shift: bool = False,
        residual_scale: float | None = None,
        precision: Precision = "auto",
        tile_rows: int | None = None,
        memory_budget: int = DEFAULT_MEMORY_BUDGET,
    ) -> None:
        nn.Module.__init__(self)  # none of the paper network's D-channel layers: only its interface
        self.num_disp = _positive(num_disp, "num_disp")
        chans = tuple(channels)
        if len(chans) != _SPATIAL_LAYERS:
            raise InputError(f"EquivariantGDN: channels must list {_SPATIAL_LAYERS} channel counts (one per 3x3 "
                             f"layer, 9 -> 7 -> 5 -> 3 -> 1), got {list(chans)}")
        self.channels = tuple(_positive(c, "channels[i]") for c in chans)
        kd = _positive(disparity_kernel, "disparity_kernel")
        if kd % 2 == 0:
            raise InputError(f"EquivariantGDN: disparity_kernel must be odd (centred on d), got {kd}")
        self.disparity_kernel = kd
        if precision not in ("auto", "bf16", "fp32"):
            raise InputError(f"EquivariantGDN: precision must be 'auto', 'bf16' or 'fp32', got {precision!r}")
        self.precision: Precision = precision
        self.relu_after_fc3 = False
        self.channels_last = None
        self.tile_rows = None if tile_rows is None else _positive(tile_rows, "tile_rows")
        self.memory_budget = _positive(memory_budget, "memory_budget")
        self.input_shift = bool(input_shift)
        bad_scale = residual_scale is not None and (
            isinstance(residual_scale, bool) or not isinstance(residual_scale, int | float)
            or not math.isfinite(residual_scale) or residual_scale <= 0)
        if bad_scale:
            raise InputError(f"EquivariantGDN: residual_scale must be None or a positive number, "
                             f"got {residual_scale!r}")
        self.residual = residual_scale is not None
        # The paper network's own residual (read by its code paths) stays off: ours is base_scale.
        self.residual_scale = None
        self.residual_init = 1.0 if residual_scale is None else float(residual_scale)
        ins = (1, *self.channels[:-1])
        self.convs: nn.ModuleList = nn.ModuleList(
            nn.Conv3d(a, b, (kd, 3, 3), padding=(kd // 2, 0, 0)) for a, b in zip(ins, self.channels, strict=True))
        c4 = self.channels[-1]
        self.score_hidden = nn.Conv3d(c4, _positive(score_hidden, "score_hidden"), 1)
        self.score_out = nn.Conv3d(score_hidden, 1, 1)
        self.base_scale = nn.Parameter(torch.ones(()))
        self.conf_hidden = nn.Linear(2 * c4 + _CONFIDENCE_STATS, _positive(confidence_hidden, "confidence_hidden"))
        self.conf_out = nn.Linear(confidence_hidden, 1)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """He-normal convolutions, zero biases; the last score layer zero with a residual; Torch-7 MLP defaults."""
        with torch.no_grad():
            for conv in (*self.convs, self.score_hidden, self.score_out):
                assert isinstance(conv, nn.Conv3d)
                nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
                assert conv.bias is not None
                conv.bias.zero_()
            if self.residual:
                self.score_out.weight.zero_()
            self.base_scale.fill_(self.residual_init)
            for lin in (self.conf_hidden, self.conf_out):
                bound = 1.0 / math.sqrt(lin.in_features)
                lin.weight.uniform_(-bound, bound)
                lin.bias.zero_()

    def extra_repr(self) -> str:
        """Show the options."""
        return (f"num_disp={self.num_disp}, channels={list(self.channels)}, disparity_kernel={self.disparity_kernel}, "
                f"input_shift={self.input_shift}, residual_scale={self.residual_init if self.residual else None}, "
                f"precision={self.precision!r}")

    # ------------------------------------------------------------------ cost
    def flops_per_pixel(self) -> int:
        """Multiply-add FLOPs (2 per MAC) per output pixel of the dense forward at ``D = num_disp``."""
        kd, d = self.disparity_kernel, self.num_disp
        ins = (1, *self.channels[:-1])
        trunk = sum(2 * kd * 9 * a * b for a, b in zip(ins, self.channels, strict=True))
        head = 2 * (self.channels[-1] * self.score_hidden.out_channels + self.score_hidden.out_channels)
        conf = 2 * (self.conf_hidden.in_features * self.conf_hidden.out_features + self.conf_out.in_features)
        return d * (trunk + head) + conf

    def flops_per_sample(self) -> int:
        """Multiply-add FLOPs (2 per MAC) of one 9×9 training window at ``D = num_disp``, forward only."""
        kd, d, size, trunk = self.disparity_kernel, self.num_disp, 2 * _HALO + 1, 0
        for a, b in zip((1, *self.channels[:-1]), self.channels, strict=True):
            size -= 2
            trunk += 2 * kd * 9 * a * b * size * size * d
        per_pixel_trunk = sum(2 * kd * 9 * a * b * d for a, b in zip((1, *self.channels[:-1]), self.channels,
                                                                      strict=True))
        return trunk + self.flops_per_pixel() - per_pixel_trunk

    # ------------------------------------------------------------------ core
    def _check(self, x: Tensor, fn: str, min_side: int) -> None:
        if not isinstance(x, Tensor):
            raise TypeError(f"EquivariantGDN.{fn}: x must be a torch.Tensor, got {type(x).__name__}")
        if x.dim() != 4 or min(x.shape) == 0:
            raise ValueError(f"EquivariantGDN.{fn}: x must be a non-empty (B, D, H, W) tensor, got shape "
                             f"{tuple(x.shape)}")
        if not x.is_floating_point():
            raise TypeError(f"EquivariantGDN.{fn}: x must be a floating point tensor, got {x.dtype}")
        if min(x.shape[-2:]) < min_side:
            raise ValueError(f"EquivariantGDN.{fn}: x must be at least {min_side}x{min_side} in (H, W), got shape "
                             f"{tuple(x.shape)}")

    def _trunk(self, x: Tensor, after_layer: Callable[[int, Tensor], Tensor] | None = None) -> Tensor:
        """``(B, D, h, w)`` input -> ``(B, c4, D, h - 8, w - 8)`` features (compute dtype), valid in y, x."""
        dtype = self.compute_dtype(x.device)
        if self.input_shift:
            x = shift_gdn_input(x)
        fmt = torch.channels_last_3d  # measured 1.6x faster than channels-first for the 3-D convolutions on CPU
        h = x.to(dtype).unsqueeze(1).contiguous(memory_format=fmt)
        for i, conv in enumerate(self.convs):
            assert isinstance(conv, nn.Conv3d)
            weight = conv.weight.to(dtype).contiguous(memory_format=fmt)
            h = F.relu(F.conv3d(h, weight, _cast(conv.bias, dtype), padding=conv.padding))
            if after_layer is not None:
                h = after_layer(i, h)
        return h

    def _score_heads(self, x: Tensor, features: Tensor) -> tuple[Tensor, Tensor]:
        """Scores ``(N, D)`` float32 and confidence logits ``(N,)`` of ``(B, c4, D, h, w)`` features.

        ``x`` is the ``(B, D, h + 8, w + 8)`` input the features come from (the residual base reads its centres).
        Pixels are in row-major order per batch element (``N = B h w``).
        """
        dtype = features.dtype
        hidden = F.relu(F.conv3d(features, self.score_hidden.weight.to(dtype), _cast(self.score_hidden.bias, dtype)))
        scores = F.conv3d(hidden, self.score_out.weight.to(dtype), _cast(self.score_out.bias, dtype))[:, 0].float()
        if self.residual:
            h, w = scores.shape[-2:]
            centre = x[:, :, _HALO:_HALO + h, _HALO:_HALO + w].float()
            scores = scores + self.base_scale * centre.clamp(min=_LOG_FLOOR).log()
        scores = scores.permute(0, 2, 3, 1).reshape(-1, scores.shape[1])  # (N, D)
        pooled = torch.cat([features.amax(dim=2), features.mean(dim=2)], dim=1)  # (B, 2 c4, h, w)
        pooled = pooled.permute(0, 2, 3, 1).reshape(scores.shape[0], -1).float()
        log_prob = F.log_softmax(scores, dim=1)
        prob = log_prob.exp()
        top2 = scores.topk(min(2, scores.shape[1]), dim=1).values
        margin = top2[:, 0] - top2[:, -1]
        entropy = -(prob * log_prob).sum(dim=1)
        stats = torch.stack([prob.amax(dim=1), entropy, margin], dim=1)
        conf_in = torch.cat([pooled, stats], dim=1)
        logit = self.conf_out(F.relu(self.conf_hidden(conf_in))).squeeze(-1)
        return scores, logit

    # ------------------------------------------------------------------ training modes
    def forward(self, x: Tensor) -> dict[str, Tensor]:
        """Score the centre pixel of each 9×9 window.

        Args:
            x: ``(B, D, 9, 9)`` windows of ``1 - tanh(C)``, zero outside the image (any ``D``).

        Returns:
            float32 ``"log_prob"`` ``(B, D)``, ``"scores"`` ``(B, D)``, ``"confidence"`` ``(B,)`` and
            ``"confidence_logit"`` ``(B,)``.
        """
        self._check(x, "forward", self.patch_size)
        if x.shape[-2:] != (self.patch_size, self.patch_size):
            raise ValueError(f"EquivariantGDN.forward: x must be (B, D, {self.patch_size}, {self.patch_size}) "
                             f"windows, got shape {tuple(x.shape)}; use forward_valid for tiles")
        scores, logit = self._score_heads(x, self._trunk(x))
        return {"log_prob": F.log_softmax(scores, dim=1), "scores": scores, "confidence": torch.sigmoid(logit),
                "confidence_logit": logit}

    def forward_valid(self, x: Tensor) -> dict[str, Tensor]:
        """Score every pixel of a tile that has 4 pixels of context on each side (valid convolutions).

        Equal to :meth:`forward` on the ``(h - 8) (w - 8)`` windows of the tile, in one pass.

        Args:
            x: ``(B, D, h, w)`` with ``h, w >= 9``.

        Returns:
            float32 ``"log_prob"`` / ``"scores"`` ``(B, D, h - 8, w - 8)`` and ``"confidence"`` /
            ``"confidence_logit"`` ``(B, h - 8, w - 8)``.
        """
        self._check(x, "forward_valid", self.patch_size)
        batch, planes = x.shape[:2]
        oh, ow = x.shape[2] - 2 * _HALO, x.shape[3] - 2 * _HALO
        scores, logit = self._score_heads(x, self._trunk(x))
        scores = scores.view(batch, oh, ow, planes).permute(0, 3, 1, 2)
        logit = logit.view(batch, oh, ow)
        return {"log_prob": F.log_softmax(scores, dim=1), "scores": scores, "confidence": torch.sigmoid(logit),
                "confidence_logit": logit}

    def forward_tiles(self, x: Tensor, pixels: Tensor | None = None) -> dict[str, Tensor]:
        """:meth:`forward_valid` flattened to pixels, the dense-training call of the training task.

        Args:
            x: ``(B, D, h + 8, w + 8)`` tiles, zero outside the image.
            pixels: optional bool ``(B, h, w)`` output pixels to return (``None``: every pixel).

        Returns:
            float32 ``"log_prob"`` / ``"scores"`` ``(N, D)`` and ``"confidence"`` / ``"confidence_logit"`` ``(N,)``
            over the selected pixels in ``(tile, row, col)`` order.
        """
        out = self.forward_valid(x)
        scores, logit = out["scores"].permute(0, 2, 3, 1), out["confidence_logit"]
        if pixels is None:
            flat, flat_logit = scores.reshape(-1, scores.shape[-1]), logit.reshape(-1)
        else:
            if tuple(pixels.shape) != tuple(logit.shape) or pixels.dtype != torch.bool:
                raise ValueError(f"EquivariantGDN.forward_tiles: pixels must be a bool {tuple(logit.shape)} mask, "
                                 f"got {pixels.dtype} {tuple(pixels.shape)}")
            flat, flat_logit = scores[pixels], logit[pixels]
        return {"log_prob": F.log_softmax(flat, dim=1), "scores": flat, "confidence": torch.sigmoid(flat_logit),
                "confidence_logit": flat_logit}

    # ------------------------------------------------------------------ dense (whole volume) mode
    def auto_tile_rows(self, batch: int, width: int, dtype: torch.dtype) -> int:
        """Band height whose activations (three of the widest layer plus the float32 heads, ``D = num_disp``) fit."""
        item = torch.empty((), dtype=dtype).element_size()
        d = self.num_disp
        widest = max(*self.channels, self.score_hidden.out_channels)
        per_row = batch * (width + 2 * _HALO) * d * (3 * widest * item + 4 * 4)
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
        """Run band by band, calling ``consume(r0, r1, scores (N, D) float32, logit (N,))`` per band."""
        if border not in ("pad", "extend"):
            raise InputError(f"EquivariantGDN.{fn}: border must be 'pad' or 'extend', got {border!r}")
        self._check(x, fn, 1)
        batch, planes, height, width = x.shape
        dtype = self.compute_dtype(x.device)
        rows = self.band_rows(tile_rows, batch, width, dtype)
        for r0 in range(0, height, rows):
            r1 = min(height, r0 + rows)
            band = x.new_zeros((batch, planes, r1 - r0 + 2 * _HALO, width + 2 * _HALO), dtype=torch.float32)
            fill_band(band, x, r0, r1, _HALO, input_writer)
            after = _outside_zeroer(r0, r1, height) if border == "pad" else None
            scores, logit = self._score_heads(band, self._trunk(band, after))
            consume(r0, r1, scores, logit)

    @contextlib.contextmanager
    def _scoring_planes(self, x: Tensor, fn: str) -> Iterator[None]:
        """Within the block ``num_disp`` is ``x``'s ``D``: the paper network's dense code reads ``D`` from it."""
        self._check(x, fn, 1)
        saved, self.num_disp = self.num_disp, int(x.shape[1])
        try:
            yield
        finally:
            self.num_disp = saved

    def forward_dense(
        self,
        x: Tensor,
        *,
        tile_rows: int | None = None,
        border: BorderMode = "pad",
        input_writer: InputWriter | None = None,
    ) -> dict[str, Tensor]:
        """The paper network's dense forward over the ``D`` planes of ``x`` (any ``D``).

        ``input_writer`` fills a float32 band of ``D`` planes. ``border="extend"`` equals :meth:`forward` on the
        zero-extended windows; ``"pad"`` zero-pads every 3-D convolution in y and x. Returns float32
        ``"log_prob"`` ``(B, D, H, W)``, ``"confidence"`` and ``"confidence_logit"`` ``(B, 1, H, W)``.
        """
        with self._scoring_planes(x, "forward_dense"):
            return super().forward_dense(x, tile_rows=tile_rows, border=border, input_writer=input_writer)

    def select(
        self,
        x: Tensor,
        *,
        tile_rows: int | None = None,
        border: BorderMode = "pad",
        input_writer: InputWriter | None = None,
        max_disp: int | None = None,
    ) -> dict[str, Tensor]:
        """The paper network's :meth:`select` over the ``D`` planes of ``x`` (any ``D``).

        Returns float32 ``(B, 1, H, W)`` ``"disp"`` (argmax over ``d < max_disp``, default all ``D``),
        ``"confidence"``, ``"confidence_logit"`` and ``"prob"``.
        """
        with self._scoring_planes(x, "select"):
            return super().select(x, tile_rows=tile_rows, border=border, input_writer=input_writer,
                                  max_disp=max_disp)
