"""Affine patch warps (functional core of patch sampling): source -> patch maps, cut-outs and source windows.

Each patch is cut out through one affine map (source -> patch)::

    translate((ws-1)/2) · shear_x(shear) · rotate(phi) · scale(sx, sy) · translate(tx, ty) · translate(-col, -row)

resampled bicubically with zero fill (:func:`extract_patch`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from stereo_lightning.data.augmentation import WarpParams

__all__ = ["extract_patch", "patch_inverse_transform", "patch_source_window", "patch_transform", "warp_patch"]


def patch_transform(row: float, col: float, patch_size: int, params: WarpParams | None = None) -> np.ndarray:
    """The affine map from source-image coordinates ``(x, y)`` to patch coordinates, as a ``(2, 3)`` matrix.

    ``translate((ws-1)/2) · shear · rotate · scale · translate(tx, ty) · translate(-col, -row)``, where the
    rotation is ``[[cos, sin], [-sin, cos]]`` and the shear ``[[1, shear], [0, 1]]``; without ``params`` only
    the two translations (the patch centre is source point ``(col, row)``).

    Args:
        row: source row of the patch centre (real-valued).
        col: source column of the patch centre (real-valued).
        patch_size: ``ws``, the side of the square patch.
        params: warp parameters, ``None`` for a plain cut-out.

    Returns:
        float64 ``(2, 3)`` matrix ``M`` with ``[u, v] = M @ [x, y, 1]``.
    """
    m = np.array([[1.0, 0.0, -float(col)], [0.0, 1.0, -float(row)], [0.0, 0.0, 1.0]])
    if params is not None:
        c, s = math.cos(params.phi), math.sin(params.phi)
        m = np.array([[1.0, 0.0, params.tx], [0.0, 1.0, params.ty], [0.0, 0.0, 1.0]]) @ m
        m = np.array([[params.sx, 0.0, 0.0], [0.0, params.sy, 0.0], [0.0, 0.0, 1.0]]) @ m
        m = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ m
        m = np.array([[1.0, params.shear, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ m
    half = (patch_size - 1) / 2.0
    m = np.array([[1.0, 0.0, half], [0.0, 1.0, half], [0.0, 0.0, 1.0]]) @ m
    return m[:2]


def patch_inverse_transform(
    row: float, col: float, patch_size: int, params: WarpParams | None = None
) -> np.ndarray:
    """The inverse of :func:`patch_transform` (patch -> source), in closed form.

    With ``A = shear · rotate · scale``: ``source = A⁻¹ (patch - (ws-1)/2) + (col - tx, row - ty)``.

    Args:
        row: source row of the patch centre.
        col: source column of the patch centre.
        patch_size: side of the square patch.
        params: warp parameters, ``None`` for a plain cut-out.

    Returns:
        float64 ``(2, 3)`` matrix, as ``cv2.warpAffine`` takes it with ``WARP_INVERSE_MAP``.
    """
    half = (patch_size - 1) / 2.0
    if params is None:
        return np.array([[1.0, 0.0, float(col) - half], [0.0, 1.0, float(row) - half]])
    c, s = math.cos(params.phi), math.sin(params.phi)
    k, sx, sy = params.shear, params.sx, params.sy
    # A = [[1, k], [0, 1]] @ [[c, s], [-s, c]] @ diag(sx, sy)
    a, b = (c - k * s) * sx, (s + k * c) * sy
    cc, d = -s * sx, c * sy
    det = a * d - b * cc
    ia, ib, ic, id_ = d / det, -b / det, -cc / det, a / det
    ox, oy = float(col) - params.tx, float(row) - params.ty
    return np.array([[ia, ib, ox - half * (ia + ib)], [ic, id_, oy - half * (ic + id_)]])


def warp_patch(image: np.ndarray, inverse: np.ndarray, patch_size: int) -> np.ndarray:
    """Resample a ``patch_size`` square patch of ``image`` through ``inverse`` (patch -> source), bicubic, zero fill.

    Args:
        image: ``(H, W)`` or ``(H, W, C)`` float32 array.
        inverse: ``(2, 3)`` patch -> source matrix (:func:`patch_inverse_transform`).
        patch_size: side of the patch.

    Returns:
        ``(C, p, p)`` float32 array.
    """
    out = cv2.warpAffine(image, inverse, (patch_size, patch_size), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out[None] if out.ndim == 2 else np.ascontiguousarray(np.moveaxis(out, -1, 0))


def _check_hwc(image: np.ndarray, name: str) -> None:
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] > 4):
        shape = getattr(image, "shape", None)
        raise ValueError(f"{name}: expected an (H, W) or (H, W, C) numpy array with C <= 4, got shape {shape}")


def extract_patch(
    image: np.ndarray, row: float, col: float, patch_size: int, params: WarpParams | None = None
) -> np.ndarray:
    """Cut one patch out of an image through :func:`patch_transform`, bicubic with zero fill.

    Args:
        image: ``(H, W)`` or ``(H, W, C)`` float32 array (OpenCV layout).
        row: source row of the patch centre.
        col: source column of the patch centre.
        patch_size: side of the square patch.
        params: warp and photometric parameters; ``None`` for a plain cut-out.

    Returns:
        ``(C, patch_size, patch_size)`` float32.
    """
    _check_hwc(image, "image")
    if patch_size < 1:
        raise ValueError(f"patch_size: expected >= 1, got {patch_size}")
    inverse = patch_inverse_transform(row, col, patch_size, params)
    patch = warp_patch(np.asarray(image, dtype=np.float32), inverse, patch_size)
    if params is not None:
        patch = patch * np.float32(params.contrast) + np.float32(params.brightness)
    return patch.astype(np.float32, copy=False)


def patch_source_window(
    inverse: np.ndarray, patch_size: int, height: int, width: int, margin: int = 3
) -> tuple[int, int, int, int]:
    """Source rows/columns a patch reads: the bounding box of its corners, widened for the bicubic taps.

    Args:
        inverse: ``(2, 3)`` patch -> source matrix (the inverse of :func:`patch_transform`).
        patch_size: side of the patch.
        height: source image height.
        width: source image width.
        margin: extra pixels on each side (bicubic reads ``floor(x) - 1 .. floor(x) + 2``).

    Returns:
        ``(r0, r1, c0, c1)``, half-open and clipped to the image; empty when the patch lies outside it.
    """
    e = float(patch_size - 1)
    corners = np.array([[0.0, 0.0, 1.0], [e, 0.0, 1.0], [0.0, e, 1.0], [e, e, 1.0]]) @ inverse.T
    x0, y0 = np.floor(corners.min(axis=0)) - margin
    x1, y1 = np.ceil(corners.max(axis=0)) + margin + 1
    r0, r1 = int(min(max(y0, 0), height)), int(min(max(y1, 0), height))
    c0, c1 = int(min(max(x0, 0), width)), int(min(max(x1, 0), width))
    return r0, r1, c0, c1
