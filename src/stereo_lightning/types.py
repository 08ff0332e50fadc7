"""Sample and batch conventions shared by every part of the package.

A dataset item is a :class:`StereoSample`, a plain ``dict`` of tensors so that the default
collate function batches it. Conventions (left-referenced, 0-indexed disparities)::

    x_right = x_left - disp

* ``left`` / ``right``: ``(C, H, W)`` float32 in ``[0, 1]``; ``C`` is 1 (gray) or 3 (RGB).
* ``disp``: ``(1, H, W)`` float32 left ground truth, **0 where there is none**.
* ``valid``: ``(H, W)`` bool, ground truth present (the "all" mask).
* ``nonocc``: ``(H, W)`` bool, ground truth present and not occluded (KITTI ``disp_noc``,
  Middlebury ``mask0nocc``); equal to ``valid`` when the dataset has no occlusion mask.
* ``disp_right``: optional ``(1, H, W)`` right-view ground truth (``x_left = x_right + disp``).
* ``max_disp``: exclusive bound of the disparity search, ``d in [0, max_disp)``.
* ``id``: a unique, file-system safe scene name.
* ``lightings``: optional other acquisitions of the same pair (Middlebury 2014 ambient images): one list per
  lighting of ``(left, right)`` pairs by exposure, each image like ``left``; used by patch training only.

Splits without ground truth leave out ``disp``, ``valid`` and ``nonocc``.
"""

from __future__ import annotations

import sys
from typing import TypedDict

import torch
from torch import Tensor

if sys.version_info >= (3, 11):
    from typing import NotRequired
else:  # pragma: no cover - Python 3.10
    from typing_extensions import NotRequired


class StereoSample(TypedDict):
    """One rectified stereo pair with optional ground truth (see module docstring)."""

    id: str
    left: Tensor
    right: Tensor
    max_disp: int
    disp: NotRequired[Tensor]
    valid: NotRequired[Tensor]
    nonocc: NotRequired[Tensor]
    disp_right: NotRequired[Tensor]
    lightings: NotRequired[list[list[tuple[Tensor, Tensor]]]]


class TensorOptions(TypedDict):
    """``dtype`` and ``device`` of a tensor factory call (``torch.empty(*size, **options)``)."""

    dtype: torch.dtype
    device: torch.device


#: Cost volumes are ``(B, D, H, W)``, lower is better; ``D = max_disp``.
COST_LAYOUT = "(B, D, H, W)"
