r"""Loss of the Global Disparity Network: weighted NLL on the scores + BCE of the reflective confidence.

With :math:`y_0` the real-valued, 0-indexed ground-truth disparity of a training patch (Shaked & Wolf, CVPR 2017, §4.1):

* **Weighted NLL** :math:`-\sum_i w_i(y_0) \log p_i`, averaged over the batch.

  - ``target_weights="code"`` (default, reference ``MulClassNLLCriterion``): with :math:`k = \lfloor y_0 \rfloor`,
    the weights :math:`\{1, 4, 10, 10, 4, 1\} / 30` on the classes :math:`k-2, \dots, k+3`; classes outside
    :math:`[0, D)` are dropped and the remaining weights are **not** renormalised. Any even-length sequence of
    weights can be given instead (divided by its sum, centred the same way: classes :math:`k-h+1 \dots k+h`).
  - ``target_weights="paper"`` (paper §4.1): every class :math:`i` with :math:`|i - y_0| \le 1` weighs
    :math:`\lambda_1 = 0.65`, :math:`1 < |i - y_0| \le 2` weighs :math:`\lambda_2 = 0.25`,
    :math:`2 < |i - y_0| \le 3` weighs :math:`\lambda_3 = 0.1` (``ring_weights``), clipped at the borders, not
    renormalised. The paper prints the log-probability as :math:`\log(e^{-y_i} / \sum_j e^{y_j})`, a sign typo
    for the log-softmax :math:`\log(e^{y_i} / \sum_j e^{y_j})` that the code (and this module) uses.

  - ``target_weights="centred"`` (our option for quantised ground truth): the code's kernel centred on
    :math:`y_0` itself. The code's six weights sit at the offsets :math:`-2.5, \dots, 2.5` from
    :math:`\lfloor y_0 \rfloor + 0.5`, so for an integer :math:`y_0` (half the Middlebury 2005/2006 pixels) the
    target peaks half a pixel too high. Here the weight of class :math:`i` is the piecewise-linear kernel through
    :math:`(\pm 3.5, 0), (\pm 2.5, 1), (\pm 1.5, 4), (\pm 0.5, 10)` (flat between :math:`\pm 0.5`) at
    :math:`i - y_0`, divided by 30: at :math:`y_0 = k + 0.5` exactly the code's weights, at an integer
    :math:`y_0 = k` the weights {0.5, 2.5, 7, 10, 7, 2.5, 0.5}/30 on :math:`k-3 \dots k+3`, peaked at
    :math:`k`; the weights always sum to 1 (before the border clipping, not renormalised, as the code's).

  - ``target_weights="window"`` (our option, the bad-N event itself): :math:`-\log \sum_{|i - y_0| \le r} p_i`
    with :math:`r` = ``window_radius`` (2 px: the Middlebury bad-2 threshold), the negative log of the
    probability that the selected disparity lands within the scored threshold. It asks nothing about the shape
    of the distribution inside the window, so a sharp peak on the winner-takes-all plane is already optimal where
    that plane is right. The weighted targets above reward a distribution spread over 6 or 7 classes; from the
    residual-to-WTA start that spreading moves the argmax on the training tiles themselves (raw bad-2 5.71 ->
    6.56 % after 100 Adam steps of the paper network), while the window NLL moves it the right way
    (docs/ablation.md, GDN section).

  The reference prints the NLL additionally divided by ``D``; its gradient (and this value) is the batch mean.
* **Reflective label** :math:`t = [\,|\arg\max_i p_i - y_0| \le \tau\,]` with :math:`\tau` = ``label_threshold``
  (1 in the code; the paper says "less than one pixel"), recomputed on every call without gradient.
* **Loss** ``nll_weight · NLL + confidence_weight · BCE(confidence, t)`` (0.85 / 0.15), the BCE computed from the
  confidence *logit* (numerically stable) and averaged over the batch.
* **Which pixels.** A batch may come with a ``visible`` mask (``(B,)`` bool: the pixel is seen in the other view).
  The NLL always averages over the visible samples (spec §e); the BCE over the visible ones
  (``confidence_pixels="visible"``, the paper) or over every sample with ground truth (``"all"``: the confidence
  then also learns that an occluded pixel's disparity is unreliable, as the left-right check's occlusion label
  and PKRN / LRD do). Without a mask every sample counts as visible and both options agree.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from stereo_lightning.errors import InputError

__all__ = [
    "CENTRED_KERNEL",
    "CODE_TARGET_WEIGHTS",
    "PAPER_RING_WEIGHTS",
    "ConfidencePixels",
    "ReflectiveLoss",
    "TargetWeights",
    "reflective_labels",
    "weighted_nll",
    "window_nll",
]

#: The reference code's target weights on classes ``k-2 ... k+3`` (divided by their sum, 30).
CODE_TARGET_WEIGHTS: tuple[float, ...] = (1.0, 4.0, 10.0, 10.0, 4.0, 1.0)
#: The paper's per-class weights λ1, λ2, λ3 for ``|i - y0|`` in ``[0, 1]``, ``(1, 2]``, ``(2, 3]``.
PAPER_RING_WEIGHTS: tuple[float, ...] = (0.65, 0.25, 0.1)
#: Knots ``(offset, weight)`` of the ``"centred"`` target's piecewise-linear kernel on ``i - y0`` (before / 30).
CENTRED_KERNEL: tuple[tuple[float, float], ...] = (
    (-3.5, 0.0), (-2.5, 1.0), (-1.5, 4.0), (-0.5, 10.0), (0.5, 10.0), (1.5, 4.0), (2.5, 1.0), (3.5, 0.0))

TargetWeights = Literal["code", "paper", "centred", "window"]
"""Named target options of :class:`ReflectiveLoss` (besides an explicit weight sequence)."""

ConfidencePixels = Literal["visible", "all"]
"""The samples the confidence BCE averages over (see the module docstring)."""


def _check_pair(log_prob: Tensor, target: Tensor, fn: str) -> None:
    if not isinstance(log_prob, Tensor) or log_prob.dim() != 2 or min(log_prob.shape) == 0:
        shape = tuple(log_prob.shape) if isinstance(log_prob, Tensor) else type(log_prob).__name__
        raise ValueError(f"{fn}: log_prob must be a non-empty (B, D) tensor, got {shape}")
    if not isinstance(target, Tensor) or tuple(target.shape) != (log_prob.shape[0],):
        shape = tuple(target.shape) if isinstance(target, Tensor) else type(target).__name__
        raise ValueError(f"{fn}: target must be (B,) = ({log_prob.shape[0]},) real-valued 0-indexed disparities, "
                         f"got {shape}")
    if not target.is_floating_point():
        raise TypeError(f"{fn}: target must be a floating point tensor of disparities, got {target.dtype}")


def _window_weights(
    target: Tensor, num_disp: int, target_weights: TargetWeights | Sequence[float],
    ring_weights: Sequence[float],
) -> tuple[Tensor, Tensor]:
    """Class indices ``(B, K)`` (clamped into range) and their weights ``(B, K)`` (0 where out of range)."""
    y0 = target.detach().to(torch.float32)
    k = torch.floor(y0).to(torch.long)
    if isinstance(target_weights, str) and target_weights == "centred":
        offsets = torch.arange(-3, 5, device=y0.device)  # k - 3 ... k + 4 covers |i - y0| < 3.5 for y0 in [k, k+1)
        classes = k[:, None] + offsets
        weights = _centred_kernel(classes.to(torch.float32) - y0[:, None])
    elif isinstance(target_weights, str) and target_weights == "paper":
        rings = torch.as_tensor(tuple(ring_weights), dtype=torch.float32, device=y0.device)
        reach = len(ring_weights)
        offsets = torch.arange(-reach, reach + 1, device=y0.device)
        classes = k[:, None] + offsets
        dist = (classes.to(torch.float32) - y0[:, None]).abs()
        ring = torch.ceil(dist).clamp(min=1).to(torch.long) - 1  # |i - y0| in (r - 1, r] -> ring r - 1 (0 in [0, 1])
        weights = torch.where(ring < reach, rings[ring.clamp(max=reach - 1)], torch.zeros_like(dist))
    else:
        seq = CODE_TARGET_WEIGHTS if isinstance(target_weights, str) else tuple(float(w) for w in target_weights)
        w = torch.as_tensor(seq, dtype=torch.float32, device=y0.device)
        w = w / w.sum()
        half = len(seq) // 2
        offsets = torch.arange(-half + 1, half + 1, device=y0.device)
        classes = k[:, None] + offsets
        weights = w.expand(classes.shape[0], -1)
    inside = (classes >= 0) & (classes < num_disp)
    return classes.clamp(0, num_disp - 1), weights * inside


def _centred_kernel(offset: Tensor) -> Tensor:
    """The ``"centred"`` target's weight (divided by 30) at ``i - y0`` (linear between :data:`CENTRED_KERNEL`)."""
    knots = torch.tensor(CENTRED_KERNEL, dtype=torch.float32, device=offset.device)
    xs, ys = knots[:, 0].contiguous(), knots[:, 1] / 30.0
    t = offset.clamp(float(xs[0]), float(xs[-1]))
    seg = (torch.searchsorted(xs, t.contiguous(), right=True) - 1).clamp(0, len(CENTRED_KERNEL) - 2)
    x0, x1, y0, y1 = xs[seg], xs[seg + 1], ys[seg], ys[seg + 1]
    return y0 + (y1 - y0) * (t - x0) / (x1 - x0)


def weighted_nll(
    log_prob: Tensor,
    target: Tensor,
    target_weights: TargetWeights | Sequence[float] = "code",
    ring_weights: Sequence[float] = PAPER_RING_WEIGHTS,
    weight: Tensor | None = None,
) -> Tensor:
    r"""Batch mean of :math:`-\sum_i w_i(y_0) \log p_i` (the module docstring defines the weights).

    Args:
        log_prob: ``(B, D)`` log-probabilities.
        target: ``(B,)`` real-valued, 0-indexed ground-truth disparities.
        target_weights: ``"code"`` (default), ``"paper"``, ``"centred"`` or an even-length weight sequence
            (normalised by its sum).
        ring_weights: the paper's λ1, λ2, ... for ``target_weights="paper"``.
        weight: optional ``(B,)`` sample weights (e.g. a 0 / 1 visibility mask): the weighted mean over the batch
            (0 when every weight is 0).

    Returns:
        Scalar loss (float32).
    """
    _check_pair(log_prob, target, "weighted_nll")
    if isinstance(target_weights, str) and target_weights == "window":
        raise InputError("weighted_nll: target_weights='window' is not a weighting; call window_nll")
    classes, weights = _window_weights(target, log_prob.shape[1], target_weights, ring_weights)
    picked = log_prob.float().gather(1, classes)
    per_sample = -(picked * weights).sum(dim=1)
    return per_sample.mean() if weight is None else _weighted_mean(per_sample, weight)


def window_nll(log_prob: Tensor, target: Tensor, radius: float = 2.0, weight: Tensor | None = None) -> Tensor:
    r"""Batch mean of :math:`-\log \sum_{|i - y_0| \le r} p_i` (``target_weights="window"``, module docstring).

    Args:
        log_prob: ``(B, D)`` log-probabilities.
        target: ``(B,)`` real-valued, 0-indexed ground-truth disparities in ``[0, D)``.
        radius: ``r`` in pixels, at least 0.5 (so that every target has a class inside its window).
        weight: optional ``(B,)`` sample weights, as in :func:`weighted_nll`.

    Returns:
        Scalar loss (float32).
    """
    _check_pair(log_prob, target, "window_nll")
    if not radius >= 0.5:
        raise InputError(f"window_nll: radius must be at least 0.5 px (a class within reach of every target), "
                         f"got {radius}")
    lp = log_prob.float()
    classes = torch.arange(lp.shape[1], device=lp.device, dtype=torch.float32)
    inside = (classes[None] - target.float()[:, None]).abs() <= radius
    per_sample = -torch.logsumexp(lp.masked_fill(~inside, float("-inf")), dim=1)
    return per_sample.mean() if weight is None else _weighted_mean(per_sample, weight)


def _weighted_mean(values: Tensor, weight: Tensor) -> Tensor:
    w = weight.to(values.dtype)
    return (values * w).sum() / w.sum().clamp(min=1.0)


def reflective_labels(log_prob: Tensor, target: Tensor, threshold: float = 1.0) -> Tensor:
    """Reflective confidence targets ``t = float(|argmax log_prob - target| <= threshold)``, without gradient.

    Args:
        log_prob: ``(B, D)`` log-probabilities (or scores: only the argmax is used).
        target: ``(B,)`` real-valued, 0-indexed ground-truth disparities.
        threshold: the correctness threshold in pixels (1 in the code).

    Returns:
        ``(B,)`` float32 tensor of 0 / 1.
    """
    _check_pair(log_prob, target, "reflective_labels")
    return (_argmax_error(log_prob, target) <= threshold).to(torch.float32)


def _argmax_error(log_prob: Tensor, target: Tensor) -> Tensor:
    """``|argmax log_prob - target|`` per sample, float32, without gradient."""
    with torch.no_grad():
        return (log_prob.argmax(dim=1).to(torch.float32) - target.float()).abs()


class ReflectiveLoss(nn.Module):
    """``nll_weight · weighted NLL + confidence_weight · BCE(confidence, reflective label)`` (module docstring).

    Args:
        nll_weight: weight of the weighted NLL (0.85, code and paper).
        confidence_weight: weight of the confidence BCE (0.15, code and paper).
        target_weights: ``"code"`` (default, {1,4,10,10,4,1}/30 on ``k-2 ... k+3``), ``"paper"`` (the λ rings),
            ``"centred"`` (the code's kernel centred on the ground truth, module docstring), ``"window"`` (the
            NLL of the mass within ``window_radius`` of the ground truth) or an even-length sequence of weights
            (e.g. ``[1, 4, 10, 10, 4, 1]``, normalised by its sum).
        window_radius: ``r`` of ``target_weights="window"`` in pixels (2: the bad-2 threshold); at least 0.5.
        ring_weights: λ1, λ2, λ3 of the paper option (0.65, 0.25, 0.1).
        label_threshold: τ of the reflective label ``|argmax - y0| <= τ`` (code 1; the paper's "less than one
            pixel" differs only for exact ties, which real-valued targets make negligible). The evaluation
            threshold (2 px on Middlebury) trains the confidence for the error rate that is scored.
        confidence_pixels: ``"visible"`` (default, the paper) or ``"all"``: the samples the BCE averages over when
            the batch carries a ``visible`` mask (module docstring).
        check_target: verify that the targets are finite and in ``[0, D)`` (a device sync on GPUs).

    ``forward(outputs, target, visible=None)`` takes the network's output dict (``"log_prob"`` ``(B, D)`` and
    ``"confidence_logit"`` ``(B,)``), the ``(B,)`` real-valued 0-indexed disparities and optionally the ``(B,)``
    visibility mask (the NLL, the accuracies and the ``"visible"`` BCE average over its true samples), and returns
    ``"loss"`` (with gradient) and the detached terms ``"nll"``, ``"bce"``, ``"label_rate"`` (fraction of
    positive reflective labels), ``"accuracy_1px"`` and ``"accuracy_3px"`` (fraction with ``|argmax - y0| <= 1`` /
    ``<= 3``).
    """

    def __init__(
        self,
        nll_weight: float = 0.85,
        confidence_weight: float = 0.15,
        target_weights: TargetWeights | Sequence[float] = "code",
        ring_weights: Sequence[float] = PAPER_RING_WEIGHTS,
        label_threshold: float = 1.0,
        confidence_pixels: ConfidencePixels = "visible",
        check_target: bool = True,
        window_radius: float = 2.0,
    ) -> None:
        super().__init__()
        if isinstance(target_weights, str):
            if target_weights not in ("code", "paper", "centred", "window"):
                raise InputError(f"ReflectiveLoss: target_weights must be 'code', 'paper', 'centred', 'window' or a "
                                 f"sequence of weights, got {target_weights!r}")
            self.target_weights: TargetWeights | tuple[float, ...] = target_weights
        else:
            seq = tuple(float(w) for w in target_weights)
            if len(seq) == 0 or len(seq) % 2 or min(seq) < 0 or sum(seq) <= 0:
                raise InputError(f"ReflectiveLoss: target_weights must have an even, non-zero number of "
                                 f"non-negative entries with a positive sum, got {list(seq)}")
            self.target_weights = seq
        rings = tuple(float(w) for w in ring_weights)
        if len(rings) == 0 or min(rings) < 0:
            raise InputError(f"ReflectiveLoss: ring_weights must be non-negative weights, got {list(rings)}")
        if label_threshold < 0:
            raise InputError(f"ReflectiveLoss: label_threshold must be >= 0, got {label_threshold}")
        self.ring_weights = rings
        if not (isinstance(window_radius, int | float) and not isinstance(window_radius, bool)
                and window_radius >= 0.5):
            raise InputError(f"ReflectiveLoss: window_radius must be a number of at least 0.5 px, "
                             f"got {window_radius!r}")
        self.window_radius = float(window_radius)
        self.nll_weight = float(nll_weight)
        self.confidence_weight = float(confidence_weight)
        self.label_threshold = float(label_threshold)
        if confidence_pixels not in ("visible", "all"):
            raise InputError(f"ReflectiveLoss: confidence_pixels must be 'visible' or 'all', got {confidence_pixels!r}")
        self.confidence_pixels: ConfidencePixels = confidence_pixels
        self.check_target = bool(check_target)

    def extra_repr(self) -> str:
        """Show the hyperparameters."""
        return (f"nll_weight={self.nll_weight}, confidence_weight={self.confidence_weight}, "
                f"target_weights={self.target_weights!r}, window_radius={self.window_radius}, "
                f"label_threshold={self.label_threshold}, "
                f"confidence_pixels={self.confidence_pixels!r}")

    def forward(self, outputs: Mapping[str, Tensor], target: Tensor,
                visible: Tensor | None = None) -> dict[str, Tensor]:
        """Return ``{"loss", "nll", "bce", "label_rate", "accuracy_1px", "accuracy_3px"}`` (class docstring)."""
        missing = {"log_prob", "confidence_logit"} - set(outputs)
        if missing:
            raise ValueError(f"ReflectiveLoss: outputs lacks {sorted(missing)} (the GlobalDisparityNetwork output "
                             f"dict), got keys {sorted(outputs)}")
        log_prob, logit = outputs["log_prob"], outputs["confidence_logit"]
        _check_pair(log_prob, target, "ReflectiveLoss")
        if tuple(logit.shape) != (log_prob.shape[0],):
            raise ValueError(f"ReflectiveLoss: confidence_logit must be ({log_prob.shape[0]},), "
                             f"got {tuple(logit.shape)}")
        num_disp = log_prob.shape[1]
        if self.check_target and not bool(((target >= 0) & (target < num_disp)).all()):
            raise ValueError(f"ReflectiveLoss: target disparities must be finite and in [0, D={num_disp}), got "
                             f"min {target.min().item()}, max {target.max().item()}")
        if visible is not None and tuple(visible.shape) != (log_prob.shape[0],):
            raise ValueError(f"ReflectiveLoss: visible must be ({log_prob.shape[0]},), got {tuple(visible.shape)}")
        seen = None if visible is None else visible.to(torch.float32)
        if self.target_weights == "window":
            nll = window_nll(log_prob, target, self.window_radius, weight=seen)
        else:
            nll = weighted_nll(log_prob, target, self.target_weights, self.ring_weights, weight=seen)
        error = _argmax_error(log_prob, target)
        label = (error <= self.label_threshold).to(torch.float32)
        bce_each = F.binary_cross_entropy_with_logits(logit.float(), label, reduction="none")
        conf_weight = seen if self.confidence_pixels == "visible" else None
        bce = bce_each.mean() if conf_weight is None else _weighted_mean(bce_each, conf_weight)
        loss = self.nll_weight * nll + self.confidence_weight * bce

        def rate(hit: Tensor) -> Tensor:
            return hit.float().mean() if seen is None else _weighted_mean(hit.float(), seen)

        return {
            "loss": loss,
            "nll": nll.detach(),
            "bce": bce.detach(),
            "label_rate": label.mean() if conf_weight is None else _weighted_mean(label, conf_weight),
            "accuracy_1px": rate(error <= 1),
            "accuracy_3px": rate(error <= 3),
        }
