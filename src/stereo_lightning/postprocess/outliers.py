"""Outliers of a disparity map: the left-right check labels them, the interpolations fill them.

Every function follows the corresponding reference CUDA kernel of the MC-CNN / λ-ResMatch post-processing and is
vectorised over pixels (loops run over disparities, shifts or walking steps only). Labels are ``(B, H, W)`` int8
with :data:`CORRECT` = 0, :data:`MISMATCH` = 1, :data:`OCCLUSION` = 2.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any, Literal

import torch
from torch import Tensor, nn

from stereo_lightning.checks import check_choice, check_max_disp
from stereo_lightning.postprocess import native
from stereo_lightning.postprocess._checks import check_disp
from stereo_lightning.postprocess.native import Backend

__all__ = [
    "CORRECT",
    "MISMATCH",
    "MISMATCH_DIRECTIONS",
    "OCCLUSION",
    "PAPER_THRESHOLDS",
    "THRESHOLD_COMPARISONS",
    "LeftRightCheck",
    "OutlierInterpolation",
    "ThresholdComparison",
    "interpolate_mismatches",
    "interpolate_occlusions",
    "left_right_labels",
]

#: Outlier label of a pixel that passes the left-right check.
CORRECT = 0
#: Outlier label of a pixel whose match failed but that has a consistent disparity elsewhere.
MISMATCH = 1
#: Outlier label of a pixel with no consistent disparity at all (or whose match leaves the image).
OCCLUSION = 2

#: The 16 ``(dx, dy)`` walking directions of the mismatch interpolation, in the reference order.
MISMATCH_DIRECTIONS: tuple[tuple[float, float], ...] = (
    (0, 1), (-0.5, 1), (-1, 1), (-1, 0.5), (-1, 0), (-1, -0.5), (-1, -1), (-0.5, -1),
    (0, -1), (0.5, -1), (1, -1), (1, -0.5), (1, 0), (1, 0.5), (1, 1), (0.5, 1),
)


ThresholdComparison = Literal["strict", "inclusive"]
"""How the left-right check compares with its thresholds: ``strict`` (``<`` / ``>``, the reference code) or
``inclusive`` (``<=`` / ``>=``, the paper)."""

#: Accepted values of ``tau_comparison``.
THRESHOLD_COMPARISONS: tuple[str, ...] = ("strict", "inclusive")

#: The left-right check of the paper (Shaked & Wolf, CVPR 2017, §5): τ1 = 1, τ2 = 0.7, τ3 = 0.1, τ4 = 1 with
#: ``<=`` / ``>=``, as keyword arguments of :func:`left_right_labels`, :class:`LeftRightCheck` and
#: :class:`~stereo_lightning.postprocess.pipeline.StereoPipeline`. The defaults are the code's (1.1, 0.7, 0.1, 1.1,
#: strict).
PAPER_THRESHOLDS: Mapping[str, Any] = MappingProxyType({"tau_consistency": 1.0, "tau_confidence": 0.7,
                                                        "tau_margin": 0.1, "tau_mismatch": 1.0,
                                                        "tau_comparison": "inclusive"})


def _check_same_map(ref: Tensor, other: Tensor, name: str, fn: str) -> None:
    if other.shape != ref.shape:
        raise ValueError(f"{fn}: {name} must have shape {tuple(ref.shape)} (like disp), got {tuple(other.shape)}")
    if other.device != ref.device:
        raise ValueError(f"{fn}: {name} is on {other.device} but disp is on {ref.device}")


def _check_labels(labels: Tensor, disp: Tensor, fn: str) -> None:
    if not isinstance(labels, Tensor):
        raise TypeError(f"{fn}: labels must be a torch.Tensor, got {type(labels).__name__}")
    batch, _, height, width = disp.shape
    if tuple(labels.shape) != (batch, height, width):
        raise ValueError(f"{fn}: labels must be (B, H, W) = ({batch}, {height}, {width}) to match disp, "
                         f"got shape {tuple(labels.shape)}")
    if labels.is_floating_point() or labels.dtype == torch.bool or labels.is_complex():
        raise TypeError(f"{fn}: labels must be an integer tensor (0 correct, 1 mismatch, 2 occlusion), "
                        f"got {labels.dtype}")
    if labels.device != disp.device:
        raise ValueError(f"{fn}: labels is on {labels.device} but disp is on {disp.device}")

def _check_nonnegative(disp: Tensor, name: str, fn: str) -> None:
    if not bool((disp >= 0).all()):
        raise ValueError(f"{fn}: {name} must hold finite disparities >= 0 (found negative or NaN values)")


def _comparisons(comparison: ThresholdComparison, fn: str) -> tuple[Callable[[Tensor, float], Tensor],
                                                                      Callable[[Tensor, float], Tensor]]:
    """``(within, above)`` of a :data:`ThresholdComparison`: ``(<, >)`` strict, ``(<=, >=)`` inclusive."""
    check_choice(comparison, THRESHOLD_COMPARISONS, "tau_comparison", fn)
    if comparison == "inclusive":
        return torch.le, torch.ge
    return torch.lt, torch.gt


def left_right_labels(
    disp_left: Tensor,
    disp_right: Tensor,
    conf_left: Tensor | None = None,
    conf_right: Tensor | None = None,
    *,
    max_disp: int,
    tau_consistency: float = 1.1,
    tau_confidence: float = 0.7,
    tau_margin: float = 0.1,
    tau_mismatch: float = 1.1,
    tau_comparison: ThresholdComparison = "strict",
) -> Tensor:
    """Label every left pixel as correct, mismatch or occlusion by comparing the two disparity maps.

    With ``d = disp_left(x, y)`` and ``dk = int(d)`` (truncation, as the kernel does), in the default
    ``tau_comparison="strict"``:

    * ``x - dk < 0``: occlusion;
    * correct if ``|d - disp_right(x - dk)| < τ1``, or if confidences are given and
      ``conf_left(p) > τ2`` and ``conf_left(p) - conf_right(x - dk) > τ3``;
    * otherwise mismatch if some ``d' in [0, max_disp)`` with ``x - d' >= 0`` has
      ``|d' - disp_right(x - d')| < τ4``; otherwise occlusion.

    The defaults are the reference code's (τ1 = τ4 = 1.1 with strict ``<``, τ2 = 0.7 and τ3 = 0.1 with strict ``>``).
    The paper (Shaked & Wolf, CVPR 2017, §5) writes τ1 = τ4 = 1, τ2 = 0.7, τ3 = 0.1 with ``<=`` / ``>=``:
    ``tau_comparison="inclusive"`` with those values (:data:`PAPER_THRESHOLDS`). In both modes the mismatch search
    runs over every ``d'``, including ``int(d)`` itself (the paper says "another" disparity; the code does not
    exclude it).

    Args:
        disp_left: ``(B, 1, H, W)`` left-reference disparities (``>= 0``).
        disp_right: ``(B, 1, H, W)`` right-reference disparities.
        conf_left: optional ``(B, 1, H, W)`` left confidence; ``None`` disables the confidence clause (the
            reference's ``t1 = t2 = 1000`` for winner-takes-all).
        conf_right: optional right confidence, required together with ``conf_left``.
        max_disp: ``D``, the exclusive bound of the searched disparities.
        tau_consistency: τ1, the largest left-right disagreement of a correct pixel.
        tau_confidence: τ2, the minimum left confidence of the confidence clause.
        tau_margin: τ3, the minimum left-minus-right confidence margin of the confidence clause.
        tau_mismatch: τ4, the largest left-right disagreement of another disparity that makes a mismatch.
        tau_comparison: ``"strict"`` (``<`` for τ1 / τ4, ``>`` for τ2 / τ3: the code) or ``"inclusive"``
            (``<=`` / ``>=``: the paper).

    Returns:
        ``(B, H, W)`` int8 labels (:data:`CORRECT`, :data:`MISMATCH`, :data:`OCCLUSION`).

    Raises:
        ValueError: on shape mismatches, negative disparities or a single confidence.
        InputError: a bad ``max_disp`` or ``tau_comparison``.
    """
    fn = "left_right_labels"
    check_disp(disp_left, "disp_left", fn)
    check_disp(disp_right, "disp_right", fn)
    _check_same_map(disp_left, disp_right, "disp_right", fn)
    if (conf_left is None) != (conf_right is None):
        raise ValueError(f"{fn}: conf_left and conf_right must be given together (got only one)")
    check_max_disp(max_disp, fn)
    within, above = _comparisons(tau_comparison, fn)
    _check_nonnegative(disp_left, "disp_left", fn)
    width = disp_left.shape[-1]
    left = disp_left[:, 0]
    right = disp_right[:, 0]
    cols = torch.arange(width, device=left.device)
    match_col = cols - left.long()  # x - int(d)
    occluded = match_col < 0
    idx = match_col.clamp(min=0)
    correct = within((left - right.gather(-1, idx)).abs(), tau_consistency)
    if conf_left is not None and conf_right is not None:
        check_disp(conf_left, "conf_left", fn)
        check_disp(conf_right, "conf_right", fn)
        _check_same_map(disp_left, conf_left, "conf_left", fn)
        _check_same_map(disp_left, conf_right, "conf_right", fn)
        c_left = conf_left[:, 0]
        c_right = conf_right[:, 0].gather(-1, idx)
        correct |= above(c_left, tau_confidence) & above(c_left - c_right, tau_margin)
    any_consistent = _any_consistent(right, max_disp, tau_mismatch, within)
    labels = torch.full_like(left, OCCLUSION, dtype=torch.int8)
    labels[any_consistent] = MISMATCH
    labels[correct] = CORRECT
    labels[occluded] = OCCLUSION
    return labels


def _any_consistent(right: Tensor, max_disp: int, tau: float, within: Callable[[Tensor, float], Tensor]) -> Tensor:
    """``(B, H, W)`` bool: some ``d' in [0, max_disp)`` with ``x - d' >= 0`` has ``|d' - D_R(x - d')|`` within ``τ``.

    Scattered from the right view: a right pixel ``u`` makes ``x = u + d'`` consistent for the few ``d'`` near
    ``D_R(u)`` that pass the test (at most ``2τ + 1`` of them), so the work is a handful of whole-map ops instead of
    one per disparity. The test is the same float32 ``|D_R(u) - d'|`` comparison.
    """
    width = right.shape[-1]
    rows = right.reshape(-1, width)
    hits = torch.zeros(rows.shape, dtype=torch.uint8, device=right.device)
    # Candidate d' around D_R(u); NaN / inf (never consistent) and far values are clamped for the indexing only.
    span = math.ceil(abs(tau)) + 1
    guide = torch.nan_to_num(rows.float(), nan=-2.0 * span, posinf=max_disp + 2.0 * span, neginf=-2.0 * span)
    base = guide.clamp(-2.0 * span, max_disp + 2.0 * span).floor().long()
    cols = torch.arange(width, device=right.device)
    for offset in range(-span, span + 1):
        cand = base + offset
        target = cols + cand
        ok = (cand >= 0) & (cand < max_disp) & (target < width) & within((rows - cand.to(rows.dtype)).abs(), tau)
        hits.scatter_reduce_(1, torch.where(ok, target, 0), ok.to(torch.uint8), reduce="amax")
    return hits.view(right.shape).bool()


def interpolate_occlusions(disp: Tensor, labels: Tensor) -> Tensor:
    """Fill occluded pixels from the nearest *correct* pixel to the left (or, failing that, to the right).

    A row without any correct pixel keeps its values.

    Args:
        disp: ``(B, 1, H, W)`` disparities.
        labels: ``(B, H, W)`` labels from :func:`left_right_labels`.

    Returns:
        A new ``(B, 1, H, W)`` tensor.
    """
    fn = "interpolate_occlusions"
    check_disp(disp, "disp", fn)
    _check_labels(labels, disp, fn)
    width = disp.shape[-1]
    values = disp[:, 0]
    correct = labels == CORRECT
    cols = torch.arange(width, device=disp.device).expand_as(correct)
    # Last correct column at or before x (-1: none) and first correct column at or after x (W: none).
    before = torch.where(correct, cols, -1).cummax(dim=-1).values
    after = torch.where(correct, cols, width).flip(-1).cummin(dim=-1).values.flip(-1)
    source = torch.where(before >= 0, before, after)
    found = source < width
    filled = values.gather(-1, source.clamp(max=width - 1))
    out = torch.where((labels == OCCLUSION) & found, filled, values)
    return out.unsqueeze(1)


def interpolate_mismatches(disp: Tensor, labels: Tensor, backend: Backend = "auto") -> Tensor:
    """Replace mismatched pixels by the median of the first non-mismatch pixel in each of 16 directions.

    From every mismatch pixel the walk steps ``(x, y) + t·(dx, dy)``, ``t = 1, 2, ...`` over
    :data:`MISMATCH_DIRECTIONS`, rounding halves away from zero like C ``round``, and stops at the first in-image
    pixel whose label is not :data:`MISMATCH` (so occlusions filled before count, as in the reference code; the
    paper says "correct") or when it leaves the image (that direction then contributes nothing). The result is
    ``sorted(values)[n // 2]``; a pixel whose 16 walks all leave the image keeps its value.

    The walks of all mismatch pixels and all directions advance together, one op per step over the list of
    unresolved walks, which shrinks until it is empty (so the step count is the longest walk, not ``max(H, W)``).

    Args:
        disp: ``(B, 1, H, W)`` disparities, normally the output of :func:`interpolate_occlusions`.
        labels: ``(B, H, W)`` labels from :func:`left_right_labels`.
        backend: ``"auto"`` (the native CPU kernel, one task per row walking each pixel's 16 directions, for
            float32 CPU disparities with int8 labels where it builds; else the tensor code), ``"torch"`` or
            ``"native"``. Both give the same values.

    Returns:
        A new ``(B, 1, H, W)`` tensor.
    """
    fn = "interpolate_mismatches"
    check_disp(disp, "disp", fn)
    _check_labels(labels, disp, fn)
    if native.use_native(backend, disp, fn, labels.dtype == torch.int8 and labels.device.type == "cpu",
                         "float32 CPU disparities and int8 CPU labels"):
        steps = torch.tensor([[int(2 * dx), int(2 * dy)] for dx, dy in MISMATCH_DIRECTIONS], dtype=torch.int32)
        return native.mismatch_interpolation(disp, labels, steps)
    _batch, _, height, width = disp.shape
    device = disp.device
    out = disp.clone()
    b_idx, y_idx, x_idx = torch.nonzero(labels == MISMATCH, as_tuple=True)
    count = b_idx.numel()
    if count == 0:
        return out
    n_dir = len(MISMATCH_DIRECTIONS)
    flat_labels = labels.reshape(-1)
    flat_disp = disp.reshape(-1)
    start = b_idx * (height * width) + y_idx * width + x_idx  # (M,)
    # Doubled steps 2dx, 2dy (integers). For v = x + t·dx >= 0, C round(v) = x + floor((t·2dx + 1) / 2), so every
    # walk is a fixed offset sequence; a walk leaves the image for good at its exit step (v < 0 or >= W - 0.5).
    steps2 = torch.tensor([[int(2 * dx), int(2 * dy)] for dx, dy in MISMATCH_DIRECTIONS], device=device)

    def exit_step(coord: Tensor, step2: Tensor, size: int) -> Tensor:
        c, s2 = coord.view(-1, 1), step2.view(1, -1)
        never = torch.full_like(c * s2, 4 * max(height, width) + 4)
        return torch.where(s2 == 2, size - c, torch.where(s2 == 1, 2 * (size - c) - 1, torch.where(
            s2 == -2, c + 1, torch.where(s2 == -1, 2 * c + 1, never))))

    t_exit = torch.minimum(exit_step(x_idx, steps2[:, 0], width), exit_step(y_idx, steps2[:, 1], height))
    # One entry per (mismatch pixel, direction), walked together and dropped once resolved.
    entry = torch.arange(count * n_dir, device=device)
    direction = entry % n_dir
    base = start.repeat_interleave(n_dir)
    t_exit = t_exit.reshape(-1)
    found_vals = disp.new_full((count * n_dir,), float("inf"))
    found = torch.zeros(count * n_dir, dtype=torch.bool, device=device)
    t = 0
    while entry.numel() > 0:
        t += 1
        alive = t_exit > t
        offsets = torch.div(t * steps2 + 1, 2, rounding_mode="floor")  # (16, 2): x and y offsets at step t
        flat = base + (offsets[:, 1] * width + offsets[:, 0])[direction]
        hit = alive & (flat_labels[flat.clamp(0, flat_labels.numel() - 1)] != MISMATCH)
        hit_entries = entry[hit]
        found_vals[hit_entries] = flat_disp[flat[hit]]
        found[hit_entries] = True
        keep = alive & ~hit
        entry, direction, base, t_exit = entry[keep], direction[keep], base[keep], t_exit[keep]
    found_vals = found_vals.view(count, n_dir)
    n_found = found.view(count, n_dir).sum(dim=1)
    ordered = found_vals.sort(dim=1).values
    median = ordered.gather(1, (n_found // 2).clamp(max=n_dir - 1).unsqueeze(1)).squeeze(1)
    new_vals = torch.where(n_found > 0, median, flat_disp[start])
    out.view(-1)[start] = new_vals
    return out


class LeftRightCheck(nn.Module):
    """Left-right consistency labels (:func:`left_right_labels`), with the four thresholds of the paper's §5.

    Args:
        tau_consistency: τ1, consistency of a correct pixel (code 1.1, strict ``<``; paper 1, ``<=``).
        tau_confidence: τ2, minimum confidence of the confidence clause (0.7, strict ``>``; paper ``>=``).
        tau_margin: τ3, minimum left-minus-right confidence margin (0.1, strict ``>``; paper ``>=``).
        tau_mismatch: τ4, consistency of another disparity for a mismatch (code 1.1, strict ``<``; paper 1, ``<=``).
        tau_comparison: ``"strict"`` (the code) or ``"inclusive"`` (the paper's ``<=`` / ``>=``).
    """

    def __init__(self, tau_consistency: float = 1.1, tau_confidence: float = 0.7, tau_margin: float = 0.1,
                 tau_mismatch: float = 1.1, tau_comparison: ThresholdComparison = "strict") -> None:
        super().__init__()
        self.tau_consistency = float(tau_consistency)
        self.tau_confidence = float(tau_confidence)
        self.tau_margin = float(tau_margin)
        self.tau_mismatch = float(tau_mismatch)
        self.tau_comparison: ThresholdComparison = check_choice(tau_comparison, THRESHOLD_COMPARISONS,
                                                                "tau_comparison", "LeftRightCheck")

    def forward(self, disp_left: Tensor, disp_right: Tensor, max_disp: int, conf_left: Tensor | None = None,
                conf_right: Tensor | None = None, *, tau_confidence: float | None = None,
                tau_margin: float | None = None) -> Tensor:
        """Return the ``(B, H, W)`` int8 labels of the left disparities.

        ``tau_confidence`` / ``tau_margin`` replace τ2 / τ3 for this call (e.g. a selector's calibrated values).
        """
        return left_right_labels(disp_left, disp_right, conf_left, conf_right, max_disp=max_disp,
                                 tau_consistency=self.tau_consistency,
                                 tau_confidence=self.tau_confidence if tau_confidence is None else tau_confidence,
                                 tau_margin=self.tau_margin if tau_margin is None else tau_margin,
                                 tau_mismatch=self.tau_mismatch, tau_comparison=self.tau_comparison)

    def extra_repr(self) -> str:
        """Hyperparameters shown by ``print(module)``."""
        return (f"tau_consistency={self.tau_consistency}, tau_confidence={self.tau_confidence}, "
                f"tau_margin={self.tau_margin}, tau_mismatch={self.tau_mismatch}, "
                f"tau_comparison={self.tau_comparison!r}")


class OutlierInterpolation(nn.Module):
    """Occlusion interpolation followed by mismatch interpolation, as in the KITTI pipeline."""

    def forward(self, disp: Tensor, labels: Tensor) -> Tensor:
        """Fill the outliers of ``disp`` (``(B, 1, H, W)``) labelled by ``labels`` (``(B, H, W)``)."""
        return interpolate_mismatches(interpolate_occlusions(disp, labels), labels)

