"""Occlusion masks from left and right ground truth: the ground-truth cross-check.

A scene that ships right-view ground truth but no occlusion mask (the Middlebury 2001, 2005 and 2006 scenes, the
SceneFlow pairs of ``../shared/realdata``) gets its non-occluded mask from :func:`cross_check_visibility`:

    a left pixel ``x`` with ground truth ``d`` is visible when ``x' = round(x - d)`` lies inside the image, the right
    ground truth is present at ``x'`` and ``|d - D_R(x')| <= 1`` px.

The rule is the core of the ``computemask`` tool of the Middlebury MiddEval3 SDK (which also checks a
y-disparity, absent here) and of how the 2001-2003 ``nonocc.png`` masks were made: a pixel whose match lies on a
surface nearer to the right camera sees a larger right disparity there and fails the test. ``round`` is numpy's
``rint`` (half to even), which matters only where ``x - d`` ends in .5 (half-size ground truth).

The datasets apply it where ``nonocc`` is built (:class:`~stereo_lightning.data.datasets.ManifestDataset`,
:func:`~stereo_lightning.data.datasets.base.read_pfm_ground_truth`, the Middlebury datasets); a shipped mask always
wins. :func:`occluded_fraction` gives the share of ground-truth pixels it marks occluded.
"""

from __future__ import annotations

import numpy as np

from stereo_lightning.errors import InputError

__all__ = ["cross_check_visibility", "occluded_fraction"]


def cross_check_visibility(
    disp_left: np.ndarray,
    valid_left: np.ndarray,
    disp_right: np.ndarray,
    valid_right: np.ndarray,
    threshold: float = 1.0,
) -> np.ndarray:
    """Visibility of the left pixels from the left/right ground-truth cross-check (the module docstring's rule).

    Args:
        disp_left: ``(H, W)`` left-referenced disparity (``x_right = x_left - d``).
        valid_left: ``(H, W)`` bool, left ground truth present.
        disp_right: ``(H, W)`` right-referenced disparity (``x_left = x_right + d``).
        valid_right: ``(H, W)`` bool, right ground truth present.
        threshold: largest accepted disagreement in pixels (1).

    Returns:
        ``(H, W)`` bool, True where the left pixel is valid and visible in the right view.

    Raises:
        InputError: when the four arrays are not one ``(H, W)`` shape.
    """
    d0 = np.asarray(disp_left, dtype=np.float64)
    d1 = np.asarray(disp_right, dtype=np.float64)
    if d0.ndim != 2 or d0.shape != d1.shape or np.shape(valid_left) != d0.shape or np.shape(valid_right) != d0.shape:
        raise InputError(
            f"cross_check_visibility: disp_left {d0.shape}, valid_left {np.shape(valid_left)}, disp_right "
            f"{d1.shape} and valid_right {np.shape(valid_right)} must all be the same (H,W)"
        )
    width = d0.shape[1]
    d0_safe = np.where(np.isfinite(d0), d0, 0.0)
    xr = np.rint(np.arange(width)[None, :] - d0_safe).astype(np.int64)
    inside = (xr >= 0) & (xr < width)
    xr = np.clip(xr, 0, width - 1)
    d1_at = np.take_along_axis(d1, xr, axis=1)
    v1_at = np.take_along_axis(np.asarray(valid_right, dtype=bool), xr, axis=1)
    return np.asarray(valid_left, dtype=bool) & inside & v1_at & (np.abs(d0_safe - d1_at) <= threshold)


def occluded_fraction(valid: np.ndarray, nonocc: np.ndarray) -> float:
    """Share of the ground-truth pixels (``valid``) outside ``nonocc`` (0 for a scene without ground truth)."""
    valid = np.asarray(valid, dtype=bool)
    count = int(valid.sum())
    return 0.0 if count == 0 else float((valid & ~np.asarray(nonocc, dtype=bool)).sum()) / count
