r"""Confidence evaluation (sparsification, ROC) and classic confidence measures from a cost volume.

**Sparsification** (Hu & Mordohai, PAMI 2012). Pixels are sorted by decreasing confidence; for each retained fraction
``p`` the error rate of the retained pixels is measured. The AUC is the area under that curve over ``p in [0, 1]``
(lower is better). A perfect confidence keeps all wrong pixels for last, which gives the optimum
:math:`\varepsilon + (1 - \varepsilon)\ln(1 - \varepsilon)` for a final error rate :math:`\varepsilon`
(:func:`sparsification_auc_optimal`).

**ROC-AUC** (:func:`roc_auc`): the area under the ROC curve of "confidence separates correct from wrong pixels",
i.e. the Mann-Whitney probability that a random correct pixel is more confident than a random wrong one, ties
counting one half (higher is better, 0.5 = chance). The paper's confidence table (0.65-0.94, higher is better) has
this scale, not the Hu-Mordohai one.

**Ties.** Both evaluations are exact under ties: the sparsification curve uses the *expected* error count of a tie
group cut by the retained fraction (as if ties were broken at random); the ROC-AUC uses average ranks.

**Cost-volume measures** take a finite ``cost`` ``(B, D, H, W)``, lower is better, and the predicted disparity
:math:`d_1` (argmin of the cost by default, otherwise the given ``disp`` rounded to the nearest integer). Notation:
:math:`c(d)` is the cost at a pixel, :math:`c_1 = c(d_1)`, :math:`c_2` the smallest *local minimum* other than
:math:`d_1`. A local minimum is the first index of a valley: :math:`c(d) < c(d-1)` and :math:`c(d) \le c(d+1)`, the
missing neighbour at the range ends being :math:`+\infty`. Where no second local minimum exists (a single valley),
:math:`c_2 = \max_d c(d)`, the most distinctive value the curve offers. All measures return ``(B, 1, H, W)``,
higher = more confident.

* MSM :math:`= -c_1`; CUR :math:`= c(d_1-1) - 2c_1 + c(d_1+1)` (a missing neighbour at ``d = 0`` or ``D-1`` is
  replaced by the other one, a mirror; 0 when ``D = 1``);
* PKRN :math:`= c_2' / c_1'` on *shifted* costs :math:`c' = c - \min c + \epsilon\,(\max c - \min c)`, min and max
  taken over each image's volume (costs after SGM can be zero or negative; a ratio needs positive values). The shift
  makes PKRN invariant to any positive affine change of the cost scale; ``eps`` bounds it by ``1 + 1/eps``;
* NEM :math:`= -H` with :math:`p(d) = \mathrm{softmax}_d(-c)`, :math:`H = -\sum_d p \log p` (the paper prints
  :math:`H`; the negative is a confidence);
* LRD :math:`= (c_2 - c_1) / (|c_1 - \min_{d'} c_R(x - d_1, y, d')| + \epsilon\,(\max c - \min c))`, 0 where
  :math:`x - d_1 < 0` (no right correspondence to check);
* PROB :math:`= \max_d \mathrm{softmax}(s)_d` of network scores (the GDN's "Prob" column).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import torch
from torch import Tensor
from torchmetrics import Metric

from stereo_lightning.checks import check_positive, check_same_shape
from stereo_lightning.errors import InputError
from stereo_lightning.metrics.functional import _as_bhw, _check_pair, _check_threshold, hole_mask

__all__ = [
    "ConfidenceROCAUC",
    "SparsificationAUC",
    "confidence_cur",
    "confidence_lrd",
    "confidence_measure",
    "confidence_msm",
    "confidence_nem",
    "confidence_pkrn",
    "confidence_prob",
    "default_fractions",
    "roc_auc",
    "sparsification_auc",
    "sparsification_auc_optimal",
    "sparsification_curve",
]

ConfidenceName = Literal["msm", "cur", "pkrn", "nem", "lrd"]


def default_fractions(step: float = 0.05, device: torch.device | str | None = None) -> Tensor:
    """Retained fractions ``step, 2*step, ..., 1`` (default 5 %, 10 %, ..., 100 %) as float64."""
    n = round(1.0 / step)
    if n < 1 or abs(n * step - 1.0) > 1e-9:
        raise InputError(f"default_fractions: `step` must divide 1 evenly, got {step}")
    return torch.arange(1, n + 1, dtype=torch.float64, device=device) / n


# ---------------------------------------------------------------------------------------------------------------------
# Evaluation of a confidence map
# ---------------------------------------------------------------------------------------------------------------------
def _select(confidence: Tensor, flag: Tensor, valid: Tensor | None, fn: str, flag_name: str) -> tuple[Tensor, Tensor]:
    """Flatten ``confidence`` and ``flag`` (same shape) to 1-D over the ``valid`` pixels."""
    if not isinstance(confidence, Tensor) or not isinstance(flag, Tensor):
        raise TypeError(f"{fn}: `confidence` and `{flag_name}` must be tensors")
    check_same_shape(confidence, flag, ("confidence", flag_name), fn)
    if flag.dtype != torch.bool:
        raise TypeError(f"{fn}: `{flag_name}` must be a bool tensor, got dtype {flag.dtype}")
    conf = confidence if confidence.is_floating_point() else confidence.double()
    if valid is not None:
        if valid.dtype != torch.bool or valid.shape != confidence.shape:
            raise ValueError(
                f"{fn}: `valid` must be a bool tensor of shape {tuple(confidence.shape)}, "
                f"got {valid.dtype} {tuple(valid.shape)}"
            )
        conf, flag = conf[valid], flag[valid]
    conf, flag = conf.reshape(-1), flag.reshape(-1)
    if torch.isnan(conf).any():
        raise ValueError(f"{fn}: `confidence` contains NaN at evaluated pixels")
    return conf, flag


def _check_fractions(fractions: Tensor | Sequence[float] | None, device: torch.device, fn: str) -> Tensor:
    if fractions is None:
        return default_fractions(device=device)
    f = torch.as_tensor(fractions, dtype=torch.float64, device=device)
    if f.dim() != 1 or f.numel() == 0:
        raise InputError(f"{fn}: `fractions` must be a non-empty 1-D sequence, got shape {tuple(f.shape)}")
    if not bool(((f > 0) & (f <= 1)).all()) or not bool((f[1:] > f[:-1]).all()):
        raise InputError(f"{fn}: `fractions` must be strictly increasing values in (0, 1], got {f.tolist()}")
    return f


def sparsification_curve(
    confidence: Tensor,
    error_mask: Tensor,
    fractions: Tensor | Sequence[float] | None = None,
    valid: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Error rate of the most confident pixels for each retained fraction.

    For a fraction ``p``, the ``k = max(1, round(p * N))`` most confident of the ``N`` evaluated pixels are kept.
    A tie group cut by ``k`` contributes its mean error rate times the number of its pixels kept (exact expectation
    over random tie-breaking), so the curve does not depend on pixel order.

    Args:
        confidence: confidence map, any shape (higher = more confident).
        error_mask: bool, same shape, ``True`` where the disparity is wrong.
        fractions: increasing retained fractions in ``(0, 1]``; default ``0.05, 0.10, ..., 1.0``.
        valid: optional bool mask of the pixels to evaluate, same shape.

    Returns:
        ``(fractions, error_rates)``, both float64 of shape ``(F,)``; the rates are ``NaN`` when no pixel is evaluated.
    """
    fn = "sparsification_curve"
    conf, err = _select(confidence, error_mask, valid, fn, "error_mask")
    f = _check_fractions(fractions, conf.device, fn)
    n = conf.numel()
    if n == 0:
        return f, torch.full_like(f, float("nan"))
    order = torch.sort(conf, descending=True, stable=True).indices
    conf_sorted = conf[order]
    err_sorted = err[order].to(torch.float64)
    _, group, counts = torch.unique_consecutive(conf_sorted, return_inverse=True, return_counts=True)
    group_end = torch.cumsum(counts, 0)  # exclusive end of each tie group in the sorted order
    group_start = group_end - counts
    cum_err = torch.cumsum(err_sorted, 0)
    errors_through_group = cum_err[group_end - 1]
    group_errors = errors_through_group - torch.cat([errors_through_group.new_zeros(1), errors_through_group[:-1]])
    k = torch.floor(f * n + 0.5).clamp(1, n).long()
    g = group[k - 1]
    kept_in_group = (k - group_start[g]).to(torch.float64)
    errors = errors_through_group[g] - group_errors[g] + kept_in_group * group_errors[g] / counts[g]
    return f, errors / k.to(torch.float64)


def _area(fractions: Tensor, rates: Tensor) -> Tensor:
    """Trapezoid area over ``fractions``, extended to 0 with the first rate (so the area spans ``[0, max(f)]``)."""
    head = fractions[0] * rates[0]
    if fractions.numel() == 1:
        return head
    return head + torch.trapezoid(rates, fractions)


def sparsification_auc(
    confidence: Tensor,
    error_mask: Tensor,
    fractions: Tensor | Sequence[float] | None = None,
    valid: Tensor | None = None,
) -> Tensor:
    """Area under the sparsification curve (Hu & Mordohai), lower is better.

    The curve of :func:`sparsification_curve` is integrated with the trapezoid rule and extended from the first
    fraction down to 0 with its first value, so the area approximates the integral over ``[0, 1]`` that
    :func:`sparsification_auc_optimal` gives in closed form. On the default 5 % grid the discrete optimum (confidence
    = ``-error``) differs from the closed form by less than ``0.025 * eps`` (eps = final error rate).

    Args:
        confidence: confidence map, any shape.
        error_mask: bool, same shape, ``True`` where the disparity is wrong.
        fractions: retained fractions; default 5 %, 10 %, ..., 100 %.
        valid: optional bool mask of the evaluated pixels.

    Returns:
        A float64 scalar in ``[0, 1]``; ``NaN`` when no pixel is evaluated.
    """
    f, rates = sparsification_curve(confidence, error_mask, fractions, valid)
    return _area(f, rates)


def sparsification_auc_optimal(error_rate: Tensor | float) -> Tensor:
    r"""Optimal sparsification AUC :math:`\varepsilon + (1 - \varepsilon)\ln(1 - \varepsilon)` for error rate ε.

    Args:
        error_rate: final error rate(s) in ``[0, 1]``, scalar or tensor.

    Returns:
        A float64 tensor of the same shape (``error_rate = 1`` gives 1, the limit of the formula).
    """
    eps = torch.as_tensor(error_rate, dtype=torch.float64)
    if bool(((eps < 0) | (eps > 1)).any()):
        raise ValueError(f"sparsification_auc_optimal: `error_rate` must lie in [0, 1], got {eps}")
    one_minus = 1.0 - eps
    # (1 - e) ln(1 - e) -> 0 as e -> 1; xlogy gives exactly 0 there instead of 0 * -inf.
    return eps + torch.special.xlogy(one_minus, one_minus)


def roc_auc(confidence: Tensor, correct_mask: Tensor, valid: Tensor | None = None) -> Tensor:
    """ROC-AUC of confidence as a correct-vs-wrong classifier (Mann-Whitney U with average ranks for ties).

    ``AUC = P(conf_correct > conf_wrong) + P(conf_correct == conf_wrong) / 2`` over all (correct, wrong) pairs,
    computed in ``O(N log N)`` from ranks: ``(R_correct - n_c (n_c + 1) / 2) / (n_c * n_w)``.

    Args:
        confidence: confidence map, any shape.
        correct_mask: bool, same shape, ``True`` where the disparity is correct.
        valid: optional bool mask of the evaluated pixels.

    Returns:
        A float64 scalar in ``[0, 1]``; ``NaN`` when either class is empty (the AUC is undefined).
    """
    conf, pos = _select(confidence, correct_mask, valid, "roc_auc", "correct_mask")
    n_pos = pos.sum(dtype=torch.int64).to(torch.float64)
    n_neg = conf.numel() - n_pos
    if conf.numel() == 0:
        return torch.tensor(float("nan"), dtype=torch.float64, device=conf.device)
    sorted_conf, order = torch.sort(conf, stable=True)
    _, group, counts = torch.unique_consecutive(sorted_conf, return_inverse=True, return_counts=True)
    end = torch.cumsum(counts, 0).to(torch.float64)
    mean_rank = end - (counts.to(torch.float64) - 1.0) / 2.0  # 1-based average rank of each tie group
    rank_pos = mean_rank[group][pos[order]].sum()
    auc = (rank_pos - n_pos * (n_pos + 1.0) / 2.0) / (n_pos * n_neg).clamp_min(1.0)
    return torch.where((n_pos > 0) & (n_neg > 0), auc, torch.full_like(auc, float("nan")))


# ---------------------------------------------------------------------------------------------------------------------
# Confidence measures from a cost volume
# ---------------------------------------------------------------------------------------------------------------------
def _check_cost(cost: Tensor, name: str, fn: str) -> Tensor:
    if not isinstance(cost, Tensor):
        raise TypeError(f"{fn}: `{name}` must be a torch.Tensor, got {type(cost).__name__}")
    if cost.dim() != 4 or cost.shape[1] < 1:
        raise ValueError(f"{fn}: `{name}` must be a (B,D,H,W) cost volume, got shape {tuple(cost.shape)}")
    return cost if cost.is_floating_point() else cost.float()


def _disparity_index(cost: Tensor, disp: Tensor | None, fn: str) -> Tensor:
    """``d_1`` as a ``(B,1,H,W)`` int64 index: argmin (first minimum) or ``disp`` rounded and clamped."""
    if disp is None:
        return cost.argmin(dim=1, keepdim=True)
    d = _as_bhw(disp, "disp", fn)
    b, num_disp, h, w = cost.shape
    if d.shape != (b, h, w):
        raise ValueError(f"{fn}: `disp` {tuple(disp.shape)} does not match the cost volume {tuple(cost.shape)}")
    if bool(hole_mask(d).any()):
        raise ValueError(f"{fn}: `disp` has holes (non-finite or negative values); their confidence is undefined")
    return torch.round(d).long().clamp(0, num_disp - 1).unsqueeze(1)


def _range(cost: Tensor) -> tuple[Tensor, Tensor]:
    """Per-image minimum and scale ``max - min`` (1 where the volume is constant), each ``(B,1,1,1)``."""
    flat = cost.flatten(1)
    lo = flat.min(dim=1).values.view(-1, 1, 1, 1)
    span = flat.max(dim=1).values.view(-1, 1, 1, 1) - lo
    return lo, torch.where(span > 0, span, torch.ones_like(span))


def _second_minimum(cost: Tensor, index: Tensor) -> Tensor:
    """Smallest local-minimum cost at an index other than ``index``; ``max_d c`` if there is none. ``(B,1,H,W)``.

    A loop over disparities keeps the memory at a few ``(B,1,H,W)`` maps instead of several ``(B,D,H,W)`` masks
    (a KITTI volume is 0.4 GB in float32); it is also faster than the vectorised form on CPU.
    """
    num_disp = cost.shape[1]
    inf = torch.full((), float("inf"), dtype=cost.dtype, device=cost.device)
    c2 = torch.full_like(cost[:, :1], float("inf"))
    for d in range(num_disp):
        cd = cost[:, d : d + 1]
        is_min = index != d
        if d > 0:
            is_min &= cd < cost[:, d - 1 : d]
        if d < num_disp - 1:
            is_min &= cd <= cost[:, d + 1 : d + 2]
        c2 = torch.minimum(c2, torch.where(is_min, cd, inf))
    return torch.where(torch.isinf(c2), cost.amax(dim=1, keepdim=True), c2)


def confidence_msm(cost: Tensor, disp: Tensor | None = None) -> Tensor:
    """Matching score measure, ``-c(d_1)``; ``cost`` ``(B,D,H,W)``, returns ``(B,1,H,W)``."""
    cost = _check_cost(cost, "cost", "confidence_msm")
    return -cost.gather(1, _disparity_index(cost, disp, "confidence_msm"))


def confidence_cur(cost: Tensor, disp: Tensor | None = None) -> Tensor:
    """Curvature ``c(d_1 - 1) - 2 c(d_1) + c(d_1 + 1)`` (mirrored neighbour at the range ends); ``(B,1,H,W)``."""
    fn = "confidence_cur"
    cost = _check_cost(cost, "cost", fn)
    num_disp = cost.shape[1]
    idx = _disparity_index(cost, disp, fn)
    if num_disp == 1:
        return torch.zeros_like(cost)
    lower = torch.where(idx > 0, idx - 1, idx + 1)
    upper = torch.where(idx < num_disp - 1, idx + 1, idx - 1)
    return cost.gather(1, lower) - 2.0 * cost.gather(1, idx) + cost.gather(1, upper)


def confidence_pkrn(cost: Tensor, disp: Tensor | None = None, eps: float = 1e-2) -> Tensor:
    """Peak ratio naive ``c_2' / c_1'`` on positively shifted costs (see the module docstring); ``(B,1,H,W)``.

    Args:
        cost: ``(B,D,H,W)`` cost volume, lower is better.
        disp: optional disparity ``(B,1,H,W)`` or ``(B,H,W)``; default argmin.
        eps: positive shift as a fraction of each image's cost range.
    """
    fn = "confidence_pkrn"
    cost = _check_cost(cost, "cost", fn)
    check_positive(eps, "eps", fn)
    idx = _disparity_index(cost, disp, fn)
    lo, span = _range(cost)
    shift = eps * span - lo
    c1 = cost.gather(1, idx) + shift
    c2 = _second_minimum(cost, idx) + shift
    return c2 / c1


def confidence_nem(cost: Tensor) -> Tensor:
    """Negative entropy ``sum_d p log p`` of ``p = softmax(-c)`` over disparities; ``(B,1,H,W)``, at most 0."""
    cost = _check_cost(cost, "cost", "confidence_nem")
    logp = torch.log_softmax(-cost, dim=1)
    return (logp.exp() * logp).sum(dim=1, keepdim=True)


def confidence_lrd(cost: Tensor, cost_right: Tensor, disp: Tensor | None = None, eps: float = 1e-2) -> Tensor:
    """Left-right difference ``(c_2 - c_1) / (|c_1 - min_d' c_R(x - d_1, y, d')| + eps * range)``; ``(B,1,H,W)``.

    Args:
        cost: left-reference volume ``C_L`` ``(B,D,H,W)``, ``C_L[d,y,x] = cost(L(x,y), R(x-d,y))``.
        cost_right: right-reference volume ``C_R`` of the same shape, ``C_R[d,y,x] = cost(R(x,y), L(x+d,y))``.
        disp: optional left disparity; default argmin of ``cost``.
        eps: denominator floor as a fraction of each image's left cost range.

    Returns:
        The LRD map; 0 where ``x - d_1 < 0`` (no right pixel to compare with).
    """
    fn = "confidence_lrd"
    cost = _check_cost(cost, "cost", fn)
    cost_right = _check_cost(cost_right, "cost_right", fn)
    check_same_shape(cost, cost_right, ("cost", "cost_right"), fn)
    check_positive(eps, "eps", fn)
    idx = _disparity_index(cost, disp, fn)
    c1 = cost.gather(1, idx)
    c2 = _second_minimum(cost, idx)
    _, span = _range(cost)
    width = cost.shape[-1]
    x = torch.arange(width, device=cost.device).view(1, 1, 1, -1)
    x_right = x - idx
    inside = x_right >= 0
    right_min = cost_right.amin(dim=1, keepdim=True).gather(-1, x_right.clamp_min(0))
    lrd = (c2 - c1) / ((c1 - right_min).abs() + eps * span)
    return torch.where(inside, lrd, torch.zeros_like(lrd))


def confidence_prob(scores: Tensor) -> Tensor:
    """Peak probability ``max_d softmax(scores)_d`` of network scores or log-probabilities ``(B,D,H,W)``."""
    scores = _check_cost(scores, "scores", "confidence_prob")
    return torch.softmax(scores, dim=1).amax(dim=1, keepdim=True)


def confidence_measure(
    name: ConfidenceName,
    cost: Tensor,
    cost_right: Tensor | None = None,
    disp: Tensor | None = None,
    eps: float = 1e-2,
) -> Tensor:
    """Dispatch to ``confidence_<name>``; ``cost_right`` is required for ``"lrd"``, ``disp`` is ignored by ``"nem"``."""
    if name == "msm":
        return confidence_msm(cost, disp)
    if name == "cur":
        return confidence_cur(cost, disp)
    if name == "pkrn":
        return confidence_pkrn(cost, disp, eps)
    if name == "nem":
        return confidence_nem(cost)
    if name == "lrd":
        if cost_right is None:
            raise ValueError("confidence_measure: 'lrd' needs `cost_right`, the right-reference cost volume")
        return confidence_lrd(cost, cost_right, disp, eps)
    raise InputError(f"confidence_measure: unknown measure {name!r}; expected one of msm, cur, pkrn, nem, lrd")


# ---------------------------------------------------------------------------------------------------------------------
# Metric classes
# ---------------------------------------------------------------------------------------------------------------------
def _safe_mean(total: Tensor, count: Tensor) -> Tensor:
    return torch.where(count > 0, total / count.clamp_min(1), torch.full_like(total, float("nan")))


class _PerImageConfidenceMetric(Metric):
    """Evaluates each image of a batch and averages over images (``dist_reduce_fx="sum"`` states)."""

    is_differentiable = False
    full_state_update = False

    value_sum: Tensor
    num_images: Tensor

    def __init__(self, threshold: float = 3.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.threshold = _check_threshold(threshold, "threshold", type(self).__name__)
        self.add_state("value_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("num_images", torch.zeros((), dtype=torch.int64), dist_reduce_fx="sum")

    def _errors(
        self, confidence: Tensor, pred: Tensor, target: Tensor, valid: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``(confidence, wrong, mask)`` as ``(B,H,W)``; wrong = hole or ``|pred - target| > threshold``."""
        name = type(self).__name__
        p, t, mask = _check_pair(pred, target, valid, name)
        conf = _as_bhw(confidence, "confidence", name)
        if conf.shape != p.shape:
            raise ValueError(
                f"{name}: `confidence` {tuple(confidence.shape)} does not match `pred` {tuple(pred.shape)}"
            )
        wrong = hole_mask(p) | ((p - t).abs() > self.threshold)
        return conf, wrong, mask

    def merge_state(self, incoming_state: dict[str, Any] | Metric) -> None:
        """Add the states of another instance (or a state dict) to this one."""
        super().merge_state(incoming_state)
        self._computed = None

    def compute(self) -> Tensor:
        """Mean of the per-image values (float32), ``NaN`` if no image was evaluated."""
        return _safe_mean(self.value_sum, self.num_images).to(torch.float32)


class SparsificationAUC(_PerImageConfidenceMetric):
    """Mean over images of the sparsification AUC (lower is better); see :func:`sparsification_auc`.

    Images without valid pixels are skipped. :attr:`optimal_sum` accumulates the per-image optimum
    (:func:`sparsification_auc_optimal` of the image's error rate); :meth:`compute_optimal` returns its mean, the
    lower bound to compare :meth:`compute` with.

    Args:
        threshold: a pixel is wrong when ``|pred - target| > threshold`` or it is a hole.
        fractions: retained fractions; default 5 %, 10 %, ..., 100 %.
        kwargs: forwarded to :class:`torchmetrics.Metric`.
    """

    higher_is_better = False
    plot_lower_bound = 0.0
    plot_upper_bound = 1.0

    optimal_sum: Tensor

    def __init__(
        self, threshold: float = 3.0, fractions: Sequence[float] | None = None, **kwargs: Any
    ) -> None:
        super().__init__(threshold=threshold, **kwargs)
        checked = None if fractions is None else _check_fractions(fractions, torch.device("cpu"), "SparsificationAUC")
        self.fractions: list[float] | None = None if checked is None else checked.tolist()
        self.add_state("optimal_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, confidence: Tensor, pred: Tensor, target: Tensor, valid: Tensor | None = None) -> None:
        """Add a batch: ``confidence``, ``pred``, ``target`` ``(B,1,H,W)`` or ``(B,H,W)``; ``valid`` bool."""
        conf, wrong, mask = self._errors(confidence, pred, target, valid)
        for i in range(conf.shape[0]):
            if not bool(mask[i].any()):
                continue
            self.value_sum += sparsification_auc(conf[i], wrong[i], self.fractions, mask[i])
            rate = wrong[i][mask[i]].to(torch.float64).mean()
            self.optimal_sum += sparsification_auc_optimal(rate)
            self.num_images += 1

    def compute_optimal(self) -> Tensor:
        """Mean over images of the optimal AUC (float32; states are synced across processes like :meth:`compute`)."""
        with self.sync_context(dist_sync_fn=self.dist_sync_fn):
            return _safe_mean(self.optimal_sum, self.num_images).to(torch.float32)


class ConfidenceROCAUC(_PerImageConfidenceMetric):
    """Mean over images of the correct-vs-wrong ROC-AUC of a confidence map (higher is better); see :func:`roc_auc`.

    Images where every valid pixel is correct, or every one is wrong, have no ROC curve and are skipped.

    Args:
        threshold: a pixel is correct when it is not a hole and ``|pred - target| <= threshold``.
        kwargs: forwarded to :class:`torchmetrics.Metric`.
    """

    higher_is_better = True
    plot_lower_bound = 0.0
    plot_upper_bound = 1.0

    def update(self, confidence: Tensor, pred: Tensor, target: Tensor, valid: Tensor | None = None) -> None:
        """Add a batch: ``confidence``, ``pred``, ``target`` ``(B,1,H,W)`` or ``(B,H,W)``; ``valid`` bool."""
        conf, wrong, mask = self._errors(confidence, pred, target, valid)
        for i in range(conf.shape[0]):
            auc = roc_auc(conf[i], ~wrong[i], mask[i])
            if bool(torch.isnan(auc)):
                continue
            self.value_sum += auc
            self.num_images += 1
