r"""Calibration of the confidence refinement (CR): the left-right check's confidence clause, τ2 and τ3.

With a confidence, the left-right check (:func:`~stereo_lightning.postprocess.outliers.left_right_labels`) also
keeps a left pixel whose disparities disagree when ``conf_L > τ2`` and ``conf_L - conf_R(x - d) > τ3`` (Shaked &
Wolf, CVPR 2017, §5: τ2 = 0.7, τ3 = 0.1). A pixel kept that way is not interpolated and seeds its neighbours'
interpolation, so a confidence that is high almost everywhere turns the rule into ``conf_L - conf_R > τ3`` and
the refinement makes the map worse. :func:`calibrate_refinement` sweeps τ2 and τ3 on validation scenes and keeps
the setting of the lowest error rate **after** the left-right check and the interpolation
(:class:`~stereo_lightning.postprocess.outliers.OutlierInterpolation`); when no setting beats the check without
the clause ("off"), the result says ``enabled=False``.

Scored: the integer disparities after the left-right check and the outlier interpolation, bad-``threshold`` on
the evaluated pixels (ground truth > 0 and the given mask), averaged over the scenes. The steps after it
(sub-pixel enhancement, median and bilateral filters) are the same for every setting and are left out.

Reported for the kept setting: ``firing_rate``, the fraction of evaluated pixels that the clause keeps and the
consistency test alone would not (the pixels the rule acts on), and ``precision``, the fraction of those whose
disparity is within ``threshold`` of the ground truth (the rule is right to keep them).

:data:`REFINEMENT_KEY` names the entry of a GDN checkpoint that holds the result (written by
:class:`~stereo_lightning.callbacks.RefinementCalibration`, read by
:class:`~stereo_lightning.postprocess.gdn.GDNSelector`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from stereo_lightning.errors import InputError
from stereo_lightning.postprocess.outliers import CORRECT, LeftRightCheck, OutlierInterpolation

__all__ = [
    "DEFAULT_TAU_CONFIDENCE_GRID",
    "DEFAULT_TAU_MARGIN_GRID",
    "REFINEMENT_KEY",
    "RefinementView",
    "calibrate_refinement",
    "check_refinement",
    "format_refinement",
]

#: The checkpoint entry that holds the calibrated refinement.
REFINEMENT_KEY = "refinement_calibration"
#: τ2 values swept by default: 0.5, 0.55, ..., 0.95.
DEFAULT_TAU_CONFIDENCE_GRID: tuple[float, ...] = tuple(round(0.5 + 0.05 * i, 2) for i in range(10))
#: τ3 values swept by default: 0.05 ... 0.6.
DEFAULT_TAU_MARGIN_GRID: tuple[float, ...] = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6)
_REQUIRED = ("tau_confidence", "tau_margin", "enabled")


@dataclass(frozen=True)
class RefinementView:
    """One validation scene: both views' selected disparities and confidences and the left ground truth.

    Attributes:
        disp_left: ``(B, 1, H, W)`` left disparities (``>= 0``).
        disp_right: ``(B, 1, H, W)`` right disparities.
        conf_left: ``(B, 1, H, W)`` left confidence in ``[0, 1]``.
        conf_right: ``(B, 1, H, W)`` right confidence.
        target: ``(B, 1, H, W)`` left ground truth (``<= 0``: none).
        mask: ``(B, 1, H, W)`` pixels to score (e.g. the non-occluded ones), or ``None``: every pixel with ground
            truth.
        max_disp: ``D`` of the left-right check's mismatch search.
    """

    disp_left: Tensor
    disp_right: Tensor
    conf_left: Tensor
    conf_right: Tensor
    target: Tensor
    mask: Tensor | None
    max_disp: int

    def evaluated(self) -> Tensor:
        """``(B, 1, H, W)`` bool: ground truth > 0 (finite) and inside the mask."""
        ok = torch.isfinite(self.target) & (self.target > 0)
        return ok if self.mask is None else ok & self.mask.bool()


def _bad(disp: Tensor, view: RefinementView, evaluated: Tensor, threshold: float) -> float:
    count = int(evaluated.sum())
    if count == 0:
        return math.nan
    wrong = ((disp - view.target).abs() > threshold) & evaluated
    return 100.0 * float(wrong.sum()) / count


def _check_grid(values: Sequence[float], name: str) -> tuple[float, ...]:
    grid = tuple(float(v) for v in values)
    if not grid or not all(math.isfinite(v) for v in grid):
        raise InputError(f"calibrate_refinement: {name} must be a non-empty list of finite thresholds, got "
                         f"{list(values)}")
    return grid


def calibrate_refinement(
    views: Sequence[RefinementView],
    *,
    tau_confidence: Sequence[float] = DEFAULT_TAU_CONFIDENCE_GRID,
    tau_margin: Sequence[float] = DEFAULT_TAU_MARGIN_GRID,
    threshold: float = 2.0,
    check: LeftRightCheck | None = None,
    min_gain: float = 0.0,
    min_precision: float = 0.5,
) -> dict[str, Any]:
    """Sweep τ2 × τ3 of the confidence clause and keep the setting of the lowest error after the refinement.

    Args:
        views: the validation scenes.
        tau_confidence: τ2 values to try.
        tau_margin: τ3 values to try.
        threshold: the error threshold in pixels of the score and of the precision (2 on Middlebury).
        check: the left-right check whose τ1, τ4 and comparison are kept (default: the code's, 1.1 / strict).
        min_gain: the clause is enabled only when it lowers the mean error rate by more than this many points.
        min_precision: ... and when at least this fraction of the pixels it rescues (failed by the check, made
            correct by the clause) is within ``threshold`` of the truth: a rescued wrong pixel keeps its wrong value
            and seeds its neighbours' interpolation, so a clause of low precision that happens to lower the error on
            the validation scenes is noise (0.5 by default; 0 keeps the error criterion alone).

    Returns:
        ``{"tau_confidence", "tau_margin", "enabled", "firing_rate", "precision", "bad", "bad_off",
        "threshold", "scenes"}``: the kept τ2 / τ3 (the best setting, also when it is not enabled), whether it beats
        "off", the rule's firing rate and precision at that setting (fractions), the mean bad-``threshold`` (%) with
        the kept setting and without the clause, the threshold and the number of scored scenes. Python floats,
        ints and bools only (it goes into a checkpoint).

    Raises:
        InputError: no view with evaluated pixels, or an empty / non-finite grid.
    """
    grid2 = _check_grid(tau_confidence, "tau_confidence")
    grid3 = _check_grid(tau_margin, "tau_margin")
    base = check if check is not None else LeftRightCheck()
    fill = OutlierInterpolation()
    scored = []
    for view in views:
        evaluated = view.evaluated()
        if bool(evaluated.any()):
            off_labels = base(view.disp_left, view.disp_right, view.max_disp)
            off = fill(view.disp_left, off_labels)
            scored.append((view, evaluated, off_labels, _bad(off, view, evaluated, threshold)))
    if not scored:
        raise InputError("calibrate_refinement: no validation scene has pixels with ground truth to score")
    bad_off = sum(s[3] for s in scored) / len(scored)
    best: tuple[float, float, float] | None = None
    for t2 in grid2:
        for t3 in grid3:
            rule = LeftRightCheck(base.tau_consistency, t2, t3, base.tau_mismatch, base.tau_comparison)
            total = 0.0
            for view, evaluated, _, _ in scored:
                labels = rule(view.disp_left, view.disp_right, view.max_disp, view.conf_left, view.conf_right)
                total += _bad(fill(view.disp_left, labels), view, evaluated, threshold)
            mean = total / len(scored)
            # The lowest error; on ties the stricter setting (it fires on fewer pixels).
            if best is None or mean < best[0] - 1e-9 or (abs(mean - best[0]) <= 1e-9 and (t2, t3) > best[1:]):
                best = (mean, t2, t3)
    assert best is not None
    bad_on, t2, t3 = best
    fired = hits = pixels = 0
    rule = LeftRightCheck(base.tau_consistency, t2, t3, base.tau_mismatch, base.tau_comparison)
    for view, evaluated, off_labels, _ in scored:
        labels = rule(view.disp_left, view.disp_right, view.max_disp, view.conf_left, view.conf_right)
        acts = ((labels == CORRECT) & (off_labels != CORRECT)).unsqueeze(1) & evaluated
        fired += int(acts.sum())
        hits += int((acts & ((view.disp_left - view.target).abs() <= threshold)).sum())
        pixels += int(evaluated.sum())
    return {
        "tau_confidence": t2,
        "tau_margin": t3,
        "enabled": bool(bad_on < bad_off - float(min_gain) and fired > 0 and hits / fired >= float(min_precision)),
        "firing_rate": fired / pixels,
        "precision": hits / fired if fired else math.nan,
        "bad": bad_on,
        "bad_off": bad_off,
        "threshold": float(threshold),
        "scenes": len(scored),
    }


def check_refinement(value: Any, where: str) -> dict[str, Any] | None:
    """A stored refinement as a plain dict, ``None`` for ``None``; an entry without τ2 / τ3 / enabled is an error.

    Args:
        value: what a checkpoint holds under :data:`REFINEMENT_KEY` (or ``None``).
        where: the file or option named in the message.
    """
    if value is None:
        return None
    if not isinstance(value, Mapping) or any(k not in value for k in _REQUIRED):
        raise InputError(f"{where}: the stored confidence refinement must be a mapping with {list(_REQUIRED)}, got "
                         f"{value!r}")
    out = dict(value)
    out["tau_confidence"], out["tau_margin"] = float(out["tau_confidence"]), float(out["tau_margin"])
    out["enabled"] = bool(out["enabled"])
    return out


def format_refinement(result: Mapping[str, Any]) -> str:
    """One line: the kept τ2 / τ3, on or off, the rule's firing rate and precision, the errors with and without."""
    state = "on" if result["enabled"] else "off (no setting beats the check without the clause)"
    precision = result.get("precision", math.nan)
    return (f"confidence refinement {state}: tau_confidence={result['tau_confidence']:.2f} "
            f"tau_margin={result['tau_margin']:.2f}, fires on {100 * result.get('firing_rate', math.nan):.2f} % of "
            f"the pixels, {100 * precision:.1f} % of them correct; bad-{result.get('threshold', 2.0):g} "
            f"{result.get('bad', math.nan):.2f} % vs {result.get('bad_off', math.nan):.2f} % without the clause "
            f"({result.get('scenes', 0)} scenes)")
