r"""The decision network of the accurate / hybrid architectures as a full-image cost volume.

:func:`decision_cost_volume` evaluates the decision network as matrix products over (pairs, channels) rows: the
first layer is linear in ``concat(u_L, u_R)``, so it is applied once per pixel (``A u_L + B u_R``) and only its
sum, the hidden layers and the output run per (pixel, disparity) pair; :func:`decision_step_plan` sizes the
disparity steps to a memory budget. The conventions (0-indexed disparities, both views, ``invalid_value``) are
those of :mod:`~stereo_lightning.models.cost_volume`, whose checks and fill this module uses.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from stereo_lightning.models.cost_volume import (
    CPU_STEP_BYTES,
    DEVICE_STEP_BYTES,
    _channels_last_rows,
    _check_features,
    _check_out,
    fill_invalid,
)

__all__ = ["decision_cost_volume", "decision_step_plan"]


def _decision_layers(decision_net: nn.Module, num_features: int) -> list[nn.Linear]:
    layers = getattr(decision_net, "layers", None)
    if layers is None or len(layers) < 2 or not all(isinstance(m, nn.Linear) for m in layers):
        raise TypeError(
            "decision_cost_volume: decision_net must expose `layers`, a sequence of >= 2 nn.Linear "
            "(hidden layers with ReLU, then the output layer), e.g. models.layers.DecisionMLP"
        )
    first, last = layers[0], layers[-1]
    if first.in_features != 2 * num_features:
        raise ValueError(
            f"decision_cost_volume: the first decision layer takes {first.in_features} inputs, but the features "
            f"have {num_features} channels (expected 2 * F = {2 * num_features})"
        )
    if last.out_features != 1:
        raise ValueError(f"decision_cost_volume: the last decision layer must output 1 value, got {last.out_features}")
    return list(layers)


_fused_linear_failed: set[torch.dtype] = set()
"""Compute dtypes for which the oneDNN linear + ReLU primitive is unavailable on this CPU (e.g. bfloat16
without AVX-512); they use the unfused GEMM + in-place ReLU."""


def _linear_relu(x: Tensor, weight: Tensor, weight_t: Tensor, bias: Tensor | None, out: Tensor) -> Tensor:
    """``relu(x @ weight^T + bias)`` for ``(N, in)`` rows, written into ``out`` unless fused.

    On the CPU the oneDNN linear primitive with the ReLU as a post-op computes it in one parallel pass (the
    bias and the ReLU inside the GEMM); elsewhere, or when the primitive is unavailable for the dtype, an
    ``addmm`` into the preallocated ``out`` then an in-place ReLU. Both give the same values within rounding.
    """
    if x.device.type == "cpu" and x.dtype not in _fused_linear_failed:
        op = getattr(torch.ops.mkldnn, "_linear_pointwise", None)
        if op is not None:
            try:
                return op(x, weight, bias, "relu", [], "")
            except (RuntimeError, TypeError):  # no such kernel for this dtype/CPU, or another signature
                pass
        _fused_linear_failed.add(x.dtype)
    y = torch.mm(x, weight_t, out=out) if bias is None else torch.addmm(bias, x, weight_t, out=out)
    return y.relu_()


def _add_relu(a: Tensor, b: Tensor, out: Tensor) -> None:
    """``out = relu(a + b)``, in one pass where the backend has the fused kernel (CPU, float32)."""
    if out.device.type == "cpu" and out.dtype == torch.float32:
        torch.ops.aten._add_relu(a, b, out=out)
    else:
        torch.add(a, b, out=out).relu_()


class _FirstLayer:
    """The first decision layer of one input order, split over its two inputs and computed once per pixel.

    ``strided = first_rows W_first^T + b_first`` is read at pixel ``j + d`` for every disparity of a step (one
    strided view), ``broadcast = second_rows W_second^T + b_second`` at pixel ``j``; a pair's first hidden layer
    is ``relu(strided(j + d) + broadcast(j))``. For the left-first order the strided operand is the left image's
    (``U_L W_l + b``) and the broadcast one the right image's (``U_R W_r``); for the swapped order the strided
    operand is ``U_L W_r`` and the broadcast one ``U_R W_l + b``.
    """

    def __init__(self, strided_rows: Tensor, strided_weight: Tensor, strided_bias: Tensor | None,
                 broadcast_rows: Tensor, broadcast_weight: Tensor, broadcast_bias: Tensor | None,
                 band: int, pad: int, hidden: int) -> None:
        self.rows = (strided_rows, broadcast_rows)
        self.weights = (strided_weight, broadcast_weight)
        self.biases = (strided_bias, broadcast_bias)
        self.strided = strided_rows.new_empty((band + pad, hidden))
        self.strided[band:] = 0
        self.broadcast = strided_rows.new_empty((band, hidden))
        self.width = strided_rows.shape[2]
        self.hidden = hidden
        self.n_rows = 0

    def compute(self, b: int, y0: int, y1: int) -> None:
        """The products of the rows ``[y0, y1)`` of batch item ``b``."""
        nf = self.rows[0].shape[-1]
        band = (y1 - y0) * self.width
        self.n_rows = y1 - y0
        for rows, weight, bias, buf in zip(self.rows, self.weights, self.biases, (self.strided, self.broadcast),
                                           strict=True):
            x = rows[b, y0:y1].reshape(band, nf)
            if bias is None:
                torch.mm(x, weight, out=buf[:band])
            else:
                torch.addmm(bias, x, weight, out=buf[:band])

    def views(self, d0: int, shape: tuple[int, int, int, int]) -> tuple[Tensor, Tensor]:
        """``(strided[y, k, j] = strided(y, j + d0 + k), broadcast[y, k, j] = broadcast(y, j))`` of a step."""
        hidden, width = self.hidden, self.width
        strided = self.strided.as_strided(shape, (width * hidden, hidden, hidden, 1), d0 * hidden)
        broadcast = self.broadcast[: self.n_rows * width].view(self.n_rows, 1, width, hidden)[:, :, : shape[2]]
        return strided, broadcast.expand(shape)


def decision_step_plan(
    height: int, width: int, max_disp: int, hidden: int, itemsize: int, budget: int, chunk: int | None = None
) -> tuple[int, int]:
    """Disparities and rows of one step of :func:`decision_cost_volume`.

    A step scores ``rows`` image rows × ``chunk`` disparities: at most ``max_pairs = budget / (3 · hidden ·
    itemsize)`` pairs (two activation buffers of ``hidden`` channels plus the band's first-layer products), at
    least one row of one disparity. A step over disparities ``[d0, d0 + chunk)`` scores the ``W - d0`` columns
    of its first disparity for all of them (one rectangular block, so that it is one operation); the
    ``(chunk - 1) / 2`` columns per disparity without a partner are wasted work, so the default ``chunk`` is kept
    below ``1/16`` of the narrowest block (≲ 3 % waste).

    Args:
        height: image rows ``H``.
        width: image columns ``W``.
        max_disp: ``D``.
        hidden: the widest hidden layer.
        itemsize: bytes per element of the compute dtype.
        budget: activation bytes of one step.
        chunk: disparities per step, or ``None`` to choose as above.

    Returns:
        ``(chunk, rows)``, with ``chunk <= min(D, W)``.
    """
    max_pairs = max(width, budget // (3 * hidden * itemsize))
    num_valid_d = max(1, min(max_disp, width))
    if chunk is None:
        narrowest = width - num_valid_d + 1
        chunk = max(1, min(num_valid_d, max_pairs // width, 1 + narrowest // 16))
    chunk = min(chunk, num_valid_d)
    rows = max(1, min(height, max_pairs // (chunk * width)))
    return chunk, rows


def decision_cost_volume(
    decision_net: nn.Module,
    feat_l: Tensor,
    feat_r: Tensor,
    max_disp: int,
    *,
    chunk: int | None = None,
    dtype: torch.dtype | None = None,
    max_chunk_bytes: int | None = None,
    invalid_value: float = 1.0,
    out: Sequence[Tensor] | None = None,
    symmetric: bool = False,
) -> tuple[Tensor, Tensor]:
    r"""Cost volumes of a decision network, ``C = sigmoid(net(concat(u_L(x), u_R(x - d))))``, both views.

    The fully connected layers of the decision network (Žbontar & LeCun, JMLR 2016, §3.2) act on every pixel
    and disparity as matrix products over ``(pairs, channels)`` rows. The first one is linear in the
    concatenation, so its weight ``[W_l, W_r]`` is split: ``A = U_L W_l^T + b`` and ``B = U_R W_r^T`` are computed
    once per pixel (per band of rows), and a pair's first hidden layer is ``relu(A(x) + B(x - d))``: an add
    instead of a product, without the concatenation. The image is processed in bands of ``rows`` rows; in a
    band, a step over the disparities ``[d0, d0 + chunk)`` reads ``A(j + d)`` for all of them through one strided
    view of the band's ``A`` (``B(j)`` broadcast) and adds them into one preallocated ``(pairs, hidden)``
    buffer (with the ReLU), runs the remaining hidden layers as GEMMs (bias and ReLU fused on the CPU), the
    output layer as a matrix-vector product and an in-place sigmoid, and writes each score to
    ``C_L[d, y, x]`` and ``C_R[d, y, x - d]``: one pass fills both views. A step is a handful of large
    operations, whatever ``chunk``, so the decision layers' GEMMs dominate; only tensor operations are used,
    so the same code runs on any device.

    Args:
        decision_net: a module with ``layers``: hidden ``nn.Linear`` layers (each followed by a ReLU) and a
            final ``nn.Linear`` to one logit, e.g. :class:`stereo_lightning.models.layers.DecisionMLP`.
        feat_l: ``(B, F, H, W)`` left descriptors (channels-last avoids one copy).
        feat_r: ``(B, F, H, W)`` right descriptors.
        max_disp: ``D``, exclusive bound of the disparities.
        chunk: disparities per step (default: see :func:`decision_step_plan`).
        dtype: compute dtype (default: the features' dtype); the output is always float32.
        max_chunk_bytes: activation budget of one step (default: 48 MiB on CPU, about a last-level cache,
            1 GiB on accelerators); see :func:`decision_step_plan`.
        invalid_value: value of the entries without a partner pixel.
        out: optional preallocated ``(cost_left, cost_right)`` float32 contiguous ``(B, D, H, W)`` tensors.
        symmetric: score every pair in both input orders and store the mean,
            ``(sigmoid(net(concat(u_L(x), u_R(x - d)))) + sigmoid(net(concat(u_R(x - d), u_L(x))))) / 2`` (twice
            the work). A decision network trained with negatives on one side of the match only (the CNES
            Middlebury weights: right patches displaced to the right, i.e. smaller disparities) has a cost
            minimum that is lopsided towards larger disparities; the swapped order is lopsided the other way,
            and the mean is not (``docs/pipeline.md``, "The accurate weights' one-sided cost"). ``False`` (the
            reference) scores the left-first order only. Both orders use the same first-layer products
            (``U_L W_l``, ``U_R W_r``, ``U_R W_l``, ``U_L W_r``, once per pixel).

    Returns:
        ``(cost_left, cost_right)``, each ``(B, D, H, W)`` float32, in ``[0, 1]``.

    Raises:
        ValueError: on mismatched features, a bad ``max_disp``/``chunk``/``out``, or a decision network whose
            input size is not ``2F``.
        TypeError: if ``decision_net`` does not expose linear ``layers``.
    """
    fn = "decision_cost_volume"
    _check_features(feat_l, feat_r, max_disp, fn)
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"{fn}: chunk must be a positive int or None, got {chunk!r}")
    bsz, nf, height, width = feat_l.shape
    layers = _decision_layers(decision_net, nf)
    work = dtype or feat_l.dtype
    cost_l, cost_r = _check_out(out, (bsz, max_disp, height, width), feat_l.device, fn)
    widest = max(layer.out_features for layer in layers[:-1])
    itemsize = torch.empty((), dtype=work).element_size()
    budget = max_chunk_bytes or (CPU_STEP_BYTES if feat_l.device.type == "cpu" else DEVICE_STEP_BYTES)
    chunk, rows = decision_step_plan(height, width, max_disp, widest, itemsize, budget, chunk)
    num_valid_d = min(max_disp, width)

    with torch.no_grad():
        first = layers[0]
        hidden = first.out_features
        w1 = first.weight.detach().to(work)
        w_left, w_right = w1[:, :nf].t().contiguous(), w1[:, nf:].t().contiguous()  # (F, hidden) each
        b1: Tensor | None = first.bias.detach().to(work) if first.bias is not None else None
        middle = []
        for layer in layers[1:-1]:
            weight = layer.weight.detach().to(work).contiguous()
            middle.append((weight, weight.t(), layer.bias.detach().to(work) if layer.bias is not None else None))
        w_out = layers[-1].weight.detach().to(work)[0]  # (hidden,): the output layer is a matrix-vector product
        b_out: Tensor | None = layers[-1].bias.detach().to(work) if layers[-1].bias is not None else None
        # (B, H, W, F) rows; free views when the descriptors are channels-last (as the networks return them).
        lrows = _channels_last_rows(feat_l, work)
        rrows = _channels_last_rows(feat_r, work)
        # The first-layer products of a band, row after row. The strided operand (the pixel at j + d, read for
        # every disparity of a step) has chunk - 1 zero rows after the band: the last columns of a step (pairs
        # without a partner, overwritten by fill_invalid) may run past the band's last pixel.
        orders = [_FirstLayer(lrows, w_left, b1, rrows, w_right, None, rows * width, chunk - 1, hidden)]
        if symmetric:  # first input u_R(j), second input u_L(j + d)
            orders.append(_FirstLayer(lrows, w_right, None, rrows, w_left, b1, rows * width, chunk - 1, hidden))
        max_pairs = rows * chunk * width
        ping = lrows.new_empty(max_pairs * widest)
        pong = lrows.new_empty(max_pairs * widest)
        scores = [lrows.new_empty(max_pairs) for _ in orders]
        for b in range(bsz):
            for y0 in range(0, height, rows):
                y1 = min(height, y0 + rows)
                n_rows = y1 - y0
                for order in orders:
                    order.compute(b, y0, y1)
                for d0 in range(0, num_valid_d, chunk):
                    ds = range(d0, min(num_valid_d, d0 + chunk))
                    cols = width - d0  # block columns j: pairs (x = j + d, x - d = j), valid for j < W - d
                    shape = (n_rows, len(ds), cols, hidden)
                    num = n_rows * len(ds) * cols
                    for order, s in zip(orders, scores, strict=True):
                        x = ping[: num * hidden].view(num, hidden)
                        _add_relu(*order.views(d0, shape), x.view(shape))
                        for i, (weight, weight_t, bias) in enumerate(middle):  # ping -> pong -> ping ...
                            y = (pong, ping)[i % 2][: num * weight.shape[0]].view(num, weight.shape[0])
                            x = _linear_relu(x, weight, weight_t, bias, y)
                        if b_out is None:
                            torch.mv(x, w_out, out=s[:num])
                        else:
                            torch.addmv(b_out, x, w_out, out=s[:num])
                        s[:num].sigmoid_()
                    if symmetric:
                        scores[0][:num].add_(scores[1][:num]).mul_(0.5)
                    block = scores[0][:num].view(n_rows, len(ds), cols)
                    for k, d in enumerate(ds):
                        sv = block[:, k, : width - d]
                        cost_l[b, d, y0:y1, d:] = sv
                        cost_r[b, d, y0:y1, : width - d] = sv
        fill_invalid(cost_l, cost_r, invalid_value)  # also covers planes d >= W (no valid entry at all)
    return cost_l, cost_r
