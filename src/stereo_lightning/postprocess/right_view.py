r"""Disparity selection on the right view, and the thresholds of the confidence clause.

A selector trained on left-referenced volumes (the Global Disparity Network) sees a different structure in a
right-referenced volume: its invalid entries sit on the right image border instead of the left one, and an
occluded region lies on the other side of an object. Mirrored, the right volume is a left volume:

.. math::

    C_R(d, y, W - 1 - x') = \mathrm{cost}(R(W - 1 - x'), L(W - 1 - x' + d)) = \mathrm{cost}(R'(x'), L'(x' - d))

with :math:`R' / L'` the images flipped along x, i.e. :math:`C_R` flipped along x is the left-referenced volume of
the flipped pair with the roles swapped (the flipped right image on the left). :func:`select_right` therefore runs
the selector on ``cost_right.flip(-1)`` and flips its outputs back (``"gdn_mirrored"``), or on the volume as it is
(``"gdn"``), or replaces it on the right view by winner-takes-all (``"wta"``, which also turns the confidence clause
off: it needs a right confidence). ``"auto"`` is ``"gdn_mirrored"`` where the confidence clause applies and
``"wta"`` where it is off (:func:`right_mode`).

:func:`refinement_thresholds` resolves ``confidence_refinement``: ``"auto"`` takes the τ2 / τ3 a selector was
calibrated with (its ``refinement`` attribute, ``{"tau_confidence", "tau_margin", "enabled"}``, stored in a GDN
checkpoint) and falls back to the pipeline's; ``"on"`` always uses the pipeline's; ``"off"`` never applies the
clause.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from torch import Tensor, nn

from stereo_lightning.errors import InputError
from stereo_lightning.postprocess.disparity import winner_takes_all

__all__ = ["CONFIDENCE_REFINEMENTS", "RIGHT_SELECTORS", "ConfidenceRefinement", "RightSelector",
           "refinement_thresholds", "right_mode", "select_right"]

#: How the right view's disparity is selected (see the module docstring).
RightSelector = Literal["auto", "wta", "gdn", "gdn_mirrored"]
RIGHT_SELECTORS: tuple[str, ...] = ("auto", "wta", "gdn", "gdn_mirrored")

#: When the confidence clause of the left-right check applies (see the module docstring).
ConfidenceRefinement = Literal["auto", "on", "off"]
CONFIDENCE_REFINEMENTS: tuple[str, ...] = ("auto", "on", "off")


def right_mode(mode: RightSelector, clause: bool) -> RightSelector:
    """``"auto"`` -> ``"gdn_mirrored"`` with the confidence ``clause``, else ``"wta"``; another ``mode`` as it is."""
    if mode != "auto":
        return mode
    return "gdn_mirrored" if clause else "wta"


def select_right(selector: nn.Module, cost_right: Tensor, mode: RightSelector) -> tuple[Tensor, Tensor | None]:
    """The right view's ``(disp, confidence | None)`` from its ``(B, D, H, W)`` post-aggregation volume.

    Args:
        selector: the pipeline's selector (``forward(cost) -> (disp, conf)``, left-referenced volumes).
        cost_right: the right-referenced volume.
        mode: ``"gdn_mirrored"`` (the selector on the mirrored volume, outputs flipped back), ``"gdn"`` (the
            selector on the volume as it is) or ``"wta"`` (winner-takes-all, no confidence); resolve ``"auto"``
            with :func:`right_mode` first.
    """
    if mode == "auto":
        raise ValueError("select_right: resolve right_selector='auto' with right_mode first")
    if mode == "wta":
        return winner_takes_all(cost_right), None
    if mode == "gdn":
        disp, conf = selector(cost_right)
        return disp, conf
    disp, conf = selector(cost_right.flip(-1))
    return disp.flip(-1), None if conf is None else conf.flip(-1)


def _calibrated(selector: nn.Module) -> Mapping[str, Any] | None:
    refinement = getattr(selector, "refinement", None)
    if refinement is None:
        return None
    if not isinstance(refinement, Mapping):
        raise InputError(f"{type(selector).__name__}.refinement must be a dict (tau_confidence, tau_margin, "
                         f"enabled) or None, got {type(refinement).__name__}")
    return refinement


def refinement_thresholds(selector: nn.Module, mode: ConfidenceRefinement, tau_confidence: float,
                          tau_margin: float) -> tuple[float, float] | None:
    """``(τ2, τ3)`` of the confidence clause, or ``None`` when the clause is off (see the module docstring).

    Args:
        selector: the pipeline's selector (its optional ``refinement`` dict is read under ``"auto"``).
        mode: ``"auto"``, ``"on"`` or ``"off"``.
        tau_confidence: the pipeline's τ2.
        tau_margin: the pipeline's τ3.

    Raises:
        InputError: a ``refinement`` that is not a dict, or one without a number for τ2 / τ3 while enabled.
    """
    if mode == "off":
        return None
    calibrated = _calibrated(selector) if mode == "auto" else None
    if calibrated is None:
        return tau_confidence, tau_margin
    if not calibrated.get("enabled", True):
        return None
    try:
        return float(calibrated["tau_confidence"]), float(calibrated["tau_margin"])
    except (KeyError, TypeError, ValueError) as err:
        raise InputError(f"{type(selector).__name__}.refinement needs numbers tau_confidence and tau_margin, got "
                         f"{dict(calibrated)!r}") from err
