r"""Decision-network cost volumes scored on a few candidate disparities per pixel (a cheap pass picks them).

The decision network of the accurate architectures dominates the run time (two ``384 × 384`` layers per pixel and
disparity). :func:`candidate_decision_cost_volume` first scores every pair with the cosine of the network's own
descriptors, ``-<û_L(x), û_R(x - d)>`` (a dot-product volume, about a thousandth of the decision work), keeps the
``candidates`` lowest of each pixel in **both** views (a left pixel's and a right pixel's own candidates, as pairs
of the left volume), and runs the decision network on those pairs only. Every other entry gets ``fill_value``
(1, the maximum cost, as entries without a partner pixel). The aggregation steps then see the decision costs
wherever the cheap pass found a plausible match; the accuracy effect is in ``docs/pipeline.md``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from stereo_lightning.models.cost_volume import _check_features, dot_product_cost_volume, fill_invalid
from stereo_lightning.models.decision_volume import _decision_layers, _linear_relu
from stereo_lightning.models.layers import l2_normalize

__all__ = ["candidate_decision_cost_volume", "candidate_mask"]

PAIRS_PER_STEP = 1 << 16
"""Pairs scored per decision step (activations of ``2 · 384`` values each: ~100 MiB in float32)."""


def candidate_mask(proxy_left: Tensor, proxy_right: Tensor, candidates: int) -> Tensor:
    """The pairs to score, as a ``(B, D, H, W)`` bool mask in left-view coordinates.

    ``mask[b, d, y, x]`` is set when ``d`` is among the ``candidates`` lowest entries of ``proxy_left[b, :, y, x]``
    or among those of ``proxy_right[b, :, y, x - d]`` (the right pixel ``x - d``'s own candidates), and ``x - d``
    is inside the image.
    """
    num_d, width = proxy_left.shape[1], proxy_left.shape[3]
    k = min(candidates, num_d)
    mask = torch.zeros(proxy_left.shape, dtype=torch.bool, device=proxy_left.device)
    mask.scatter_(1, proxy_left.topk(k, dim=1, largest=False).indices, True)
    right = torch.zeros_like(mask)
    right.scatter_(1, proxy_right.topk(k, dim=1, largest=False).indices, True)
    for d in range(min(num_d, width)):  # C_R[d, y, x - d] is the pair C_L[d, y, x]
        mask[:, d, :, d:] |= right[:, d, :, : width - d]
        mask[:, d, :, :d] = False
    mask[:, width:] = False
    return mask


def candidate_decision_cost_volume(
    decision_net: nn.Module,
    feat_l: Tensor,
    feat_r: Tensor,
    max_disp: int,
    candidates: int,
    *,
    dtype: torch.dtype | None = None,
    symmetric: bool = False,
    fill_value: float = 1.0,
    invalid_value: float = 1.0,
) -> tuple[Tensor, Tensor]:
    """Both views' decision volumes, the network scored only on the candidate pairs (module docstring).

    Args:
        decision_net: a module with linear ``layers`` (see
            :func:`~stereo_lightning.models.decision_volume.decision_cost_volume`).
        feat_l: ``(B, F, H, W)`` left descriptors.
        feat_r: ``(B, F, H, W)`` right descriptors.
        max_disp: ``D``.
        candidates: disparities kept per pixel and view (``>= D`` scores every pair, as
            :func:`~stereo_lightning.models.decision_volume.decision_cost_volume`).
        dtype: compute dtype (default: the features'); the volumes are float32.
        symmetric: the mean of both input orders (as in ``decision_cost_volume``).
        fill_value: cost of the pairs that are not scored.
        invalid_value: cost of the entries without a partner pixel.

    Returns:
        ``(cost_left, cost_right)``, ``(B, D, H, W)`` float32.

    Raises:
        ValueError: on bad features or ``candidates < 1``.
    """
    fn = "candidate_decision_cost_volume"
    _check_features(feat_l, feat_r, max_disp, fn)
    if isinstance(candidates, bool) or not isinstance(candidates, int) or candidates < 1:
        raise ValueError(f"{fn}: candidates must be a positive int, got {candidates!r}")
    _, nf, height, width = feat_l.shape
    layers = _decision_layers(decision_net, nf)
    work = dtype or feat_l.dtype
    with torch.no_grad():
        cost_l, cost_r = dot_product_cost_volume(l2_normalize(feat_l.float()), l2_normalize(feat_r.float()),
                                                 max_disp, dtype=work)
        mask = candidate_mask(cost_l, cost_r, candidates)
        cost_l.fill_(fill_value)
        cost_r.fill_(fill_value)
        w1 = layers[0].weight.detach().to(work)
        b1 = None if layers[0].bias is None else layers[0].bias.detach().to(work)
        middle = [(w.contiguous(), w.t(), None if layer.bias is None else layer.bias.detach().to(work))
                  for layer in layers[1:-1] for w in [layer.weight.detach().to(work)]]
        w_out = layers[-1].weight.detach().to(work)[0]
        b_out = None if layers[-1].bias is None else layers[-1].bias.detach().to(work)
        rows_l = feat_l.permute(0, 2, 3, 1).to(work).reshape(-1, nf)  # (B·H·W, F)
        rows_r = feat_r.permute(0, 2, 3, 1).to(work).reshape(-1, nf)
        w_first, w_second = w1[:, :nf].t(), w1[:, nf:].t()

        def first_layer(rows: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
            return rows @ weight if bias is None else torch.addmm(bias, rows, weight)

        # the first layer once per pixel, split over its two inputs: (left-first order, swapped order)
        orders = [(first_layer(rows_l, w_first, b1), first_layer(rows_r, w_second, None))]
        if symmetric:
            orders.append((first_layer(rows_r, w_first, b1), first_layer(rows_l, w_second, None)))
        hidden = w1.shape[0]
        widest = max([hidden, *(w.shape[0] for w, _, _ in middle)])
        step = PAIRS_PER_STEP
        gather = rows_l.new_empty((2, step, hidden))
        ping, pong = rows_l.new_empty(step * widest), rows_l.new_empty(step * widest)
        scores = [rows_l.new_empty(step) for _ in orders]
        pairs = mask.nonzero()  # (N, 4): b, d, y, x
        plane = height * width
        for start in range(0, pairs.shape[0], step):
            b, d, y, x = pairs[start : start + step].unbind(1)
            num = b.shape[0]
            pix_l = (b * height + y) * width + x
            pix = (pix_l, pix_l - d)  # the left pixel x and the right pixel x - d
            for (first, second), s, (i_first, i_second) in zip(orders, scores, ((0, 1), (1, 0)), strict=False):
                torch.index_select(first, 0, pix[i_first], out=gather[0, :num])
                torch.index_select(second, 0, pix[i_second], out=gather[1, :num])
                h = torch.add(gather[0, :num], gather[1, :num], out=ping[: num * hidden].view(num, hidden)).relu_()
                for k, (weight, weight_t, bias) in enumerate(middle):
                    h = _linear_relu(h, weight, weight_t, bias, (pong, ping)[k % 2][: num * weight.shape[0]].view(
                        num, weight.shape[0]))
                torch.mv(h, w_out, out=s[:num]) if b_out is None else torch.addmv(b_out, h, w_out, out=s[:num])
                s[:num].sigmoid_()
            if symmetric:
                scores[0][:num].add_(scores[1][:num]).mul_(0.5)
            score = scores[0][:num].float()
            flat = (b * max_disp + d) * plane + y * width + x
            cost_l.view(-1)[flat] = score
            cost_r.view(-1)[flat - d] = score
        fill_invalid(cost_l, cost_r, invalid_value)
    return cost_l, cost_r
