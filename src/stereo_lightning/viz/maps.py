"""Colour maps of disparities and errors, the bad-pixel rate and the conversions of every picture.

Part of :mod:`stereo_lightning.viz` (which re-exports every name): inputs are NumPy arrays or torch tensors, outputs
``(H, W, 3)`` uint8 RGB arrays.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
import torch
from torch import Tensor

from stereo_lightning.checks import check_positive, check_same_shape
from stereo_lightning.errors import InputError

ArrayLike = np.ndarray | Tensor

__all__ = [
    "KITTI_ERROR_COLORS",
    "ArrayLike",
    "colorize_disparity",
    "error_map",
    "error_rate",
    "to_chw_float",
]

#: Log-scale error colours of the KITTI stereo devkit: ``(low, high, R, G, B)`` with the error normalised so that 1 is
#: the outlier threshold; blue shades are inliers, orange to red outliers.
KITTI_ERROR_COLORS: tuple[tuple[float, float, int, int, int], ...] = (
    (0.0, 0.0625, 49, 54, 149),
    (0.0625, 0.125, 69, 117, 180),
    (0.125, 0.25, 116, 173, 209),
    (0.25, 0.5, 171, 217, 233),
    (0.5, 1.0, 224, 243, 248),
    (1.0, 2.0, 254, 224, 144),
    (2.0, 4.0, 253, 174, 97),
    (4.0, 8.0, 244, 109, 67),
    (8.0, 16.0, 215, 48, 39),
    (16.0, float("inf"), 165, 0, 38),
)


# ---------------------------------------------------------------------------------------------------------------------
# Conversions
# ---------------------------------------------------------------------------------------------------------------------
def _to_numpy(x: ArrayLike, name: str, fn: str) -> np.ndarray:
    if isinstance(x, Tensor):
        return x.detach().to("cpu").numpy()
    if isinstance(x, np.ndarray):
        return x
    raise TypeError(f"{fn}: `{name}` must be a numpy array or a torch tensor, got {type(x).__name__}")


def _as_map(x: ArrayLike, name: str, fn: str) -> np.ndarray:
    """Return a 2-D float64 map from ``(H,W)``, ``(1,H,W)`` or ``(H,W,1)``."""
    a = _to_numpy(x, name, fn)
    if a.ndim == 3 and a.shape[0] == 1:
        a = a[0]
    elif a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        raise ValueError(f"{fn}: `{name}` must be (H,W), (1,H,W) or (H,W,1), got shape {a.shape}")
    return a.astype(np.float64, copy=False)


def _as_mask(valid: ArrayLike | None, shape: tuple[int, ...], fn: str) -> np.ndarray | None:
    if valid is None:
        return None
    v = _to_numpy(valid, "valid", fn)
    if v.ndim == 3 and v.shape[0] == 1:
        v = v[0]
    elif v.ndim == 3 and v.shape[2] == 1:
        v = v[..., 0]
    if v.shape != shape:
        raise ValueError(f"{fn}: `valid` has shape {v.shape}, expected {shape}")
    if v.dtype != np.bool_:
        raise TypeError(f"{fn}: `valid` must be a bool mask, got dtype {v.dtype}")
    return v


def _to_rgb_u8(img: ArrayLike, name: str, fn: str) -> np.ndarray:
    """``(H,W)``, ``(H,W,1|3)`` array (or ``(C,H,W)`` tensor) in uint8 or float ``[0, 1]`` -> ``(H,W,3)`` uint8."""
    if isinstance(img, Tensor):
        t = img.detach().to("cpu")
        if t.dim() == 3 and t.shape[0] in (1, 3):
            t = t.permute(1, 2, 0)
        a = t.numpy()
    else:
        a = _to_numpy(img, name, fn)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 3) or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{fn}: `{name}` must be an (H,W), (H,W,1) or (H,W,3) image, got shape {a.shape}")
    if a.dtype == np.bool_:
        a = a.astype(np.uint8) * 255
    elif a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.floating):
            raise TypeError(f"{fn}: `{name}` must be uint8, bool or float in [0, 1], got dtype {a.dtype}")
        a = (np.clip(np.nan_to_num(a, nan=0.0), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    return np.ascontiguousarray(a)


def _colormap_id(name: str) -> int:
    attr = f"COLORMAP_{name.upper()}"
    if not hasattr(cv2, attr):
        known = sorted(k[len("COLORMAP_"):].lower() for k in dir(cv2) if k.startswith("COLORMAP_"))
        raise InputError(f"colorize_disparity: unknown `colormap` {name!r}; choose 'gray' or one of {known}")
    return int(getattr(cv2, attr))


def to_chw_float(img: ArrayLike) -> Tensor:
    """``(H,W,3)`` uint8 picture -> ``(3,H,W)`` float32 tensor in ``[0, 1]`` (the default ``add_image`` layout).

    Args:
        img: an image accepted by :func:`make_stereo_grid` (gray images are repeated to 3 channels).

    Returns:
        A contiguous CPU tensor.
    """
    rgb = _to_rgb_u8(img, "img", "to_chw_float")
    return torch.from_numpy(rgb).permute(2, 0, 1).contiguous().float().div_(255.0)


# ---------------------------------------------------------------------------------------------------------------------
# Disparities and errors
# ---------------------------------------------------------------------------------------------------------------------
def colorize_disparity(
    disp: ArrayLike,
    max_disp: float | None = None,
    valid: ArrayLike | None = None,
    colormap: str = "jet",
    min_disp: float = 0.0,
    zero_is_invalid: bool = False,
) -> np.ndarray:
    """Colour a disparity map with an OpenCV colormap; invalid pixels are black.

    Invalid = not finite, negative, ``False`` in ``valid``, or 0 when ``zero_is_invalid`` (ground-truth maps use 0 for
    "no ground truth"). Values are mapped linearly from ``min_disp`` to ``max_disp`` and clipped.

    Args:
        disp: ``(H,W)``, ``(1,H,W)`` or ``(H,W,1)`` disparities.
        max_disp: disparity of the top colour; default the largest valid value.
        valid: optional bool mask of the same spatial shape.
        colormap: an OpenCV colormap name (``"jet"``, ``"turbo"``, ``"magma"``, ``"viridis"``, ...) or ``"gray"``.
        min_disp: disparity of the bottom colour.
        zero_is_invalid: treat exact zeros as missing.

    Returns:
        ``(H,W,3)`` uint8 RGB.
    """
    fn = "colorize_disparity"
    d = _as_map(disp, "disp", fn)
    ok = np.isfinite(d) & (d >= 0)
    if zero_is_invalid:
        ok &= d != 0
    mask = _as_mask(valid, d.shape, fn)
    if mask is not None:
        ok &= mask
    if max_disp is None:
        max_disp = float(d[ok].max()) if ok.any() else min_disp + 1.0
    if not np.isfinite(max_disp) or not np.isfinite(min_disp):
        raise ValueError(f"{fn}: `max_disp` and `min_disp` must be finite, got {max_disp} and {min_disp}")
    span = max_disp - min_disp if max_disp > min_disp else 1.0
    scaled = np.clip((np.where(ok, d, min_disp) - min_disp) / span, 0.0, 1.0)
    u8 = (scaled * 255.0 + 0.5).astype(np.uint8)
    if colormap == "gray":
        rgb = np.repeat(u8[..., None], 3, axis=2)
    else:
        rgb = cv2.applyColorMap(u8, _colormap_id(colormap))[..., ::-1].copy()
    rgb[~ok] = 0
    return rgb


def _normalised_errors(pred: ArrayLike, target: ArrayLike, valid: ArrayLike | None, threshold: float,
                       rel_threshold: float | None, fn: str) -> tuple[np.ndarray, np.ndarray]:
    """``(has_gt, norm)``: where ground truth exists, and the error over the threshold (``inf`` for a hole)."""
    p = _as_map(pred, "pred", fn)
    t = _as_map(target, "target", fn)
    check_same_shape(p, t, ("pred", "target"), fn)
    check_positive(threshold, "threshold", fn)
    if rel_threshold is not None and not rel_threshold > 0:
        raise InputError(f"{fn}: `rel_threshold` must be positive or None, got {rel_threshold}")
    mask = _as_mask(valid, p.shape, fn)
    has_gt = np.isfinite(t) & ((t > 0) if mask is None else mask)
    hole = ~np.isfinite(p) | (p < 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.where(hole, np.inf, np.abs(np.nan_to_num(p) - np.nan_to_num(t)))
        norm = err / threshold
        if rel_threshold is not None:
            norm = np.minimum(norm, err / (rel_threshold * np.abs(t)))
        norm = np.where(hole, np.inf, np.nan_to_num(norm, nan=np.inf))
    return has_gt, norm


def error_rate(
    pred: ArrayLike,
    target: ArrayLike,
    valid: ArrayLike | None = None,
    threshold: float = 3.0,
    rel_threshold: float | None = None,
) -> float:
    """Percentage of the ground-truth pixels that :func:`error_map` paints red (wrong), ``nan`` without any.

    Args:
        pred: predicted disparity.
        target: ground truth (0 or non-finite = none when ``valid`` is ``None``).
        valid: optional bool mask of the pixels with ground truth.
        threshold: outlier threshold in pixels (bad-``threshold``).
        rel_threshold: optional relative threshold, as in :func:`error_map`.
    """
    has_gt, norm = _normalised_errors(pred, target, valid, threshold, rel_threshold, "error_rate")
    count = int(has_gt.sum())
    return 100.0 * float((norm[has_gt] > 1.0).sum()) / count if count else float("nan")


def error_map(
    pred: ArrayLike,
    target: ArrayLike,
    valid: ArrayLike | None = None,
    threshold: float = 3.0,
    style: Literal["overlay", "kitti"] = "overlay",
    rel_threshold: float | None = None,
) -> np.ndarray:
    """Picture of disparity errors where ground truth exists; pixels without ground truth are black.

    * ``"overlay"``: green = correct, red = wrong. Wrong = hole (non-finite or negative prediction) or
      ``|pred - target| > threshold`` (and ``> rel_threshold * target`` when given, the KITTI 2015 rule).
    * ``"kitti"``: the devkit's log colour scale (:data:`KITTI_ERROR_COLORS`) of the normalised error
      ``|e| / threshold`` (or ``min(|e| / threshold, |e| / (rel_threshold * target))``); blue shades are below the
      threshold, orange to dark red above; holes take the darkest red.

    Args:
        pred: predicted disparity ``(H,W)``, ``(1,H,W)`` or ``(H,W,1)``.
        target: ground truth of the same shape; 0 or non-finite = none when ``valid`` is ``None``.
        valid: optional bool mask of the pixels with ground truth (combined with a finite target).
        threshold: outlier threshold in pixels.
        style: ``"overlay"`` or ``"kitti"``.
        rel_threshold: optional relative threshold (0.05 for KITTI 2015 D1).

    Returns:
        ``(H,W,3)`` uint8 RGB.
    """
    fn = "error_map"
    has_gt, norm = _normalised_errors(pred, target, valid, threshold, rel_threshold, fn)
    out = np.zeros((*norm.shape, 3), dtype=np.uint8)
    if style == "overlay":
        wrong = norm > 1.0
        out[has_gt & ~wrong] = (0, 255, 0)
        out[has_gt & wrong] = (255, 0, 0)
    elif style == "kitti":
        for low, high, r, g, b in KITTI_ERROR_COLORS:
            out[has_gt & (norm >= low) & (norm < high)] = (r, g, b)
        out[has_gt & np.isinf(norm)] = KITTI_ERROR_COLORS[-1][2:]
    else:
        raise InputError(f"{fn}: `style` must be 'overlay' or 'kitti', got {style!r}")
    return out
